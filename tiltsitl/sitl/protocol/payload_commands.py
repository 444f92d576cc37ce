"""DO_SET_ACTUATOR (187) on the wire, and the payload outputs in telemetry (``flight/payload.py`` models them).

PX4's Commander answers DO_SET_ACTUATOR ACCEPTED whatever its parameters (Commander.cpp,
handle_command), and FunctionActuatorSet takes the values (src/lib/mixer_module/functions). So does this
vehicle; what PX4 does silently is said here in a STATUSTEXT: a param7 that names another set than 0
(nothing changes, as in PX4), a value given to a set no output has as its function (kept, nothing moves).
The same handler runs the DO_SET_ACTUATOR mission item when it is reached (``Autopilot.run_command``).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.sitl.flight import payload
from tiltsitl.telemetry.messages import ACTUATOR_COUNT, OUTPUTS_ACTIVE, payload_key

C = mavlink


class PayloadCommands:
    """``autopilot``: the Autopilot (params, vehicle, statustext)."""

    def __init__(self, autopilot):
        self.ap = autopilot
        self.outputs = payload.PayloadOutputs()
        self.commands = {C.MAV_CMD_DO_SET_ACTUATOR: self._cmd_set_actuator}
        self._shown: tuple = (None, {})   # (what they depend on, values): streamed at 50 Hz, they seldom change

    def _cmd_set_actuator(self, p: list, msg, ch):
        index = payload.set_index(p[6])
        if not self.outputs.command(p):
            self.ap.statustext(C.MAV_SEVERITY_WARNING,
                               f"DO_SET_ACTUATOR: param7 {p[6]:g} names actuator set {index}; only set 0 exists "
                               "(Offboard Actuator Set 1-6 in param1-6): nothing changed")
            return C.MAV_RESULT_ACCEPTED, []
        params = self.ap.params
        unbound = [i + 1 for i in range(payload.ACTUATOR_SET_COUNT)
                   if math.isfinite(p[i]) and not self.outputs.outputs_for(i, params)]
        if unbound:
            sets = ", ".join(f"{payload.ACTUATOR_SET_1 + i - 1}" for i in unbound)
            self.ap.statustext(C.MAV_SEVERITY_WARNING,
                               f"DO_SET_ACTUATOR: no output has function {sets} (PWM_MAIN_FUNC9..16): kept, "
                               "nothing moves")
        return C.MAV_RESULT_ACCEPTED, []

    def values(self) -> dict:
        """What ACTUATOR_OUTPUT_STATUS and SERVO_OUTPUT_RAW show of the payload outputs (messages.payload_key),
        made again only after a parameter change, an arming or a command (a store without a change count:
        every time)."""
        changes = getattr(self.ap.params, "changes", None)
        key = (changes, self.ap.vehicle.armed, self.outputs.version)
        if changes is None or key != self._shown[0]:
            self._shown = (key, self._values())
        return self._shown[1]

    def _values(self) -> dict:
        outputs = self.outputs.values(self.ap.params, self.ap.vehicle.armed)
        values: dict = {OUTPUTS_ACTIVE: max(outputs, default=ACTUATOR_COUNT)}
        for k, v in outputs.items():
            values[payload_key(k)] = v
            values[payload_key(k, pwm=True)] = payload.pwm_us(v)
        return values
