"""The vehicle's MAVLink protocol: messages in, replies, parameters and telemetry schedules out."""
