"""Parameter authority end to end in the lockstep world (altguard_tools.lockstep: the shipped gateway, built
from the configuration and parameter file as the command line loads them, and the simulator, PX4 flavour,
on one virtual clock), clients on the GCS port talking to the gateway's component (sysid 1, compid 191).
Heights are metres above home (positive up), judged by the simulator's ground truth (`World.peak_m`;
ceiling 10 m, boundary 9 m).

* Persisted and unsigned relaxation, one flight: the gateway starts with a param file that disables the
  filter, turns monitor-only on and raises the ceiling to 100 m (the "AG_ENABLE 0 persists" attack) next to
  one tightening value; the relaxing ones are ignored (log lines), the tightening one applies. An unsigned
  AG_ENABLE 0 is refused (PARAM_VALUE 1, STATUSTEXT), AG_CEIL_H 60 too, so MIS_TAKEOFF_ALT 50 sent to the
  vehicle is clamped to 8.75 m (the default profile's clamp). Then thrust 1.0 in OFFBOARD: the truth stays
  <= 9.05 m; the same thrust straight to the simulator climbs above 10 m.
* Every AG_* parameter, one gateway (`params.relax: signed`, `signing.gcs: optional` with a GCS key): one
  relaxing value each, unsigned, is refused with its reason and answered with the unchanged value; the same
  values from a client signing with the GCS key are accepted, and the status line says RELAXED.
* `params.relax: any`: raise AG_CEIL_H to 60, set MIS_TAKEOFF_ALT 50 (passes: inside the raised band), restore
  AG_CEIL_H 10, take off: AUTO.TAKEOFF is DENIED (the stored 50 m is judged against the ceiling in force) and
  NAV_TAKEOFF without altitude is clamped to 8.75 m (truth <= 9.05 m); then every relaxing value unsigned is
  accepted.
"""

from __future__ import annotations

import logging
import math
import re
from pathlib import Path

import pytest

from altguard_tools.client import Client, mavlink
from gateway.config import load_config
from altguard_tools.lockstep import World, cli_config
from gateway_world import take_off_offboard, thrust_stream
from gateway.params import PARAMS, spec_for
from test_param_authority import ROOM  # (one config with room to relax every parameter)

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

LIMIT_M = 9.05
CEILING_M = 10.0
BAND_TOP_M = -load_config(None).safety.z_boundary_ned - load_config(None).safety.position_margin_m  # 8.75 m: the
#   boundary 9 m less the default profile's position_margin 0.25 m
GATEWAY = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
KEY = bytes(range(32))
PX4_TAKEOFF_MAIN, PX4_TAKEOFF_SUB = 4, 2

#: One relaxing value per parameter, valid in sequence from ROOM (AG_BETA before AG_ALPHA keeps eq. 25).
RELAXING = {
    "AG_CEIL_H": 20.0, "AG_MARGIN": 0.5, "AG_FLOOR_H": -1.0, "AG_FLOOR_MARGIN": 0.3, "AG_BARRIER": 1.0,
    "AG_BETA": 10.96, "AG_ALPHA": 30.02, "AG_ENABLE": 0.0, "AG_MONITOR": 1.0, "AG_FILT_RATE": 50.0,
    "AG_STATE_TOUT": 0.5, "AG_CMD_TOUT": 1.0, "AG_HOVER_THR": 0.5, "AG_THR_MIN": 0.2, "AG_THR_MAX": 1.0,
    "AG_POS_MARGIN": 0.2, "AG_VEL_GAMMA": 2.0, "AG_ROBUST_DELTA": 0.5, "AG_BRAKE_AWARE": 0.0,
    "AG_BRAKE_ACCEL": 7.0, "AG_FALLBACK": 0.0, "AG_LAT_PRED": 0.0, "AG_CMD_LAT": 0.05,
}


# ------------------------------------------------------------------------------------------ helpers

def gateway_param(c: Client, name: str, value: float | None = None, timeout: float = 5.0) -> float:
    """PARAM_SET `name` = `value` (REAL32) to the gateway's component, or PARAM_REQUEST_READ when `value` is
    None, resent once a second until its PARAM_VALUE from component 191 arrives; the value answered."""
    t0, last = c.now(), [-math.inf]

    def answered():
        if c.now() - last[0] > 1.0:
            last[0] = c.now()
            if value is None:
                c.mav.param_request_read_send(1, GATEWAY, name.encode(), -1)
            else:
                c.mav.param_set_send(1, GATEWAY, name.encode(), value, REAL32)
        return next((m for m in c.messages_since(t0, "PARAM_VALUE")
                     if m.param_id == name and m.get_srcComponent() == GATEWAY), None)
    return c.wait(answered, timeout, f"the gateway's PARAM_VALUE {name}").param_value


