"""The SITL: the simulation core behind a MAVLink endpoint (``tiltsitl serve``).

Three layers, lowest first (the wire itself, shared with the ground station, is ``tiltsitl.mavlink``):

* ``flight/``   -- the vehicle's flight logic, without sockets or clocks: arming and modes (``vehicle``),
  offboard setpoints (``setpoints``), the geofence (``geofence``), what the actuators can no longer do
  (``actuators``)
* ``protocol/`` -- the vehicle's MAVLink side: one link's state (``channel``), telemetry schedules
  (``streams``), the PARAM protocol (``params``), replies that are not built from an OUT row (``replies``),
  and the dispatcher of decoded messages (``autopilot``)
* ``clock``, ``server`` -- the imperative shell: pacing against the wall clock, sockets, the loop, the
  ``serve`` command
"""
