"""Offboard: a ground program's position, velocity or attitude setpoints, shaped and flown (PX4's rules)."""

from __future__ import annotations

import math
from typing import NamedTuple

from quadsitl.fc.flight import AttitudeTarget, heading_of
from quadsitl.fc.moves import TurningRamp, move_to, ramp
from quadsitl.fc.navigator.base import IN_AIR_HEIGHT_M
from quadsitl.fc.trajectory import Reference, hold

LIFTOFF_REF_M = 0.1  # offboard: a reference this far above the ground lifts the vehicle off


class OffboardTarget(NamedTuple):
    """One SET_POSITION_TARGET_LOCAL_NED in NED, with None for what its type_mask ignores."""

    pos: tuple[float, float, float] | None
    vel: tuple[float, float, float] | None
    acc: tuple[float, float, float] | None
    yaw_rad: float | None
    yaw_rate_rad_s: float | None
    heading_frame: bool = False  # vel is (forward, right, down) in the heading frame: it turns with the yaw


class OffboardMode:
    """Offboard: the latest setpoint, its timeout, and the reference it becomes."""

    def offboard_setpoint(self, t: float, target: OffboardTarget | AttitudeTarget) -> None:
        """A new offboard setpoint (already validated and in NED): a position/velocity target for the SMC, or an
        attitude or rates with thrust (SET_ATTITUDE_TARGET) that bypasses it. The newest kind is flown."""
        self.offboard = target
        self.offboard_at = t

    def _offboard_streaming(self, t: float) -> bool:
        """PX4's entry rule as its commander applies it: a setpoint newer than COM_OF_LOSS_T.

        (PX4's docs ask for a stream faster than 2 Hz; MAVSDK sends one setpoint and then starts
        offboard at once, and PX4 accepts that, so the check is the timeout, as in PX4.)
        """
        return self.offboard is not None and self._offboard_alive(t)

    def _offboard_alive(self, t: float) -> bool:
        if self.offboard_at is None:
            return False
        return t - self.offboard_at <= max(self.params["COM_OF_LOSS_T"], 0.05)

    def _offboard_ref(self, t: float) -> Reference:
        """The SMC's r, r', r'' from the latest offboard setpoint (PX4's type_mask semantics)."""
        sp = self.offboard
        dt = min(max(t - (self._offboard_t if self._offboard_t is not None else t), 0.0), 0.1)
        self._offboard_t = t
        if isinstance(sp, AttitudeTarget):  # the reference follows the vehicle: any stop starts from where it is
            self.offboard_move = self.offboard_goal = None
            est = self.est
            self.yaw = heading_of(est)
            ref = Reference(est.position_ned, est.velocity_ned, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            if self.landed and est.position_ned[2] < self.ground_ned[2] - IN_AIR_HEIGHT_M:
                self._lift_off()
            return ref
        if sp.yaw_rad is not None:
            self.yaw = sp.yaw_rad
        elif sp.yaw_rate_rad_s is not None:
            self.yaw = math.remainder(self.yaw + sp.yaw_rate_rad_s * dt, math.tau)
        prev = self.ref
        if sp.pos is not None and sp.vel is not None:  # a trajectory point: r and r' (and r'') as given
            self.offboard_move = None
            ref = Reference(sp.pos, sp.vel, sp.acc or (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        elif sp.pos is not None or sp.vel is not None:  # a position step, or a velocity change, shaped
            goal = ("pos", sp.pos) if sp.pos is not None else ("vel", sp.vel, sp.heading_frame, sp.yaw_rad, sp.yaw_rate_rad_s)
            if self.offboard_goal != goal or self.offboard_move is None:  # planned from where the reference is
                self.offboard_goal = goal
                lim = self._limits("MPC_JERK_MAX")
                if sp.pos is not None:
                    self.offboard_move = move_to(prev, sp.pos, t, lim)
                elif sp.heading_frame:  # turning with the yaw reference: one plan follows the circle it asks
                    rate = sp.yaw_rate_rad_s if sp.yaw_rad is None and sp.yaw_rate_rad_s is not None else 0.0
                    self.offboard_move = TurningRamp(prev, sp.vel, self.yaw, rate, t, lim)
                else:
                    self.offboard_move = ramp(prev, sp.vel, t, lim)
            ref = self.offboard_move.at(t)
        else:
            ref = hold(prev.pos)
        if self.landed and (ref.pos[2] < self.ground_ned[2] - LIFTOFF_REF_M
                            or self.est.position_ned[2] < self.ground_ned[2] - IN_AIR_HEIGHT_M):
            self._lift_off()  # the setpoint lifts the vehicle off
        return ref
