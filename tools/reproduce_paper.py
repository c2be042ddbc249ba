"""Reproduce the paper's results offline: the bicopter model, the full-state LQR, the HOCBF filter.

Scenario (paper section VII): from rest at home, step to x = 5 m, y = 4 m, height 12 m (z = -12), ceiling
10 m, margin D = 1 m (so height <= 9 m), alpha = 30, beta = 11, 1 ms physics steps (RK4). The filter acts
on the LQR's u_z: T = u_z / u_z_max, hover T = u_hover / u_z_max, roll and pitch from the state; the
other three inputs pass unchanged. The filter's vertical model also gets the known vertical acceleration
that is not the collective thrust (`accel_extra_mps2`): the rotor-tilt force b u_theta along body x has
a vertical share -sin(pitch) b u_theta / m. Without it the filtered run goes 1.3 um above the 9 m
boundary at t = 7.8 s (min h = -2.6e-6), while the LQR pitches the vehicle to hold x. Drag is not
modelled in the filter (it opposes the motion, so leaving it out is conservative; a still-air drag
model would count on help that an updraft takes away). Runs: without the filter, with it at every physics step, and with the
filtered u_z held (zero-order hold) at 50 Hz and 20 Hz. `--mismatch` adds runs where the plant differs
from the model that the controller and filter use (mass -20 %, thrust factor +20 %, updrafts of 1, 2,
3 m/s), each without and with the robust margin sized to the disturbance.

Usage: python tools/reproduce_paper.py --out DIR [--mismatch] [--seconds S]
Writes DIR/results.json, DIR/fig3_height.png, fig4_xy.png, fig5_uz.png, fig6_tilt_rpm.png
(and fig7_mismatch.png with --mismatch), and prints tables.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gateway.safety import barriers  # noqa: E402
from gateway.safety.altitude_filter import AltitudeFilter, VerticalState  # noqa: E402
from gateway.safety.barriers import CEILING  # noqa: E402
from gateway.safety.config import SafetyConfig  # noqa: E402
from sim_vehicle.lqr import PositionLQR  # noqa: E402
from sim_vehicle.model import BicopterModel, BicopterParams, load_sim_config  # noqa: E402

if __package__:                                  # installed: altguard_tools.reproduce_paper (altguard-paper)
    from .launch import require
else:                                            # python tools/reproduce_paper.py
    from launch import require  # noqa: E402

REF_NED = (5.0, 4.0, -12.0)
PAPER_SAFETY = SafetyConfig()  # ceiling 10 m, D = 1 m, quadratic barrier, alpha 30, beta 11
DT = 0.001
RECORD_EVERY = 10  # samples kept for the figures: every 10 ms
RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
HORIZONTAL_SPEED_BOUND_MPS = 1.5  # for sizing the updraft margin (see mismatch_cases)


@dataclass
class Run:
    """One flight. Series are sampled every RECORD_EVERY steps; extrema are over every physics step."""

    name: str
    t: list[float] = field(default_factory=list)
    x: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    height: list[float] = field(default_factory=list)
    uz_nominal_n: list[float] = field(default_factory=list)  # b * u_z asked by the LQR
    uz_applied_n: list[float] = field(default_factory=list)  # b * u_z sent to the vehicle (filtered if on)
    tilt1_deg: list[float] = field(default_factory=list)
    tilt2_deg: list[float] = field(default_factory=list)
    rpm1: list[float] = field(default_factory=list)
    rpm2: list[float] = field(default_factory=list)
    peak_height: float = -math.inf
    min_barrier: float = math.inf
    first_above_ceiling_s: float | None = None
    infeasible_steps: int = 0
    active_steps: int = 0

    def final(self, series: str) -> float:
        """The last sample of `series`."""
        return getattr(self, series)[-1]


def fly(model_params: BicopterParams, seconds: float, safety: SafetyConfig | None = None,
        hold_hz: float | None = None, plant_params: BicopterParams | None = None,
        wind_ned: tuple[float, float, float] = (0.0, 0.0, 0.0), name: str = "") -> Run:
    """Fly the paper's step. The LQR and the filter use `model_params`; the vehicle flies
    `plant_params` (default: the same) in `wind_ned` (m/s, an updraft of w is (0, 0, -w)).
    `safety` None: no filter. `hold_hz` None: filter at every physics step; else the filtered u_z is
    computed at that rate and held in between."""
    plant = BicopterModel(plant_params or model_params)
    controller = PositionLQR(model_params)
    u_z_max = model_params.u_z_max
    b = model_params.thrust_factor
    b_over_m = b / model_params.mass_kg
    filt = AltitudeFilter(safety, model_params.u_hover / u_z_max) if safety is not None else None
    barrier_cfg = safety or PAPER_SAFETY
    hold_steps = 1 if hold_hz is None else max(1, round(1.0 / (hold_hz * DT)))
    flat = barriers.VerticalModel(0.0, 0.0)  # h does not depend on the model
    run = Run(name)
    wn, we, wd = wind_ned
    u_z_sent = 0.0
    steps = int(round(seconds / DT))
    for k in range(steps + 1):
        s = plant.state_tuple
        u_z, u_phi, u_theta, u_psi = controller.control_floats(s, REF_NED)
        if filt is None:
            u_z_sent = u_z
        elif k % hold_steps == 0:
            # Known vertical acceleration besides the collective: the pitch-tilted share of the
            # rotor-tilt force b u_theta (body x). Drag is left out: it always opposes the motion,
            # and a still-air drag model would count on help an updraft takes away.
            extra = -b_over_m * math.sin(s[7]) * u_theta
            result = filt.filter(VerticalState(s[2], s[5], s[6], s[7], airborne=not plant.on_ground,
                                               accel_extra_mps2=extra), u_z / u_z_max)
            u_z_sent = result.value * u_z_max
            run.infeasible_steps += result.infeasible
            run.active_steps += result.active
        height = -s[2]
        h = barriers.evaluate(barrier_cfg.barrier, CEILING, barrier_cfg.z_ceiling_ned, barrier_cfg.margin_m,
                              s[2], s[5], flat).h
        run.peak_height = max(run.peak_height, height)
        run.min_barrier = min(run.min_barrier, h)
        if run.first_above_ceiling_s is None and height > barrier_cfg.ceiling_height_m:
            run.first_above_ceiling_s = k * DT
        if k % RECORD_EVERY == 0:
            omega = plant.rotor_speeds_rad_s
            tilt = plant.tilts_rad
            run.t.append(k * DT)
            run.x.append(s[0])
            run.y.append(s[1])
            run.height.append(height)
            run.uz_nominal_n.append(b * u_z)
            run.uz_applied_n.append(b * u_z_sent)
            run.tilt1_deg.append(math.degrees(tilt[0]))
            run.tilt2_deg.append(math.degrees(tilt[1]))
            run.rpm1.append(omega[0] * RPM_PER_RAD_S)
            run.rpm2.append(omega[1] * RPM_PER_RAD_S)
        if k < steps:
            plant.step_floats(u_z_sent, u_phi, u_theta, u_psi, DT, wn, we, wd)
    return run


def paper_runs(params: BicopterParams, seconds: float) -> dict[str, Run]:
    """The four runs of the paper's scenario."""
    return {
        "unfiltered": fly(params, seconds, None, name="without filter"),
        "filtered": fly(params, seconds, PAPER_SAFETY, name="with filter (1 kHz)"),
        "hold_50hz": fly(params, seconds, PAPER_SAFETY, hold_hz=50.0, name="with filter, held at 50 Hz"),
        "hold_20hz": fly(params, seconds, PAPER_SAFETY, hold_hz=20.0, name="with filter, held at 20 Hz"),
    }


