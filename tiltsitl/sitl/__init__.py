"""The SITL: the simulation core behind a MAVLink endpoint (``tiltsitl serve``).

Grouped by what each part is, lowest first (the wire itself, shared with the ground station, is
``tiltsitl.mavlink``: endpoints, framing, the kinds of bad packets, signing, PX4 modes, wire facts):

* ``flight/``   -- the vehicle's flight logic, without sockets or clocks: arming and modes (``vehicle``),
  offboard setpoints (``setpoints``), the failsafes on setpoint-stream and GCS-link loss
  (``failsafes``), the geofence (``geofence``), what the actuators can no longer do (``actuators``)
* ``protocol/`` -- the vehicle's MAVLink side: one link's state (``channel``), telemetry schedules
  (``streams``), the PARAM protocol (``params``), replies that are not built from an OUT row (``replies``),
  the health of the links (``health``), the throttle of repeated reports (``throttle``), and the
  dispatcher of decoded messages (``autopilot``)
* ``clock``, ``server`` -- the imperative shell: pacing against the wall clock, sockets, the loop, the
  ``serve`` command
"""
