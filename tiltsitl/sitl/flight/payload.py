"""Payload outputs: the outputs beyond the airframe's own, driven by PX4's actuator functions.

PX4 gives every output a function (``PWM_MAIN_FUNCn``, src/lib/mixer_module/output_functions.yaml). Here
outputs 1-4 are the motors (101..104) and 5-8 the tilt servos (201..204), wired for good; outputs 9-16
are free for payloads with these functions:

* 0 disabled: the output is off (0 in SERVO_OUTPUT_RAW, NaN in ACTUATOR_OUTPUT_STATUS);
* 1 constant min, 2 constant max: -1 and +1;
* 301..306 Offboard Actuator Set 1..6: the value DO_SET_ACTUATOR last gave its param1..6 (-1..1).

``command(params)`` is PX4's FunctionActuatorSet::update: param7 rounded to the nearest whole number
picks the set (only set 0 exists: MAVSDK's ``set_actuator(index)`` sends param7 = (index - 1) // 6), a
finite param overwrites its value, NaN leaves it; the value is kept while the function changes.
``values(params, armed)`` is PX4's MixingOutput::update: an output follows its function while armed, or
while prearmed (COM_PREARM_MODE 2), otherwise it has no value (PX4 sends the disarmed PWM); a value
outside -1..1 is clipped (math::interpolate). ``pwm_us`` maps them as PX4's output_limit_calc_single: -1
to PWM_MIN_US, +1 to PWM_MAX_US, no value PWM_DISARMED_US (pwm_out module.yaml's defaults).

Pure: parameters and commands in, output values out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

FIRST, LAST = 9, 16                 # the payload outputs (PWM_MAIN_FUNC9..16)
DISABLED, CONSTANT_MIN, CONSTANT_MAX = 0, 1, 2
ACTUATOR_SET_1, ACTUATOR_SET_COUNT = 301, 6
PREARM_ALWAYS = 2                   # COM_PREARM_MODE: prearmed from power up
PWM_DISARMED_US, PWM_MIN_US, PWM_MAX_US = 900, 1000, 2000   # PWM_MAIN_DISn, _MINn, _MAXn defaults (pwm_out)


def function_of(params, output: int) -> int:
    return int(params.get(f"PWM_MAIN_FUNC{output}"))


def set_index(param7: float) -> int | None:
    """The actuator set DO_SET_ACTUATOR's param7 names ((int)(param7 + 0.5f) in PX4), None when NaN."""
    return None if not math.isfinite(param7) else math.floor(param7 + 0.5)


@dataclass
class PayloadOutputs:
    """The six Offboard Actuator Set values (NaN: never set), as DO_SET_ACTUATOR left them."""

    sets: list = field(default_factory=lambda: [math.nan] * ACTUATOR_SET_COUNT)
    version: int = 0   # counts the commands taken (what shows the outputs may be kept until it moves)

    def command(self, p: list) -> bool:
        """Apply DO_SET_ACTUATOR params 1-7; False when param7 names a set that does not exist (nothing changes)."""
        if set_index(p[6]) != 0:
            return False
        for i in range(ACTUATOR_SET_COUNT):
            if math.isfinite(p[i]):
                self.sets[i] = float(p[i])
        self.version += 1
        return True

    def function_value(self, function: int) -> float:
        """The value (-1..1, NaN: none yet) of a payload function (one of MODELLED)."""
        if function == CONSTANT_MIN:
            return -1.0
        if function == CONSTANT_MAX:
            return 1.0
        if ACTUATOR_SET_1 <= function < ACTUATOR_SET_1 + ACTUATOR_SET_COUNT:
            v = self.sets[function - ACTUATOR_SET_1]
            return v if math.isnan(v) else max(-1.0, min(1.0, v))
        return math.nan

    def values(self, params, armed: bool) -> dict[int, float]:
        """Output number -> value (-1..1; NaN: no value, the disarmed PWM) of every payload output with a
        modelled function; disabled outputs (and functions not modelled) are left out."""
        live = armed or int(params.get("COM_PREARM_MODE")) == PREARM_ALWAYS
        out = {}
        for k in range(FIRST, LAST + 1):
            function = function_of(params, k)
            if function in MODELLED:
                out[k] = self.function_value(function) if live else math.nan
        return out

    def outputs_for(self, set_slot: int, params) -> list[int]:
        """The outputs whose function is Offboard Actuator Set ``set_slot + 1``."""
        return [k for k in range(FIRST, LAST + 1) if function_of(params, k) == ACTUATOR_SET_1 + set_slot]


SET_FUNCTIONS = frozenset(range(ACTUATOR_SET_1, ACTUATOR_SET_1 + ACTUATOR_SET_COUNT))
MODELLED = SET_FUNCTIONS | {CONSTANT_MIN, CONSTANT_MAX}


def pwm_us(value: float) -> int:
    """PX4's output_limit_calc_single with the default range: -1..1 onto PWM_MIN_US..PWM_MAX_US (clipped),
    no value (NaN) the disarmed PWM."""
    if math.isnan(value):
        return PWM_DISARMED_US
    v = max(-1.0, min(1.0, value))
    return round(PWM_MIN_US + (v + 1.0) * (PWM_MAX_US - PWM_MIN_US) / 2.0)
