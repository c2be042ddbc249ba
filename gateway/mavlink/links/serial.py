"""Serial links through pyserial: URL forms, flow control, reopening a device that went away.

    DEVICE[,BAUD][,rtscts]      /dev/ttyAMA0,921600   /dev/serial/by-id/usb-ArduPilot_Pixhawk6X_...-if00,115200,rtscts
    DEVICE:BAUD                 /dev/ttyUSB0:57600    (MAVProxy/mavlink-router style; BAUD one of STANDARD_BAUDS)

DEVICE is any path (by-id and by-path names included, with ':' in them: a trailing ':NUMBER' is read as the
baud rate only when NUMBER is a standard rate). Default 57600 baud (the SiK radios' and PX4 TELEM's), 8N1;
`rtscts` turns on hardware (RTS/CTS) flow control, which PX4's TELEM ports and ArduPilot's SERIALx with
BRD_SERx_RTSCTS use at high rates. The device is opened exclusively (a second program cannot open it).

pyserial opens and configures the port (raw mode, the rate, flow control; POSIX, and a pty too); the
link then reads and writes its file descriptor without blocking like the TCP links (`gateway.mavlink.links.stream`).
A device that goes away (a USB adapter unplugged, a hangup) is reopened with backoff, and so is one that is
missing when the link is made (a USB adapter not plugged in yet, a udev name not made yet): both are
announced at WARNING (`lost ...; reopening` / `waiting for DEVICE`), and so is the device's return
(`DEVICE opened`). Any other failure at start (permission denied, busy, not a tty) is a LinkError; one
that says "Permission denied" adds the usual fix (the user needs the `dialout` group). pyserial is
imported when a serial link opens, so the other links do not need it.
"""

from __future__ import annotations

import errno
import logging
import os

from gateway.mavlink.links.base import LinkError, LinkSpec
from gateway.mavlink.links.stream import RECONNECT_MAX_S, RECONNECT_MIN_S, Conn, StreamLink

log = logging.getLogger("gateway.mavlink.links.serial")

DEFAULT_BAUD = 57600
STANDARD_BAUDS = frozenset((1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000,
                            921600, 1000000, 1500000, 2000000, 3000000))
FLOW_CONTROL = "rtscts"
FORMS = "DEVICE[,BAUD][,rtscts] or DEVICE:BAUD"
#: errnos of a device that is not there (yet): waited for, at start as at run time
ABSENT = frozenset((errno.ENOENT, errno.ENODEV, errno.ENXIO))
DIALOUT_HINT = ("the user running the gateway needs the group that owns the device, on Debian and "
                "Raspberry Pi OS 'dialout': sudo usermod -aG dialout USER, then log in again (the unit: "
                "SupplementaryGroups=dialout)")


def parse_serial(url: str) -> LinkSpec:
    """The LinkSpec of a serial URL (see the module docstring). Raises LinkError with the reason."""
    text = url.strip()
    device, *options = text.split(",")
    baud: int | None = None
    flow = False
    if not options:
        head, sep, tail = device.rpartition(":")
        if sep and head and tail.isdigit() and int(tail) in STANDARD_BAUDS:
            device, baud = head, int(tail)
    for option in options:
        if option.strip().isdigit() and baud is None:
            baud = int(option)
            if baud not in STANDARD_BAUDS:
                raise LinkError(f"bad link URL {url!r}: unsupported baud rate {baud} (standard rates: "
                                f"{', '.join(map(str, sorted(STANDARD_BAUDS)))})")
        elif option.strip().lower() == FLOW_CONTROL and not flow:
            flow = True
        else:
            raise LinkError(f"bad link URL {url!r}: {option!r} is not a number (a baud rate) nor {FLOW_CONTROL} "
                            f"(expected {FORMS})")
    if not device.startswith("/"):
        raise LinkError(f"bad link URL {url!r}: a serial device is a path (expected {FORMS})")
    return LinkSpec(kind="serial", url=text, device=device, baud=baud or DEFAULT_BAUD, flow_control=flow)


class SerialLink(StreamLink):
    """A serial device (see the module docstring): 8N1 at `spec.baud`, RTS/CTS if `spec.flow_control`."""

    empty_read_is_eof = False      # a tty read with nothing waiting returns b"" (VMIN 0); a hangup is an error

    def __init__(self, spec: LinkSpec, name: str) -> None:
        super().__init__(spec, name)
        self._next_attempt = 0.0
        self._backoff = RECONNECT_MIN_S
        self._closing = False
        self._failure: str | None = None         # the last reopen failure's reason (announced when new)
        try:
            self._open()
        except OSError as e:
            if e.errno in ABSENT:
                self._failure = _explained(e)
                log.warning("%s: waiting for %s (%s); it is opened when it appears", name, spec.device,
                            self._failure)
                self._schedule_reopen()
                return
            self._ep.close()
            raise LinkError(f"{spec.device}: cannot open serial device: {_explained(e)}") from None

    def _open(self) -> None:
        import serial            # pyserial, a dependency of the package, imported only for serial links

        port = serial.Serial(baudrate=self.spec.baud, rtscts=self.spec.flow_control, timeout=0, write_timeout=0,
                             exclusive=True)
        port.port = self.spec.device
        port.open()              # SerialException is an OSError
        self._add_conn(port.fileno(), port.close, self.spec.device)
        self._backoff = RECONNECT_MIN_S

    def _drop_conn(self, conn: Conn, reason: str) -> None:
        if not self._closing and conn.fd in self._conns:
            log.warning("%s: %s lost (%s); reopening it when it is back", self.name, self.spec.device, reason)
        super()._drop_conn(conn, reason)

    def _on_closed(self, conn: Conn) -> None:
        if not self._closing:
            self._schedule_reopen()

    def close(self) -> None:
        self._closing = True
        super().close()

    def _schedule_reopen(self) -> None:
        self._next_attempt = self.platform.monotonic() + self._backoff
        self._backoff = min(self._backoff * 2, RECONNECT_MAX_S)

    def tick(self, now: float) -> None:
        if not self._conns and now >= self._next_attempt:
            try:
                self._open()
                log.warning("%s: %s opened", self.name, self.spec.device)
            except OSError as e:
                self._schedule_reopen()
                reason = _explained(e)
                say = log.warning if reason != self._failure else log.debug    # a new reason is announced
                self._failure = reason
                say("%s: cannot open %s yet: %s", self.name, self.spec.device, reason)
            else:
                self._failure = None


def _reason(e: OSError) -> str:
    """One short line: the system's words for the errno when there is one (pyserial repeats the path)."""
    return os.strerror(e.errno) if isinstance(e.errno, int) and e.errno > 0 else str(e)


def _explained(e: OSError) -> str:
    """`_reason(e)`, with the dialout hint after a permission error."""
    return _reason(e) + (f"; {DIALOUT_HINT}" if e.errno in (errno.EACCES, errno.EPERM) else "")