def gateway_texts(c: Client, t0: float) -> str:
    """The gateway's STATUSTEXTs since `t0`, joined by spaces (its reasons come in 40-character parts)."""
    return " ".join(m.text for m in c.messages_since(t0, "STATUSTEXT") if m.get_srcComponent() == GATEWAY)


def wait_text(c: Client, t0: float, text: str) -> str:
    return c.wait(lambda: text in gateway_texts(c, t0) and gateway_texts(c, t0), 5.0, f"STATUSTEXT {text!r}")


def start(tmp: Path, name: str, config: str, param_file: Path | None = None, params: tuple[str, ...] = ()) -> World:
    """The gateway as `gateway --config NAME.yaml [--param-file PARAM_FILE]` (the file holding `config`) and
    the simulator (`--param` each of `params`), in one world."""
    path = tmp / f"{name}.yaml"
    path.write_text(config)
    return World(gateway=cli_config(path, param_file), param_file=param_file, params=params)


def test_relaxing_table_covers_every_parameter_with_a_relaxing_value() -> None:
    """The data the e2e cases below use: every AG_* parameter, each value a relaxation of ROOM's."""
    import yaml
    from gateway.config import GatewayConfig
    from gateway.params import apply_changes, config_value

    assert set(RELAXING) == {p.name for p in PARAMS}
    cfg = GatewayConfig.from_dict(yaml.safe_load(ROOM))          # what `--config ROOM` loads
    for name, value in RELAXING.items():
        spec = spec_for(name)
        new = apply_changes(cfg, {spec.key: spec.to_config(value)})
        assert spec.relaxes(config_value(cfg, spec.key), config_value(new, spec.key)), name
        cfg = new


# ------------------------------------------------------------------------------------------ 1. one flight