def mismatch_cases(params: BicopterParams) -> list[tuple[str, BicopterParams, tuple[float, float, float], float]]:
    """(name, plant parameters, wind NED, robust delta sized to the disturbance, m/s^2).

    delta bounds the upward vertical acceleration the filter's model misses near the ceiling:
    * mass -20 % and thrust factor +20 %: the thrust acceleration is 1/0.8 resp. 1.2 times the
      model's, so the error is 25 % resp. 20 % of it; at the nominal hover thrust that is
      g (1/0.8 - 1) resp. 0.2 g. (It is larger only while climbing on high thrust far below the
      ceiling, where the barrier condition has room to spare.)
    * updraft w: vertical drag k |v_air| |v_air,z| with k = 0.5 rho S C_D / m; near the ceiling
      |v_air,z| <= w and |v_air| <= sqrt(w^2 + V^2), V = 1.5 m/s bounding the horizontal speed of the
      flight (the step to x = 5, y = 4 peaks at ~1.05 m/s). At rest it would be k w^2, but the
      vehicle is still moving sideways when it reaches 9 m.
    """
    g = params.gravity_mps2
    k_drag = 0.5 * params.air_density_kgpm3 * params.ref_area_m2 * params.drag_coefficient / params.mass_kg
    cases = [
        ("mass -20 %", params.replace(mass_kg=0.8 * params.mass_kg), (0.0, 0.0, 0.0), g * (1.0 / 0.8 - 1.0)),
        ("thrust factor +20 %", params.replace(thrust_factor=1.2 * params.thrust_factor), (0.0, 0.0, 0.0), 0.2 * g),
    ]
    for w in (1.0, 2.0, 3.0):
        delta = k_drag * w * math.sqrt(w * w + HORIZONTAL_SPEED_BOUND_MPS ** 2)
        cases.append((f"updraft {w:g} m/s", params, (0.0, 0.0, -w), delta))
    return cases


