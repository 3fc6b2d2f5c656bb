"""MAV_CMD_INJECT_FAILURE's parameters, read the one way both the fc (which answers it) and the plant
(which applies it) read them.

param1 is a MAVLink FAILURE_UNIT, param2 a FAILURE_TYPE, param3 the instance (0: all). The simulator
can fail the magnetometer, barometer, GPS, vision position (our motion capture, `odometry`) and a
motor; a sensor can be ok (restored), off, stuck, garbage or intermittent, a motor ok or off.
"""

from __future__ import annotations

import math
from typing import NamedTuple

# MAVLink common.xml values, so neither part needs the dialect to read them
UNIT_SENSOR = {2: "mag", 3: "baro", 4: "gps", 6: "odometry"}  # MAG, BARO, GPS, VIO
UNIT_MOTOR = 101
TYPE_MODE = {0: "ok", 1: "off", 2: "stuck", 3: "garbage", 7: "intermittent"}  # 4 WRONG, 5 SLOW, 6 DELAYED: no
MOTOR_MODES = ("ok", "off")


class Injection(NamedTuple):
    target: str | int  # a sensor name, or a motor 1..n (0: every motor)
    mode: str

    def describe(self) -> str:
        if isinstance(self.target, str):  # the motion capture is MAVLink's vision position (VIO)
            return f"{'vision' if self.target == 'odometry' else self.target} {self.mode}"
        return f"{'motor %d' % self.target if self.target else 'all motors'} {self.mode}"


class InjectionRefused(ValueError):
    """Why a MAV_CMD_INJECT_FAILURE cannot be applied; `unsupported` tells a missing feature from bad input."""

    def __init__(self, reason: str, unsupported: bool = False) -> None:
        super().__init__(reason)
        self.unsupported = unsupported


def read_injection(unit: float, kind: float, instance: float, n_motors: int) -> Injection:
    """The failure param1..3 ask for, or InjectionRefused (non-finite or fractional values included)."""
    if not all(math.isfinite(v) and v == int(v) for v in (unit, kind, instance)):
        raise InjectionRefused("parameters not whole numbers")
    u, k, i = int(unit), int(kind), int(instance)
    name = "motor" if u == UNIT_MOTOR else UNIT_SENSOR.get(u)
    if name is None:
        raise InjectionRefused(f"unit {u} not supported", unsupported=True)
    mode = TYPE_MODE.get(k)
    if mode is None or (name == "motor" and mode not in MOTOR_MODES):
        raise InjectionRefused(f"type {k} not supported for {name}", unsupported=True)
    if not 0 <= i <= (n_motors if name == "motor" else 1):
        raise InjectionRefused(f"no {name} instance {i}")
    return Injection(i if name == "motor" else name, mode)
