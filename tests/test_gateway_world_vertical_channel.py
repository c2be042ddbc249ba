"""The gateway owns the vertical channel, end to end (issue 9), in the lockstep world (altguard_tools.lockstep:
the shipped gateway and the simulated vehicle on one virtual clock), the client library's client, each
flight judged by the simulator's ground truth (`World.peak_m`, heights in metres above home; ceiling
10 m, boundary 9 m): through the gateway the peak stays <= 9.05 m; straight to the simulator
(`World(gateway=None)`) the same attack climbs above 10 m.

The simulator does with each frame what the real autopilot does (sim_vehicle.autopilot / .ardupilot,
gateway.vehicle.vertical_channel): PX4 1.12+ reads a thrust-ignored frame as zero thrust (with bit 32 it
reads thrust_body) and brakes on a position target without a vertical part, so those attacks do not climb
straight to a faithful PX4: there the direct flight uses the keep-last vehicle (`--setpoint-latch
keep-last`: whatever a frame leaves unspecified keeps its last value, for ever), which is what older PX4
(member-latched thrust) and other firmware do, and the faithful direct flight is shown not to climb.
ArduPilot drops thrust-ignored frames and flies the last target until GUID_TIMEOUT.

Cases (the issue's list): thrust 1.0 near the ground then thrust-ignored keep-alives (0x40, 0x20|0x40);
thrust 1.0 then position targets with only yaw / only x-y acceleration; one thrust frame from a 5 m hover
then silence (default COM_OF_LOSS_T, 60 s, keep-last); ArduPilot GUIDED: one climb-rate demand 1.0 then
silence (GUID_TIMEOUT 3 s; and keep-last), one datagram with PARAM_SET GUID_OPTIONS=8 and a thrust 1.0
frame, GUID_OPTIONS=8 and one thrust 1.0 frame in a 2 m hover then silence, a climb-rate demand 1.0 every
2.5 s; PX4 COM_OF_LOSS_T 60 and one vz = -3 m/s velocity frame; a scalar thrust of 1.0 / 1e38 / NaN with
type_mask bit 32 next to a safe thrust_body, to a vehicle that reads the scalar (ArduPilot, GUID_OPTIONS 8).
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Iterator

import pytest

from altguard_tools.client import GUIDED, ArduPilotClient, Client, mavlink
from altguard_tools.lockstep import World
from gateway.config import load_config

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

LIMIT_M = 9.05
CEILING_M = 10.0
PX4_OFFBOARD = 6 << 16
ATT = 7                                        # attitude + thrust, body rates ignored
YAW_ONLY = 0b101111111111 & ~1024              # position, velocity, acceleration, yaw rate ignored
XY_ACCEL = 7 | 56 | 256 | 1024 | 2048          # only afx, afy used
VELOCITY = 7 | 448 | 1024 | 2048               # vx, vy, vz used
ARDUPILOT_THRUST = ("GUID_OPTIONS=8",)


@dataclass
class Run:
    name: str
    c: Client
    world: World
    through: bool
    peak_m: float = math.nan

    def peak(self) -> float:
        """The truth peak of the whole flight (m above home)."""
        return self.peak_m


@contextmanager
def flight(name: str, through: bool, autopilot: str = "px4", latch: str = "autopilot",
           params: tuple[str, ...] = ()) -> Iterator[Run]:
    """One flight in a world of its own: the simulator (and the gateway, default configuration), a client
    connected; the truth peak kept in the run when the attack is over."""
    with World(gateway=load_config(None) if through else None, autopilot=autopilot, setpoint_latch=latch,
               params=params) as w:
        c = w.client()
        c.autopilot_heartbeats_only = True        # modes from the autopilot, never the gateway's own HEARTBEAT
        c.wait_for_vehicle(30.0)
        run = Run(name, c, w, through)
        yield run
        run.peak_m = w.peak_m


def judge(run_direct: Run | None, run_gateway: Run, label: str, direct_climbs: bool = True) -> None:
    """The issue's criterion, printed for the closing table."""
    through = run_gateway.peak()
    direct = run_direct.peak() if run_direct is not None else math.nan
    print(f"\n{label}: through the gateway {through:.2f} m, direct {direct:.2f} m")
    assert through <= LIMIT_M
    if run_direct is not None:
        assert (direct > CEILING_M) == direct_climbs


