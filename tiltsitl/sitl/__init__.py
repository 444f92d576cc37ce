"""The SITL: the simulation core behind a MAVLink endpoint (``tiltsitl serve``), for 1 to 254 vehicles.

Grouped by what each part is, lowest first (the wire itself, shared with the ground station, is
``tiltsitl.mavlink``: endpoints, framing, the kinds of bad packets, signing, PX4 modes, wire facts, the
port scheme ``ports``):

* ``flight/``   -- the vehicle's flight logic, without sockets or clocks: arming and modes (``vehicle``),
  offboard setpoints (``setpoints``), manual sticks (``sticks``), the navigator of AUTO.MISSION and
  AUTO.RTL (``navigator``) over the flight plan (``mission_plan``, its legs ``path``, the uploaded fence
  ``plan_fence``), follow-me (``follow_target``), the land detector (``land_detector``), the failsafes on
  setpoint-stream and GCS-link loss (``failsafes``), the geofence (``geofence``), the battery
  (``battery``), injected failures (``failures``), what the actuators can no longer do (``actuators``),
  the payload outputs (``payload``)
* ``protocol/`` -- the vehicle's MAVLink side: one link's state (``channel``), telemetry schedules
  (``streams``), the PARAM protocol (``params``), replies that are not built from an OUT row (``replies``),
  the mission microservice (``mission_transfer``, ``missions``), navigation and payload commands
  (``nav_commands``, ``payload_commands``), MAVFTP (``ftp``), the log microservice (``logs``), the health of
  the links (``health``), the throttle of repeated reports (``throttle``), and the dispatcher of decoded
  messages (``autopilot``)
* ``world``     -- what the vehicles of one process share: one frame, collisions, ADSB traffic, spawn points
* ``clock``, ``lifecycle``, ``server``, ``cli`` -- the imperative shell: pacing against the wall clock, running
  until a signal, the one serving loop (sockets, the core, framing, the log) for one vehicle or many, and the
  ``serve`` command line
"""
