"""The guards' event log: every `GuardEvent` counted, written to a CSV and announced.

`GuardReporter` (the runner's `EventSink`) counts events by action and by source, writes them to
`gateway-guards-<stamp>.csv` next to the flight log (in batches, by `flush()`), and says so with a STATUSTEXT
when an event carries a notice (rate-limited per kind by the component; an unchanged notice of a kind at
most every NOTICE_REPEAT_S, so a stream clamped the same way for a minute does not say so sixty times).
Times are monotonic seconds; the CSV has Unix time. The CSV obeys the log directory's rules
(`gateway.logfiles`).
"""

from __future__ import annotations

import csv
import io
import time
from pathlib import Path
from typing import Callable

from gateway.guards.events import ACTIONS, GuardEvent
from gateway.logfiles import LogControl, RotatingFile

NOTICE_REPEAT_S = 10.0       # the same notice of the same kind is repeated at most this often

COLUMNS = ("t", "source", "field", "action", "nominal", "sent", "reemitted", "reason")


class GuardReporter:
    """Counts, logs and announces guard events.

    statustext(text, severity, key, now) is the component's rate-limited STATUSTEXT; monitor_only() says
    whether decisions are only being reported (notices are then prefixed "monitor:"). Times are monotonic
    seconds; the CSV has Unix time (monotonic + `clock_offset`; default: the offset now). `stamp`: the
    run's stamp in the CSV's name (default: the local time now).
    """

    def __init__(self, statustext: Callable[[str, int, str | None, float | None], bool],
                 monitor_only: Callable[[], bool], log_dir: str | Path | None = None,
                 control: LogControl | None = None, clock_offset: float | None = None,
                 stamp: str | None = None) -> None:
        self.statustext = statustext
        self.monitor_only = monitor_only
        self.counts: dict[str, int] = {a: 0 for a in ACTIONS}
        self.by_source: dict[tuple[str, str], int] = {}
        self.last: GuardEvent | None = None
        self._last_notice: dict[str, tuple[str, float]] = {}
        self._rows: list[tuple[object, ...]] = []
        self._file = None
        self._writer = None
        self._clock_offset = time.time() - time.monotonic() if clock_offset is None else clock_offset
        self._control = None
        if log_dir is not None:
            path = Path(log_dir) / f"gateway-guards-{stamp or time.strftime('%Y%m%d-%H%M%S')}.csv"
            self._control = control or LogControl(path.parent)
            self._text = io.StringIO()
            self._writer = csv.writer(self._text)
            self._writer.writerow(COLUMNS)
            self._file = RotatingFile(path, self._control, self._take_text())
            self.path: Path | None = path
        else:
            self.path = None

    def report(self, e: GuardEvent) -> None:
        self.counts[e.action] = self.counts.get(e.action, 0) + 1
        key = (e.source.split(" ")[0], e.action)
        self.by_source[key] = self.by_source.get(key, 0) + 1
        self.last = e
        if self._writer is not None and self._control.recording():      # type: ignore[union-attr]
            self._rows.append((f"{e.t + self._clock_offset:.6f}", e.source, e.field, e.action, f"{e.nominal:.4f}",
                               f"{e.sent:.4f}", int(e.reemitted), e.reason))
        if e.notice:
            kind = f"{key[0]} {e.field} {e.action}"
            last = self._last_notice.get(kind)
            if last is not None and last[0] == e.notice and e.t - last[1] < NOTICE_REPEAT_S:
                return
            prefix = "monitor: " if self.monitor_only() else ""
            severity = 4 if e.action in ("deny", "drop") else 5          # WARNING / NOTICE
            if self.statustext(prefix + e.notice, severity, kind, e.t):
                self._last_notice[kind] = (e.notice, e.t)

    def status(self) -> str:
        c = self.counts
        return f"guards clamp {c['clamp']} limit {c['limit']} deny {c['deny']} drop {c['drop']}"

    def flush(self) -> None:
        if self._writer is not None and self._rows and self._file is not None and not self._file.closed:
            self._writer.writerows(self._rows)
            self._rows.clear()
            self._file.write(self._take_text())

    def _take_text(self) -> bytes:
        data = self._text.getvalue().encode("utf-8")
        self._text.seek(0)
        self._text.truncate()
        return data

    def close(self) -> None:
        self.flush()
        if self._file is not None:
            self._file.close()
