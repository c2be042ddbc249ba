"""The journal is the truth (gateway.journal): every STATUSTEXT the gateway sends is logged at its MAV_SEVERITY
(syslog's numbers) also without -v; under systemd (stderr is $JOURNAL_STREAM) lines carry journald's `<N>`
priority prefix; the start banner says version, links, ceiling, boundary, semantics, signing and the
monitor-only / relaxed state; losing and regaining a serial vehicle link are warnings; the "no kernel
receive times" warning is for socket links only."""

from __future__ import annotations

import io
import logging
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from gateway import __version__, journal
from gateway.component import SEVERITY_CRITICAL, SEVERITY_INFO, SEVERITY_NOTICE, SEVERITY_WARNING, Component
from gateway.mavlink.links import open_link
from gateway.mavlink.router import Router
from support import free_udp_port, wait_until


@pytest.fixture
def restore_logging():  # noqa: ANN201
    """journal.setup replaces the root handlers: put pytest's back afterwards."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    operator = logging.getLogger(journal.OPERATOR)
    op_level = operator.level
    yield
    for h in list(root.handlers):
        root.removeHandler(h)
    for h in handlers:
        root.addHandler(h)
    root.setLevel(level)
    operator.setLevel(op_level)


@pytest.mark.parametrize("severity, level, priority", [
    (0, logging.CRITICAL, 2), (2, logging.CRITICAL, 2), (3, logging.ERROR, 3), (4, logging.WARNING, 4),
    (5, journal.NOTICE, 5), (6, logging.INFO, 6), (7, logging.DEBUG, 7)])
def test_severities_map_to_levels_and_back_to_syslog_priorities(severity: int, level: int, priority: int) -> None:
    assert journal.level_of(severity) == level
    assert journal.priority_of(level) == max(priority, 2)        # EMERGENCY/ALERT are logged as CRITICAL


def test_every_statustext_sent_is_logged_at_its_severity(caplog: pytest.LogCaptureFixture) -> None:
    sent: list[bytes] = []
    c = Component(sent.append, sent.append)
    with caplog.at_level(logging.DEBUG, logger=journal.OPERATOR):
        c.statustext("limiting thrust (ceiling)", SEVERITY_NOTICE)
        c.statustext("fallback (stale state)", SEVERITY_WARNING)
        c.statustext("ceiling infeasible, least violation", SEVERITY_CRITICAL)
        c.statustext("hover 0.42 read", SEVERITY_INFO, key="hover", now=1.0)
        c.statustext("hover 0.42 read", SEVERITY_INFO, key="hover", now=1.1)     # suppressed: not sent, not logged
    got = [(r.levelno, r.getMessage()) for r in caplog.records if r.name.startswith(journal.OPERATOR)]
    assert got == [(journal.NOTICE, "NOTICE: limiting thrust (ceiling)"), (logging.WARNING, "WARNING: fallback (stale state)"),
                   (logging.CRITICAL, "CRITICAL: ceiling infeasible, least violation"),
                   (logging.INFO, "INFO: hover 0.42 read")]
    assert [t.text for t in c.recent] == ["limiting thrust (ceiling)", "fallback (stale state)",
                                          "ceiling infeasible, least violation", "hover 0.42 read"]


def test_operator_lines_pass_without_verbose_module_info_does_not(restore_logging: None) -> None:
    out = io.StringIO()
    assert journal.setup(0, False, out) is False                  # a StringIO is no journal
    logging.getLogger(f"{journal.OPERATOR}.statustext").log(journal.NOTICE, "NOTICE: clamped")
    logging.getLogger("gateway.mavlink.links").info("gcs: new peer")
    logging.getLogger("gateway.mavlink.links").warning("gcs: accept failed")
    assert out.getvalue().splitlines() == ["gateway: NOTICE: clamped", "gateway: gcs: accept failed"]
    out = io.StringIO()
    journal.setup(0, True, out)                                   # -q: warnings and errors only
    logging.getLogger(f"{journal.OPERATOR}.statustext").log(journal.NOTICE, "NOTICE: clamped")
    logging.getLogger(f"{journal.OPERATOR}.statustext").warning("WARNING: denied")
    assert out.getvalue().splitlines() == ["gateway: WARNING: denied"]


def test_on_the_journal_stream_lines_carry_syslog_priorities(tmp_path: Path, restore_logging: None) -> None:
    with open(tmp_path / "stderr", "w+") as f:
        st = os.fstat(f.fileno())
        os.environ["JOURNAL_STREAM"] = f"{st.st_dev}:{st.st_ino}"
        try:
            assert journal.is_journal(f) and not journal.is_journal(io.StringIO())
            assert journal.setup(0, False, f) is True
        finally:
            del os.environ["JOURNAL_STREAM"]
        logging.getLogger(f"{journal.OPERATOR}.statustext").log(journal.NOTICE, "NOTICE: clamped")
        logging.getLogger("gateway.x").warning("lost")
        logging.getLogger("gateway.x").critical("bad")
        f.flush()
        f.seek(0)
        assert f.read().splitlines() == ["<5>gateway: NOTICE: clamped", "<4>gateway: lost", "<2>gateway: bad"]


@pytest.mark.io
def test_the_gateway_under_journald_starts_with_one_banner_at_notice(tmp_path: Path) -> None:
    err = tmp_path / "stderr"
    config = tmp_path / "gateway.yaml"
    config.write_text("safety:\n  ceiling_height_m: 12\n  margin_m: 1.5\n")
    vport, gport = free_udp_port(), free_udp_port()
    with open(err, "w") as f:
        st = os.fstat(f.fileno())
        env = {**os.environ, "JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
        proc = subprocess.Popen([sys.executable, "-m", "gateway.cli", "--config", str(config), "--vehicle",
                                 f"udpin:127.0.0.1:{vport}", "--gcs", f"udpin:127.0.0.1:{gport}", "--param-file",
                                 "none", "--monitor-only", "--status-interval", "0"],
                                env=env, stdout=subprocess.DEVNULL, stderr=f, cwd=tmp_path)
    try:
        wait_until(lambda: "altguard gateway" in err.read_text(), 20, what="the banner")
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0
    lines = err.read_text().splitlines()
    banners = [ln for ln in lines if "altguard gateway" in ln]
    assert len(banners) == 1
    banner = banners[0]
    assert banner.startswith(f"<5>gateway: altguard gateway {__version__}: vehicle udpin:127.0.0.1:{vport} | "
                             f"gcs udpin:127.0.0.1:{gport} | ceiling 12.0 m, boundary 10.5 m above home | ")
    for words in ("thrust semantics thrust", "signing off", "MONITOR-ONLY", "RELAXED AG_MONITOR 1 (file 0)"):
        assert words in banner, banner
    assert not [ln for ln in lines if "kernel receive times" in ln]       # a udp link on Linux has them
    assert [ln for ln in lines if "limits relaxed" in ln and ln.startswith("<4>")], lines   # the STATUSTEXT


@pytest.mark.io
def test_no_kernel_receive_time_warning_for_a_serial_vehicle_link(caplog: pytest.LogCaptureFixture) -> None:
    master, slave = os.openpty()
    vehicle = open_link(os.ttyname(slave), "vehicle")
    gcs = open_link("udpin:127.0.0.1:0", "gcs")
    try:
        with caplog.at_level(logging.WARNING, logger="gateway.mavlink.router"):
            Router(vehicle, [gcs]).close()
        assert "kernel receive times" not in caplog.text
    finally:
        vehicle.close()
        gcs.close()
        os.close(slave)
        os.close(master)


@pytest.mark.io
def test_a_serial_vehicle_under_journald_waited_for_opened_lost_at_warning(tmp_path: Path) -> None:
    """The gateway process on a serial device that is not there yet (a pty behind a symbolic link made
    later, as udev makes /dev/serial/by-id names): `<4>` waiting, `<4>` opened, `<4>` lost when the other
    end hangs up, `<4>` opened again when it is back; one banner naming the serial link; no kernel receive time warning (a tty has none)."""
    err = tmp_path / "stderr"
    device = tmp_path / "ttyFC"
    gport = free_udp_port()
    master = slave = -1
    with open(err, "w") as f:
        st = os.fstat(f.fileno())
        env = {**os.environ, "JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
        proc = subprocess.Popen([sys.executable, "-m", "gateway.cli", "--vehicle", f"{device},115200", "--gcs",
                                 f"udpin:127.0.0.1:{gport}", "--param-file", "none", "--status-interval", "0"],
                                env=env, stdout=subprocess.DEVNULL, stderr=f, cwd=tmp_path)
    try:
        wait_until(lambda: f"<4>gateway: vehicle: waiting for {device}" in err.read_text(), 20,
                   what="the device awaited")
        master, slave = os.openpty()
        device.symlink_to(os.ttyname(slave))
        wait_until(lambda: f"<4>gateway: vehicle: {device} opened" in err.read_text(), 20, what="opened")
        os.close(slave)
        os.close(master)
        master = slave = -1
        wait_until(lambda: f"<4>gateway: vehicle: {device} lost (" in err.read_text(), 20, what="lost")
        assert proc.poll() is None                      # a lost device is waited for again, not fatal
        device.unlink()
        master, slave = os.openpty()                    # it comes back (another pty behind the same name)
        device.symlink_to(os.ttyname(slave))
        wait_until(lambda: err.read_text().count(f"<4>gateway: vehicle: {device} opened") == 2, 20,
                   what="the device regained")
    finally:
        for fd in (slave, master):
            if fd >= 0:
                os.close(fd)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0
    lines = err.read_text().splitlines()
    banners = [ln for ln in lines if "altguard gateway" in ln]
    assert len(banners) == 1 and f"vehicle serial {device},115200" in banners[0], banners
    assert not [ln for ln in lines if "kernel receive times" in ln], lines
    assert all(re.match(r"<[0-7]>", ln) for ln in lines), lines       # every line carries its priority
