"""systemd's notification protocol (sd_notify) without a library: READY, WATCHDOG, STOPPING, STATUS.

Under a unit with `Type=notify`, systemd passes the path of a datagram socket in $NOTIFY_SOCKET (a file
path, or an abstract-namespace name written with a leading '@'); each notification is one datagram of
`KEY=VALUE` lines (sd_notify(3)). With `WatchdogSec=`, systemd also sets $WATCHDOG_USEC (microseconds)
and $WATCHDOG_PID; the service must send `WATCHDOG=1` more often than that, else systemd kills and
(with `Restart=`) restarts it. The gateway sends it from a router timer (`Notifier.watchdog_period_s`, half
the watchdog time, as sd_watchdog_enabled(3) advises): the notification goes out only while the router's
loop turns, so a hung loop is a restart.

Outside systemd ($NOTIFY_SOCKET unset) every call is a no-op. Sending never blocks and never raises: a
notification that cannot be delivered (systemd gone) is counted in `failures`.
"""

from __future__ import annotations

import os
import socket
from typing import Mapping

NOTIFY_SOCKET = "NOTIFY_SOCKET"
WATCHDOG_USEC = "WATCHDOG_USEC"
WATCHDOG_PID = "WATCHDOG_PID"


class Notifier:
    """Notifications to the service manager named by `environ` (default: the process environment).

    enabled: a notify socket is set. watchdog_period_s: s between WATCHDOG=1 notifications (half of
    $WATCHDOG_USEC), or None when systemd watches no watchdog for this process.
    """

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        path = env.get(NOTIFY_SOCKET, "")
        self._address = ("\0" + path[1:]) if path.startswith("@") else path
        self._sock: socket.socket | None = None
        self.failures = 0
        self.sent = 0
        self.watchdog_period_s = _watchdog_period(env) if path else None

    @property
    def enabled(self) -> bool:
        return bool(self._address)

    def notify(self, **fields: str | int) -> bool:
        """Send one notification of `KEY=VALUE` lines (`notify(READY=1, STATUS="...")`); True if delivered."""
        if not self._address:
            return False
        text = "\n".join(f"{key}={value}" for key, value in fields.items())
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            self._sock.sendto(text.encode("utf-8", "replace"), self._address)
        except OSError:
            self.failures += 1
            return False
        self.sent += 1
        return True

    def ready(self, status: str) -> bool:
        """READY=1 with a STATUS text: the links are open and the router is about to run."""
        return self.notify(READY=1, STATUS=status)

    def watchdog(self) -> bool:
        """WATCHDOG=1: the router's loop is turning (call from a router timer only)."""
        return self.notify(WATCHDOG=1)

    def stopping(self) -> bool:
        """STOPPING=1: a clean shutdown began."""
        return self.notify(STOPPING=1)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _watchdog_period(env: Mapping[str, str]) -> float | None:
    """Half of $WATCHDOG_USEC in s, if the watchdog is meant for this process ($WATCHDOG_PID, when set, is
    ours); None when there is no (valid) watchdog."""
    pid = env.get(WATCHDOG_PID)
    if pid is not None and pid.strip() != str(os.getpid()):
        return None
    try:
        usec = int(env.get(WATCHDOG_USEC, ""))
    except ValueError:
        return None
    return usec / 2e6 if usec > 0 else None
