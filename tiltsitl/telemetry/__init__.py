"""Telemetry: MAVLink messages built from the core's output rows, and .tlog files."""
