"""The relative-degree-2 HOCBF condition as one linear row `a u <= b` (signs corrected).

With psi1 = h' + alpha1(h) and psi2 = psi1' + p2 psi1, the condition psi2 >= 0 reads

    Lf^2 h + LgLf h u + (alpha1'(h) + p2) Lf h + p2 alpha1(h) >= 0

so `a = -LgLf h` and `b = Lf^2 h + (alpha1'(h) + p2) Lf h + p2 alpha1(h)`. With the paper's linear
alpha1(h) = p1 h this is eq. 24, `b = Lf^2 h + beta Lf h + alpha h` (beta = p1 + p2, alpha = p1 p2).
The text we were given writes eq. 26 with `a = LgLf h`, `b = -Lf^2 h - ...`: the condition reversed.

Options beyond the paper:

* braking-aware: alpha1 limits the approach speed to the braking speed. In distance units
  (x = e - D, m) the approach speed is kept below `A(x) = p1 x / sqrt(1 + k |x|)`, `k = p1^2 / (2 a_b)`:
  about p1 x near the boundary (the linear HOCBF), about sqrt(2 a_b x) far from it (the vehicle can stop
  within x braking at a_b). Equivalently the distance left must exceed a smooth stopping distance
  `x_stop(v) = v^2/(4 a_b) + sqrt((v^2/(4 a_b))^2 + (v/p1)^2)` (about v/p1 at low speed,
  v^2/(2 a_b) at high speed), counted only while moving toward the obstacle. A is C^1 and class K, so
  the barrier stays a relative-degree-2 HOCBF; inside {h >= 0, psi1 >= 0} the condition never asks for
  more deceleration than a_b (with p1 the smaller root; a_b + delta with the robust margin), so the QP
  stays feasible whenever the vehicle can brake that hard. For the linear form alpha1(h) = A(h); for the quadratic form
  alpha1(h) = 2 e A(e - D), the same speed limit.
* robust margin: an unmodelled vertical acceleration |w| <= delta changes h'' by at most
  `disturbance_gain * delta` (2 |e| delta quadratic, delta linear), so b is tightened by that amount.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from gateway.safety.barriers import BarrierTerms


@dataclass(frozen=True, slots=True)
class HocbfGains:
    """p1 <= p2 (1/s): the negated roots of s^2 + beta s + alpha. `brake_accel_mps2` None: no braking
    awareness. `robust_delta_mps2`: bound on unmodelled vertical acceleration (0: none)."""

    p1: float
    p2: float
    brake_accel_mps2: float | None = None
    robust_delta_mps2: float = 0.0

    @classmethod
    def from_alpha_beta(cls, alpha: float, beta: float, brake_accel_mps2: float | None = None,
                        robust_delta_mps2: float = 0.0) -> HocbfGains:
        """Gains from the paper's alpha, beta (requires beta^2 >= 4 alpha, alpha, beta > 0)."""
        if not (alpha > 0.0 and beta > 0.0 and beta * beta >= 4.0 * alpha):
            raise ValueError(f"need alpha, beta > 0 and beta^2 >= 4 alpha, got alpha={alpha}, beta={beta}")
        disc = math.sqrt(beta * beta - 4.0 * alpha)
        return cls((beta - disc) / 2.0, (beta + disc) / 2.0, brake_accel_mps2, robust_delta_mps2)


class HocbfRow(NamedTuple):
    """The condition `a u <= b` on the input u (normalised thrust or NED acceleration)."""

    a: float
    b: float


def hocbf_row(terms: BarrierTerms, gains: HocbfGains) -> HocbfRow:
    """The HOCBF row for one barrier (see the module docstring for the formula)."""
    if gains.brake_accel_mps2 is None:  # the paper's alpha1(h) = p1 h
        alpha1, alpha1_prime = gains.p1 * terms.h, gains.p1
    else:
        alpha1, alpha1_prime = _braking_alpha1(terms, gains.p1, gains.brake_accel_mps2)
    b = (terms.lf2_h + (alpha1_prime + gains.p2) * terms.lf_h + gains.p2 * alpha1
         - terms.disturbance_gain * gains.robust_delta_mps2)
    return HocbfRow(a=-terms.lglf_h, b=b)


def _braking_alpha1(terms: BarrierTerms, p1: float, brake_accel_mps2: float) -> tuple[float, float]:
    """The braking-aware alpha1(h) and its derivative d alpha1 / dh."""
    k = p1 * p1 / (2.0 * brake_accel_mps2)
    if terms.form == "linear":
        return braking_speed_limit(terms.h, p1, k)
    # quadratic: h = e^2 - D^2 (e > 0), alpha1(h) = 2 e A(e - D), d/dh = A(x)/e + A'(x).
    e = terms.distance
    if e <= 0.0:  # beyond the obstacle: the filter overrides this row; keep the value defined
        return p1 * terms.h, p1
    speed, slope = braking_speed_limit(e - terms.margin, p1, k)
    return 2.0 * e * speed, speed / e + slope


def braking_speed_limit(x: float, p1: float, k: float) -> tuple[float, float]:
    """A(x) = p1 x / sqrt(1 + k |x|) (m/s for x in m) and A'(x) = p1 (1 + k|x|/2) / (1 + k|x|)^1.5."""
    s = 1.0 + k * abs(x)
    root = math.sqrt(s)
    return p1 * x / root, p1 * (1.0 + 0.5 * k * abs(x)) / (s * root)
