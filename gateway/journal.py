"""The gateway's log on stderr, written so that journald files every line at its priority.

Priorities are syslog's (0 emergency .. 7 debug), which MAVLink's MAV_SEVERITY copies number for number;
`level_of(severity)` maps a STATUSTEXT severity to a `logging` level (NOTICE, 5, gets its own level,
`NOTICE` = 25, between INFO and WARNING), and `priority_of(level)` maps back.

Under systemd (stderr is the journal stream named by $JOURNAL_STREAM, "DEVICE:INODE", as systemd.exec(5)
says to check) every line starts with `<N>`, the syslog priority: journald's `SyslogLevelPrefix=` (on by
default) strips the prefix and files the line at that priority, so `journalctl -p warning` shows the
warnings. Elsewhere lines are plain `gateway: message`.

Two kinds of logger: the modules' own (`gateway.*`, at the level of `-v`/`-q`: WARNING by default) and the
operator's, `OPERATOR` (`gateway.operator.*`: every STATUSTEXT the gateway sends, the start banner), which
stays at INFO also without `-v` (WARNING with `-q`): what the GCS is told is always in the journal.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import TextIO

NOTICE = 25
OPERATOR = "gateway.operator"
logging.addLevelName(NOTICE, "NOTICE")

#: MAV_SEVERITY / syslog priority -> logging level.
_LEVELS = (logging.CRITICAL, logging.CRITICAL, logging.CRITICAL, logging.ERROR, logging.WARNING, NOTICE,
           logging.INFO, logging.DEBUG)
#: logging level -> syslog priority, highest level first.
_PRIORITIES = ((logging.CRITICAL, 2), (logging.ERROR, 3), (logging.WARNING, 4), (NOTICE, 5), (logging.INFO, 6))
DEBUG_PRIORITY = 7
ERR, NOTICE_PRIORITY, INFO_PRIORITY = 3, 5, 6
_on_journal = False             # set by setup(): whether stderr is the journal stream


def level_of(severity: int) -> int:
    """The logging level of a MAV_SEVERITY (0 EMERGENCY .. 7 DEBUG; out of range: the nearest end)."""
    return _LEVELS[min(max(int(severity), 0), len(_LEVELS) - 1)]


def priority_of(level: int) -> int:
    """The syslog priority of a logging level (CRITICAL 2 .. INFO 6, below INFO 7)."""
    for floor, priority in _PRIORITIES:
        if level >= floor:
            return priority
    return DEBUG_PRIORITY


def is_journal(stream: TextIO, environ: dict[str, str] | None = None) -> bool:
    """True if `stream` is the journal stream systemd connected ($JOURNAL_STREAM names its device:inode)."""
    value = (os.environ if environ is None else environ).get("JOURNAL_STREAM", "")
    dev, sep, ino = value.partition(":")
    if not sep:
        return False
    try:
        st = os.fstat(stream.fileno())
        return (st.st_dev, st.st_ino) == (int(dev), int(ino))
    except (OSError, ValueError, AttributeError):
        return False


class _JournalFormatter(logging.Formatter):
    """`<N>gateway: message`, N the record's syslog priority."""

    def format(self, record: logging.LogRecord) -> str:
        return f"<{priority_of(record.levelno)}>{super().format(record)}"


def setup(verbose: int, quiet: bool, stream: TextIO | None = None) -> bool:
    """Configure logging to `stream` (default stderr): the modules at WARNING (`verbose` 1: INFO, 2: DEBUG,
    `quiet`: ERROR), the operator's logger at INFO (WARNING when quiet; DEBUG with -vv). Return whether
    lines carry journald priority prefixes."""
    out = sys.stderr if stream is None else stream
    level = logging.ERROR if quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[min(verbose, 2)]
    global _on_journal
    journal = _on_journal = is_journal(out)
    handler = logging.StreamHandler(out)
    fmt = "gateway: %(message)s"
    handler.setFormatter(_JournalFormatter(fmt) if journal else logging.Formatter(fmt))
    root = logging.getLogger()
    for old in list(root.handlers):
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(level)
    logging.getLogger(OPERATOR).setLevel(logging.WARNING if quiet else min(level, logging.INFO))
    return journal



def prefixed(text: str, priority: int) -> str:
    """`text` as a line written straight to stderr (not through logging: the status line, the stop summary,
    a fatal error): with journald's `<N>` prefix once setup() found the journal stream, else unchanged."""
    return f"<{priority}>{text}" if _on_journal else text