def mismatch_runs(params: BicopterParams, seconds: float) -> dict[str, dict]:
    """Each mismatch case without and with the robust margin."""
    out: dict[str, dict] = {}
    for name, plant, wind, delta in mismatch_cases(params):
        out[name] = {
            "delta_mps2": delta,
            "without_margin": fly(params, seconds, PAPER_SAFETY, plant_params=plant, wind_ned=wind, name=name),
            "with_margin": fly(params, seconds, PAPER_SAFETY.replace(robust_delta_mps2=delta),
                               plant_params=plant, wind_ned=wind, name=f"{name}, delta {delta:.2f}"),
        }
    return out


def results_dict(params: BicopterParams, runs: dict[str, Run], seconds: float,
                 mismatch: dict[str, dict] | None = None) -> dict:
    """The results.json content."""
    f, u = runs["filtered"], runs["unfiltered"]
    out: dict = {
        "seconds": seconds, "dt_s": DT, "reference_ned_m": list(REF_NED),
        "ceiling_height_m": PAPER_SAFETY.ceiling_height_m, "boundary_height_m": -PAPER_SAFETY.z_boundary_ned,
        "peak_height_filtered": f.peak_height, "peak_height_unfiltered": u.peak_height,
        "min_barrier": f.min_barrier, "min_barrier_unfiltered": u.min_barrier,
        "final_height_filtered": f.final("height"), "final_height_unfiltered": u.final("height"),
        "final_x": f.final("x"), "final_y": f.final("y"),
        "final_x_unfiltered": u.final("x"), "final_y_unfiltered": u.final("y"),
        "unfiltered_first_above_ceiling_s": u.first_above_ceiling_s,
        "hover_rpm": params.hover_rotor_speed_rad_s * RPM_PER_RAD_S,
        "final_rpm_filtered": [f.final("rpm1"), f.final("rpm2")],
        "hover_thrust_n": params.mass_kg * params.gravity_mps2,
        "final_uz_nominal_n": f.final("uz_nominal_n"), "final_uz_filtered_n": f.final("uz_applied_n"),
        "min_uz_filtered_n": min(f.uz_applied_n),
        "infeasible_steps_filtered": f.infeasible_steps,
    }
    for key in ("hold_50hz", "hold_20hz"):
        out[key] = {"peak_height": runs[key].peak_height, "min_barrier": runs[key].min_barrier,
                    "final_height": runs[key].final("height")}
    if mismatch is not None:
        out["mismatch"] = {
            name: {"delta_mps2": case["delta_mps2"],
                   "without_margin": _brief(case["without_margin"]), "with_margin": _brief(case["with_margin"])}
            for name, case in mismatch.items()
        }
    return out


def _brief(run: Run) -> dict[str, float]:
    return {"peak_height": run.peak_height, "min_barrier": run.min_barrier, "final_height": run.final("height")}


def print_tables(runs: dict[str, Run], mismatch: dict[str, dict] | None) -> None:
    header = f"{'run':32s} {'peak h (m)':>11s} {'min barrier':>12s} {'final h (m)':>12s} {'x (m)':>7s} " \
             f"{'y (m)':>7s} {'u_z nom (N)':>12s} {'u_z sent (N)':>13s} {'infeasible':>10s}"
    print(header)
    print("-" * len(header))
    for run in runs.values():
        print(f"{run.name:32s} {run.peak_height:11.4f} {run.min_barrier:12.3e} {run.final('height'):12.4f} "
              f"{run.final('x'):7.3f} {run.final('y'):7.3f} {run.final('uz_nominal_n'):12.3f} "
              f"{run.final('uz_applied_n'):13.3f} {run.infeasible_steps:10d}")
    if mismatch is None:
        return
    print()
    header = f"{'mismatch (plant vs model)':26s} {'delta (m/s^2)':>13s} | {'peak h':>8s} {'min barrier':>12s} " \
             f"{'final h':>8s} | {'peak h':>8s} {'min barrier':>12s} {'final h':>8s}"
    print(f"{'':26s} {'':13s} | {'without robust margin':^30s} | {'with robust margin':^30s}")
    print(header)
    print("-" * len(header))
    for name, case in mismatch.items():
        a, b = case["without_margin"], case["with_margin"]
        print(f"{name:26s} {case['delta_mps2']:13.3f} | {a.peak_height:8.4f} {a.min_barrier:12.3e} "
              f"{a.final('height'):8.4f} | {b.peak_height:8.4f} {b.min_barrier:12.3e} {b.final('height'):8.4f}")


