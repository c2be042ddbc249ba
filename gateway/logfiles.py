"""The log directory's rules, shared by the flight log, the guards' event log and the tlog.

`LogSettings` is the `logs:` section of the gateway YAML:

    max_log_mb    MB (10^6 bytes), the most one log file grows to: at the cap it is moved to NAME.old
                  (replacing an older one) and a new NAME begun (the CSVs with their header again), so
                  one run's files take at most twice the cap each.
    keep_logs     runs kept in the directory, the current one included: at start, the files of the older
                  runs beyond this many are deleted (0: keep every run). The current run is never
                  deleted, whatever the clock says (see `LogControl.prune`).
    min_free_mb   MB; logging stops when the log file system has less free space than this (checked at
                  most once a second, before writing).
    armed_only    record only while the vehicle is armed (the gateway tells `LogControl.armed`).

`LogControl` is the one switch every writer asks before it records or writes: logging stops for good on
the first disk error (`fail`, with the OSError) or when free space runs low, and every later record is
dropped at once (counted), so memory stays bounded and the I/O thread never raises; the gateway goes on
filtering. `take_notice()` returns the reason once, for the one STATUSTEXT the owner sends from its own
thread; `stopped` keeps it for the status line. `RotatingFile` is a log file that obeys the cap.
"""

from __future__ import annotations

import os
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from gateway.safety.checks import ConfigError, section_fields

MB = 1_000_000
FREE_CHECK_PERIOD_S = 1.0
STAMP = re.compile(r"^gateway-(?:flight-|guards-)?(\d{8}-\d{6})\.(?:csv|tlog)(?:\.old)?$")


