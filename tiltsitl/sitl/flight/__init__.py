"""The vehicle's flight logic: arming, modes, setpoints, failsafes, geofence."""
