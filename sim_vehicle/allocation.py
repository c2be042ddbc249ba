"""Control allocation of the tilt-rotor bicopter: rotor speeds and tilts <-> virtual inputs.

Virtual inputs (the paper's eqs. 12-15), all in rad^2/s^2 (sums of Omega^2):

    u_z     = W1 cos d1 + W2 cos d2        (total vertical thrust / b)
    u_phi   = W1 cos d1 - W2 cos d2        (roll: rotor 1 is on the left, y = -a)
    u_theta = W1 sin d1 + W2 sin d2        (pitch, and forward force / b)
    u_psi   = W1 sin d1 - W2 sin d2        (yaw)

with Wi = Omega_i^2 (rad^2/s^2) and di the tilt of rotor i (rad, positive tilts the thrust forward, +x body).

The inverse is eqs. 27-30 with the misprint fixed (per rotor it is half of the sums, not a division by b):

    d1 = atan((u_theta + u_psi) / (u_z + u_phi)),   W1 = (u_z + u_phi) / (2 cos d1)
    d2 = atan((u_theta - u_psi) / (u_z - u_phi)),   W2 = (u_z - u_phi) / (2 cos d2)

Saturation keeps each rotor's vertical thrust component (what the altitude channel and its safety filter
command) and gives up the horizontal one first: the tilt is clamped to +-tilt_max, W is then computed
from the vertical component with the clamped tilt, and finally clamped to [omega_min^2, omega_max^2].
A rotor asked for zero or negative vertical thrust gets omega_min at zero tilt.

The float functions (`allocate`, `forward_sq`) are the simulator's hot path; `forward` and `inverse` are
the numpy API.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from sim_vehicle.model import BicopterParams


def _rotor(vertical: float, horizontal: float, w2_min: float, w2_max: float,
           tilt_max: float) -> tuple[float, float]:
    """One rotor: desired (vertical, horizontal) components of Omega^2 -> (Omega^2, tilt rad), saturated."""
    if vertical <= 0.0:
        return w2_min, 0.0
    tilt = math.atan(horizontal / vertical)
    if tilt > tilt_max:
        tilt = tilt_max
    elif tilt < -tilt_max:
        tilt = -tilt_max
    w2 = vertical / math.cos(tilt)
    if w2 > w2_max:
        w2 = w2_max
    elif w2 < w2_min:
        w2 = w2_min
    return w2, tilt


def allocate(u_z: float, u_phi: float, u_theta: float, u_psi: float, w2_min: float, w2_max: float,
             tilt_max: float) -> tuple[float, float, float, float]:
    """Inverse allocation on floats: virtual inputs (rad^2/s^2) -> (Omega1^2, tilt1, Omega2^2, tilt2).

    `w2_min`, `w2_max` are the squared rotor speed limits (rad^2/s^2), `tilt_max` the tilt limit (rad).
    """
    w1, d1 = _rotor(0.5 * (u_z + u_phi), 0.5 * (u_theta + u_psi), w2_min, w2_max, tilt_max)
    w2, d2 = _rotor(0.5 * (u_z - u_phi), 0.5 * (u_theta - u_psi), w2_min, w2_max, tilt_max)
    return w1, d1, w2, d2


def forward_sq(w1: float, d1: float, w2: float, d2: float) -> tuple[float, float, float, float]:
    """Eqs. 12-15 on floats: (Omega1^2, tilt1, Omega2^2, tilt2) -> (u_z, u_phi, u_theta, u_psi), rad^2/s^2."""
    v1 = w1 * math.cos(d1)
    v2 = w2 * math.cos(d2)
    h1 = w1 * math.sin(d1)
    h2 = w2 * math.sin(d2)
    return v1 + v2, v1 - v2, h1 + h2, h1 - h2


def forward(omega_rad_s: np.ndarray, tilt_rad: np.ndarray) -> np.ndarray:
    """Eqs. 12-15: rotor speeds (rad/s, shape (2,)) and tilts (rad, shape (2,)) -> u_virtual (4,), rad^2/s^2."""
    o1, o2 = (float(v) for v in omega_rad_s)
    t1, t2 = (float(v) for v in tilt_rad)
    return np.array(forward_sq(o1 * o1, t1, o2 * o2, t2))


def inverse(u_virtual: np.ndarray, params: "BicopterParams") -> tuple[np.ndarray, np.ndarray]:
    """Eqs. 27-30 (errata fixed), saturating: u_virtual (4,) rad^2/s^2 -> (rotor speeds rad/s, tilts rad)."""
    u_z, u_phi, u_theta, u_psi = (float(v) for v in u_virtual)
    w1, d1, w2, d2 = allocate(u_z, u_phi, u_theta, u_psi, params.omega_min_rad_s ** 2,
                              params.omega_max_rad_s ** 2, params.tilt_max_rad)
    return np.array([math.sqrt(w1), math.sqrt(w2)]), np.array([d1, d2])