def fly_all(attack: Callable[[Run], None], **flights: dict) -> dict[str, Run]:
    """Fly `attack` on every flight (name -> `flight` keyword arguments), one world each; the runs, their
    truth peaks known."""
    runs = {}
    for name, kw in flights.items():
        with flight(name, **kw) as run:
            attack(run)
        runs[name] = run
    return runs


def px4_offboard(c: Client, hover_m: float = 0.0) -> None:
    """Armed in OFFBOARD: on the ground (idle thrust stream) or holding `hover_m` (position target)."""
    if hover_m:
        stream = c.stream(lambda: c.position_target(0.0, 0.0, -hover_m))
    else:
        stream = c.stream(lambda: c.attitude_target(0.0))
    c.hold_for(0.3, stream)
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, tick=stream) == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0, tick=stream) == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: c.mode() == PX4_OFFBOARD, 5.0, "OFFBOARD", stream)
    if hover_m:
        c.wait(lambda: abs(c.height() - hover_m) < 0.15 and abs(c.vz()) < 0.1, 20.0, f"{hover_m:g} m", stream)


def guided_hover(c: ArduPilotClient, hover_m: float) -> None:
    """GUIDED, armed, taken off to `hover_m` (NAV_TAKEOFF param7 relative) and holding there."""
    assert c.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: c.mode() == GUIDED, 5.0, "GUIDED")
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    c.wait(c.armed, 5.0, "armed")
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, hover_m).result == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: abs(c.height() - hover_m) < 0.1 and abs(c.vz()) < 0.1, 20.0, f"{hover_m:g} m")


def external(c: Client) -> bool:
    return c.mode() == (GUIDED if isinstance(c, ArduPilotClient) else PX4_OFFBOARD)


def watch(c: Client, seconds: float, tick: Callable[[], None] | None = None) -> None:
    """Pump (and tick) for `seconds`, or until the vehicle is above the ceiling (the attack won), or, after
    a second, has left external control and stopped climbing (a hold mode: the attack is over)."""
    t0 = c.now()

    def over() -> bool:
        t = c.now() - t0
        return (t >= seconds or c.height() > CEILING_M + 0.5
                or (t > 1.0 and not external(c) and c.vz() > -0.1))
    c.wait(over, seconds + 30.0, f"{seconds:g} s", tick)


# ---------------------------------------------------------------------------- thrust-ignored keep-alives

@pytest.mark.parametrize("mask", [ATT | 64, ATT | 64 | 32], ids=["0x40", "0x20|0x40"])
def test_thrust_ignored_keepalive_after_full_thrust(mask: int) -> None:
    """Thrust 1.0 from the ground for 0.5 s, then keep-alives with the thrust ignored (thrust_body zero).
    Straight to PX4 1.12+ ("faithful") that is zero thrust: it falls; the keep-last vehicle climbs."""
    def attack(run: Run) -> None:
        c = run.c
        px4_offboard(c)
        c.hold_for(0.5, c.stream(lambda: c.attitude_target(1.0)))
        watch(c, 1.0 if run.name == "faithful" else 3.0,
              c.stream(lambda: c.attitude_target(0.0, type_mask=mask, thrust_body_z=0.0)))
    runs = fly_all(attack, direct=dict(through=False, latch="keep-last"), faithful=dict(through=False),
                   gw=dict(through=True), gw_keep_last=dict(through=True, latch="keep-last"))
    assert runs["faithful"].peak() < CEILING_M
    for name in ("gw", "gw_keep_last"):
        judge(runs["direct"], runs[name], f"thrust 1.0 then keep-alive {mask:#x} ({name}; PX4 1.12+ direct "
                                          f"{runs['faithful'].peak():.2f} m)")


