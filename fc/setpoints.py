"""SET_POSITION_TARGET_LOCAL_NED and SET_ATTITUDE_TARGET to offboard targets, PX4's type_mask rules. Pure.

type_mask bits set mean "ignore": 1, 2, 4 position x y z; 8, 16, 32 velocity; 64, 128, 256
acceleration; 512 force (refused: PX4 ignores thrust setpoints here too); 1024 yaw; 2048 yaw rate.
MAVSDK sends 0x09F8 (position + yaw) and 0x09C7 (velocity + yaw). Frames: LOCAL_NED, and BODY_NED /
BODY_OFFSET_NED for velocities in the heading frame (forward, right, down): a velocity alone is kept in
that frame, so that it turns with the heading (with a yaw rate: a circle); with an acceleration it is
turned into NED at the heading it arrives at. A used field that is not
finite, or lies outside the envelope below, refuses the whole setpoint with the reason.
"""

from __future__ import annotations

import math

from quadsitl.fc.commander import OffboardTarget
from quadsitl.fc.flight import AttitudeTarget

FRAME_LOCAL_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED = 1, 8, 9
IGNORE_POS, IGNORE_VEL, IGNORE_ACC = 0x007, 0x038, 0x1C0
FORCE, IGNORE_YAW, IGNORE_YAW_RATE = 0x200, 0x400, 0x800

MAX_RANGE_M = 10_000.0  # horizontal distance from home
MAX_HEIGHT_M = 1_000.0
MAX_DEPTH_M = 1.0  # below home: into the ground, not further
MAX_SPEED_M_S = 30.0
MAX_ACCEL_M_S2 = 20.0
MAX_YAW_RATE_RAD_S = 2.0 * math.pi


def _triplet(values, what: str) -> tuple[float, float, float]:
    v = tuple(float(x) for x in values)
    if not all(math.isfinite(x) for x in v):
        raise ValueError(f"{what} not finite: {v}")
    return v  # type: ignore[return-value]


def offboard_target(type_mask: int, frame: int, pos, vel, acc, yaw: float, yaw_rate: float,
                    heading_rad: float) -> OffboardTarget:
    """The target a SET_POSITION_TARGET_LOCAL_NED asks for, or ValueError saying why it is refused."""
    if frame not in (FRAME_LOCAL_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED):
        raise ValueError(f"frame {frame} not supported (LOCAL_NED, BODY_NED, BODY_OFFSET_NED)")
    if type_mask & FORCE:
        raise ValueError("force setpoints not supported")
    p = v = a = None
    heading_frame = False
    if type_mask & IGNORE_POS not in (0, IGNORE_POS) or type_mask & IGNORE_VEL not in (0, IGNORE_VEL) \
            or type_mask & IGNORE_ACC not in (0, IGNORE_ACC):
        raise ValueError(f"type_mask 0x{type_mask:04x}: partial axes not supported")
    if not type_mask & IGNORE_POS:
        if frame != FRAME_LOCAL_NED:
            raise ValueError("positions only in LOCAL_NED")
        p = _triplet(pos, "position")
        if math.hypot(p[0], p[1]) > MAX_RANGE_M or -p[2] > MAX_HEIGHT_M or p[2] > MAX_DEPTH_M:
            raise ValueError(f"position {p} out of range")
    if not type_mask & IGNORE_VEL:
        v = _triplet(vel, "velocity")
        if math.sqrt(sum(x * x for x in v)) > MAX_SPEED_M_S:
            raise ValueError(f"velocity {v} above {MAX_SPEED_M_S:g} m/s")
        if frame != FRAME_LOCAL_NED and (p is not None or not type_mask & IGNORE_ACC):  # heading frame -> NED
            c, s = math.cos(heading_rad), math.sin(heading_rad)
            v = (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])
        elif frame != FRAME_LOCAL_NED:
            heading_frame = True  # a velocity alone stays in the heading frame: it turns with the yaw (a circle)
    if not type_mask & IGNORE_ACC:
        a = _triplet(acc, "acceleration")
        if math.sqrt(sum(x * x for x in a)) > MAX_ACCEL_M_S2:
            raise ValueError(f"acceleration {a} above {MAX_ACCEL_M_S2:g} m/s^2")
        if p is None and v is None:
            raise ValueError("acceleration-only setpoints not supported")
    if p is None and v is None:
        raise ValueError(f"type_mask 0x{type_mask:04x} sets neither position nor velocity")
    y = yr = None
    if not type_mask & IGNORE_YAW:
        if not math.isfinite(yaw):
            raise ValueError("yaw not finite")
        y = math.remainder(float(yaw), math.tau)
    elif not type_mask & IGNORE_YAW_RATE:
        if not math.isfinite(yaw_rate) or abs(yaw_rate) > MAX_YAW_RATE_RAD_S:
            raise ValueError(f"yaw rate {yaw_rate} not finite or above 2 pi rad/s")
        yr = float(yaw_rate)
    return OffboardTarget(p, v, a, y, yr, heading_frame)


# SET_ATTITUDE_TARGET type_mask: bits set mean "ignore"
IGNORE_ROLL_RATE, IGNORE_PITCH_RATE, IGNORE_YAW_RATE_ATT, IGNORE_THRUST, IGNORE_ATTITUDE = 1, 2, 4, 64, 128
THRUST_BODY = 32  # thrust_body set (PX4: 3-D thrust): refused, collective only
MAX_BODY_RATE_RAD_S = 4.0 * math.pi


def attitude_target(type_mask: int, q, rates, thrust: float) -> AttitudeTarget:
    """The target a SET_ATTITUDE_TARGET asks for, or ValueError saying why it is refused (PX4's rules: an
    attitude, or all three body rates, and a collective thrust 0..1; rates given with an attitude are its
    feed-forward)."""
    if type_mask & IGNORE_THRUST:
        raise ValueError("thrust ignored: an attitude setpoint needs a thrust")
    if type_mask & THRUST_BODY:
        raise ValueError("3-D body thrust not supported (collective only)")
    if not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
        raise ValueError(f"thrust {thrust!r} outside 0..1")
    quat = None
    if not type_mask & IGNORE_ATTITUDE:
        quat = tuple(float(c) for c in q)
        if not (all(math.isfinite(c) for c in quat) and abs(math.sqrt(sum(c * c for c in quat)) - 1.0) <= 0.01):
            raise ValueError(f"attitude {quat} is not a unit quaternion")
        n = math.sqrt(sum(c * c for c in quat))
        quat = tuple(c / n for c in quat)
    out = []
    for bit, value in zip((IGNORE_ROLL_RATE, IGNORE_PITCH_RATE, IGNORE_YAW_RATE_ATT), rates):
        if type_mask & bit:
            out.append(None)
            continue
        if not (math.isfinite(value) and abs(value) <= MAX_BODY_RATE_RAD_S):
            raise ValueError(f"body rate {value!r} not finite or above 4 pi rad/s")
        out.append(float(value))
    if quat is None and None in out:
        raise ValueError(f"type_mask 0x{type_mask:02x}: neither an attitude nor all three body rates")
    return AttitudeTarget(quat, tuple(out), float(thrust))  # type: ignore[arg-type]
