"""Live telemetry (rerun), the flight recorder and replay; all off the control path."""