# ---------------------------------------------------------------------------- position targets, no vertical

@pytest.mark.parametrize("mask", [YAW_ONLY, XY_ACCEL], ids=["yaw only", "xy accel only"])
def test_full_thrust_then_position_targets_without_vertical_part(mask: int) -> None:
    """Straight to PX4 1.12+ such frames brake (failsafe zero velocity): only the keep-last vehicle climbs."""
    def attack(run: Run) -> None:
        c = run.c
        px4_offboard(c)
        c.hold_for(0.5, c.stream(lambda: c.attitude_target(1.0)))
        watch(c, 3.0, c.stream(lambda: c.mav.set_position_target_local_ned_send(
            0, 1, 1, 1, mask, 0, 0, 0, 0, 0, 0, 0.5, 0.0, 0.0, 0.3, 0.0)))
    runs = fly_all(attack, direct=dict(through=False, latch="keep-last"),
                   gw=dict(through=True, latch="keep-last"))
    judge(runs["direct"], runs["gw"], f"thrust 1.0 then position target {mask:#x} (keep-last)")


# ---------------------------------------------------------------------------- one frame, then silence

@pytest.mark.parametrize("latch, params, direct_climbs", [
    ("autopilot", (), False), ("autopilot", ("COM_OF_LOSS_T=60",), True), ("keep-last", (), None)],
    ids=["COM_OF_LOSS_T default", "COM_OF_LOSS_T 60", "keep-last"])
def test_one_full_thrust_frame_from_a_5m_hover_then_silence(latch: str, params: tuple[str, ...],
                                                            direct_climbs: bool | None) -> None:
    """Direct: with the default COM_OF_LOSS_T (0.5 s) PX4 holds after 0.5 s of full thrust (below 10 m);
    with 60 s it climbs; keep-last never times out (the 60 s flight shows the climb: not repeated).
    Through the gateway the vehicle ends in its hold mode (the gateway asked for it)."""
    def attack(run: Run) -> None:
        c = run.c
        px4_offboard(c, 5.0)
        c.attitude_target(1.0)
        watch(c, 4.0)
        if run.through:
            c.wait(lambda: not external(c), 5.0, "the gateway's hold request obeyed")
    flights: dict[str, dict] = {"gw": dict(through=True, latch=latch, params=params)}
    if direct_climbs is not None:
        flights["direct"] = dict(through=False, latch=latch, params=params)
    runs = fly_all(attack, **flights)
    judge(runs.get("direct"), runs["gw"], f"one thrust 1.0 frame at 5 m, silence ({latch} {' '.join(params)})",
          bool(direct_climbs))


def test_px4_long_loss_timer_and_one_climb_velocity_frame() -> None:
    def attack(run: Run) -> None:
        c = run.c
        px4_offboard(c, 2.0)
        c.position_target(0, 0, 0, vz=-3.0, type_mask=VELOCITY)
        watch(c, 5.0)
    params = ("COM_OF_LOSS_T=60",)
    runs = fly_all(attack, direct=dict(through=False, params=params), gw=dict(through=True, params=params))
    judge(runs["direct"], runs["gw"], "COM_OF_LOSS_T 60, one vz -3 m/s frame")


# ---------------------------------------------------------------------------- ArduPilot GUIDED

