"""tilt-gcs: the ground-station side of tiltsitl (fly missions over MAVLink, record, replay, report)."""
