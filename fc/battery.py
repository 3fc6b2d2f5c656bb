"""A simulated battery, drained by the power the rotors draw, with PX4's warning levels (pure).

The plant's protocol carries no battery, so the fc simulates one, as PX4's SITL does (its battery
simulator). Power: each rotor's shaft power is its reaction torque times its speed, k_m w^3 (w from the
control, w = u w_max, as the plant maps it), divided by BAT_SIM_EFF (motor and ESC efficiency), plus
BAT_SIM_IDLE_W for the electronics. The pack is BAT1_N_CELLS cells of BAT1_CAPACITY mAh; its open-circuit
voltage is linear in the state of charge between BAT1_V_EMPTY and BAT1_V_CHARGED per cell (PX4's
voltage-based estimate, inverted) and sags by I R under load (BAT1_R_INTERNAL). SIM_BAT_DRAIN > 0 instead
drains the full capacity linearly in that many seconds while armed, down to SIM_BAT_MIN_PCT (PX4's
simulator parameters, for tests of the failsafes). Levels follow PX4's thresholds on the remaining charge:
BAT_LOW_THR, BAT_CRIT_THR, BAT_EMERGEN_THR; fc/commander.py acts on them (COM_LOW_BAT_ACT).
"""

from __future__ import annotations

from typing import NamedTuple

from quadsitl.common.native import optional_extension, wanted
from quadsitl.common.vehicle import Vehicle
from quadsitl.fc.params import ParameterStore

_control = optional_extension("quadsitl.fc._control")  # Battery.step's drain in C (fc/_control.c, the same numbers)

OK, LOW, CRITICAL, EMERGENCY = 0, 1, 2, 3  # MAV_BATTERY_CHARGE_STATE is these + 1
LEVEL_NAMES = ("ok", "low", "critical", "emergency")


class BatteryState(NamedTuple):
    remaining: float  # state of charge, 0..1
    voltage_v: float  # pack voltage under the present load
    current_a: float
    consumed_mah: float
    energy_j: float
    level: int  # OK, LOW, CRITICAL, EMERGENCY
    cells: int
    time_remaining_s: float = 0.0  # to empty at the present current (0: not draining)


if _control is not None:
    _control.set_type("BatteryState", BatteryState)


class Battery:
    """State of charge from the rotors' power, integrated per control tick."""

    def __init__(self, params, vehicle: Vehicle) -> None:
        self.params = params
        # the store's own dict, read afresh every step (PARAM_SET changes it in place); a plain mapping as is
        self._values = params.values if isinstance(params, ParameterStore) else params
        self.km = vehicle.torque_coefficient_nm_per_rad2_s2
        self.w_max = vehicle.max_rotor_speed_rad_s
        self.consumed_mah = 0.0
        self.energy_j = 0.0
        self.current_a = 0.0
        self.last_us = -1
        self.state = self._state(0.0)
        self.use_c = wanted(_control)  # False: the Python reference below

    def step(self, t_us: int, controls: list[float], armed: bool) -> BatteryState:
        """Drain for the time since the last step at the present controls; the new state."""
        if self.use_c:  # None: the Python answers (the linear drain, an odd parameter, a value not finite)
            out = _control.battery_step(self._values, self.km, self.w_max, self.consumed_mah, self.energy_j,
                                        self.current_a, self.last_us, t_us, controls, armed)
            if out is not None:
                self.last_us = t_us
                self.consumed_mah, self.energy_j, self.current_a, self.state = out
                return self.state
        return self.step_python(t_us, controls, armed)

    def step_python(self, t_us: int, controls: list[float], armed: bool) -> BatteryState:
        """The reference step (fc/_control.c's battery_step does the same arithmetic in the same order)."""
        dt = 0.0 if self.last_us < 0 else max(0.0, (t_us - self.last_us) * 1e-6)
        self.last_us = t_us
        p = self._values
        cap_mah = p["BAT1_CAPACITY"]
        drain_s = p["SIM_BAT_DRAIN"]
        if drain_s > 0.0:  # PX4's simulator: a linear drain while armed, never below SIM_BAT_MIN_PCT
            floor = p["SIM_BAT_MIN_PCT"] / 100.0
            if armed and 1.0 - self.consumed_mah / cap_mah > floor:
                self.consumed_mah = min(cap_mah * (1.0 - floor), self.consumed_mah + cap_mah * dt / drain_s)
            self.current_a = cap_mah * 3.6 / drain_s if armed else 0.0
            self.state = self._state(self.current_a)
            return self.state
        power_w = p["BAT_SIM_IDLE_W"]
        if armed:
            k = self.km * self.w_max ** 3 / p["BAT_SIM_EFF"]
            cubes = 0.0  # sum of clamp(u, 0, 1)^3, in order (as sum() adds floats on Python 3.11)
            for u in controls:
                u = u if u < 1.0 else 1.0  # min(1.0, u)
                u = u if u > 0.0 else 0.0  # max(0.0, u)
                cubes += u ** 3
            power_w += k * cubes
        volts = self._open_circuit_v() - self.current_a * p["BAT1_R_INTERNAL"]
        volts = 1.0 if volts < 1.0 else volts  # max(volts, 1.0), NaN kept
        self.current_a = power_w / volts
        consumed = self.consumed_mah + self.current_a * dt / 3.6
        self.consumed_mah = consumed if consumed < cap_mah else cap_mah  # min(cap_mah, consumed)
        self.energy_j += power_w * dt
        self.state = self._state(self.current_a)
        return self.state

    def _open_circuit_v(self) -> float:
        p = self._values
        soc = max(0.0, 1.0 - self.consumed_mah / p["BAT1_CAPACITY"])
        empty, full = p["BAT1_V_EMPTY"], p["BAT1_V_CHARGED"]
        return p["BAT1_N_CELLS"] * (empty + (full - empty) * soc)

    def _state(self, current_a: float) -> BatteryState:
        p = self._values
        cap_mah = p["BAT1_CAPACITY"]
        remaining = 1.0 - self.consumed_mah / cap_mah
        remaining = remaining if remaining > 0.0 else 0.0  # max(0.0, remaining); it is also the charge
        level = OK
        if remaining <= p["BAT_EMERGEN_THR"]:
            level = EMERGENCY
        elif remaining <= p["BAT_CRIT_THR"]:
            level = CRITICAL
        elif remaining <= p["BAT_LOW_THR"]:
            level = LOW
        empty = p["BAT1_V_EMPTY"]  # _open_circuit_v() at this charge
        volts = p["BAT1_N_CELLS"] * (empty + (p["BAT1_V_CHARGED"] - empty) * remaining) - current_a * p["BAT1_R_INTERNAL"]
        volts = 0.0 if volts < 0.0 else volts  # max(volts, 0.0), NaN kept
        # at the present current, to empty (0: not draining)
        left_s = (cap_mah - self.consumed_mah) * 3.6 / current_a if current_a > 0.0 else 0.0
        return tuple.__new__(BatteryState, (remaining, volts, current_a, self.consumed_mah, self.energy_j, level,
                                            int(p["BAT1_N_CELLS"]), left_s))  # BatteryState(...), one frame less
