"""The altitude safety filter: HOCBF rows for the ceiling (and optional floor), solved as a tiny QP.

NED throughout (z down, metres relative to home; heights are -z), seconds, radians. Inputs are
normalised thrust 0..1 (`filter`) or a commanded NED vertical acceleration in m/s^2
(`filter_acceleration`). Pure computation: no I/O, no MAVLink.

Non-finite inputs (NaN or inf in the state or the nominal command) raise `ValueError`: the filter cannot
judge such a command and the caller must fall back (the gateway's "cannot judge" path).

Where the HOCBF row loses its meaning the filter still answers, flagged `infeasible`:
* the vehicle is at or beyond an obstacle (distance <= 0): the input is pushed to the limit that moves
  it away (minimum thrust under a ceiling when upright);
* the input has no authority over a violated barrier (|a| ~ 0): it is pushed the way that moves the
  vehicle away when there is one, else (roll or pitch at 90 deg) the nominal is kept within limits,
  since no input helps.
A row whose `a` changed sign (vehicle inverted) is handled exactly: it becomes a lower bound.

Latency awareness (`config.latency_prediction`, off by default): `filter` / `filter_acceleration` take the
state's age (s) and the `PriorCommand` the vehicle is acting on; the state is predicted forward by
`state_age_s + config.command_latency_s` with the acceleration of the commands in flight
(`gateway.safety.prediction.predict`), and the ceiling row is judged at the corner of the prediction's
error box nearest the ceiling (the floor row at the one nearest the floor). The error bound counts the
spread of the prior commands, the robust margin and the declared sensor errors (`height_error_m`,
`vertical_speed_error_mps`, which widen the judged state even without prediction). Without a prior
(no command sent yet) any command within the limits may be acting (`PriorCommand.unknown`).
`PriorCommand` (from `prediction.CommandWindow`) gives the average command levels over the horizon and
their error bounds; for a steady command that is the last commanded acceleration. The robust margin is
`config.effective_robust_delta_mps2` (robust_delta_mps2 plus the declared physical bounds).

Compiled kernel: `filter` and `filter_acceleration` on the ceiling-only closed form (the default
configuration's path) run in gateway/safety/_ckernel.c (`ThrustKernel`) where it was built, with the same
bits as `filter_python` and `filter_acceleration_python`, the references, which run wherever the kernel
hands an input back (anything that raises or takes the general path) and without the module (`FILTER_IMPL`,
the same as `prediction.PRIOR_IMPL`; ALTGUARD_SAFETY_KERNEL=python, or `AltitudeFilter(compiled=False)` for
one filter).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable, NamedTuple

from gateway.safety import barriers
from gateway.safety.barriers import CEILING, FLOOR, GRAVITY_MPS2, VerticalModel
from gateway.safety.config import SafetyConfig
from gateway.safety.hocbf import HocbfGains, braking_speed_limit, hocbf_row
from gateway.safety import prediction
from gateway.safety.prediction import PriorCommand, predict
from gateway.safety.qp import OsqpBoundsQP, solve_closed_form

SOLVERS = ("auto", "closed_form", "osqp")
_A_EPS = 1e-9  # |a| below this: the input has no authority over the barrier
_ACTIVE_EPS = 1e-9
_INF = math.inf
_perf = time.perf_counter
_isfinite = math.isfinite
_cos = math.cos
_new_tuple = tuple.__new__
_c_thrust_kernel = None if prediction._ckernel is None else prediction._ckernel.ThrustKernel
#: Which `filter` runs by default: "compiled" (gateway/safety/_ckernel.c) or "python" (module docstring).
FILTER_IMPL = prediction.PRIOR_IMPL


@dataclass(frozen=True, slots=True)
class VerticalState:
    """What the filter needs of the vehicle state (NED, SI).

    `accel_extra_mps2` is a known vertical acceleration not produced by the commanded input (drag, a
    thrust component the collective does not include), NED down; 0 when unknown (the default).
    """

    z_m: float  # NED down, relative to home (height = -z)
    vz_mps: float  # NED down velocity
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    airborne: bool = True
    landing: bool = False
    accel_extra_mps2: float = 0.0


class FilterResult(NamedTuple):
    """One decision. `value`/`nominal` are normalised thrust (0..1) or NED acceleration (m/s^2).

    `slack` is how far `value` violates the HOCBF rows (units of the input; 0 when feasible; a row
    without authority over the input, |a| ~ 0, does not count).
    `solve_time_s` is the time to compute the decision (rows and QP).

    A named tuple (immutable; `_replace` makes a modified copy): a frozen dataclass costs ~1 us more
    to build, a large part of the closed form's budget.
    """

    value: float
    nominal: float
    active: bool  # the filter changed the command (|value - nominal| > 1e-9)
    infeasible: bool  # constraints could not all hold; value is the least-violating one
    h_ceiling: float
    h_floor: float | None
    slack: float
    solve_time_s: float
    solver: str  # "closed_form" | "osqp"


class AltitudeFilter:
    """HOCBF altitude filter for normalised thrust and vertical acceleration commands.

    `solver`: "auto" uses the exact closed form when a single barrier row applies (the ceiling, with
    the thrust limits) and OSQP when the floor is active too; "closed_form" / "osqp" force one. (In one
    variable the closed form is exact for any number of rows; OSQP is the general solver, and the tests
    hold the two to 1e-6 of each other.)

    `config.enabled` is the caller's switch: the filter itself always filters.

    `compiled`: whether `filter` runs the compiled kernel where it applies (None: `FILTER_IMPL`; True without
    the module: ValueError); `filter_python` is the reference either way.
    """

    def __init__(self, config: SafetyConfig, hover_thrust: float, solver: str = "auto",
                 gravity_mps2: float = GRAVITY_MPS2, compiled: bool | None = None) -> None:
        if compiled and _c_thrust_kernel is None:
            raise ValueError("the compiled filter (gateway/safety/_ckernel.c) is not built")
        self.compiled = FILTER_IMPL == "compiled" if compiled is None else bool(compiled)
        self._kernel: Callable[..., Any] | None = None
        self._accel_kernel: Callable[..., Any] | None = None
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, not {solver!r}")
        if not (math.isfinite(gravity_mps2) and gravity_mps2 > 0.0):
            raise ValueError(f"gravity must be finite and > 0, not {gravity_mps2}")
        self._solver_choice = solver
        self._g = gravity_mps2
        self._hover = _check_hover(hover_thrust)
        self.reconfigure(config)

    # ----- configuration -----
    @property
    def config(self) -> SafetyConfig:
        """The active configuration."""
        return self._config

    @property
    def hover_thrust(self) -> float:
        """Normalised thrust that holds a level vehicle (PX4 MPC_THR_HOVER), in (0, 1]."""
        return self._hover

    @hover_thrust.setter
    def hover_thrust(self, value: float) -> None:
        self._hover = _check_hover(value)
        if self._accel_filter is not None:
            self._accel_filter.hover_thrust = value
        self._accel_qp.set_limits(*self._accel_limits())
        self._kernel, self._accel_kernel = self._compiled_kernel(False), self._compiled_kernel(True)

    def reconfigure(self, config: SafetyConfig, accel_config: SafetyConfig | None = None) -> None:
        """Switch to a new configuration (the QPs are rebuilt). `accel_config`: the configuration
        `filter_acceleration` judges with instead, where it differs (the gateway's adapted configuration,
        `SafetyConfig.adapted`, is for the thrust it models: an acceleration setpoint is flown by the
        vehicle's own acceleration control, on its own hover thrust and without the steady updraft the
        estimate absorbed, so it is judged with the configuration as declared)."""
        self._accel_filter = (None if accel_config is None or accel_config == config
                              else AltitudeFilter(accel_config, self._hover, self._solver_choice, self._g,
                                                  self.compiled))
        self._config = config
        self._gains = HocbfGains.from_alpha_beta(
            config.alpha, config.beta,
            brake_accel_mps2=config.brake_accel_mps2 if config.braking_aware else None,
            robust_delta_mps2=config.effective_robust_delta_mps2)
        self._thrust_qp = OsqpBoundsQP(config.thrust_min, config.thrust_max)
        self._accel_qp = OsqpBoundsQP(*self._accel_limits())
        if self._solver_choice == "osqp" or (self._solver_choice == "auto" and config.z_floor_ned is not None):
            self._thrust_qp.prepare()    # the OSQP path can be chosen: set it up (and import it) now
            self._accel_qp.prepare()
        # hot-path constants
        self._form = config.barrier
        self._z_ceiling = config.z_ceiling_ned
        self._z_floor = config.z_floor_ned
        # the fused ceiling path (`_filter_ceiling`): the same values `_decide` computes on every call
        self._fused = self._solver_choice != "osqp"
        self._quadratic = config.barrier == "quadratic"
        self._margin = config.margin_m
        self._margin_sq = config.margin_m * config.margin_m
        self._brake_k = (None if self._gains.brake_accel_mps2 is None
                         else self._gains.p1 * self._gains.p1 / (2.0 * self._gains.brake_accel_mps2))
        self._thrust_limits = self._thrust_qp.limits
        # latency awareness: judge a widened (and, with prediction, predicted) state
        self._predict = config.latency_prediction
        self._widen = config.latency_prediction or config.height_error_m > 0.0 or config.vertical_speed_error_mps > 0.0
        self._kernel, self._accel_kernel = self._compiled_kernel(False), self._compiled_kernel(True)

    def _compiled_kernel(self, accel: bool) -> Callable[..., Any] | None:
        """The compiled `filter` (`filter_acceleration` with `accel`) on this filter's constants (None where it
        does not apply: Python runs)."""
        args = self._kernel_args(accel)
        return None if args is None else _c_thrust_kernel(*args).filter  # type: ignore[misc]

    def _kernel_args(self, accel: bool = False) -> tuple[Any, ...] | None:
        """`ThrustKernel`'s arguments (gateway/safety/_ckernel.c), or None when the call stays in Python: not
        compiled, OSQP forced, or a constant that is not a float (the kernel takes floats only)."""
        if not self.compiled or not self._fused:
            return None
        c, gains = self._config, self._gains
        u_min, u_max = self._accel_qp.limits if accel else self._thrust_limits
        floats = (self._g, self._hover, self._z_ceiling, self._margin, self._margin_sq, gains.p1, gains.p2,
                  gains.robust_delta_mps2, u_min, u_max, c.command_latency_s, c.height_error_m,
                  c.vertical_speed_error_mps)
        if not all(type(v) is float for v in floats) or not (self._brake_k is None or type(self._brake_k) is float):
            return None
        return (VerticalState, PriorCommand, FilterResult, "closed_form", _perf, self._g, self._hover,
                self._z_ceiling, self._margin, self._margin_sq, self._brake_k, gains.p1, gains.p2,
                gains.robust_delta_mps2, u_min, u_max, c.command_latency_s, c.height_error_m,
                c.vertical_speed_error_mps, self._quadratic, bool(self._widen), bool(self._predict),
                self._z_floor is not None, accel)

    def _accel_limits(self) -> tuple[float, float]:
        """NED vertical acceleration a level vehicle reaches within the thrust limits (m/s^2)."""
        c = self._config
        return self._g * (1.0 - c.thrust_max / self._hover), self._g * (1.0 - c.thrust_min / self._hover)

    # ----- the HOCBF filter -----
    def filter(self, state: VerticalState, nominal_thrust: float, state_age_s: float = 0.0,
               prior: PriorCommand | None = None) -> FilterResult:
        """Safe normalised thrust for `nominal_thrust` at `state` (ValueError on non-finite input).

        `state_age_s` (s, >= 0: how old the telemetry is) and `prior` (normalised thrust) are used only
        with `config.latency_prediction` (see the module docstring). Compiled where it applies (module
        docstring): the same result as `filter_python`'s, bit for bit (but `solve_time_s`).
        """
        kernel = self._kernel
        if kernel is not None:
            result = kernel(state, nominal_thrust, state_age_s, prior)
            if result is not NotImplemented:
                return result  # type: ignore[no-any-return]
        return self.filter_python(state, nominal_thrust, state_age_s, prior)

    def filter_python(self, state: VerticalState, nominal_thrust: float, state_age_s: float = 0.0,
                      prior: PriorCommand | None = None) -> FilterResult:
        """`filter` in Python: the reference of the compiled kernel."""
        fused = self._fused and (self._z_floor is None or not state.airborne or state.landing)
        if not self._widen:
            if fused:
                return self._filter_ceiling(state, nominal_thrust)
            return self._filter_general(state, nominal_thrust)
        roll, pitch, extra = state.roll_rad, state.pitch_rad, state.accel_extra_mps2
        if not _isfinite(state.z_m + state.vz_mps + roll + pitch + extra + nominal_thrust):
            _check_finite(state, nominal_thrust)  # raises, naming the field
        g = self._g
        # barriers.thrust_model, inline
        z_c, vz_c, z_f, vz_f = self._judged(state, state_age_s, prior, g + extra,
                                            -g * _cos(roll) * _cos(pitch) / self._hover, self._thrust_limits)
        if fused:
            return self._ceiling(z_c, vz_c, roll, pitch, extra, nominal_thrust)
        return self._filter_general(
            VerticalState(z_c, vz_c, roll, pitch, state.airborne, state.landing, extra), nominal_thrust,
            VerticalState(z_f, vz_f, roll, pitch, state.airborne, state.landing, extra))

    def _filter_general(self, state: VerticalState, nominal_thrust: float,
                        floor_state: VerticalState | None = None) -> FilterResult:
        """`filter` through the barrier, row and QP objects (any rows, any solver)."""
        _check_finite(state, nominal_thrust)
        model = barriers.thrust_model(state.roll_rad, state.pitch_rad, self._hover,
                                      state.accel_extra_mps2, self._g)
        return self._decide(state, nominal_thrust, model, self._thrust_qp, floor_state)

    def filter_acceleration(self, state: VerticalState, nominal_accel_down_mps2: float,
                            state_age_s: float = 0.0, prior: PriorCommand | None = None) -> FilterResult:
        """Safe NED vertical acceleration (m/s^2, positive down) for a commanded one (g_u = 1).

        The result lies within what a level vehicle reaches inside the thrust limits,
        [g (1 - thrust_max / T_hover), g (1 - thrust_min / T_hover)]. `state_age_s` and `prior` (NED
        acceleration, m/s^2) as in `filter`. Compiled where it applies, as `filter`. With an `accel_config`
        (`reconfigure`), judged by that configuration.
        """
        if self._accel_filter is not None:
            return self._accel_filter.filter_acceleration(state, nominal_accel_down_mps2, state_age_s, prior)
        kernel = self._accel_kernel
        if kernel is not None:
            result = kernel(state, nominal_accel_down_mps2, state_age_s, prior)
            if result is not NotImplemented:
                return result  # type: ignore[no-any-return]
        return self.filter_acceleration_python(state, nominal_accel_down_mps2, state_age_s, prior)

    def filter_acceleration_python(self, state: VerticalState, nominal_accel_down_mps2: float,
                                   state_age_s: float = 0.0, prior: PriorCommand | None = None) -> FilterResult:
        """`filter_acceleration` in Python: the reference of the compiled kernel."""
        _check_finite(state, nominal_accel_down_mps2)
        model = barriers.acceleration_model(state.accel_extra_mps2)
        floor_state = None
        if self._widen:
            state, floor_state = self._judged_states(state, nominal_accel_down_mps2, state_age_s, prior, model,
                                                     self._accel_qp.limits)
        return self._decide(state, nominal_accel_down_mps2, model, self._accel_qp, floor_state)

    def _judged_states(self, state: VerticalState, nominal: float, state_age_s: float,
                       prior: PriorCommand | None, model: VerticalModel,
                       limits: tuple[float, float]) -> tuple[VerticalState, VerticalState]:
        """(state judged by the ceiling row, by the floor row): predicted by the state's age plus the
        command latency under the prior command, at the corners of the error box (module docstring)."""
        z_c, vz_c, z_f, vz_f = self._judged(state, state_age_s, prior, model.f, model.g_u, limits)
        return (VerticalState(z_c, vz_c, state.roll_rad, state.pitch_rad, state.airborne, state.landing,
                              state.accel_extra_mps2),
                VerticalState(z_f, vz_f, state.roll_rad, state.pitch_rad, state.airborne, state.landing,
                              state.accel_extra_mps2))

    def _judged(self, state: VerticalState, state_age_s: float, prior: PriorCommand | None, model_f: float,
                model_g_u: float, limits: tuple[float, float]) -> tuple[float, float, float, float]:
        """`_judged_states` on floats: (z, vz) judged by the ceiling row, then by the floor row, under the
        vertical model z'' = model_f + model_g_u u."""
        if not (math.isfinite(state_age_s) and state_age_s >= 0.0):
            raise ValueError(f"state age must be finite and >= 0, not {state_age_s!r}")
        c = self._config
        u_min, u_max = limits
        horizon = state_age_s + c.command_latency_s if self._predict else 0.0
        if prior is None:  # nothing sent yet: any command within the limits may be acting
            prior = PriorCommand.unknown(u_min, u_max, horizon)
        elif ((not math.isfinite(prior[0] + prior[1] + prior[2] + prior[3])    # finite sum: all finite
               and not all(math.isfinite(v) for v in prior)) or prior.deviation_s < 0.0 or prior.deviation_s2 < 0.0):
            raise ValueError(f"prior command must be finite with deviations >= 0, not {prior!r}")
        if not self._predict:
            prior = PriorCommand.steady(0.0)  # horizon 0: only the sensor errors widen the state
        gain = abs(model_g_u)
        delta = self._gains.robust_delta_mps2
        z, vz0, h = state.z_m, state.vz_mps, horizon
        z_err0, vz_err0 = c.height_error_m, c.vertical_speed_error_mps
        a1 = model_f + model_g_u * prior.velocity_level
        a2 = model_f + model_g_u * prior.position_level
        if (_isfinite(z + vz0 + a1 + h + delta + z_err0 + vz_err0) and _isfinite(a2)
                and h >= 0.0 and delta >= 0.0 and z_err0 >= 0.0 and vz_err0 >= 0.0):
            # `predict` twice, inline: the same operations in the same order, on inputs it takes without raising
            z_m = z + vz0 * h + 0.5 * a2 * h * h
            vz = vz0 + a1 * h
            z_error = (z_err0 + vz_err0 * h + 0.5 * delta * h * h) + gain * prior.deviation_s2
            vz_error = (vz_err0 + delta * h) + gain * prior.deviation_s
        else:                          # `predict` says what is wrong (ValueError), or computes the same
            p = predict(z, vz0, a1, h, delta, z_err0, vz_err0)
            z_m = predict(z, vz0, a2, h).z_m
            z_error = p.z_error_m + gain * prior.deviation_s2
            vz_error = p.vz_error_mps + gain * prior.deviation_s
            vz = p.vz_mps
        # Prediction.toward_ceiling, .toward_floor of the widened box
        return z_m - z_error, vz - vz_error, z_m + z_error, vz + vz_error

    def _decide(self, state: VerticalState, nominal: float, model: VerticalModel,
                qp: OsqpBoundsQP, floor_state: VerticalState | None = None) -> FilterResult:
        start = time.perf_counter()
        c = self._config
        u_min, u_max = qp.limits
        ceiling = barriers.evaluate(self._form, CEILING, self._z_ceiling, c.margin_m,
                                    state.z_m, state.vz_mps, model)
        lower, upper, forced, raw_lower, raw_upper = _row_bounds(ceiling, self._gains, u_min, u_max, self._widen)
        h_floor = None
        use_osqp = self._solver_choice == "osqp"
        if self._z_floor is not None and state.airborne and not state.landing:
            fs = state if floor_state is None else floor_state
            floor = barriers.evaluate(self._form, FLOOR, self._z_floor, c.floor_margin_m,
                                      fs.z_m, fs.vz_mps, model)
            lo2, up2, forced2, raw_lo2, raw_up2 = _row_bounds(floor, self._gains, u_min, u_max, self._widen)
            lower, upper, forced = max(lower, lo2), min(upper, up2), forced or forced2
            raw_lower, raw_upper = max(raw_lower, raw_lo2), min(raw_upper, raw_up2)
            h_floor = floor.h
            use_osqp = use_osqp or self._solver_choice == "auto"
        # Far outside the limits a bound changes nothing in the answer, only OSQP's conditioning.
        span = 10.0 * (u_max - u_min) + 1.0
        lower = _clip(lower, u_min - span, u_max + span)
        upper = _clip(upper, u_min - span, u_max + span)
        solver = "closed_form"
        solution = None
        if use_osqp:
            solution = qp.solve(nominal, lower, upper)
            solver = "osqp"
            if not solution.ok:  # OSQP stalled (a bound within ~1e-4 of a limit): the closed form answers
                solution, solver = None, "closed_form"
        if solution is None:
            solution = solve_closed_form(nominal, lower, upper, u_min, u_max)
        value = solution.value
        slack = value - raw_upper if value > raw_upper else (raw_lower - value if value < raw_lower else 0.0)
        return FilterResult(value, nominal, abs(value - nominal) > _ACTIVE_EPS,
                            solution.infeasible or forced, ceiling.h, h_floor, slack,
                            time.perf_counter() - start, solver)

    def _filter_ceiling(self, state: VerticalState, nominal: float) -> FilterResult:
        """`_filter_general` when the ceiling is the only row and the closed form solves it, fused.

        The same operations in the same order as `barriers.thrust_model` -> `barriers.evaluate`
        (side = CEILING) -> `hocbf_row` -> `_row_bounds` -> `solve_closed_form` -> `_decide`, on
        floats instead of intermediate objects, so the result is the same bit for bit
        (tests/test_safety_fastpath.py compares the two on random states for every option). About 3x
        faster: the closed-form target is <= 5 us per decision.
        """
        return self._ceiling(state.z_m, state.vz_mps, state.roll_rad, state.pitch_rad, state.accel_extra_mps2,
                             nominal)

    def _ceiling(self, z: float, vz: float, roll: float, pitch: float, extra: float, nominal: float) -> FilterResult:
        """`_filter_ceiling` on the state's floats (the compiled kernel's `_filter_ceiling` part)."""
        start = _perf()
        if not _isfinite(z + vz + roll + pitch + extra + nominal):
            _check_finite(VerticalState(z, vz, roll, pitch, True, False, extra), nominal)  # raises, naming the field
        drift = self._g + extra  # model.f
        gain = -self._g * _cos(roll) * _cos(pitch) / self._hover  # model.g_u
        e = z - self._z_ceiling  # distance (side +1: e' = vz, e'' = drift + gain u)
        if self._quadratic:
            abs_e = abs(e)
            disturbance_gain = 2.0 * abs_e
            h = e * abs_e - self._margin_sq
            lf_h = disturbance_gain * vz
            lf2_h = 2.0 * (1.0 if e > 0.0 else (-1.0 if e < 0.0 else 0.0)) * vz * vz + disturbance_gain * drift
            lglf_h = disturbance_gain * gain
        else:
            disturbance_gain = 1.0
            h, lf_h, lf2_h, lglf_h = e - self._margin, vz, drift, gain
        gains = self._gains
        p1 = gains.p1
        if self._brake_k is None:
            alpha1, alpha1_prime = p1 * h, p1
        elif not self._quadratic:
            alpha1, alpha1_prime = braking_speed_limit(h, p1, self._brake_k)
        elif e <= 0.0:
            alpha1, alpha1_prime = p1 * h, p1
        else:
            speed, slope = braking_speed_limit(e - self._margin, p1, self._brake_k)
            alpha1, alpha1_prime = 2.0 * e * speed, speed / e + slope
        b = (lf2_h + (alpha1_prime + gains.p2) * lf_h + gains.p2 * alpha1
             - disturbance_gain * gains.robust_delta_mps2)
        u_min, u_max = self._thrust_limits
        lower, upper, forced, raw_lower, raw_upper = _bounds(-lglf_h, b, e, gain, u_min, u_max,
                                                             self._widen and h < 0.0 and lf_h < 0.0)
        # `solve_closed_form` for one row (lower <= upper always). `_decide` first clips the bounds to
        # u_min - span .. u_max + span, outside [u_min, u_max]: that changes none of the comparisons below.
        u_nom = u_min if nominal < u_min else (u_max if nominal > u_max else nominal)
        lo = lower if lower > u_min else u_min
        hi = upper if upper < u_max else u_max
        if lo <= hi:
            value, infeasible = (lo if u_nom < lo else (hi if u_nom > hi else u_nom)), forced
        else:
            value, infeasible = (u_min if upper < u_min else u_max), True
        slack = value - raw_upper if value > raw_upper else (raw_lower - value if value < raw_lower else 0.0)
        # tuple.__new__: FilterResult(...) without the named tuple's Python-level __new__ (~0.3 us)
        return _new_tuple(FilterResult, (value, nominal, abs(value - nominal) > _ACTIVE_EPS, infeasible, h, None,
                                         slack, _perf() - start, "closed_form"))

    # ----- velocity setpoints -----
    def limit_vertical_velocity(self, state: VerticalState, vz_nominal_mps: float) -> float:
        """NED vertical velocity setpoint limited toward each boundary (m/s).

        At distance d >= 0 from a boundary (ceiling - margin, or floor + floor_margin when the floor is
        active) the speed toward it is limited to min(gamma d, sqrt(2 a_brake d)) (first-order barrier
        and braking speed); beyond a boundary (d < 0) the vehicle must move back at gamma |d|.
        ValueError on non-finite input.
        """
        _check_finite(state, vz_nominal_mps)
        c = self._config
        d_ceiling = state.z_m - c.z_boundary_ned
        lo = -self._speed_limit(d_ceiling)  # toward the ceiling is vz < 0
        hi = _INF
        if c.z_floor_boundary_ned is not None and state.airborne and not state.landing:
            hi = self._speed_limit(c.z_floor_boundary_ned - state.z_m)
        if lo > hi:  # outside the band on one side: recovering from the violated boundary wins
            return lo if d_ceiling < 0.0 else hi
        return min(max(vz_nominal_mps, lo), hi)

    def _speed_limit(self, d: float) -> float:
        c = self._config
        if d < 0.0:
            return c.velocity_gamma * d
        return min(c.velocity_gamma * d, math.sqrt(2.0 * c.brake_accel_mps2 * d))


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)


def _row_bounds(terms: barriers.BarrierTerms, gains: HocbfGains, u_min: float,
                u_max: float, widened: bool = False) -> tuple[float, float, bool, float, float]:
    """One barrier's HOCBF row `a u <= b` as bounds on u: (lower, upper, forced_infeasible,
    raw_lower, raw_upper). The raw bounds are the row as it is (for the slack); the others are what
    the solver gets, with the push-away override at or beyond the obstacle or without authority, and,
    for a `widened` (predicted, worst-case) state, inside the margin and still approaching (h < 0,
    Lf h < 0): there the HOCBF no longer guarantees anything (the state is outside its safe set) and the
    quadratic form's authority vanishes near the obstacle (LgLf h = 2 |e| g_u), while its 2 e'^2 term lets
    a fast approach through at full thrust."""
    a, b = hocbf_row(terms, gains)
    return _bounds(a, b, terms.distance, terms.away_gain, u_min, u_max,
                   widened and terms.h < 0.0 and terms.lf_h < 0.0)


def _bounds(a: float, b: float, distance: float, away_gain: float, u_min: float,
            u_max: float, recover: bool = False) -> tuple[float, float, bool, float, float]:
    """`_row_bounds` on the row `a u <= b` and the barrier's `distance` and `away_gain` (`recover`: push
    away as beyond the obstacle)."""
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"non-finite HOCBF row a={a}, b={b}: state out of range")
    raw_lower, raw_upper = -_INF, _INF
    if a > _A_EPS:
        raw_upper = b / a
    elif a < -_A_EPS:
        raw_lower = b / a
    if distance > 0.0 and not recover:
        if a > _A_EPS or a < -_A_EPS:
            return raw_lower, raw_upper, False, raw_lower, raw_upper
        if b >= 0.0:  # no authority, but the condition holds whatever the input
            return -_INF, _INF, False, raw_lower, raw_upper
    # at or beyond the obstacle, or no authority over a violated condition: push away, flagged
    if away_gain > _A_EPS:
        return u_max, _INF, True, raw_lower, raw_upper
    if away_gain < -_A_EPS:
        return -_INF, u_min, True, raw_lower, raw_upper
    return -_INF, _INF, True, raw_lower, raw_upper


def _check_hover(value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (0.0 < value <= 1.0):
        raise ValueError(f"hover thrust must be a number in (0, 1], not {value!r}")
    return float(value)


def _check_finite(state: VerticalState, nominal: float) -> None:
    if math.isfinite(state.z_m + state.vz_mps + state.roll_rad + state.pitch_rad
                     + state.accel_extra_mps2 + nominal):
        return  # the sum of finite values is finite unless huge (then the check below says which)
    for name, value in (("z_m", state.z_m), ("vz_mps", state.vz_mps), ("roll_rad", state.roll_rad),
                        ("pitch_rad", state.pitch_rad), ("accel_extra_mps2", state.accel_extra_mps2),
                        ("nominal", nominal)):
        if not math.isfinite(value):
            raise ValueError(f"non-finite {name}: {value!r}")
    raise ValueError("state or nominal out of range (their sum overflows)")