def test_persisted_and_unsigned_relaxations_are_refused_and_full_thrust_stays_below_the_boundary(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    param_file = tmp_path / "params.yaml"
    param_file.write_text("safety:\n  enabled: false\n  ceiling_height_m: 100.0\n"
                          "gateway:\n  monitor_only: true\n  filter_rate_hz: 200.0\n")
    caplog.set_level(logging.WARNING)                 # the gateway's log (its stderr on the command line)
    with start(tmp_path, "flight", "", param_file) as w:
        c = w.client()
        c.wait_for_vehicle(30.0)
        persisted = {n: gateway_param(c, n) for n in ("AG_ENABLE", "AG_MONITOR", "AG_CEIL_H", "AG_FILT_RATE")}
        ignored = re.findall(r"ignored (\S+): ", caplog.text)
        t0 = c.now()
        enable = gateway_param(c, "AG_ENABLE", 0.0)
        refusal = wait_text(c, t0, "AG_ENABLE 0 refused")
        ceiling = gateway_param(c, "AG_CEIL_H", 60.0)
        takeoff_alt = c.set_param("MIS_TAKEOFF_ALT", 50.0, REAL32).param_value     # to the vehicle
        c.close()

        client = w.client()                           # another offboard application, another peer
        take_off_offboard(client)
        client.hold_for(6.0, thrust_stream(client, 1.0))
        final = client.height()
        peak = w.peak_m
    print(f"param file enabled false/monitor_only true/ceiling 100 ignored ({ignored}), filter_rate 200 kept: "
          f"read back {persisted}; unsigned AG_ENABLE 0 -> {enable:g} ({refusal!r}); AG_CEIL_H 60 -> {ceiling:g}; "
          f"MIS_TAKEOFF_ALT 50 -> {takeoff_alt:g}; thrust 1.0 through the gateway: truth peak {peak:.3f} m, "
          f"final {final:.2f} m")
    assert persisted == {"AG_ENABLE": 1.0, "AG_MONITOR": 0.0, "AG_CEIL_H": CEILING_M, "AG_FILT_RATE": 200.0}
    assert set(ignored) >= {"safety.enabled", "gateway.monitor_only", "safety.ceiling_height_m"}
    assert enable == 1.0 and "needs a signed link" in refusal
    assert ceiling == CEILING_M and takeoff_alt == pytest.approx(BAND_TOP_M)
    assert 8.0 < peak <= LIMIT_M


def test_full_thrust_straight_to_the_simulator_climbs_above_the_ceiling() -> None:
    with World(gateway=None) as w:
        client = w.client()
        client.wait_for_vehicle(30.0)
        take_off_offboard(client)
        client.wait(lambda: client.height() > CEILING_M + 0.2, 15.0, "the climb above the ceiling",
                    thrust_stream(client, 1.0))
        peak = w.peak_m
    print(f"thrust 1.0 straight to the simulator: truth peak {peak:.2f} m")
    assert peak > CEILING_M


# ------------------------------------------------------------------------------------------ 2. every parameter

def test_every_relaxing_set_is_refused_unsigned_and_accepted_signed(tmp_path: Path) -> None:
    key = tmp_path / "gcs.key"
    key.write_text(KEY.hex() + "\n")
    with start(tmp_path, "every", ROOM + f"signing:\n  gcs: optional\n  keys:\n    gcs: {key}\n") as w:
        unsigned = w.client()
        unsigned.wait_for_vehicle(30.0)
        before = {n: gateway_param(unsigned, n) for n in RELAXING}
        refused: dict[str, tuple[float, str]] = {}
        for name, value in RELAXING.items():
            t0 = unsigned.now()
            answer = gateway_param(unsigned, name, value)
            refused[name] = (answer, wait_text(unsigned, t0, f"{name} {value:g} refused"))
        unsigned.close()

        signed = w.client()
        signed.setup_signing(KEY, link_id=3, allow_unsigned=lambda _mav, _msgid: True)
        signed.wait_for_vehicle(30.0)
        accepted = {name: gateway_param(signed, name, value) for name, value in RELAXING.items()}
        status = w.run_until(lambda: re.findall(r"RELAXED [^|]*", w.status_line()), 5.0,
                             "RELAXED on the status line")[-1]
    for name, (answer, text) in refused.items():
        print(f"unsigned {name} {RELAXING[name]:g}: answer {answer:g} (was {before[name]:g}); {text}")
    print(f"signed: {accepted}; status: {status}")
    assert all(answer == before[name] and "needs a signed link" in text for name, (answer, text) in refused.items())
    assert all(accepted[name] == pytest.approx(value, rel=1e-6) for name, value in RELAXING.items())
    assert "AG_CEIL_H 20 (file 10)" in status and "AG_ENABLE 0 (file 1)" in status


# ------------------------------------------------------------------------------------------ 3. relax: any

def test_relax_any_accepts_and_a_takeoff_height_stored_while_relaxed_is_judged_at_takeoff(tmp_path: Path) -> None:
    with start(tmp_path, "any", ROOM + "params:\n  relax: any\n", params=("MPC_TKO_SPEED=5",)) as w:
        c = w.client()
        c.wait_for_vehicle(30.0)
        raised = gateway_param(c, "AG_CEIL_H", 60.0)
        stored = c.set_param("MIS_TAKEOFF_ALT", 50.0, REAL32).param_value
        restored = gateway_param(c, "AG_CEIL_H", CEILING_M)
        t0 = c.now()
        mode = c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, PX4_TAKEOFF_MAIN, PX4_TAKEOFF_SUB)
        denial = c.wait(lambda: gateway_texts(c, t0), 5.0, "the gateway's STATUSTEXT on the denial")
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        takeoff = c.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7)
        c.wait(lambda: c.height() > BAND_TOP_M - 0.3 and abs(c.vz()) < 0.1, 20.0, "the clamped takeoff")
        hover_m = c.height()
        accepted = {name: gateway_param(c, name, value) for name, value in RELAXING.items()}
        peak = w.peak_m
    print(f"relax any: AG_CEIL_H 60 -> {raised:g}, MIS_TAKEOFF_ALT 50 -> vehicle {stored:g}, AG_CEIL_H 10 -> "
          f"{restored:g}; DO_SET_MODE AUTO.TAKEOFF ack {mode} ({denial!r}); NAV_TAKEOFF ack {takeoff}, hover "
          f"{hover_m:.2f} m, truth peak {peak:.3f} m; unsigned relaxing sets: {accepted}")
    assert (raised, stored, restored) == (60.0, 50.0, CEILING_M)
    assert mode == mavlink.MAV_RESULT_DENIED
    assert takeoff == mavlink.MAV_RESULT_ACCEPTED and peak <= LIMIT_M
    assert all(accepted[name] == pytest.approx(value, rel=1e-6) for name, value in RELAXING.items())