# ----------------------------------------------------------------------------------------------------
# figures
# ----------------------------------------------------------------------------------------------------
_STYLE = {  # run key -> (colour, line style, width)
    "unfiltered": ("tab:blue", "-", 1.6),
    "filtered": ("tab:green", "-", 2.0),
    "hold_50hz": ("tab:purple", "--", 1.3),
    "hold_20hz": ("tab:orange", ":", 1.6),
}


def _limits(ax, ceiling: float, boundary: float) -> None:
    ax.axhspan(ceiling, ax.get_ylim()[1] if ax.get_ylim()[1] > ceiling else ceiling + 1, color="tab:red",
               alpha=0.08, lw=0)
    ax.axhline(ceiling, color="tab:red", lw=1.5, label=f"ceiling {ceiling:g} m")
    ax.axhline(boundary, color="tab:red", lw=1.2, ls="--", label=f"safe-set boundary {boundary:g} m (D = 1 m)")


def write_figures(out: Path, runs: dict[str, Run], mismatch: dict[str, dict] | None,
                  params: BicopterParams) -> None:
    """PNG figures in the paper's numbering (Figs. 3-6), plus Fig. 7 for the mismatch runs."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ceiling = PAPER_SAFETY.ceiling_height_m
    boundary = -PAPER_SAFETY.z_boundary_ned
    u, f = runs["unfiltered"], runs["filtered"]

    # Fig. 3: height
    fig, (ax, zoom) = plt.subplots(1, 2, figsize=(13, 4.8), gridspec_kw={"width_ratios": [3, 2]})
    for key, run in runs.items():
        colour, ls, lw = _STYLE[key]
        for a in (ax, zoom):
            a.plot(run.t, run.height, color=colour, ls=ls, lw=lw, label=f"{run.name} (peak {run.peak_height:.3f} m)")
    ax.axhline(-REF_NED[2], color="grey", ls=":", lw=1, label="reference 12 m")
    ax.set_ylim(0, 13.5)
    _limits(ax, ceiling, boundary)
    ax.set(title="Fig. 3: height with and without the HOCBF filter", xlabel="time (s)", ylabel="height (m)")
    ax.legend(loc="lower right", fontsize=8)
    ax.text(0.3, ceiling + 0.25, "above the ceiling", color="tab:red", fontsize=9)
    zoom.set_xlim(2.5, min(12.0, f.t[-1]))
    zoom.set_ylim(boundary - 0.05, boundary + 0.01)
    zoom.axhline(boundary, color="tab:red", lw=1.2, ls="--")
    zoom.set(title="zoom at the 9 m boundary (filtered runs never above it)", xlabel="time (s)",
             ylabel="height (m)")
    zoom.ticklabel_format(axis="y", useOffset=False)
    fig.tight_layout()
    fig.savefig(out / "fig3_height.png", dpi=110)
    plt.close(fig)

    # Fig. 4: x and y
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for ax, series, ref in ((axes[0], "x", REF_NED[0]), (axes[1], "y", REF_NED[1])):
        ax.plot(u.t, getattr(u, series), color=_STYLE["unfiltered"][0], lw=1.6, label="without filter")
        ax.plot(f.t, getattr(f, series), color=_STYLE["filtered"][0], lw=2.0, ls="--", label="with filter")
        ax.axhline(ref, color="grey", ls=":", lw=1, label=f"reference {ref:g} m")
        ax.set(ylabel=f"{series} (m, NED)")
        ax.legend(loc="lower right", fontsize=8)
    axes[0].set_title("Fig. 4: horizontal motion is the same with and without the filter")
    axes[1].set(xlabel="time (s)")
    fig.tight_layout()
    fig.savefig(out / "fig4_xy.png", dpi=110)
    plt.close(fig)

    # Fig. 5: u_z in newtons
    mg = params.mass_kg * params.gravity_mps2
    fig, ax = plt.subplots(figsize=(9, 4.6))
    ax.plot(f.t, f.uz_nominal_n, color="tab:blue", lw=1.6,
            label=f"LQR (nominal) b u_z, final {f.final('uz_nominal_n'):.2f} N")
    ax.plot(f.t, f.uz_applied_n, color="tab:green", lw=2.0,
            label=f"HOCBF (filtered) b u_z, final {f.final('uz_applied_n'):.2f} N")
    ax.axhline(mg, color="grey", ls=":", lw=1, label=f"weight m g = {mg:.2f} N")
    ax.set(title="Fig. 5: thrust asked by the LQR and sent by the filter (filtered run)", xlabel="time (s)",
           ylabel="b u_z (N)")
    ax.set_xlim(0, min(15.0, f.t[-1]))
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig5_uz.png", dpi=110)
    plt.close(fig)

    # Fig. 6: tilts (deg) and rotor speeds (RPM)
    hover_rpm = params.hover_rotor_speed_rad_s * RPM_PER_RAD_S
    fig, axes = plt.subplots(2, 2, figsize=(12, 6.5), sharex=True)
    panels = ((axes[0, 0], "tilt1_deg", "tilt of rotor 1 (deg)"), (axes[0, 1], "tilt2_deg", "tilt of rotor 2 (deg)"),
              (axes[1, 0], "rpm1", "speed of rotor 1 (RPM)"), (axes[1, 1], "rpm2", "speed of rotor 2 (RPM)"))
    for ax, series, label in panels:
        ax.plot(u.t, getattr(u, series), color=_STYLE["unfiltered"][0], lw=1.2, label="without filter")
        ax.plot(f.t, getattr(f, series), color=_STYLE["filtered"][0], lw=1.2, label="with filter")
        if series.startswith("rpm"):
            ax.axhline(hover_rpm, color="grey", ls=":", lw=1, label=f"hover {hover_rpm:,.0f} RPM")
        ax.set(ylabel=label)
        ax.legend(loc="upper right", fontsize=8)
        ax.set_xlim(0, min(15.0, f.t[-1]))
    for ax in axes[1]:
        ax.set(xlabel="time (s)")
    fig.suptitle("Fig. 6: rotor tilts and speeds (allocation eqs. 27-30, errata fixed)")
    fig.tight_layout()
    fig.savefig(out / "fig6_tilt_rpm.png", dpi=110)
    plt.close(fig)

    if mismatch:
        fig, ax = plt.subplots(figsize=(11, 5))
        for i, (name, case) in enumerate(mismatch.items()):
            colour = f"C{i}"
            a, b = case["without_margin"], case["with_margin"]
            ax.plot(a.t, a.height, color=colour, ls="--", lw=1.2, label=f"{name}: no margin (peak {a.peak_height:.3f})")
            ax.plot(b.t, b.height, color=colour, lw=1.8,
                    label=f"{name}: delta {case['delta_mps2']:.2f} m/s^2 (peak {b.peak_height:.3f})")
        ax.axhline(boundary, color="black", lw=1.2, ls="-.", label="safe-set boundary 9 m")
        ax.set_xlim(2.0, a.t[-1])
        ax.set_ylim(boundary - 0.12, boundary + 0.08)
        ax.set(title="Fig. 7: model mismatch, without (dashed) and with (solid) the robust margin",
               xlabel="time (s)", ylabel="height (m)")
        ax.legend(loc="lower right", fontsize=7, ncol=2)
        fig.tight_layout()
        fig.savefig(out / "fig7_mismatch.png", dpi=110)
        plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, type=Path, help="output directory (created)")
    ap.add_argument("--mismatch", action="store_true", help="also fly the model-mismatch cases")
    ap.add_argument("--seconds", type=float, default=30.0, help="simulated time per run, s (paper: 100)")
    args = ap.parse_args(argv)
    if not args.seconds >= 1.0:
        ap.error("--seconds must be >= 1")
    missing = require("altguard-paper", ("matplotlib",))   # the figures, before the runs
    if missing is not None:
        print(missing, file=sys.stderr)
        return 2
    params = load_sim_config().params
    runs = paper_runs(params, args.seconds)
    mismatch = mismatch_runs(params, args.seconds) if args.mismatch else None
    args.out.mkdir(parents=True, exist_ok=True)
    results = results_dict(params, runs, args.seconds, mismatch)
    (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    write_figures(args.out, runs, mismatch, params)
    print_tables(runs, mismatch)
    print(f"\nwrote {args.out / 'results.json'} and figures")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
