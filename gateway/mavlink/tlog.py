"""Telemetry log (`.tlog`) of every frame the gateway routed, in MAVProxy's format.

Each record is an 8-byte big-endian unsigned count of microseconds since the Unix epoch, then the raw
MAVLink frame (v1 or v2, signature included) exactly as it went out. pymavlink reads it
(`mavutil.mavlink_connection("x.tlog")`, `mavlogdump.py x.tlog`), as do MAVProxy, MAVExplorer and QGC.

Off the hot path: `record()` / `record_many()` append `(time.time(), frames)` to a deque (thread-safe, no
I/O); a writer thread packs and writes the queue every `flush_interval` s, and `close()` writes what is
left. If the writer falls behind by more than `max_pending` entries, or the disk fails, frames are
counted in `dropped` instead of growing memory or raising on the I/O thread (`error` keeps the first
OSError). The file obeys the rules it is given (`LogRules`: the app passes the log directory's,
gateway.logfiles.LogControl: size cap, free space, armed only); without them it is written plainly.

The gateway adds its writer to the router as its sink (`Router.add_sink`, the one recording path): every
frame read from the vehicle link (as it arrived, one entry per datagram or read), every GCS frame forwarded
to the vehicle (as sent; a rewritten command after the command as it arrived, so a replay shows both), every
GCS frame the gateway kept from the vehicle, and the gateway's own frames to either side: the vehicle's side
of the traffic, like MAVProxy's, and what the gateway did with it. Traffic between two GCSs only is not
recorded.
"""

from __future__ import annotations

import struct
import threading
import time
from collections import deque
from pathlib import Path
from typing import BinaryIO, Callable, Protocol, Sequence

from gateway.mavlink.router import Disposition

_USEC = struct.Struct(">Q")     # the tlog's own record header: microseconds since the epoch, big endian


class LogFile(Protocol):
    """A log file the writer appends to (gateway.logfiles.RotatingFile)."""

    @property
    def closed(self) -> bool: ...

    def write(self, data: bytes | bytearray) -> bool:
        """Append `data`; False if it was not written (logging stopped). May raise OSError."""

    def close(self) -> None: ...


class LogRules(Protocol):
    """Whether a record may be kept, what happens on a disk error, and the file (gateway.logfiles.LogControl)."""

    @property
    def error(self) -> OSError | None: ...

    def recording(self) -> bool:
        """True if a record made now may be kept."""

    def fail(self, error: OSError) -> None:
        """A write failed: stop logging."""

    def open(self, path: Path) -> LogFile:
        """The file at `path` (parents made, an existing file truncated). Raises OSError."""


class _PlainFile:
    """A file written as it is asked: no cap, no rules (a writer given no LogRules)."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO | None = open(path, "wb")

    @property
    def closed(self) -> bool:
        return self._file is None

    def write(self, data: bytes | bytearray) -> bool:
        if self._file is None:
            return False
        self._file.write(data)
        self._file.flush()
        return True

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


class _NoRules:
    """Every record kept; the first disk error stops the writer."""

    def __init__(self) -> None:
        self.error: OSError | None = None

    def recording(self) -> bool:
        return self.error is None

    def fail(self, error: OSError) -> None:
        self.error = self.error or error

    def open(self, path: Path) -> LogFile:
        return _PlainFile(path)


class TlogWriter:
    """Writes a `.tlog` at `path` (parent directories created, an existing file truncated).

    flush_interval: s between writer-thread flushes. max_pending: frames queued at most between flushes.
    Counters: frames_written, bytes_written (file bytes, timestamps included), dropped.
    """

    def __init__(self, path: str | Path, flush_interval: float = 0.5, max_pending: int = 500_000,
                 control: LogRules | None = None, wall: Callable[[], float] = time.time) -> None:
        self.path = Path(path)
        self.wall = wall                       # "now" for frames recorded without a time (Unix s)
        self.control: LogRules = control or _NoRules()
        self._file = self.control.open(self.path)
        self.flush_interval = flush_interval
        self.max_pending = max_pending
        self.frames_written = 0
        self.bytes_written = 0
        self.dropped = 0
        self.error: OSError | None = None
        # entries: (Unix time, a frame) or (Unix time, [(frame, ...), ...]): a batch as Link.read_raw yields it
        self._queue: deque[tuple[float, object]] = deque()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="tlog", daemon=True)
        self._thread.start()

    def record(self, frame: bytes, t: float | None = None) -> None:
        """Queue one frame (bytes as sent) with its time `t` (s, Unix epoch; default now). Never blocks."""
        if len(self._queue) >= self.max_pending or self._closed or not self.control.recording():
            self.dropped += 1
            return
        self._queue.append((self.wall() if t is None else t, frame))

    def record_many(self, frames: Sequence[bytes], t: float | None = None) -> None:
        """Queue several frames with one time `t` (s, Unix epoch; default now) as one entry. Never blocks."""
        self.record_batch([(f,) for f in frames], t)

    def record_frame(self, frame: bytes, disposition: Disposition, original: bytes | None = None) -> None:
        """A frame the router shows its sink (gateway.mavlink.router.FrameSink): written as it went (or was
        kept), a rewritten one after its `original`. Never blocks."""
        if original is None:
            self.record(frame)
        else:
            self.record_batch(((original,), (frame,)))

    def record_batch(self, raws: Sequence[Sequence[object]], t: float | None = None) -> None:
        """Queue the frames `r[0] for r in raws` (the batches Link.read_raw yields, kept as they are: no
        copying on the I/O thread) with one time `t` (default now). Never blocks."""
        if len(self._queue) >= self.max_pending or self._closed or not self.control.recording():
            self.dropped += len(raws)
            return
        self._queue.append((self.wall() if t is None else t, raws))

    def flush(self) -> None:
        """Write every queued frame now (any thread)."""
        with self._lock:
            queue = self._queue
            n = len(queue)
            if n == 0 or self._file.closed:
                return
            batch = [queue.popleft() for _ in range(n)]
            pack = _USEC.pack
            data = bytearray()
            count = 0
            for t, item in batch:
                stamp = pack(int(t * 1e6))
                if isinstance(item, (bytes, bytearray, memoryview)):
                    data += stamp
                    data += item
                    count += 1
                else:
                    for raw in item:                    # type: ignore[attr-defined]
                        data += stamp
                        data += raw[0]
                        count += 1
            if self.error is not None:
                self.dropped += count
                return
            try:
                written = self._file.write(data)          # False once logging stopped
            except OSError as e:
                self.control.fail(e)
                written = False
            if not written:
                self.error = self.error or self.control.error
                self.dropped += count
                return
            self.frames_written += count
            self.bytes_written += len(data)

    def close(self) -> None:
        """Stop the writer thread, write the rest, close the file. Later `record()` calls are dropped."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.flush()
        with self._lock:
            try:
                self._file.close()
            except OSError as e:
                self.error = self.error or e

    def __enter__(self) -> "TlogWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _run(self) -> None:
        while not self._stop.wait(self.flush_interval):
            self.flush()
