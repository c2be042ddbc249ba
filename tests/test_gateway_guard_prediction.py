"""The latency-aware prediction the attitude and manual guards share (gateway/guards/prediction.py): what its
command window remembers, and how the manual guard fills and seeds it (gateway/guards/manual.py)."""

from __future__ import annotations

import math

from gateway.guards.attitude import ThrustGuard
from gateway.guards import manual
from gateway.guards.manual import CLIMB_RATE, RELEASED, THRUST, ManualGuard, StickMap, px4_thrust
import pytest

from gateway.guards.prediction import LatencyPrediction, span
from gateway.safety.altitude_filter import AltitudeFilter
from gateway.safety.barriers import GRAVITY_MPS2
from gateway.safety.config import SafetyConfig
from gateway.safety.prediction import PriorCommand
from gateway_guards_support import PX4, guard_context, make_state

STABILIZED = 7 << 16
AUTO_LOITER = 4 << 16 | 3 << 24


def curve(n: float) -> float:
    return px4_thrust(n, 0.4, 0.08, 1.0, 0)


STICKS = StickMap(THRUST, curve)
CLIMB = StickMap(CLIMB_RATE)


def test_both_guards_hold_the_shared_prediction() -> None:
    ctx = guard_context(make_state(autopilot=PX4, custom_mode=STABILIZED))
    assert isinstance(ThrustGuard(ctx).prediction, LatencyPrediction)
    assert isinstance(ManualGuard(ctx).prediction, LatencyPrediction)


def test_the_window_remembers_what_the_vehicle_acts_on_and_what_it_latched() -> None:
    p = LatencyPrediction(guard_context(make_state(autopilot=PX4, custom_mode=AUTO_LOITER)))
    assert p.empty and p.horizon(1.0) == (0.0, None)          # prediction off (the default SafetyConfig)
    p.record(1.0, 0.7, True)
    p.record(1.1, math.nan, True)                              # not remembered
    assert p.window.prior(1.2, 0.1, 0.05) == PriorCommand.steady(0.7)
    p.seed(1.2, 0.2)                                           # only into an empty window
    assert p.window.prior(1.2, 0.1, 0.05) == PriorCommand.steady(0.7)
    low, high = p.own_control()                                # hover 0.4 accelerated up by 2 m/s^2, level
    assert low == 0.0 and high == pytest.approx(0.4 * (1.0 + 2.0 / GRAVITY_MPS2))
    p.record(1.3, 0.3, False)                                  # not acted on yet: latched, or its own control
    assert p.window.prior(1.5, 0.1, 0.05) == PriorCommand.steady(high)
    assert p.low.prior(1.5, 0.1, 0.05) == PriorCommand.steady(low)
    p.record(1.6, 0.9, False)                                  # above its own control: the command itself
    assert p.window.prior(1.8, 0.1, 0.05) == pytest.approx(PriorCommand.steady(0.9))
    p.clear()
    assert p.empty
    p.seed(1.4, 0.3)
    assert p.window.prior(1.4, 0.1, 0.05) == PriorCommand.steady(0.3)


def test_the_prior_spans_the_highest_and_the_lowest_command() -> None:
    h = 0.2
    assert span(PriorCommand.steady(0.6), PriorCommand.steady(0.2), h) == pytest.approx(
        PriorCommand.unknown(0.2, 0.6, h))
    same = PriorCommand(0.5, 0.45, 0.01, 0.001)
    assert span(same, same, h) is same and span(same, None, h) is same


def test_before_any_command_the_vehicle_flying_itself_is_judged_by_its_own_control() -> None:
    state = make_state(z=-8.5, autopilot=PX4, custom_mode=AUTO_LOITER)
    flt = AltitudeFilter(SafetyConfig.from_dict({}), 0.4)
    p = LatencyPrediction(guard_context(state, flt))
    p.model.position_age = lambda state, now: 0.05             # type: ignore[method-assign]
    age, prior = p.horizon(1.0, acting=False)
    low, high = p.own_control()
    assert prior == span(PriorCommand.steady(high), PriorCommand.steady(low), age + 0.05)
    assert p.horizon(1.0, acting=True)[1] is None              # acting and nothing known: any command

@pytest.mark.parametrize("autopilot, custom_mode", [(PX4, STABILIZED), (PX4, 2 << 16), (PX4, 1 << 16),
                                                     (3, 0), (3, 2), (3, 16), (0, AUTO_LOITER)])
def test_in_a_stick_mode_or_an_unknown_one_the_vehicles_own_control_is_any_thrust(autopilot: int,
                                                                                   custom_mode: int) -> None:
    # the pilot's throttle (a GCS's sticks, a radio's) flies a stick mode: a setpoint sent there and latched is
    # judged as if any thrust within the limits acts until the vehicle is known to fly it
    p = LatencyPrediction(guard_context(make_state(autopilot=autopilot, custom_mode=custom_mode)))
    assert p.own_control() == (0.0, 1.0)
    p.record(1.0, 0.3, False)
    assert p.window.prior(1.2, 0.1, 0.05) == PriorCommand.steady(1.0)
    assert p.low.prior(1.2, 0.1, 0.05) == PriorCommand.steady(0.0)


def test_the_manual_window_holds_thrust_of_sticks_in_a_thrust_mode_and_is_seeded_by_the_latched_stick() -> None:
    g = ManualGuard(guard_context(make_state(autopilot=PX4, custom_mode=STABILIZED)))
    g._seed(STICKS, 1.0)
    assert g.prediction.empty                                  # no stick forwarded: nothing known, no seed
    g._flown(1.0, CLIMB, 0.5)                                  # a climb-rate mode: latched, not flown as thrust
    assert g.latched == 0.5 and g.prediction.empty
    g._seed(STICKS, 1.1)                                       # switched to STABILIZED: flies curve(0.5)
    assert g.prediction.window.prior(1.1, 0.1, 0.05) == PriorCommand.steady(curve(0.5))
    g._flown(1.1, STICKS, 0.9)
    prior = g.prediction.window.prior(1.15, 0.1, 0.05)
    assert prior.deviation_s > 0.0 and curve(0.5) < prior.velocity_level < curve(0.9)
    g._flown(1.2, STICKS, RELEASED)                            # ArduPilot release: the radio's throttle
    assert g.prediction.empty and g.latched == RELEASED
    g._seed(STICKS, 1.3)
    assert g.prediction.empty                                  # not known: the filter's unknown prior


def test_a_stick_passed_unread_and_out_of_range_leaves_the_latched_stick_unknown() -> None:
    g = ManualGuard(guard_context(make_state(autopilot=PX4, custom_mode=STABILIZED)))
    g._flown(1.0, CLIMB, 0.5)                                  # latched 0.5 in a climb-rate mode
    z = manual._INT16                                          # MANUAL_CONTROL z: 0..1000
    beyond = manual.Throttle("MANUAL_CONTROL z", "z", 1500, 0, z, False, 0.0, 1000.0)
    g._passed_unread(1.1, beyond, ardupilot=False)             # passed in a mode that does not read it
    assert g.latched is None                                   # the vehicle latched something the gateway cannot read
    g._seed(STICKS, 1.2)
    assert g.prediction.empty                                  # no seed: the filter's unknown prior
    within = manual.Throttle("MANUAL_CONTROL z", "z", 300, 0, z, False, 0.0, 1000.0)
    g._passed_unread(1.3, within, ardupilot=False)
    assert g.latched == 0.3
    g._passed_unread(1.4, "not decodable", ardupilot=False)
    assert g.latched is None
