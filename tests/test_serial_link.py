"""Serial links (pyserial) over a pty pair: URL forms (DEV,BAUD / DEV:BAUD / ,rtscts), device paths with ':'
(by-path names) and by-id symlinks, the rate and RTS/CTS set on the port, frames both ways, exclusive
open, a vanished device reopened when it is back; udpbcast: is the udpout link toward a broadcast address."""

from __future__ import annotations

import os
import termios
import time
from pathlib import Path

import pytest

from gateway.mavlink.links import LinkError, open_link, parse_url
from gateway.mavlink.serial_link import DEFAULT_BAUD
from support import wait_until
from test_links import _read_some, collect, hb


@pytest.mark.parametrize("url, device, baud, flow", [
    ("/dev/ttyAMA0", "/dev/ttyAMA0", DEFAULT_BAUD, False),
    ("/dev/ttyAMA0,921600", "/dev/ttyAMA0", 921600, False),
    ("/dev/ttyUSB0:115200", "/dev/ttyUSB0", 115200, False),
    ("/dev/ttyS1,460800,rtscts", "/dev/ttyS1", 460800, True),
    ("/dev/ttyS1,RTSCTS", "/dev/ttyS1", DEFAULT_BAUD, True),
    ("/dev/serial/by-id/usb-ArduPilot_Pixhawk6X_3A0029-if00,115200", "/dev/serial/by-id/usb-ArduPilot_Pixhawk6X_3A0029-if00",
     115200, False),
    ("/dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0", "/dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0",
     DEFAULT_BAUD, False),
    ("/dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0:921600", "/dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0",
     921600, False),
    ("/tmp/radio:2", "/tmp/radio:2", DEFAULT_BAUD, False),          # ':2' is no standard rate: part of the name
])
def test_serial_url_forms(url: str, device: str, baud: int, flow: bool) -> None:
    spec = parse_url(url)
    assert (spec.kind, spec.device, spec.baud, spec.flow_control) == ("serial", device, baud, flow)


@pytest.mark.parametrize("url, words", [("/dev/ttyS0,fast", "is not a number .a baud rate. nor rtscts"),
                                        ("/dev/ttyS0,10", "unsupported baud rate 10"),
                                        ("/dev/ttyS0,57600,9600", "'9600' is not a number"),
                                        ("/dev/ttyS0,rtscts,rtscts", "'rtscts' is not a number")])
def test_bad_serial_urls_say_why(url: str, words: str) -> None:
    with pytest.raises(LinkError, match=words):
        parse_url(url)


def test_udpbcast_is_udpout_toward_a_broadcast_address() -> None:
    spec = parse_url("udpbcast:192.168.1.255:14550")
    assert (spec.kind, spec.host, spec.port) == ("udpout", "192.168.1.255", 14550)


def test_a_pty_through_a_by_id_style_link_with_a_colon_at_921600_with_rtscts(tmp_path: Path) -> None:
    master, slave = os.openpty()
    by_id = tmp_path / "usb-Holybro_radio:if00"
    by_id.symlink_to(os.ttyname(slave))
    link = open_link(f"{by_id},921600,rtscts", "radio")
    try:
        fd = link._conns[next(iter(link._conns))].fd
        attrs = termios.tcgetattr(fd)
        assert attrs[4] == termios.B921600 and attrs[5] == termios.B921600
        assert attrs[2] & termios.CRTSCTS and attrs[2] & termios.CS8 and not attrs[2] & termios.PARENB
        assert not attrs[3] & (termios.ICANON | termios.ECHO)             # raw
        with pytest.raises(LinkError, match="cannot open serial device"):
            open_link(str(by_id), "second")                               # opened exclusively
        os.write(master, hb(1, 1) + hb(1, 1, 1))
        assert [f for _h, f in collect(link, 2)] == [hb(1, 1), hb(1, 1, 1)]
        link.send(hb(255, 190))
        os.set_blocking(master, False)
        assert wait_until(lambda: _read_some(master), 5, what="bytes on the pty master") == hb(255, 190)
    finally:
        link.close()
        os.close(slave)
        os.close(master)


def test_a_device_that_goes_away_is_reopened_when_it_is_back(tmp_path: Path) -> None:
    master, slave = os.openpty()
    path = tmp_path / "ttyRADIO"
    path.symlink_to(os.ttyname(slave))
    link = open_link(f"{path}:57600", "radio")
    try:
        os.close(slave)
        os.close(master)                                   # hangup: the link notices and retries
        wait_until(lambda: (link.read(), not link.peers)[1], 5, what="hangup noticed")
        link.send(hb())
        assert link.counters.dropped == 1
        master, slave = os.openpty()                       # the device is back (a new pty behind the name)
        path.unlink()
        path.symlink_to(os.ttyname(slave))
        wait_until(lambda: (link.tick(time.monotonic() + 10), bool(link.peers))[1], 10, what="reopened")
        os.write(master, hb(1, 1))
        assert [f for _h, f in collect(link, 1)] == [hb(1, 1)]
    finally:
        link.close()
        os.close(slave)
        os.close(master)


def test_a_missing_device_is_one_clear_line() -> None:
    with pytest.raises(LinkError) as e:
        open_link("/dev/ttyNOPE_altguard,115200", "vehicle")
    assert str(e.value) == "/dev/ttyNOPE_altguard: cannot open serial device: No such file or directory"
