"""Serial links (pyserial) over a pty pair: URL forms (DEV,BAUD / DEV:BAUD / ,rtscts), device paths with ':'
(by-path names) and by-id symlinks, the rate and RTS/CTS set on the port, frames both ways, exclusive
open, a vanished device reopened when it is back; udpbcast: is the udpout link toward a broadcast address."""

from __future__ import annotations

import errno
import logging
import os
import termios
import time
from pathlib import Path

import pytest

from gateway.mavlink.links import LinkError, open_link, parse_url
from gateway.mavlink.links.serial import DEFAULT_BAUD, _explained
from support import wait_until
from test_links import _read_some, collect, hb


@pytest.mark.parametrize("url, device, baud, flow", [
    ("/dev/ttyAMA0", "/dev/ttyAMA0", DEFAULT_BAUD, False),
    ("/dev/ttyAMA0,921600", "/dev/ttyAMA0", 921600, False),
    ("/dev/ttyUSB0:115200", "/dev/ttyUSB0", 115200, False),
    ("/dev/ttyS1,460800,rtscts", "/dev/ttyS1", 460800, True),
    ("/dev/ttyS1,RTSCTS", "/dev/ttyS1", DEFAULT_BAUD, True),
    ("/dev/serial/by-id/usb-ArduPilot_Pixhawk6X_3A0029-if00,115200",
     "/dev/serial/by-id/usb-ArduPilot_Pixhawk6X_3A0029-if00", 115200, False),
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


def test_a_device_missing_at_start_is_waited_for_and_opened_when_it_appears(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = tmp_path / "ttyLATE"
    with caplog.at_level(logging.WARNING, logger="gateway.mavlink.links.serial"):
        link = open_link(f"{path},115200", "vehicle")
    master = slave = -1
    try:
        assert f"vehicle: waiting for {path} (No such file or directory)" in caplog.text
        assert not link.peers
        link.send(hb())
        assert link.counters.dropped == 1                            # nothing to send to yet, nothing raised
        master, slave = os.openpty()
        path.symlink_to(os.ttyname(slave))                           # the device appears
        with caplog.at_level(logging.WARNING, logger="gateway.mavlink.links.serial"):
            wait_until(lambda: (link.tick(time.monotonic() + 10), bool(link.peers))[1], 10, what="opened")
        assert f"vehicle: {path} opened" in caplog.text
        os.write(master, hb(1, 1))
        assert [f for _h, f in collect(link, 1)] == [hb(1, 1)]
        os.close(slave)
        os.close(master)
        master = slave = -1
        with caplog.at_level(logging.WARNING, logger="gateway.mavlink.links.serial"):
            wait_until(lambda: (link.read(), not link.peers)[1], 5, what="hangup noticed")
        assert f"vehicle: {path} lost (" in caplog.text                # the loss is a warning, not only -v
    finally:
        link.close()
        for fd in (slave, master):
            if fd >= 0:
                os.close(fd)


def test_permission_denied_says_how_to_fix_it() -> None:
    """Opened by a user without access to the device: nobody (a forked child drops to it when run as root)."""
    master, slave = os.openpty()
    r, w = os.pipe()
    try:
        os.chmod(os.ttyname(slave), 0o600)
        pid = os.fork()
        if pid == 0:                                       # the child: never returns into pytest
            try:
                if os.geteuid() == 0:
                    os.setgroups([])
                    os.setgid(65534)
                    os.setuid(65534)
                open_link(os.ttyname(slave), "vehicle")
                os.write(w, b"opened")
            except LinkError as e:
                os.write(w, str(e).encode())
            finally:
                os._exit(0)
        os.close(w)
        w = -1
        os.waitpid(pid, 0)
        said = os.read(r, 4096).decode()
        assert "cannot open serial device: Permission denied; " in said and "dialout" in said
        assert "\n" not in said
    finally:
        for fd in (slave, master, r, w):
            if fd >= 0:
                os.close(fd)


def test_the_permission_hint_names_the_dialout_group() -> None:
    e = PermissionError(errno.EACCES, "Permission denied")
    assert _explained(e).startswith("Permission denied; ") and "usermod -aG dialout" in _explained(e)
    assert _explained(FileNotFoundError(errno.ENOENT, "x")) == "No such file or directory"
