"""The vehicle as the gateway knows it: its state from telemetry and its profile (autopilot, parameters)."""
