"""The control tick: measurement -> controller -> guard -> setpoint, with no I/O (docs/architecture.md)."""
