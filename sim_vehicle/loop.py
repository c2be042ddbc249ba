"""One simulated vehicle's loop: physics steps, what is due to send, what arrived. The caller paces it:
`sim-vehicle` against the wall clock (`sim_vehicle.cli.run`), the lockstep harness (altguard_tools.lockstep)
on its virtual clock; the steps and their order are these either way.

Ground truth (`TruthLog`): CSV in SI units, NED (z down, metres; heights above home are -z), one row every
`every_steps` physics steps, header `TRUTH_HEADER`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TextIO

from .ardupilot import ArduPilotAutopilot
from .autopilot import Autopilot
from .mavlink_io import MavlinkVehicle, UdpEndpoint
from .model import SimConfig
from .plant import Plant
from .world import SimWorld

STEP_S = 0.001                 # the physics step, s

TRUTH_HEADER = "t,x,y,z,vx,vy,vz,roll,pitch,yaw,p,q,r,omega1,omega2,tilt1,tilt2,u_z,mode,armed"
#: The autopilot flavours by name (`sim-vehicle --autopilot`).
AUTOPILOTS: dict[str, type[Autopilot]] = {cls.flavour: cls for cls in (Autopilot, ArduPilotAutopilot)}


class TruthLog:
    """Ground-truth CSV (SI units, NED, header TRUTH_HEADER), written every `every_steps` steps,
    buffered; the owner flushes it (`sim-vehicle` once a second) and closes it."""

    def __init__(self, path: Path, every_steps: int) -> None:
        self.file: TextIO = open(path, "w", encoding="ascii", buffering=1 << 16)
        self.file.write(TRUTH_HEADER + "\n")
        self.every_steps = every_steps
        self._countdown = 0
        self._lines: list[str] = []

    def maybe_write(self, ap: Autopilot) -> None:
        """Record the current state if this step is one of the decimated ones."""
        if self._countdown > 0:
            self._countdown -= 1
            return
        self._countdown = self.every_steps - 1
        m = ap.model
        s = m.state_tuple
        w = m.rotor_speeds_rad_s
        d = m.tilts_rad
        self._lines.append(
            f"{m.time_s:.3f},{s[0]:.4f},{s[1]:.4f},{s[2]:.4f},{s[3]:.4f},{s[4]:.4f},{s[5]:.4f},"
            f"{s[6]:.5f},{s[7]:.5f},{s[8]:.5f},{s[9]:.5f},{s[10]:.5f},{s[11]:.5f},"
            f"{w[0]:.2f},{w[1]:.2f},{d[0]:.5f},{d[1]:.5f},{m.applied_u_virtual[0]:.1f},"
            f"{ap.mode_name},{int(ap.armed)}\n")

    def flush(self) -> None:
        if self._lines:
            self.file.write("".join(self._lines))
            self._lines.clear()
        self.file.flush()

    def close(self) -> None:
        self.flush()
        self.file.close()



class VehicleLoop:
    """One vehicle composed as RotorPy's simulation loop composes one: the plant (`plant`, the model: the
    autopilot's own, `ap.plant`, unless given), the autopilot `ap` (the controller: it reads the plant's
    state and returns the step's inputs), the world around them (`world`: gust on the plant, link and noise
    on the MAVLink face; None: ideal), the MAVLink face `vehicle` and the truth log (None: none).
    `step()` is one physics step of `ap.dt` s: the world's wind, the autopilot's inputs, the plant's step;
    `send()` sends what is due (streams, acks, the link's delayed frames); `receive()` handles what arrived
    (call it when the socket is readable or `input_pending`)."""

    def __init__(self, ap: Autopilot, vehicle: MavlinkVehicle, truth: TruthLog | None = None,
                 world: SimWorld | None = None, plant: Plant | None = None) -> None:
        self.ap = ap
        self.plant = plant if plant is not None else ap.plant
        self.vehicle = vehicle
        self.truth = truth
        self.world = world

    def step(self) -> None:
        world = self.world
        if world is not None and world.windy:          # (`before_step` does nothing in still air)
            world.before_step()
        ap = self.ap
        u = ap.update()
        plant = self.plant
        if type(plant) is Plant:                       # Plant.step, without the call (every physics step)
            plant.model.step_floats(u[0], u[1], u[2], u[3], ap.dt)
        else:
            plant.step(u, ap.dt)
        if self.truth is not None:
            self.truth.maybe_write(self.ap)

    def send(self) -> None:
        self.vehicle.service()
        world = self.world
        if world is not None and world.link is not None:   # (`world.service` does nothing without a link)
            world.service()

    @property
    def input_pending(self) -> bool:
        """True while datagrams received are still in the world's link (poll again, socket quiet or not)."""
        world = self.world
        return world is not None and world.link is not None and world.input_pending

    def receive(self) -> None:
        self.vehicle.poll_input()

    def close(self) -> None:
        """Flush and close the truth log, close the endpoint."""
        if self.truth is not None:
            self.truth.close()
        self.vehicle.endpoint.close()


def build_vehicle(config: SimConfig, endpoint: UdpEndpoint, autopilot: str = "px4", sysid: int = 1,
                  setpoint_latch: str = "autopilot", params: list[str] | tuple[str, ...] = (),
                  signing_key: bytes | None = None, truth_path: Path | None = None,
                  truth_rate_hz: float = 50.0) -> VehicleLoop:
    """The vehicle `sim-vehicle` flies, on an open endpoint: the `autopilot` flavour (AUTOPILOTS) with its
    setpoint latch and the `params` ("NAME=VALUE", as if saved), its MAVLink face (the config's telemetry
    rates, MAVLink 2 signing with `signing_key`), the config's world, and the truth log at `truth_path`
    (`truth_rate_hz` rows a second; None: none). Raises ValueError saying what is wrong, OSError (the log)."""
    plant = Plant(config.params)
    ap = AUTOPILOTS[autopilot](config, sysid=sysid, dt=STEP_S, plant=plant)
    ap.setpoint_latch = setpoint_latch
    error = apply_params(ap, params)
    if error:
        raise ValueError(error)
    vehicle = MavlinkVehicle(ap, endpoint, sysid, dict(config.telemetry_rates_hz), signing_key=signing_key)
    world = SimWorld(config.world, ap, vehicle)
    truth = TruthLog(truth_path, max(1, round(1.0 / (truth_rate_hz * STEP_S)))) if truth_path else None
    return VehicleLoop(ap, vehicle, truth, world, plant)


def apply_params(autopilot: Autopilot, assignments: list[str] | tuple[str, ...]) -> str:
    """Apply --param NAME=VALUE assignments; return the first error ("" if none)."""
    for text in assignments:
        name, sep, value_text = text.partition("=")
        try:
            value = float(value_text)
        except ValueError:
            value = math.nan
        if not sep or not name or math.isnan(value):
            return f"--param {text!r}: expected NAME=NUMBER"
        param, error = autopilot.params.set_value(name.strip().upper(), value)
        if param is None or error:
            return f"--param {text!r}: {error}"
    return ""


