"""`quadsitl bench moves`: how far the vehicle lags behind the fc's own shaped moves at PX4's default limits.

Flown in lockstep in one process (tools/inprocess.py: paper-case1's vehicle, sensors and disturbance, the
fc's estimator), commanded as a ground station would: DO_REPOSITION steps (MPC_JERK_AUTO), offboard
position steps and velocity changes (MPC_JERK_MAX). The lag is the largest distance between the true
position and the reference while the move runs and 2 s after; velocity changes also print how far the
true speed is from the commanded one once the change has run. Deterministic for a seed: not a speed figure.
"""

from __future__ import annotations

import math
from typing import Callable

from quadsitl.common.mav import mavlink as M
from quadsitl.tools.inprocess import NAN7, Station

SETTLE_S = 2.0
VEL_MASK = 0x0DC7  # SET_POSITION_TARGET_LOCAL_NED: velocity only (and yaw)
POS_MASK = 0x0DF8  # position only (and yaw)


def _track(st: Station, seconds: float, until_still: bool = True) -> tuple[float, float]:
    """Fly on for the move (while the reference moves, at most `seconds`) and SETTLE_S more; the largest
    distance truth - reference, and the duration of the move."""
    worst, t0 = 0.0, st.t
    moving_until = t0
    for _ in range(round(seconds * 250)):
        st.run(1 / 250)
        ref = st.commander.ref
        worst = max(worst, math.dist(ref.pos, st.truth[:3]))
        if any(abs(v) > 1e-6 for v in (*ref.vel, *ref.acc)):
            moving_until = st.t
        elif until_still and st.t - moving_until > SETTLE_S and st.t - t0 > 0.5:
            break
    return worst, moving_until - t0


def _body_circle(st: Station, echo: Callable[[str], None]) -> dict[str, float]:
    """MAVSDK's body-velocity circle: 5 m/s forward while turning at 30 deg/s, streamed at 20 Hz in BODY_NED
    (each setpoint turned into NED at the heading it meets). A circle of radius v / w = 9.55 m when flown."""
    speed, rate = 5.0, math.radians(30.0)
    st.stream = (M.MAV_FRAME_BODY_NED, VEL_MASK & ~0x800 | 0x400, 0, 0, 0, speed, 0, 0, 0, 0, 0, 0.0, rate)
    st.run(10.0)  # up to speed and turning
    pts, speeds = [], []
    for _ in range(round(2 * math.pi / rate * 25)):  # one turn, at 25 Hz
        st.run(0.04)
        pts.append(st.truth[:2])
        speeds.append(math.hypot(*st.truth[3:5]))
    cn = sum(p[0] for p in pts) / len(pts)
    ce = sum(p[1] for p in pts) / len(pts)
    radii = [math.hypot(p[0] - cn, p[1] - ce) for p in pts]
    want = speed / rate
    r_mean = sum(radii) / len(radii)
    echo(f"body-velocity circle {speed:g} m/s, 30 deg/s: radius {r_mean:.2f} m (flown at that rate: {want:.2f} m), "
         f"radius spread {max(radii) - min(radii):.2f} m, speed {min(speeds):.2f}..{max(speeds):.2f} m/s")
    st.stream = (M.MAV_FRAME_LOCAL_NED, VEL_MASK, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0.0, 0.0)
    st.run(5.0)
    return {"circle radius error": abs(r_mean - want), "circle speed error": max(abs(s - speed) for s in speeds)}


def bench_moves(seed: int = 3, echo: Callable[[str], None] = print) -> dict[str, float]:
    """Fly the moves; print one line each; the lags by name [m]."""
    st = Station(seed=seed)
    p = st.commander.params
    echo(f"limits: MPC_XY_VEL_MAX {p['MPC_XY_VEL_MAX']:g} m/s, MPC_ACC_HOR {p['MPC_ACC_HOR']:g} m/s^2, "
         f"MPC_JERK_AUTO {p['MPC_JERK_AUTO']:g} m/s^3, MPC_JERK_MAX {p['MPC_JERK_MAX']:g} m/s^3, "
         f"MPC_Z_VEL_MAX_UP {p['MPC_Z_VEL_MAX_UP']:g} m/s, MPC_ACC_UP_MAX {p['MPC_ACC_UP_MAX']:g} m/s^2")
    out: dict[str, float] = {}
    st.run(1.0)
    st.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    st.command(M.MAV_CMD_NAV_TAKEOFF, *NAN7)
    lag, took = _track(st, 20.0)
    out["takeoff"] = lag
    echo(f"take-off to {p['MIS_TAKEOFF_ALT']:g} m: lag {lag * 100:.1f} cm (move {took:.1f} s)")
    home = st.flight.fc.fc.home

    def goto(north: float, east: float, down: float, name: str) -> None:
        lat, lon, alt = home.to_geodetic(north, east, down)
        st.send(st.mav.command_int_encode(1, 1, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_REPOSITION, 0, 1, -1, 1, 0,
                                          math.nan, round(lat * 1e7), round(lon * 1e7), alt))
        lag, took = _track(st, 60.0)
        out[name] = lag
        echo(f"{name}: lag {lag * 100:.1f} cm (move {took:.1f} s)")

    goto(10.0, 0.0, -2.5, "goto 10 m step")
    goto(10.0, 50.0, -2.5, "goto 50 m step (cruise)")
    goto(0.0, 0.0, -8.0, "goto 50 m back and 5.5 m up")
    here = st.commander.ref.pos
    st.start_offboard((M.MAV_FRAME_LOCAL_NED, POS_MASK, *here, 0, 0, 0, 0, 0, 0, 0.0, 0.0))
    st.stream = (M.MAV_FRAME_LOCAL_NED, POS_MASK, here[0] + 10.0, here[1], here[2], 0, 0, 0, 0, 0, 0, 0.0, 0.0)
    lag, took = _track(st, 20.0)
    out["offboard 10 m position step"] = lag
    echo(f"offboard 10 m position step: lag {lag * 100:.1f} cm (move {took:.1f} s)")
    for vel in ((2.0, 0.0, 0.0), (-2.0, 0.0, 0.0), (0.0, 3.0, -1.0), (3.0, -3.0, 0.0), (0.0, 0.0, 0.0)):
        st.stream = (M.MAV_FRAME_LOCAL_NED, VEL_MASK, 0, 0, 0, *vel, 0, 0, 0, 0.0, 0.0)
        lag, _ = _track(st, 6.0, until_still=False)
        speed = math.sqrt(sum(v * v for v in vel))
        miss = math.dist(st.truth[3:6], vel)
        name = f"velocity to ({vel[0]:g}, {vel[1]:g}, {vel[2]:g}) m/s"
        out[name] = lag
        rel = f", {100 * miss / speed:.1f}% of the speed" if speed > 0 else ""
        echo(f"{name}: lag {lag * 100:.1f} cm, velocity error after 6 s {miss * 100:.1f} cm/s{rel}")
    out.update(_body_circle(st, echo))
    worst = max(v for k, v in out.items() if k.startswith(("take", "goto", "offboard", "velocity")))
    echo(f"largest lag behind the profile: {worst * 100:.1f} cm")
    return out
