"""The robust margin `robust_delta` derived from declared physical bounds, so a user states the vehicle
and the weather, not filter internals.

Units: SI; accelerations m/s^2 (a bound on |unmodelled vertical acceleration|, the filter's
`robust_delta_mps2`), speeds m/s, fractions as plain numbers (0.2 = 20 %). Pure computation.

The filter's model is `z'' = g - g cos(roll) cos(pitch) T / T_hover` (NED, down positive): no mass,
no drag. What it misses, upward, near the ceiling:

* **thrust effectiveness.** The vehicle's thrust acceleration is `F / m`. With a mass up to
  `mass_error` lighter than the model (m_true >= (1 - e_m) m) and a thrust factor up to
  `thrust_factor_error` stronger (b_true <= (1 + e_b) b), a command produces up to
  `k = (1 + e_b) / (1 - e_m)` times the modelled thrust acceleration. Near the ceiling the filter holds
  the vehicle with about the hover command, whose modelled thrust acceleration is g, so the error is
  `g (k - 1)`. (Far below the ceiling the filter may allow more thrust, but there the barrier condition
  has room to spare: tools/campaign.py checks the bound over the whole flight.)
* **air.** Drag is `-k_d |v_air| v_air` per unit mass (`drag_per_mass_per_m` = 0.5 rho S C_D / m, 1/m)
  with `v_air = v - wind`. A vertical wind `w = updraft_mps + gust_mps` (upward) on a vehicle hovering
  near the ceiling, moving sideways at up to `horizontal_speed_mps`, pushes it up with at most
  `k_d w sqrt(w^2 + V^2)`, and a lighter vehicle feels it `1 / (1 - e_m)` times more. (A vehicle
  climbing toward the ceiling feels less: its own speed reduces the relative wind.)

`robust_delta` is the sum. Zero bounds give zero (the paper's filter).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gateway.safety.barriers import GRAVITY_MPS2


@dataclass(frozen=True)
class DeclaredBounds:
    """Physical bounds a user declares (see the module docstring). Validated on construction
    (ValueError naming the field): every value finite and >= 0, `mass_error` < 1."""

    mass_error: float = 0.0  # the vehicle is at most this fraction lighter than modelled
    thrust_factor_error: float = 0.0  # its rotors at most this fraction stronger than modelled
    updraft_mps: float = 0.0  # steady upward wind, m/s
    gust_mps: float = 0.0  # bound on the upward vertical gust on top of it, m/s
    horizontal_speed_mps: float = 0.0  # bound on the horizontal airspeed near the ceiling, m/s
    drag_per_mass_per_m: float = 0.0  # k_d = 0.5 rho S C_D / m, 1/m

    def __post_init__(self) -> None:
        for name in ("mass_error", "thrust_factor_error", "updraft_mps", "gust_mps", "horizontal_speed_mps",
                     "drag_per_mass_per_m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value < 0.0:
                raise ValueError(f"{name}: must be a finite number >= 0, not {value!r}")
        if self.mass_error >= 1.0:
            raise ValueError(f"mass_error: must be below 1, not {self.mass_error!r}")


def thrust_effectiveness_ratio(mass_error: float, thrust_factor_error: float) -> float:
    """Largest true / modelled thrust acceleration: (1 + thrust_factor_error) / (1 - mass_error)."""
    return (1.0 + thrust_factor_error) / (1.0 - mass_error)


def thrust_delta(bounds: DeclaredBounds, gravity_mps2: float = GRAVITY_MPS2) -> float:
    """Unmodelled upward acceleration of a hover-like command, m/s^2: g (k - 1)."""
    return gravity_mps2 * (thrust_effectiveness_ratio(bounds.mass_error, bounds.thrust_factor_error) - 1.0)


def air_delta(bounds: DeclaredBounds) -> float:
    """Upward drag of the declared vertical wind on a vehicle near the ceiling, m/s^2."""
    w = bounds.updraft_mps + bounds.gust_mps
    v = bounds.horizontal_speed_mps
    return bounds.drag_per_mass_per_m * w * math.sqrt(w * w + v * v) / (1.0 - bounds.mass_error)


def robust_delta(bounds: DeclaredBounds, gravity_mps2: float = GRAVITY_MPS2) -> float:
    """The robust margin for the declared bounds (m/s^2): thrust effectiveness plus air."""
    return thrust_delta(bounds, gravity_mps2) + air_delta(bounds)
