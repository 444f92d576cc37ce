"""tilt-gcs: the ground-station side of tiltsitl (fly mission files and flight plans over MAVLink, record, replay,
report)."""