@dataclass(frozen=True)
class LogSettings:
    """The `logs:` section (see the module docstring for units and meaning)."""

    max_log_mb: float = 200.0
    keep_logs: int = 20
    min_free_mb: float = 100.0
    armed_only: bool = False

    def __post_init__(self) -> None:
        for name, lo, hi in (("max_log_mb", 0.01, 1e6), ("min_free_mb", 0.0, 1e6)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
                raise ConfigError(f"logs.{name}", f"must be a number in {lo:g}..{hi:g} MB, got {v!r}")
            object.__setattr__(self, name, float(v))
        if isinstance(self.keep_logs, bool) or not isinstance(self.keep_logs, int) or self.keep_logs < 0:
            raise ConfigError("logs.keep_logs", f"must be a whole number >= 0, got {self.keep_logs!r}")
        if not isinstance(self.armed_only, bool):
            raise ConfigError("logs.armed_only", f"must be true or false, got {self.armed_only!r}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> "LogSettings":
        """Build from the YAML section; unknown keys and bad values raise ConfigError."""
        return cls(**section_fields(cls, "logs", data))


class LogControl:
    """Whether the logs may record and write now (any thread). See the module docstring.

    free_bytes(path) -> bytes free on the file system of `path` (default: os.statvfs); clock: monotonic s.
    """

    def __init__(self, directory: str | Path, settings: LogSettings = LogSettings(),
                 free_bytes: Callable[[Path], int] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.directory = Path(directory)
        self.settings = settings
        self.armed = False
        self.stopped: str | None = None       # why logging stopped (None: it did not)
        self.error: OSError | None = None     # the disk error that stopped it, if one did
        self.dropped = 0                      # records not written because logging was off or stopped
        self._free_bytes = free_bytes or _statvfs_free
        self._clock = clock
        self._free_checked = -float("inf")
        self._notice: str | None = None
        self._lock = threading.Lock()

    def recording(self) -> bool:
        """True if a record made now may be kept (not stopped; armed, with armed_only). Counts the others."""
        if self.stopped is None and (self.armed or not self.settings.armed_only):
            return True
        self.dropped += 1
        return False

    def may_write(self) -> bool:
        """True if a writer may write now: not stopped, and enough free space (checked once a second)."""
        if self.stopped is not None:
            return False
        now = self._clock()
        if now - self._free_checked >= FREE_CHECK_PERIOD_S:
            self._free_checked = now
            try:
                free = self._free_bytes(self.directory)
            except OSError as e:
                self.fail(e)
                return False
            if free < self.settings.min_free_mb * MB:
                self._stop(f"less than {self.settings.min_free_mb:g} MB free in {self.directory}")
                return False
        return True

    def open(self, path: str | Path, header: bytes = b"") -> RotatingFile:
        """A file at `path` that obeys these rules (`RotatingFile`); raises OSError (logging stopped)."""
        return RotatingFile(path, self, header)

    def fail(self, error: OSError) -> None:
        """A write, flush or open failed: stop logging (the first reason is kept)."""
        if self.error is None:
            self.error = error
        self._stop(f"{error.strerror or error} in {self.directory}")

    def status(self) -> str:
        """For the status line: 'log on', 'log waiting for arming' (armed_only, disarmed) or
        'LOG STOPPED: REASON'."""
        if self.stopped is not None:
            return f"LOG STOPPED: {self.stopped}"
        return "log waiting for arming" if self.settings.armed_only and not self.armed else "log on"

    def tick(self, armed: bool) -> str | None:
        """Call from the owner's thread about ten times a second: note whether the vehicle is armed, and
        return the notice to send (see `take_notice`)."""
        self.armed = armed
        return self.take_notice()

    def take_notice(self) -> str | None:
        """'logging stopped: REASON' once after logging stopped, then None."""
        with self._lock:
            notice, self._notice = self._notice, None
        return notice

    def prune(self, current: Iterable[str | Path] = (), keep: int | None = None) -> list[Path]:
        """Delete the files of all but the newest `keep` (default settings.keep_logs) runs; return them.

        A run is the files sharing one stamp in their name (`STAMP`). `current` are the files of the run
        being recorded: their run (all their stamps, should they straddle a second) is always kept and
        counts as one of the `keep`. The other runs are ranked by their stamp, newest first. The wall
        clock is the only source of both the stamp and a file's modification time, so when it was set
        back (a companion computer without a real-time clock, a GPS time fix), older runs can carry later
        stamps than the current one; ranking by modification time would not help (the same wrong clock
        set it, and a copy or a backup tool changes it), so the stamp, which the operator also sees, is
        kept as the order and the current run is exempted by name instead of by its place in the order.
        """
        keep = self.settings.keep_logs if keep is None else keep
        if keep <= 0 or not self.directory.is_dir():
            return []
        current_stamps = {m.group(1) for m in (STAMP.match(Path(c).name) for c in current) if m}
        runs: dict[str, list[Path]] = {}
        for p in self.directory.iterdir():
            m = STAMP.match(p.name)
            if m and m.group(1) not in current_stamps and p.is_file():
                runs.setdefault(m.group(1), []).append(p)
        others = keep - 1 if current_stamps else keep
        removed = []
        for stamp in sorted(runs, reverse=True)[others:]:
            for p in runs[stamp]:
                try:
                    p.unlink()
                    removed.append(p)
                except OSError:
                    pass
        return removed

    def _stop(self, reason: str) -> None:
        with self._lock:
            if self.stopped is None:
                self.stopped = reason
                self._notice = f"logging stopped: {reason}"


class RotatingFile:
    """A log file at `path` that obeys `control`: written only while `control.may_write()`, moved to
    PATH.old at `control.settings.max_log_mb` and begun again with `header`. An OSError stops logging
    (`control.fail`) instead of raising. Data and header are bytes."""

    def __init__(self, path: str | Path, control: LogControl, header: bytes = b"") -> None:
        self.path = Path(path)
        self.control = control
        self.header = header
        self.size = 0
        self.rotations = 0
        self._file = None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._open()
        except OSError as e:
            control.fail(e)
            raise

    def write(self, data: bytes | bytearray) -> bool:
        """Write `data` (one batch of whole records); False if it was not written (logging stopped)."""
        if self._file is None or not self.control.may_write():
            return False
        try:
            if self.size + len(data) > self.control.settings.max_log_mb * MB and self.size > len(self.header):
                self._file.close()
                os.replace(self.path, self.path.with_name(self.path.name + ".old"))
                self.rotations += 1
                self._open()
            self._file.write(data)
            self._file.flush()
        except OSError as e:
            self.control.fail(e)
            self._close_quietly()
            return False
        self.size += len(data)
        return True

    def close(self) -> None:
        """Close the file (errors are the disk's: they stop logging, they do not raise)."""
        if self._file is None:
            return
        try:
            self._file.close()
        except OSError as e:
            self.control.fail(e)
        self._file = None

    @property
    def closed(self) -> bool:
        return self._file is None

    def _open(self) -> None:
        self._file = open(self.path, "wb")
        self.size = 0
        if self.header:
            self._file.write(self.header)
            self._file.flush()
            self.size = len(self.header)

    def _close_quietly(self) -> None:
        try:
            self._file.close()            # type: ignore[union-attr]
        except OSError:
            pass                          # the buffered rest cannot be written either
        self._file = None


def _statvfs_free(path: Path) -> int:
    st = os.statvfs(path)
    return st.f_bavail * st.f_frsize
