"""Flight log: one CSV row per filter decision, written in batches off the I/O thread.

`record()` only appends a tuple to a deque (the hot path; deque append/popleft are thread-safe); a writer
thread drains and writes it every `flush_interval` s, and `close()` writes the rest. Columns:

    t          s, Unix time (wall clock, so the log lines up with other logs of the same flight)
    z, vz      m, m/s: NED, relative to home (height = -z), as the filter saw them (last known if stale)
    h          barrier value at that state (nan when it could not be evaluated)
    nominal    commanded normalised thrust (nan when the command was unusable)
    filtered   thrust sent (or that would have been sent, in monitor-only mode)
    active     1 if the sent thrust differs from the nominal
    infeasible 1 if the constraints could not all hold
    fallback   1 if the fail-safe replaced the command
    reemitted  1 for a decision of the held-setpoint service, 0 for an arriving command
    reason     why ('' for plain filtering)
    hover      hover thrust the filter used (normalised)
    hover_est  the online hover-thrust estimate (nan until one; see gateway.vehicle.hover)
    ceiling    m above home, the configured ceiling at that moment (parameters may change in flight)
    boundary   m above home, ceiling - margin: the height the filter keeps the vehicle under
    semantics  what the thrust field meant: thrust | climb_rate

Under `thrust_semantics: climb_rate`, nominal/filtered are the thrust field read as a climb-rate demand
(0.5 = hold) and h is the distance to the boundary in metres (the first-order barrier).

The file obeys the log directory's rules (`gateway.logfiles`: size cap and rotation, free space, armed
only, stop on the first disk error); at most `max_pending` rows wait for the writer, the rest are counted
in `dropped`.
"""

from __future__ import annotations

import csv
import io
from collections import deque
import threading
import time
from pathlib import Path

from gateway.guards.attitude import Decision
from gateway.logfiles import LogControl, RotatingFile

COLUMNS = ("t", "z", "vz", "h", "nominal", "filtered", "active", "infeasible", "fallback", "reemitted", "reason",
           "hover", "hover_est", "ceiling", "boundary", "semantics")


class FlightLog:
    """CSV flight log at `path`; `record` is cheap and thread-safe, `close` flushes and stops the writer.

    Decision times are monotonic seconds; `clock_offset` (s; default: time.time() - time.monotonic() now)
    turns them into Unix time. `context` is the
    tuple (hover_est, ceiling_m, boundary_m, semantics) written with every row; the owner replaces it when
    it changes.
    """

    def __init__(self, path: str | Path, flush_interval: float = 0.5, control: LogControl | None = None,
                 max_pending: int = 100_000, clock_offset: float | None = None) -> None:
        self.path = Path(path)
        self.control = control or LogControl(self.path.parent)
        self._text = io.StringIO()
        self._writer = csv.writer(self._text)
        self._writer.writerow(COLUMNS)
        self._file = RotatingFile(self.path, self.control, self._take_text())
        self.max_pending = max_pending
        self.dropped = 0
        self._rows: deque[tuple[Decision, tuple[float, float, float, str]]] = deque()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.clock_offset = time.time() - time.monotonic() if clock_offset is None else clock_offset
        self.flush_interval = flush_interval
        self.rows_written = 0
        self.context: tuple[float, float, float, str] = (float("nan"), float("nan"), float("nan"), "thrust")
        self._thread = threading.Thread(target=self._run, name="flightlog", daemon=True)
        self._thread.start()

    def record(self, d: Decision) -> None:
        """Queue one decision (called on the I/O thread); dropped (counted) when the logs may not record."""
        if len(self._rows) >= self.max_pending or not self.control.recording():
            self.dropped += 1
            return
        self._rows.append((d, self.context))

    def flush(self) -> None:
        """Write every queued row now."""
        with self._lock:
            if self._file.closed:
                return
            rows = [self._rows.popleft() for _ in range(len(self._rows))]
            if not rows:
                return
            off = self.clock_offset
            self._writer.writerows(
                (f"{d.t + off:.6f}", f"{d.z:.4f}", f"{d.vz:.4f}", f"{d.h:.4f}", f"{d.nominal:.5f}",
                 f"{d.filtered:.5f}", int(d.active), int(d.infeasible), int(d.fallback), int(d.reemitted),
                 d.reason, f"{d.hover:.4f}", f"{est:.4f}", f"{ceiling:.3f}", f"{boundary:.3f}", semantics)
                for d, (est, ceiling, boundary, semantics) in rows)
            if self._file.write(self._take_text()):
                self.rows_written += len(rows)
            else:
                self.dropped += len(rows)

    def _take_text(self) -> bytes:
        """The CSV text formatted since the last call, as bytes."""
        data = self._text.getvalue().encode("utf-8")
        self._text.seek(0)
        self._text.truncate()
        return data

    def close(self) -> None:
        """Stop the writer thread, write what is left, close the file."""
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.flush()
        with self._lock:
            self._file.close()

    def _run(self) -> None:
        while not self._stop.wait(self.flush_interval):
            self.flush()
