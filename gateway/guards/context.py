"""What every guard is built from (`GuardContext`): the altitude filter, the vehicle's state and model, and
the live settings (`GuardSettings`, replaced as a whole by the app when the configuration changes).

Guards read these; they never write them (the observer updates the model, the app the settings).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

from gateway.safety.altitude_filter import AltitudeFilter
from gateway.vehicle.model import VehicleModel
from gateway.vehicle.state import VehicleState



@dataclass(frozen=True, slots=True)
class GuardSettings:
    """The configuration the guards read, live. commands: "clamp" | "deny" (`gateway.commands`); mission:
    "clamp" | "reject"; fallback: "hover" | "hold" | "brake"; monitor_only: decisions are only reported;
    message_rates_hz: the telemetry the gateway needs (message name -> Hz)."""

    commands: str = "clamp"
    mission: str = "clamp"
    fallback: str = "hover"
    monitor_only: bool = False
    message_rates_hz: Mapping[str, float] = field(default_factory=dict)


@dataclass(slots=True)
class GuardContext:
    """What `gateway.guards.registry.build_guards` builds every guard from; `settings` is replaced by the app
    when the configuration changes (the guards read it at every decision)."""

    filter: AltitudeFilter
    state: VehicleState
    model: VehicleModel
    settings: GuardSettings = field(default_factory=GuardSettings)
