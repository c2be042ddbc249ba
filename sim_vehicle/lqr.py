"""LQR designs for the bicopter from its model linearised around hover (numerical Jacobian).

* `PositionLQR`: the paper's full-state LQR (authors' Q and R) on all 12 states and 4 virtual inputs,
  u = u_hover + (-K (x - x_ref)).
* `AttitudeController`: an LQR on the rotational subsystem (roll, pitch, yaw and body rates; inputs
  u_phi, u_theta, u_psi), with u_z = thrust_norm * u_z_max, for offboard attitude + thrust.

Units: state as in `sim_vehicle.model` (NED, m, m/s, rad, rad/s); inputs rad^2/s^2.
Both `control` methods compute on floats (they run at the simulator rate) and return numpy arrays.
"""

from __future__ import annotations

import functools
import math
from typing import Sequence

import numpy as np
import scipy.linalg

from sim_vehicle.model import STEP_IMPL, BicopterParams, state_derivative

PAPER_Q = np.diag([100.0, 100.0, 10000.0, 100.0, 100.0, 100.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
PAPER_R = np.diag([1e-6, 1e-3, 1e-4, 1e-4])

ATTITUDE_BANDWIDTH_RAD_S = 12.0   # natural frequency of each attitude axis, rad/s (10 deg step settles in ~0.45 s)
ATTITUDE_DAMPING = 0.9


def hover_input(params: BicopterParams) -> np.ndarray:
    """The hover input [u_hover, 0, 0, 0], rad^2/s^2."""
    return np.array([params.u_hover, 0.0, 0.0, 0.0])


def linearise(params: BicopterParams, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """A (12x12), B (12x4) of x' = f(x, u) about hover (x = 0, u = [u_hover, 0, 0, 0]).

    Central differences: state perturbation `eps` (SI units), input perturbation `eps * u_hover`
    (rad^2/s^2; the dynamics are affine in u, so the input columns are exact up to rounding).
    Computed once per (params, eps) in a process (every vehicle built with them gets copies).
    """
    A, B = _linearise(params, eps)
    return A.copy(), B.copy()


@functools.lru_cache(maxsize=64)
def _linearise(params: BicopterParams, eps: float) -> tuple[np.ndarray, np.ndarray]:
    x0 = np.zeros(12)
    u0 = hover_input(params)
    A = np.zeros((12, 12))
    B = np.zeros((12, 4))
    for i in range(12):
        dx = np.zeros(12)
        dx[i] = eps
        A[:, i] = (state_derivative(params, x0 + dx, u0) - state_derivative(params, x0 - dx, u0)) / (2 * eps)
    du_size = eps * params.u_hover
    for j in range(4):
        du = np.zeros(4)
        du[j] = du_size
        B[:, j] = (state_derivative(params, x0, u0 + du) - state_derivative(params, x0, u0 - du)) / (2 * du_size)
    return A, B


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Continuous-time LQR gain K (m x n) minimising the integral of x'Qx + u'Ru, u = -K x.

    The inputs are rescaled to unit weight (u = R^-1/2 v) before solving the Riccati equation, which
    keeps it well conditioned when the input magnitudes differ by orders (here 1e6 rad^2/s^2).
    Solved once per (A, B, Q, R) in a process (a copy each time: every vehicle built alike has the same).
    """
    key = tuple((m.shape, m.dtype.str, m.tobytes()) for m in map(np.asarray, (A, B, Q, R)))
    K = _GAINS.get(key)
    if K is None:
        if len(_GAINS) >= 64:
            _GAINS.clear()
        K = _GAINS[key] = _lqr_gain(A, B, Q, R)
    return K.copy()


_GAINS: dict[tuple, np.ndarray] = {}


def _lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    scale = np.diag(1.0 / np.sqrt(np.diag(R))) if np.allclose(R, np.diag(np.diag(R))) else \
        np.linalg.inv(np.linalg.cholesky(R)).T
    Bs = B @ scale
    Rs = scale.T @ R @ scale
    P = scipy.linalg.solve_continuous_are(A, Bs, Q, Rs)
    return scale @ np.linalg.solve(Rs, Bs.T @ P)


def _dot6(k: Sequence[float], e: Sequence[float]) -> float:
    """sum(map(mul, k, e)) for 6 floats, the same additions in the same order (from 0, left to right: what
    CPython 3.11's sum does; 3.12's compensated float sum would differ in the last bits), unrolled."""
    k0, k1, k2, k3, k4, k5 = k
    e0, e1, e2, e3, e4, e5 = e
    return 0.0 + k0 * e0 + k1 * e1 + k2 * e2 + k3 * e3 + k4 * e4 + k5 * e5


def _dot12(k: Sequence[float], e: Sequence[float]) -> float:
    """`_dot6` for 12 floats."""
    k0, k1, k2, k3, k4, k5, k6, k7, k8, k9, k10, k11 = k
    e0, e1, e2, e3, e4, e5, e6, e7, e8, e9, e10, e11 = e
    return (0.0 + k0 * e0 + k1 * e1 + k2 * e2 + k3 * e3 + k4 * e4 + k5 * e5 + k6 * e6 + k7 * e7 + k8 * e8
            + k9 * e9 + k10 * e10 + k11 * e11)


_PI = math.pi
_TWO_PI = 2.0 * math.pi

try:                               # the control laws compiled (sim_vehicle/_cstep.c), bit-equal to the Python ones
    from sim_vehicle._cstep import attitude_u as _attitude_u, position_u as _position_u
except ImportError:                # not built (or built before it had them): the Python laws
    _attitude_u = _position_u = None

#: Which laws `AttitudeController.control_floats` and `PositionLQR.control_floats` run: "compiled" with the
#: compiled physics step (`sim_vehicle.model.STEP_IMPL`; ALTGUARD_SIM_STEP=python runs all in Python), else
#: "python" (`python_floats`, the reference).
ATTITUDE_IMPL = "compiled" if _attitude_u is not None and STEP_IMPL == "compiled" else "python"


def _wrap_pi(angle: float) -> float:
    """Angle wrapped into [-pi, pi), rad."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class PositionLQR:
    """The paper's full-state LQR: u = u_hover + (-K (x - x_ref)), x_ref = (pos_ref, vel_ref, 0, 0, yaw_ref, 0, 0, 0).

    The position and velocity errors are expressed in the heading frame (NED rotated by the current
    yaw), so the gains designed at yaw 0 hold at any heading; at yaw 0 this is exactly -K (x - x_ref).

    With a velocity reference the LQR alone would trail the moving reference (it tilts only in
    response to an error: about 1.7 m at 1 m/s against drag). With `drag_feedforward` the reference
    also carries the trim for that velocity in still air: the roll and pitch that point the thrust
    against drag plus gravity, and the u_z of that thrust. For vel_ref = 0 the trim is hover, so
    the law is exactly the paper's.
    """

    def __init__(self, params: BicopterParams, Q: np.ndarray = PAPER_Q, R: np.ndarray = PAPER_R,
                 drag_feedforward: bool = True) -> None:
        self.params = params
        self.A, self.B = linearise(params)
        self.K = lqr_gain(self.A, self.B, Q, R)
        self.u_hover = params.u_hover
        self.drag_feedforward = drag_feedforward
        self._rows = tuple(tuple(float(v) for v in row) for row in self.K)
        self._flat_rows = tuple(v for row in self._rows for v in row)
        self.compiled = _position_u if ATTITUDE_IMPL == "compiled" else None   # (see `control_floats`)
        self._g = params.gravity_mps2
        self._kdrag = 0.5 * params.air_density_kgpm3 * params.ref_area_m2 * params.drag_coefficient / params.mass_kg
        self._m_over_b = params.mass_kg / params.thrust_factor
        self._trim_constants = (self._kdrag, self._g, self._m_over_b)   # `_trim`'s, for the compiled law

    def control(self, state: np.ndarray | Sequence[float], pos_ref_ned: Sequence[float], yaw_ref: float = 0.0,
                vel_ref_ned: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
        """Virtual inputs [u_z, u_phi, u_theta, u_psi] (rad^2/s^2, unsaturated) toward the reference.

        `pos_ref_ned` m, `vel_ref_ned` m/s (feed-forward for moving references), `yaw_ref` rad.
        """
        return np.array(self.control_floats(state, pos_ref_ned, yaw_ref, vel_ref_ned))

    def control_floats(self, state: Sequence[float], pos_ref_ned: Sequence[float], yaw_ref: float = 0.0,
                       vel_ref_ned: Sequence[float] = (0.0, 0.0, 0.0)) -> tuple[float, float, float, float]:
        """`control` on floats, returning a 4-tuple."""
        if self.compiled is not None and type(state) is tuple:   # compiled, but for a trim it leaves (None)
            u = self.compiled(self._flat_rows, self.u_hover, self.drag_feedforward, state, pos_ref_ned,
                              yaw_ref, vel_ref_ned, self._trim_constants)
            if u is not None:
                return u
        return self.python_floats(state, pos_ref_ned, yaw_ref, vel_ref_ned)

    def python_floats(self, state: Sequence[float], pos_ref_ned: Sequence[float], yaw_ref: float = 0.0,
                      vel_ref_ned: Sequence[float] = (0.0, 0.0, 0.0)) -> tuple[float, float, float, float]:
        """`control_floats` in Python (the reference of the compiled law)."""
        # the model's state tuple is floats already (the hot path: every physics step); anything else converted
        x, y, z, vx, vy, vz, phi, th, psi, p, q, r = state if type(state) is tuple else map(float, state)
        rvx, rvy, rvz = float(vel_ref_ned[0]), float(vel_ref_ned[1]), float(vel_ref_ned[2])
        ex = x - float(pos_ref_ned[0])
        ey = y - float(pos_ref_ned[1])
        evx = vx - rvx
        evy = vy - rvy
        c = math.cos(psi)
        s = math.sin(psi)
        u_trim, phi_trim, th_trim = self.u_hover, 0.0, 0.0
        if self.drag_feedforward and (rvx != 0.0 or rvy != 0.0 or rvz != 0.0):
            u_trim, phi_trim, th_trim = self._trim(c * rvx + s * rvy, -s * rvx + c * rvy, rvz)
        # e = the error vector; -K e by rows, as `_dot12(row, e)` computes each (the same additions in the same
        # order), written out: every physics step in the position modes
        e0, e1, e2 = c * ex + s * ey, -s * ex + c * ey, z - float(pos_ref_ned[2])
        e3, e4, e5 = c * evx + s * evy, -s * evx + c * evy, vz - rvz
        e6, e7, e8 = phi - phi_trim, th - th_trim, (psi - float(yaw_ref) + _PI) % _TWO_PI - _PI   # _wrap_pi
        (a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11), (b0, b1, b2, b3, b4, b5, b6, b7, b8, b9, b10, b11), \
            (c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11), \
            (d0, d1, d2, d3, d4, d5, d6, d7, d8, d9, d10, d11) = self._rows
        return (u_trim - (0.0 + a0 * e0 + a1 * e1 + a2 * e2 + a3 * e3 + a4 * e4 + a5 * e5 + a6 * e6 + a7 * e7
                          + a8 * e8 + a9 * p + a10 * q + a11 * r),
                -(0.0 + b0 * e0 + b1 * e1 + b2 * e2 + b3 * e3 + b4 * e4 + b5 * e5 + b6 * e6 + b7 * e7 + b8 * e8
                  + b9 * p + b10 * q + b11 * r),
                -(0.0 + c0 * e0 + c1 * e1 + c2 * e2 + c3 * e3 + c4 * e4 + c5 * e5 + c6 * e6 + c7 * e7 + c8 * e8
                  + c9 * p + c10 * q + c11 * r),
                -(0.0 + d0 * e0 + d1 * e1 + d2 * e2 + d3 * e3 + d4 * e4 + d5 * e5 + d6 * e6 + d7 * e7 + d8 * e8
                  + d9 * p + d10 * q + d11 * r))

    def _trim(self, vx: float, vy: float, vz: float) -> tuple[float, float, float]:
        """(u_z, roll, pitch) that hold velocity (vx, vy, vz) (heading frame, m/s) in still air."""
        kv = self._kdrag * math.sqrt(vx * vx + vy * vy + vz * vz)
        ax, ay, az = kv * vx, kv * vy, kv * vz - self._g   # thrust acceleration needed, heading frame
        norm = math.sqrt(ax * ax + ay * ay + az * az)
        # Body z axis (heading frame, yaw 0) = (cos phi sin theta, -sin phi, cos phi cos theta) = -a / |a|.
        return norm * self._m_over_b, math.asin(ay / norm), math.atan2(-ax, -az)


class AttitudeController:
    """Attitude LQR on the rotational subsystem plus direct thrust: u_z = thrust_norm * u_z_max.

    Design model: rows/columns 6..11 of the hover linearisation (phi, theta, psi, p, q, r) with inputs
    u_phi, u_theta, u_psi. The weights are chosen per axis so that each behaves like a double integrator
    with natural frequency `bandwidth_rad_s` and damping `damping`: with the input scaled by that axis's
    control effectiveness B_i (rad/s^2 per rad^2/s^2), Q = diag(1, 1, 1, qr, qr, qr) and
    R = rho diag(B_i^2), where rho = bandwidth^-4 and qr = (4 damping^2 - 2) bandwidth^2 rho.
    """

    def __init__(self, params: BicopterParams, bandwidth_rad_s: float = ATTITUDE_BANDWIDTH_RAD_S,
                 damping: float = ATTITUDE_DAMPING) -> None:
        if not (bandwidth_rad_s > 0.0 and damping >= math.sqrt(0.5)):
            raise ValueError("AttitudeController: bandwidth must be > 0 and damping >= 0.707")
        self.params = params
        A, B = linearise(params)
        self.A = A[6:12, 6:12]
        self.B = B[6:12, 1:4]
        effectiveness = np.array([self.B[3, 0], self.B[4, 1], self.B[5, 2]])
        rho = bandwidth_rad_s ** -4
        q_rate = (4.0 * damping ** 2 - 2.0) * bandwidth_rad_s ** 2 * rho
        self.Q = np.diag([1.0, 1.0, 1.0, q_rate, q_rate, q_rate])
        self.R = np.diag(rho * effectiveness ** 2)
        self.K = lqr_gain(self.A, self.B, self.Q, self.R)
        self.u_z_max = params.u_z_max
        self._rows = tuple(tuple(float(v) for v in row) for row in self.K)
        # compiled(state_tuple, roll_ref, pitch_ref, yaw_ref, thrust_norm): `control_floats` on the model's
        # state tuple, compiled (None: not built, or the Python step asked for)
        self.compiled = (functools.partial(_attitude_u, tuple(v for row in self._rows for v in row), self.u_z_max)
                         if ATTITUDE_IMPL == "compiled" else None)

    def control(self, state: np.ndarray | Sequence[float], roll_ref: float, pitch_ref: float, yaw_ref: float,
                thrust_norm: float) -> np.ndarray:
        """Virtual inputs (rad^2/s^2) holding roll/pitch/yaw references (rad) at normalised thrust 0..1."""
        return np.array(self.control_floats(state, roll_ref, pitch_ref, yaw_ref, thrust_norm))

    def control_floats(self, state: Sequence[float], roll_ref: float, pitch_ref: float, yaw_ref: float,
                       thrust_norm: float) -> tuple[float, float, float, float]:
        """`control` on floats, returning a 4-tuple."""
        if type(state) is tuple and self.compiled is not None:
            return self.compiled(state, roll_ref, pitch_ref, yaw_ref, thrust_norm)
        return self.python_floats(state, roll_ref, pitch_ref, yaw_ref, thrust_norm)

    def python_floats(self, state: Sequence[float], roll_ref: float, pitch_ref: float, yaw_ref: float,
                      thrust_norm: float) -> tuple[float, float, float, float]:
        """`control_floats` in Python (the reference of the compiled law)."""
        if type(state) is tuple:                  # the model's state tuple: floats already (every physics step)
            _x, _y, _z, _vx, _vy, _vz, phi, th, psi, p, q, r = state
        else:
            phi, th, psi, p, q, r = map(float, state[6:12])
        e0, e1, e2 = phi - roll_ref, th - pitch_ref, (psi - yaw_ref + _PI) % _TWO_PI - _PI    # _wrap_pi
        # -_dot6(row, (e0, e1, e2, p, q, r)) for each row, inlined (the hot path: every physics step)
        (a0, a1, a2, a3, a4, a5), (b0, b1, b2, b3, b4, b5), (c0, c1, c2, c3, c4, c5) = self._rows
        return (float(thrust_norm) * self.u_z_max,
                -(0.0 + a0 * e0 + a1 * e1 + a2 * e2 + a3 * p + a4 * q + a5 * r),
                -(0.0 + b0 * e0 + b1 * e1 + b2 * e2 + b3 * p + b4 * q + b5 * r),
                -(0.0 + c0 * e0 + c1 * e1 + c2 * e2 + c3 * p + c4 * q + c5 * r))
