"""The SITL: the simulation core behind a MAVLink endpoint (``tiltsitl serve``), for 1 to 254 vehicles.

Grouped by what each part is, lowest first (the wire itself, shared with the ground station, is
``tiltsitl.mavlink``: endpoints, framing, the kinds of bad packets, signing, PX4 modes, wire facts, the flight
plan items, the port scheme ``ports``; home and the geodetic map are ``tiltsitl.base.geodesy``):

* ``flight/``   -- the vehicle's flight logic, without sockets or clocks: arming and modes (``vehicle``),
  offboard setpoints (``setpoints``), manual control (``sticks``), the land detector (``land_detector``),
  the failsafes on setpoint-stream, GCS-link and battery loss (``failsafes``), the battery (``battery``),
  the geofence (``geofence``) and the uploaded fence zones (``plan_fence``), what the vehicle takes of a
  flight plan (``plan``), AUTO.MISSION and AUTO.RTL (``navigator``) along jerk-limited legs (``path``),
  AUTO.FOLLOW_TARGET (``follow_target``), payload outputs (``payload``), injected failures (``failures``),
  what the actuators can no longer do (``actuators``), a failed motor found from its ESC and flown on three
  rotors (``motor_failure``), and a swarm's checks as arrays over its vehicles (``fleet_logic``)
* ``protocol/`` -- the vehicle's MAVLink side: one link's state (``channel``), telemetry schedules
  (``streams``), the PARAM protocol (``params``), the mission protocol's transfer (``mission_transfer``) and
  its place in the autopilot with the mission commands (``missions``), navigation and payload commands
  (``nav_commands``, ``payload_commands``), MAVFTP (``ftp``), the log protocol (``logs``), replies that are
  not built from an OUT row (``replies``), the health of the links (``health``), the throttle of repeated
  reports (``throttle``), and the dispatcher of decoded messages (``autopilot``)
* ``world``     -- what the vehicles of one process share: one frame, collisions, ADSB traffic, spawn points
* ``ulog_recorder`` -- a vehicle's ULog, written as it flies (``serve --ulog``)
* ``kernel_switch`` -- a parameter that needs another compiled variant of the core (SIM_SENS_PRESET,
  CTL_ALLOC) takes effect once a background compile has it, while the vehicle flies on
* ``clock``, ``lockstep``, ``lifecycle``, ``server``, ``cli`` -- the imperative shell: pacing against the wall
  clock, the clock held by a lockstep client, running until a signal, the one serving loop (sockets, the core,
  framing, the log) for one vehicle or many, and the ``serve`` command line
"""
