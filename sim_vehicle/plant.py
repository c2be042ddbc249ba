"""The plant: the simulated vehicle's physics (`sim_vehicle.model.BicopterModel`), composed beside the
autopilot as RotorPy's simulation loop composes its vehicle and controller: the loop (`sim_vehicle.loop`)
asks the autopilot for the step's inputs (`Autopilot.update()`) and steps the plant with them; the world
(`sim_vehicle.world.SimWorld`) sets the plant's wind before each step. The autopilot only reads the
plant's state.
"""

from __future__ import annotations

from .model import BicopterModel, BicopterParams


class Plant:
    """The model of the vehicle (`model`), stepped by `step(u, dt)` with the virtual inputs u (u_z,
    u_phi, u_theta, u_psi, rad^2/s^2) over `dt` s."""

    def __init__(self, params: BicopterParams) -> None:
        self.model = BicopterModel(params)

    def step(self, u: tuple[float, float, float, float], dt: float) -> None:
        self.model.step_floats(u[0], u[1], u[2], u[3], dt)