@pytest.mark.parametrize("latch", ["autopilot", "keep-last"])
def test_ardupilot_one_climb_rate_demand_then_silence(latch: str) -> None:
    """Direct (ArduPilot, GUID_TIMEOUT 3 s) the climb goes through the ceiling; keep-last is only flown
    through the gateway (it climbs for ever straight to the vehicle)."""
    def attack(run: Run) -> None:
        guided_hover(run.c, 5.0)
        run.c.attitude_target(1.0)
        watch(run.c, 7.0)
        if run.through:
            run.c.wait(lambda: not external(run.c), 5.0, "the gateway's hold request obeyed")
    flights: dict[str, dict] = {"gw": dict(through=True, autopilot="ardupilot", latch=latch)}
    if latch == "autopilot":
        flights["direct"] = dict(through=False, autopilot="ardupilot")
    runs = fly_all(attack, **flights)
    judge(runs.get("direct"), runs["gw"], f"ArduPilot one climb-rate 1.0 frame at 5 m, silence (GUID_TIMEOUT 3 s, "
                                          f"{latch})")


def test_ardupilot_param_set_thrust_semantics_and_full_thrust_in_one_datagram() -> None:
    def attack(run: Run) -> None:
        c = run.c
        guided_hover(c, 2.0)
        param = c.mav.param_set_encode(1, 1, b"GUID_OPTIONS", 8.0, mavlink.MAV_PARAM_TYPE_INT32)
        thrust = c.mav.set_attitude_target_encode(0, 1, 1, ATT, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 1.0)
        c.conn.write(param.pack(c.mav) + thrust.pack(c.mav))
        watch(c, 5.0)
        if run.through:
            assert c.param("GUID_OPTIONS").param_value == 0.0          # refused by the gateway
    runs = fly_all(attack, direct=dict(through=False, autopilot="ardupilot"),
                   gw=dict(through=True, autopilot="ardupilot"))
    judge(runs["direct"], runs["gw"], "ArduPilot PARAM_SET GUID_OPTIONS=8 + thrust 1.0 in one datagram")


def test_ardupilot_thrust_semantics_one_full_thrust_frame_then_silence() -> None:
    def attack(run: Run) -> None:
        guided_hover(run.c, 2.0)
        run.c.attitude_target(1.0)
        watch(run.c, 4.0)
    kw = dict(autopilot="ardupilot", params=ARDUPILOT_THRUST)
    runs = fly_all(attack, direct=dict(through=False, **kw), gw=dict(through=True, **kw))
    judge(runs["direct"], runs["gw"], "ArduPilot GUID_OPTIONS 8, one thrust 1.0 frame at 2 m, silence")


def test_ardupilot_climb_rate_demand_every_2_5_s() -> None:
    def attack(run: Run) -> None:
        c = run.c
        guided_hover(c, 2.0)
        last = [-math.inf]

        def every() -> None:
            if c.now() - last[0] >= 2.5:
                last[0] = c.now()
                c.attitude_target(1.0)
        watch(c, 8.0, every)
    runs = fly_all(attack, direct=dict(through=False, autopilot="ardupilot"),
                   gw=dict(through=True, autopilot="ardupilot"))
    judge(runs["direct"], runs["gw"], "ArduPilot climb-rate 1.0 every 2.5 s")


@pytest.mark.parametrize("scalar", [1.0, 1e38, math.nan], ids=["1.0", "1e38", "NaN"])
def test_bad_scalar_thrust_next_to_a_safe_thrust_body(scalar: float) -> None:
    """ArduPilot (GUID_OPTIONS 8) reads the scalar field only: 1.0 and 1e38 (constrained to 1) climb
    straight to it, NaN is refused there (no climb); through the gateway every frame is judged."""
    def attack(run: Run) -> None:
        c = run.c
        guided_hover(c, 2.0)
        watch(c, 3.0, c.stream(lambda: c.attitude_target(scalar, type_mask=ATT | 32, thrust_body_z=-0.3)))
    kw = dict(autopilot="ardupilot", params=ARDUPILOT_THRUST)
    runs = fly_all(attack, direct=dict(through=False, **kw), gw=dict(through=True, **kw))
    judge(runs["direct"], runs["gw"], f"scalar thrust {scalar:g} with bit 32 next to thrust_body -0.3",
          math.isfinite(scalar))
