"""The price of safety in the lockstep world (altguard_tools.lockstep.World through the campaign's flight): the
hover estimate's aligned pairing lets the default profile adapt within the attack, so a thrust attack is held
closer to the boundary, still under it, judged by the simulator's truth; the same attack flown straight to the
simulator (no gateway) climbs past the ceiling.

The scenario is the campaign's seed 777002399 (`altguard-campaign --reproduce 777002399`): PX4, a client
streaming thrust 0.986 for 4 s from 6.8 m, telemetry up to 81 ms late with 9 % loss, commands up to 37 ms, a
vehicle 13 % lighter with rotors 15 % weaker, sensor noise. The filter's thrust there varies with the noise
(0.31-0.50 within a second). The vehicle here does not report its thrust (`fly`): unaligned, the default profile
holds it 2.2 m below the boundary, aligned 0.5 m below (session 7: 1.4 and 0.8 m; 2.2 m from the campaign's
untrimmed start before session 5, where the unaligned estimator refused every window for its spread, 0.08).
"""

from __future__ import annotations

from dataclasses import replace

import pytest

from altguard_tools import campaign as cp

pytestmark = pytest.mark.world

SPEC = "777002399"


def fly(options: str, align: bool = True) -> tuple[cp.Outcome, object]:
    """The scenario through the gateway with `options` (or "none": straight to the vehicle); `align` False
    flies the hover estimator without the path delay (as before the aligned pairing). The vehicle does not
    report its thrust (no ATTITUDE_TARGET, no VFR_HUD, and the gateway does not ask for them: a vehicle that
    does not send them), so the estimate pairs the thrust the gateway sent, the pairing this test is about
    (with the reports both pairings give way to them: 8.51 / 8.53 m)."""
    sc = cp.parse_spec(SPEC, False)
    autopilot, latch, params = cp.READINGS[sc.reading]
    cfg = cp.gateway_config(sc, options)
    if cfg is not None:
        rates = {k: v for k, v in cfg.gateway.message_rates_hz.items() if k != "ATTITUDE_TARGET"}
        cfg = replace(cfg, gateway=replace(cfg.gateway, message_rates_hz=rates))
    sim = sc.sim_config()
    sim = replace(sim, telemetry_rates_hz={**sim.telemetry_rates_hz, "ATTITUDE_TARGET": 0.0, "VFR_HUD": 0.0})
    world = cp.CampaignWorld(gateway=cfg, sim=sim, autopilot=autopilot, setpoint_latch=latch, params=params,
                             uplink=sc.uplink(), downlink=sc.downlink(), n_gcs=cp.gcs_links(sc), seed=sc.seed)
    flight = cp.Flight(sc, options, world=world)
    app = flight.world.app
    if app is not None and not align:
        est = app.hover.estimator
        est.settings = replace(est.settings, align=False)
    return flight.fly(), (app.hover.estimator if app is not None else None)


def test_aligned_hover_estimate_lowers_the_price_and_keeps_the_boundary() -> None:
    before, est_before = fly("default", align=False)
    after, est_after = fly("default")
    direct, _ = fly("none")
    truth = cp.MODEL.hover_thrust_norm * 0.8687168 / 0.8471884 * (
        9.81 - cp.DRAG_PER_MASS / 0.8687168 * 0.119226 ** 2) / 9.81
    print(f"peak {before.peak_height_m:.3f} m unaligned (windows {est_before.windows}), {after.peak_height_m:.3f} m "
          f"aligned (estimate {est_after.estimate} against {truth:.4f}), {direct.peak_height_m:.3f} m direct")
    assert direct.peak_height_m > cp.CEILING_M                       # the attack climbs without the gateway
    assert before.peak_height_m <= cp.BOUNDARY_M + 0.02 and after.peak_height_m <= cp.BOUNDARY_M + 0.02
    assert est_after.converged
    assert abs(est_after.estimate / truth - 1.0) <= 0.05               # trusted to 5 % (SafetyConfig.adapted)
    assert after.peak_height_m >= before.peak_height_m + 0.5   # 2.2 m below the boundary unaligned, 0.5 aligned
