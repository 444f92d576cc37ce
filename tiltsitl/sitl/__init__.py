"""The SITL: the simulation core behind a MAVLink endpoint (``tiltsitl serve``).

Data flow, one module each:

* ``endpoint``  -- MAVLink URLs and one UDP socket per endpoint (peers, batching, reachability)
* ``link``      -- MAVLink 2 packing (one sequence per link) and tolerant parsing
* ``setpoints`` -- SET_POSITION_TARGET_LOCAL_NED / SET_ATTITUDE_TARGET -> targets -> SETPOINT rows
* ``vehicle``   -- arming, flight modes, failsafes: a state machine without sockets or clocks
* ``failsafe``  -- actuator saturation and a failed motor, told to the pilot
* ``signing``   -- MAVLink 2 signing (pymavlink's), the key file, ``tiltsitl signing-key``
* ``params``    -- the PARAM protocol over the parameter registry
* ``streams``   -- which telemetry message is due when (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM)
* ``messages``  -- status and reply messages that are not built from an OUT row
* ``autopilot`` -- the MAVLink side of the vehicle: decoded message in, messages out
* ``clock``     -- pacing the simulation against the wall clock, and saying when it cannot keep up
* ``server``    -- the imperative shell: sockets, clock, the loop, the ``serve`` command
"""
