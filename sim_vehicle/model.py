"""Nonlinear 6-DOF model of the tilt-rotor bicopter (the paper's eqs. 1-11, errata fixed), RK4 at 1 ms.

Frames: inertial NED with its origin at home on the ground (z down, so height = -z); body x forward,
y right, z down. Rotor 1 sits at (0, -a, -h) (left, above the CoM), rotor 2 at (0, +a, -h).

State (shape (12,), the authors' order): x, y, z (NED, m), vx, vy, vz (inertial NED velocity, m/s),
phi, theta, psi (roll, pitch, yaw: ZYX Euler angles, rad), p, q, r (body rates, rad/s).

Forces: gravity m g along +z NED; quadratic drag -0.5 rho S C_D |v_air| v_air with v_air = v - wind
(eq. 3: the norm is frame-free, so it is applied in NED); rotor thrust (eq. 4) b [u_theta, 0, -u_z] in
body axes. Moments (eqs. 6, 7) in body axes: [a b u_phi - d u_psi, -b h u_theta, a b u_psi + d u_phi].
Rotation: Newton-Euler with the full inertia tensor (eq. 8); attitude: Euler kinematics (eq. 9).
Translation: integrated as inertial NED velocity, equivalent to eqs. 10-11.

Ground: the vehicle rests on z = 0. At touchdown the velocity, roll, pitch and body rates are zeroed
(no bounce, no tipping); while on the ground it stays put until the thrust lifts it (vertical
acceleration of the resting vehicle upwards).

The integrator works on plain Python floats (`step_floats`); numpy appears only at the API boundary.
The same step compiled (sim_vehicle/_cstep.c, built by `pip install` when a C compiler is there) runs
when it is importable: `STEP_IMPL` says which ("compiled" or "python"; the environment variable
ALTGUARD_SIM_STEP=python forces the Python one, `BicopterModel(compiled=False)` for one model). The
Python step is the reference; both give bit-equal states (tests/test_sim_model.py).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import yaml

from gateway.safety.barriers import GRAVITY_MPS2
from sim_vehicle.allocation import allocate, forward_sq
from sim_vehicle.world import WorldConfig

try:
    from sim_vehicle._cstep import Stepper as _Stepper
except ImportError:                       # installed without a C compiler: the Python step
    _Stepper = None

DEFAULT_CONFIG_PATH = Path(str(resources.files("sim_vehicle") / "data" / "bicopter.yaml"))
#: Which physics step the models run by default: "compiled" (sim_vehicle/_cstep.c) or "python".
STEP_IMPL = "compiled" if _Stepper is not None and os.environ.get("ALTGUARD_SIM_STEP") != "python" else "python"

STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r")

Derivative = Callable[..., tuple[float, ...]]
Rates = Callable[..., tuple[float, ...]]


@dataclass(frozen=True)
class BicopterParams:
    """Physical parameters (Table I and the authors' model). SI units; angles in radians."""

    mass_kg: float
    gravity_mps2: float
    air_density_kgpm3: float
    ref_area_m2: float
    drag_coefficient: float       # C_D, dimensionless
    thrust_factor: float          # b, N s^2/rad^2
    drag_factor: float            # d, N m s^2/rad^2
    arm_length_m: float           # a: rotors at y = -a (rotor 1, left) and y = +a
    rotor_height_m: float         # h: rotors at z = -h, above the CoM
    inertia_kgm2: tuple[tuple[float, float, float], ...]  # 3x3 tensor about the CoM, body axes, kg m^2
    omega_max_rad_s: float
    omega_min_rad_s: float
    tilt_max_rad: float
    motor_time_constant_s: float  # 0 = no lag
    servo_time_constant_s: float  # 0 = no lag

    def __post_init__(self) -> None:
        for name in ("mass_kg", "gravity_mps2", "thrust_factor", "arm_length_m", "omega_max_rad_s",
                     "tilt_max_rad"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)!r}")
        for name in ("air_density_kgpm3", "ref_area_m2", "drag_coefficient", "drag_factor",
                     "rotor_height_m", "omega_min_rad_s", "motor_time_constant_s", "servo_time_constant_s"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)!r}")
        if not self.omega_min_rad_s < self.omega_max_rad_s:
            raise ValueError("omega_min_rad_s: must be below omega_max_rad_s")
        if not self.tilt_max_rad < math.pi / 2:
            raise ValueError("tilt_max_rad: must be below 90 degrees")
        inertia = np.array(self.inertia_kgm2, dtype=float)
        if inertia.shape != (3, 3) or not np.allclose(inertia, inertia.T):
            raise ValueError("inertia_kgm2: must be a symmetric 3x3 matrix")
        if not np.all(np.linalg.eigvalsh(inertia) > 0.0):
            raise ValueError("inertia_kgm2: must be positive definite")
        object.__setattr__(self, "inertia_kgm2", tuple(tuple(float(v) for v in row) for row in inertia))

    @property
    def u_hover(self) -> float:
        """u_z that balances the weight with both rotors untilted: m g / b, rad^2/s^2."""
        return self.mass_kg * self.gravity_mps2 / self.thrust_factor

    @property
    def u_z_max(self) -> float:
        """Largest u_z (both rotors at omega_max, zero tilt): 2 omega_max^2, rad^2/s^2."""
        return 2.0 * self.omega_max_rad_s ** 2

    @property
    def hover_thrust_norm(self) -> float:
        """Normalised thrust (0..1, u_z / u_z_max) that holds a level hover (PX4 MPC_THR_HOVER)."""
        return self.u_hover / self.u_z_max

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        """Rotor speed in level hover, rad/s: sqrt(m g / (2 b))."""
        return math.sqrt(0.5 * self.u_hover)

    def replace(self, **changes: Any) -> "BicopterParams":
        """A copy with some fields changed (validated), e.g. for mass-mismatch studies."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "BicopterParams":
        """Build from the `vehicle:` section of bicopter.yaml (tilt in degrees, inertia by components;
        `gravity_mps2` optional: the project's one constant, `gateway.safety.barriers.GRAVITY_MPS2`)."""
        data = {"gravity_mps2": GRAVITY_MPS2, **data}
        expected = {f.name for f in dataclasses.fields(cls)} - {"tilt_max_rad"} | {"tilt_max_deg"}
        _check_keys("vehicle", data, expected)
        inertia = data["inertia_kgm2"]
        _check_keys("vehicle.inertia_kgm2", inertia, {"ixx", "iyy", "izz", "ixy", "ixz", "iyz"})
        i = {k: float(v) for k, v in inertia.items()}
        tensor = ((i["ixx"], i["ixy"], i["ixz"]), (i["ixy"], i["iyy"], i["iyz"]), (i["ixz"], i["iyz"], i["izz"]))
        values = {k: float(v) for k, v in data.items() if k not in ("inertia_kgm2", "tilt_max_deg")}
        return cls(inertia_kgm2=tensor, tilt_max_rad=math.radians(float(data["tilt_max_deg"])), **values)


@dataclass(frozen=True)
class SimConfig:
    """Everything in bicopter.yaml: the vehicle, its home (NED origin), default telemetry rates and the
    world around it (optional section: link, sensor noise, gusts; `sim_vehicle.world`)."""

    params: BicopterParams
    home_lat_deg: float
    home_lon_deg: float
    home_alt_amsl_m: float
    telemetry_rates_hz: dict[str, float]   # MAVLink message name (upper case) -> Hz
    world: WorldConfig = field(default_factory=WorldConfig)


def _check_keys(section: str, data: Any, expected: set[str]) -> None:
    if not isinstance(data, Mapping):
        raise ValueError(f"{section}: must be a mapping")
    missing = expected - set(data)
    unknown = set(data) - expected
    if missing:
        raise ValueError(f"{section}: missing keys {sorted(missing)}")
    if unknown:
        raise ValueError(f"{section}: unknown keys {sorted(unknown)}")


_YAML_CACHE: dict[Path, tuple[tuple[int, int, int], Any]] = {}


def _read_yaml(path: Path) -> Any:
    """`yaml.safe_load` of the file at `path`, parsed once while the file stays the same (its inode, size and
    modification time: every world of a campaign reads the packaged file); a fresh copy each time."""
    with open(path, encoding="utf-8") as fh:
        st = os.fstat(fh.fileno())
        stamp = (st.st_ino, st.st_size, st.st_mtime_ns)
        cached = _YAML_CACHE.get(path)
        if cached is None or cached[0] != stamp:
            cached = _YAML_CACHE[path] = (stamp, yaml.safe_load(fh))
    return copy.deepcopy(cached[1])


def load_sim_config(path: str | Path | None = None) -> SimConfig:
    """Load and validate bicopter.yaml (default: the packaged sim_vehicle/data/bicopter.yaml)."""
    data = _read_yaml(Path(DEFAULT_CONFIG_PATH if path is None else path))
    _check_keys("bicopter.yaml", data, {"vehicle", "home", "telemetry_rates_hz"} | ({"world"} & set(data or {})))
    home = data["home"]
    _check_keys("home", home, {"lat_deg", "lon_deg", "alt_amsl_m"})
    rates = data["telemetry_rates_hz"]
    if not isinstance(rates, Mapping) or not all(float(v) >= 0.0 for v in rates.values()):
        raise ValueError("telemetry_rates_hz: must map message names to rates >= 0 Hz")
    return SimConfig(params=BicopterParams.from_dict(data["vehicle"]), home_lat_deg=float(home["lat_deg"]),
                     home_lon_deg=float(home["lon_deg"]), home_alt_amsl_m=float(home["alt_amsl_m"]),
                     telemetry_rates_hz={str(k).upper(): float(v) for k, v in rates.items()},
                     world=WorldConfig.from_dict(data.get("world")))


def wrench_from_inputs(params: BicopterParams, u_z: float, u_phi: float, u_theta: float,
                       u_psi: float) -> tuple[float, float, float, float, float]:
    """Applied virtual inputs (rad^2/s^2) -> (F_x/m, F_z/m in body axes, m/s^2; M_x, M_y, M_z, N m).

    Eqs. 4, 6, 7 written with eqs. 12-15: thrust b [u_theta, 0, -u_z]; moments
    [a b u_phi - d u_psi, -b h u_theta, a b u_psi + d u_phi].
    """
    b, d, a, h = params.thrust_factor, params.drag_factor, params.arm_length_m, params.rotor_height_m
    inv_m = 1.0 / params.mass_kg
    return (b * u_theta * inv_m, -b * u_z * inv_m,
            a * b * u_phi - d * u_psi, -b * h * u_theta, a * b * u_psi + d * u_phi)


def _rates_constants(params: BicopterParams) -> tuple[float, ...]:
    """The constants of the flight dynamics (`make_rates`, and the compiled step): g, the drag factor over the
    mass, the inertia tensor's six components (ixx, ixy, ixz, iyy, iyz, izz) and its inverse by rows."""
    kdrag = 0.5 * params.air_density_kgpm3 * params.ref_area_m2 * params.drag_coefficient / params.mass_kg
    (ixx, ixy, ixz), (_, iyy, iyz), (_, _, izz) = params.inertia_kgm2
    inv = np.linalg.inv(np.array(params.inertia_kgm2))
    return (params.gravity_mps2, kdrag, ixx, ixy, ixz, iyy, iyz, izz,
            *(float(v) for row in inv for v in row))


def make_rates(params: BicopterParams) -> Rates:
    """The state derivative without its first three components (which are the velocity) as a float function
    f(vx, vy, vz, phi, theta, psi, p, q, r, fxm, fzm, mx, my, mz, wn, we, wd) -> 9-tuple (the derivatives
    of vx .. r).

    The arguments are state components 3..11, (fxm, fzm, mx, my, mz) from `wrench_from_inputs` and
    (wn, we, wd) the wind in NED (m/s). No saturation and no ground: pure flight dynamics.
    """
    (g, kdrag, ixx, ixy, ixz, iyy, iyz, izz, j00, j01, j02, j10, j11, j12, j20, j21, j22) = _rates_constants(params)
    sin, cos, sqrt = math.sin, math.cos, math.sqrt

    def rates(vx: float, vy: float, vz: float, phi: float, th: float, psi: float, p: float, q: float, r: float,
              fxm: float, fzm: float, mx: float, my: float, mz: float,
              wn: float, we: float, wd: float) -> tuple[float, ...]:
        cph = cos(phi)
        sph = sin(phi)
        cth = cos(th)
        sth = sin(th)
        cps = cos(psi)
        sps = sin(psi)
        # Columns 0 and 2 of C_B^I (ZYX): the body thrust has no y component.
        r00 = cth * cps
        r10 = cth * sps
        r02 = cph * sth * cps + sph * sps
        r12 = cph * sth * sps - sph * cps
        r22 = cph * cth
        ux = vx - wn
        uy = vy - we
        uz = vz - wd
        kd = kdrag * sqrt(ux * ux + uy * uy + uz * uz)
        ax = r00 * fxm + r02 * fzm - kd * ux
        ay = r10 * fxm + r12 * fzm - kd * uy
        az = g - sth * fxm + r22 * fzm - kd * uz
        # Eq. 9.
        w = sph * q + cph * r
        phid = p + w * sth / cth
        thd = cph * q - sph * r
        psid = w / cth
        # Eq. 8: I w' = M - w x (I w).
        hx = ixx * p + ixy * q + ixz * r
        hy = ixy * p + iyy * q + iyz * r
        hz = ixz * p + iyz * q + izz * r
        tx = mx - (q * hz - r * hy)
        ty = my - (r * hx - p * hz)
        tz = mz - (p * hy - q * hx)
        return (ax, ay, az, phid, thd, psid,
                j00 * tx + j01 * ty + j02 * tz, j10 * tx + j11 * ty + j12 * tz, j20 * tx + j21 * ty + j22 * tz)

    return rates


def make_derivative(params: BicopterParams) -> Derivative:
    """The state derivative as a float function f(s, fxm, fzm, mx, my, mz, wn, we, wd) -> 12-tuple.

    `s` is the 12-element state (sequence of floats), (fxm, fzm, mx, my, mz) from `wrench_from_inputs`,
    (wn, we, wd) the wind in NED (m/s). No saturation and no ground: pure flight dynamics.
    """
    rates = make_rates(params)

    def derivative(s: Sequence[float], fxm: float, fzm: float, mx: float, my: float, mz: float,
                   wn: float, we: float, wd: float) -> tuple[float, ...]:
        _, _, _, vx, vy, vz, phi, th, psi, p, q, r = s
        return (vx, vy, vz) + rates(vx, vy, vz, phi, th, psi, p, q, r, fxm, fzm, mx, my, mz, wn, we, wd)

    return derivative


def state_derivative(params: BicopterParams, state: np.ndarray, u_virtual: np.ndarray,
                     wind_ned: np.ndarray | None = None) -> np.ndarray:
    """Flight dynamics x' = f(x, u) for applied virtual inputs u (rad^2/s^2): no saturation, no ground."""
    wind = (0.0, 0.0, 0.0) if wind_ned is None else tuple(float(v) for v in wind_ned)
    wrench = wrench_from_inputs(params, *(float(v) for v in u_virtual))
    return np.array(_derivative_of(params)([float(v) for v in state], *wrench, *wind))


# make_derivative once per parameters (the linearisation asks for the derivative 32 times per design)
_derivative_of = functools.lru_cache(maxsize=16)(make_derivative)


class BicopterModel:
    """The simulated vehicle: allocation with saturation, optional motor/servo lag, RK4, ground contact.

    `state` (property) is a read-only numpy copy of the 12-element state (see the module docstring);
    assign a new array to change it. `state_tuple` gives the same as floats without numpy.
    `wind_ned` (m/s, NED; an updraft of w is (0, 0, -w)) is the ambient wind, added to the wind a step
    is given (`sim_vehicle.world.VerticalGust` sets it every step). `compiled`: step with the compiled
    step (True; ValueError if it is not built), the Python one (False), or as `STEP_IMPL` says (None);
    the attribute `compiled` says which this model runs.
    """

    def __init__(self, params: BicopterParams, state: np.ndarray | None = None,
                 compiled: bool | None = None) -> None:
        self._params = params
        self.time_s = 0.0
        self._rates = make_rates(params)
        self._w2_min = params.omega_min_rad_s ** 2
        self._w2_max = params.omega_max_rad_s ** 2
        self._tilt_max = params.tilt_max_rad
        self._b = params.thrust_factor
        self._wrench_coeffs = (params.thrust_factor / params.mass_kg, params.arm_length_m * params.thrust_factor,
                               params.drag_factor, params.thrust_factor * params.rotor_height_m)
        self._omega = [params.omega_min_rad_s, params.omega_min_rad_s]
        self._tilt = [0.0, 0.0]
        self._u_applied = (0.0, 0.0, 0.0, 0.0)
        self._accel = (0.0, 0.0, 0.0)
        self._lag_dt = -1.0
        self._motor_alpha = 1.0
        self._servo_alpha = 1.0
        # the state as a tuple of floats (same order as `state`): read it, never assign it (assign `state`);
        # a plain attribute, not a property: the controllers read it several times on every physics step
        self.state_tuple: tuple[float, ...] = (0.0,) * 12
        self.on_ground = True                 # True while resting on z = 0 (read it; a plain attribute)
        self.wind_ned = (0.0, 0.0, 0.0)
        self.state = np.zeros(12) if state is None else state
        if compiled is None:
            compiled = STEP_IMPL == "compiled"
        if compiled and _Stepper is None:
            raise ValueError("the compiled physics step is not built (pip install with a C compiler)")
        self.compiled = compiled
        self._stepper = _Stepper(*_rates_constants(params), self._w2_min, self._w2_max, self._tilt_max,
                                 *self._wrench_coeffs, params.motor_time_constant_s,
                                 params.servo_time_constant_s, self._omega, self._tilt) if compiled else None

    @property
    def params(self) -> BicopterParams:
        """The parameters the model was built with (fixed: build a new model to change them)."""
        return self._params

    # ---- state -------------------------------------------------------------------------------------
    @property
    def state(self) -> np.ndarray:
        """Copy of the state, shape (12,), read-only (assign to `state` to change it)."""
        arr = np.array(self.state_tuple)
        arr.flags.writeable = False
        return arr

    @state.setter
    def state(self, value: np.ndarray | Sequence[float]) -> None:
        s = [float(v) for v in value]
        if len(s) != 12 or not all(math.isfinite(v) for v in s):
            raise ValueError("state: must be 12 finite numbers")
        if s[2] >= 0.0:                       # at or below the ground: put it on the ground
            s[2] = 0.0
            if s[5] >= 0.0:
                self._rest(s)
        self.state_tuple = tuple(s)
        self.on_ground = s[2] == 0.0 and s[5] == 0.0

    # ---- actuators and outputs ---------------------------------------------------------------------
    @property
    def rotor_speeds_rad_s(self) -> np.ndarray:
        """Actual rotor speeds (after saturation and motor lag), rad/s, shape (2,)."""
        return np.array(self._omega)

    @property
    def tilts_rad(self) -> np.ndarray:
        """Actual rotor tilts (after saturation and servo lag), rad, shape (2,)."""
        return np.array(self._tilt)

    @property
    def applied_u_virtual(self) -> np.ndarray:
        """Virtual inputs actually applied in the last step (eqs. 12-15 of the actual rotors), rad^2/s^2."""
        return np.array(self._u_applied)

    @property
    def thrust_force_n(self) -> float:
        """Vertical (body -z) thrust actually applied in the last step, b u_z, N."""
        return self._b * self._u_applied[0]

    @property
    def accel_ned(self) -> np.ndarray:
        """Mean inertial acceleration over the last step (change of NED velocity / dt), m/s^2, shape (3,)."""
        return np.array(self._accel)

    # ---- stepping ----------------------------------------------------------------------------------
    def step(self, u_virtual: np.ndarray, dt: float = 0.001, wind_ned: np.ndarray | None = None) -> None:
        """Advance by dt seconds with commanded u_virtual = [u_z, u_phi, u_theta, u_psi] (rad^2/s^2).

        `wind_ned` is the air velocity in NED (m/s); an updraft of w m/s is (0, 0, -w).
        """
        u_z, u_phi, u_theta, u_psi = (float(v) for v in u_virtual)
        if wind_ned is None:
            self.step_floats(u_z, u_phi, u_theta, u_psi, dt)
        else:
            wn, we, wd = (float(v) for v in wind_ned)
            self.step_floats(u_z, u_phi, u_theta, u_psi, dt, wn, we, wd)

    def step_floats(self, u_z: float, u_phi: float, u_theta: float, u_psi: float, dt: float = 0.001,
                    wn: float = 0.0, we: float = 0.0, wd: float = 0.0) -> None:
        """`step` on plain floats (the hot path): inputs rad^2/s^2, dt s, wind NED m/s (plus `wind_ned`)."""
        stepper = self._stepper
        if stepper is not None:
            self.state_tuple, self.on_ground, self._u_applied, self._accel = stepper.step(
                self.state_tuple, self.on_ground, self.wind_ned, u_z, u_phi, u_theta, u_psi, dt, wn, we, wd)
            self.time_s += dt
            return
        awn, awe, awd = self.wind_ned
        wn += awn
        we += awe
        wd += awd
        if not (math.isfinite(u_z) and math.isfinite(u_phi) and math.isfinite(u_theta)
                and math.isfinite(u_psi) and math.isfinite(wn) and math.isfinite(we) and math.isfinite(wd)):
            raise ValueError("step: inputs and wind must be finite")
        if not dt > 0.0:
            raise ValueError("step: dt must be > 0")
        w1, d1, w2, d2 = allocate(u_z, u_phi, u_theta, u_psi, self._w2_min, self._w2_max, self._tilt_max)
        w1, d1, w2, d2 = self._actuate(w1, d1, w2, d2, dt)
        uz, uphi, uth, upsi = self._u_applied = forward_sq(w1, d1, w2, d2)
        bm, ab, d, bh = self._wrench_coeffs
        fxm = bm * uth
        fzm = -bm * uz
        mx = ab * uphi - d * upsi
        my = -bh * uth
        mz = ab * upsi + d * uphi
        x, y, z, vx, vy, vz, phi, th, psi, p, q, r = s = self.state_tuple
        rates = self._rates
        k1 = rates(vx, vy, vz, phi, th, psi, p, q, r, fxm, fzm, mx, my, mz, wn, we, wd)
        self.time_s += dt
        if self.on_ground:
            if k1[2] >= 0.0:
                self._accel = (0.0, 0.0, 0.0)
                return                        # resting: thrust does not exceed the weight
            self.on_ground = False

        h2 = 0.5 * dt                         # RK4's stages: the rates at the state advanced by h * k
        k2 = rates(vx + h2 * k1[0], vy + h2 * k1[1], vz + h2 * k1[2], phi + h2 * k1[3], th + h2 * k1[4],
                   psi + h2 * k1[5], p + h2 * k1[6], q + h2 * k1[7], r + h2 * k1[8], fxm, fzm, mx, my, mz, wn, we, wd)
        k3 = rates(vx + h2 * k2[0], vy + h2 * k2[1], vz + h2 * k2[2], phi + h2 * k2[3], th + h2 * k2[4],
                   psi + h2 * k2[5], p + h2 * k2[6], q + h2 * k2[7], r + h2 * k2[8], fxm, fzm, mx, my, mz, wn, we, wd)
        k4 = rates(vx + dt * k3[0], vy + dt * k3[1], vz + dt * k3[2], phi + dt * k3[3], th + dt * k3[4],
                   psi + dt * k3[5], p + dt * k3[6], q + dt * k3[7], r + dt * k3[8], fxm, fzm, mx, my, mz, wn, we, wd)
        h6 = dt / 6.0
        # The position's rates at the four stages are the stages' velocities.
        n = [x + h6 * (vx + 2.0 * ((vx + h2 * k1[0]) + (vx + h2 * k2[0])) + (vx + dt * k3[0])),
             y + h6 * (vy + 2.0 * ((vy + h2 * k1[1]) + (vy + h2 * k2[1])) + (vy + dt * k3[1])),
             z + h6 * (vz + 2.0 * ((vz + h2 * k1[2]) + (vz + h2 * k2[2])) + (vz + dt * k3[2]))]
        n += [a + h6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(s[3:], k1, k2, k3, k4)]
        if n[2] >= 0.0:                       # touched (or is still on) the ground
            n[2] = 0.0
            if n[5] >= 0.0:
                self._rest(n)
                self.on_ground = True
        inv_dt = 1.0 / dt
        self._accel = ((n[3] - s[3]) * inv_dt, (n[4] - s[4]) * inv_dt, (n[5] - s[5]) * inv_dt)
        self.state_tuple = tuple(n)

    @staticmethod
    def _rest(s: list[float]) -> None:
        """Put state `s` at rest on the ground in place: no velocity, level, no rates, yaw kept."""
        s[2] = 0.0
        s[3] = s[4] = s[5] = 0.0
        s[6] = s[7] = 0.0
        s[9] = s[10] = s[11] = 0.0

    def _actuate(self, w1: float, d1: float, w2: float, d2: float,
                 dt: float) -> tuple[float, float, float, float]:
        """Apply first-order motor (on rotor speed) and servo (on tilt) lag, exact for a held command."""
        p = self._params
        if dt != self._lag_dt:
            self._lag_dt = dt
            tm, ts = p.motor_time_constant_s, p.servo_time_constant_s
            self._motor_alpha = 1.0 if tm == 0.0 else 1.0 - math.exp(-dt / tm)
            self._servo_alpha = 1.0 if ts == 0.0 else 1.0 - math.exp(-dt / ts)
        om, tl = self._omega, self._tilt
        if self._motor_alpha < 1.0:
            am = self._motor_alpha
            om[0] += am * (math.sqrt(w1) - om[0])
            om[1] += am * (math.sqrt(w2) - om[1])
            w1 = om[0] * om[0]
            w2 = om[1] * om[1]
        else:
            om[0] = math.sqrt(w1)
            om[1] = math.sqrt(w2)
        if self._servo_alpha < 1.0:
            a_s = self._servo_alpha
            tl[0] += a_s * (d1 - tl[0])
            tl[1] += a_s * (d2 - tl[1])
            d1, d2 = tl[0], tl[1]
        else:
            tl[0] = d1
            tl[1] = d2
        return w1, d1, w2, d2
