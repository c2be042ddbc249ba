"""Serial links through pyserial: URL forms, flow control, reopening a device that went away.

    DEVICE[,BAUD][,rtscts]      /dev/ttyAMA0,921600   /dev/serial/by-id/usb-ArduPilot_Pixhawk6X_...-if00,115200,rtscts
    DEVICE:BAUD                 /dev/ttyUSB0:57600    (MAVProxy/mavlink-router style; BAUD one of STANDARD_BAUDS)

DEVICE is any path (by-id and by-path names included, with ':' in them: a trailing ':NUMBER' is read as the
baud rate only when NUMBER is a standard rate). Default 57600 baud (the SiK radios' and PX4 TELEM's), 8N1;
`rtscts` turns on hardware (RTS/CTS) flow control, which PX4's TELEM ports and ArduPilot's SERIALx with
BRD_SERx_RTSCTS use at high rates. The device is opened exclusively (a second program cannot open it).

pyserial opens and configures the port (raw mode, the rate, flow control; POSIX, and a pty too); the
link then reads and writes its file descriptor without blocking like the TCP links (`links._StreamLink`).
A device that goes away (a USB adapter unplugged, a hangup) is reopened with backoff. pyserial is imported
when a serial link opens, so the other links do not need it.
"""

from __future__ import annotations

import logging
import os

from gateway.mavlink.links import RECONNECT_MAX_S, RECONNECT_MIN_S, LinkError, LinkSpec, _Conn, _StreamLink

log = logging.getLogger("gateway.mavlink.serial_link")

DEFAULT_BAUD = 57600
STANDARD_BAUDS = frozenset((1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000,
                            921600, 1000000, 1500000, 2000000, 3000000))
FLOW_CONTROL = "rtscts"
FORMS = "DEVICE[,BAUD][,rtscts] or DEVICE:BAUD"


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


class SerialLink(_StreamLink):
    """A serial device (see the module docstring): 8N1 at `spec.baud`, RTS/CTS if `spec.flow_control`."""

    empty_read_is_eof = False      # a tty read with nothing waiting returns b"" (VMIN 0); a hangup is an error

    def __init__(self, spec: LinkSpec, name: str) -> None:
        super().__init__(spec, name)
        self._next_attempt = 0.0
        self._backoff = RECONNECT_MIN_S
        try:
            self._open()
        except OSError as e:
            self._ep.close()
            raise LinkError(f"{spec.device}: cannot open serial device: {_reason(e)}") from None

    def _open(self) -> None:
        import serial            # pyserial, a dependency of the package, imported only for serial links

        port = serial.Serial(baudrate=self.spec.baud, rtscts=self.spec.flow_control, timeout=0, write_timeout=0,
                             exclusive=True)
        port.port = self.spec.device
        port.open()              # SerialException is an OSError
        self._add_conn(port.fileno(), port.close, self.spec.device)
        self._backoff = RECONNECT_MIN_S

    def _on_closed(self, conn: _Conn) -> None:
        self._schedule_reopen()

    def _schedule_reopen(self) -> None:
        self._next_attempt = self.platform.monotonic() + self._backoff
        self._backoff = min(self._backoff * 2, RECONNECT_MAX_S)

    def tick(self, now: float) -> None:
        if not self._conns and now >= self._next_attempt:
            try:
                self._open()
                log.info("%s: reopened", self.name)
            except OSError as e:
                self._schedule_reopen()
                log.debug("%s: reopen failed: %s", self.name, _reason(e))


def _reason(e: OSError) -> str:
    """One short line: the system's words for the errno when there is one (pyserial repeats the path)."""
    return os.strerror(e.errno) if isinstance(e.errno, int) and e.errno > 0 else str(e)
