"""Altitude barrier functions and their Lie derivatives along the vertical model.

Frames and units: NED (z down), metres, seconds. The vertical model is control-affine,

    z'' = f + g_u * u,

with u either normalised thrust (0..1) or a commanded NED acceleration (m/s^2); see `thrust_model` and
`acceleration_model`.

A barrier keeps the vehicle on one side of an obstacle plane at NED z = `z_obstacle`, at least `margin`
(D) away from it. Let `side` be +1 for a ceiling (safe below it: z > z_obstacle) and -1 for a floor (safe
above it: z < z_obstacle), and let the signed distance be `e = side * (z - z_obstacle)` (positive on the
safe side), so `e' = side * vz` and `e'' = side * z''`. Then

* quadratic (paper eq. 23): `h = e |e| - D^2`. For e > 0 this is the paper's `(z - z_min)^2 - D^2`;
  the odd extension `e |e|` makes h negative beyond the obstacle (the paper's form turns positive again
  there, which would call a vehicle far above the ceiling "safe").
  `Lf h = 2 |e| e'`, `Lf^2 h = 2 sgn(e) e'^2 + 2 |e| side f`, `LgLf h = 2 |e| side g_u`.
* linear (the authors' published form): `h = e - D`, `Lf h = e'`, `Lf^2 h = side f`, `LgLf h = side g_u`.

Either way h >= 0 exactly when the vehicle is at least D from the obstacle on the safe side.
"""

from __future__ import annotations

import math
from typing import NamedTuple

GRAVITY_MPS2 = 9.81
CEILING = 1  # side of a ceiling barrier
FLOOR = -1  # side of a floor barrier


class VerticalModel(NamedTuple):
    """z'' = f + g_u * u (NED, m/s^2). `f` is the drift, `g_u` the input gain (per unit of u)."""

    f: float
    g_u: float


class BarrierTerms(NamedTuple):
    """A barrier evaluated at one state.

    h, lf_h (1/s), lf2_h (1/s^2), lglf_h (per unit of input) in units of h (m^2 quadratic, m linear).
    `distance` is e (m, positive on the safe side), `margin` D (m), `form` "quadratic" | "linear".
    `disturbance_gain` is |d(Lf h)/d(vz)|: an unmodelled vertical acceleration w adds at most
    `disturbance_gain * |w|` to h''. `away_gain` is d(e'')/du: its sign says which way the input moves
    the vehicle away from the obstacle (0: the input has no vertical authority).
    """

    h: float
    lf_h: float
    lf2_h: float
    lglf_h: float
    distance: float
    margin: float
    form: str
    disturbance_gain: float
    away_gain: float


def thrust_model(roll_rad: float, pitch_rad: float, hover_thrust: float,
                 accel_extra_mps2: float = 0.0, gravity_mps2: float = GRAVITY_MPS2) -> VerticalModel:
    """Vertical model for normalised thrust T: z'' = g + a_extra - g cos(roll) cos(pitch) T / T_hover.

    `F / m = g T / T_hover`, so no mass is needed. `accel_extra_mps2` is any known vertical acceleration
    that is not the collective thrust (drag, other thrust components), NED down.
    """
    return VerticalModel(
        f=gravity_mps2 + accel_extra_mps2,
        g_u=-gravity_mps2 * math.cos(roll_rad) * math.cos(pitch_rad) / hover_thrust,
    )


def acceleration_model(accel_extra_mps2: float = 0.0) -> VerticalModel:
    """Vertical model for a commanded NED acceleration A: z'' = a_extra + A (g_u = 1)."""
    return VerticalModel(f=accel_extra_mps2, g_u=1.0)


def evaluate(form: str, side: int, z_obstacle_m: float, margin_m: float,
             z_m: float, vz_mps: float, model: VerticalModel) -> BarrierTerms:
    """Evaluate the barrier of `form` ("quadratic" | "linear") for an obstacle at NED z `z_obstacle_m`
    on `side` (CEILING or FLOOR), at NED position `z_m` and velocity `vz_mps`."""
    e = side * (z_m - z_obstacle_m)
    e_dot = side * vz_mps
    drift = side * model.f  # e'' = drift + gain * u
    gain = side * model.g_u
    if form == "quadratic":
        abs_e = abs(e)
        sgn = 1.0 if e > 0.0 else (-1.0 if e < 0.0 else 0.0)
        return BarrierTerms(
            h=e * abs_e - margin_m * margin_m,
            lf_h=2.0 * abs_e * e_dot,
            lf2_h=2.0 * sgn * e_dot * e_dot + 2.0 * abs_e * drift,
            lglf_h=2.0 * abs_e * gain,
            distance=e, margin=margin_m, form=form,
            disturbance_gain=2.0 * abs_e, away_gain=gain,
        )
    if form == "linear":
        return BarrierTerms(
            h=e - margin_m, lf_h=e_dot, lf2_h=drift, lglf_h=gain,
            distance=e, margin=margin_m, form=form,
            disturbance_gain=1.0, away_gain=gain,
        )
    raise ValueError(f"unknown barrier form {form!r}")
