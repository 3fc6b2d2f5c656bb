"""`quadsitl send-trajectory paper [--endpoint URL]`: stream the paper's r(t) to a flying vehicle.

The paper's "r(t) available on line": a ground-side client sends r(t) = a t^2 - b t^3 (eq. 9-12) with
its velocity and acceleration as SET_POSITION_TARGET_LOCAL_NED (type_mask 0x0800: position, velocity,
acceleration and yaw) in offboard mode, from the point the vehicle holds. It arms and takes off first
if the vehicle is on the ground, streams the start point before asking for offboard (PX4's rule),
and prints two errors: the fc's own tracking (LOCAL_POSITION_NED, its estimate, against the reference
it reports in POSITION_TARGET_LOCAL_NED at the same tick) and the end-to-end error against r(t) at the
time the position arrived here, which also holds the link latency and the setpoint's hold between
two sends (at the paper's peak 6.2 m/s, every 10 ms of lag is 6 cm).
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from quadsitl.common.mav import mavlink
from quadsitl.fc.commander import PX4_AUTO_LOITER, PX4_OFFBOARD
from quadsitl.fc.trajectory import Cubic, PAPER_T_S
from quadsitl.tools.groundclient import GroundClient, GroundClientError

TRAJECTORY_MASK = 0x0800  # use position, velocity, acceleration and yaw; ignore yaw rate
AXES = {"paper": (1.0, 0.0, 0.0), "paper_xy": (1.0, 1.0, 0.0)}
SETTLE_S = 10.0  # the error is summarised after the first 10 s, as `fly` does


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("trajectory", choices=sorted(AXES), help="paper: r(t) on north (Fig. 4); paper_xy: on north and east")
    p.add_argument("--endpoint", default="udpin:127.0.0.1:14540",
                   help="where to meet the vehicle (default udpin:127.0.0.1:14540, the bridge's MAVSDK port; "
                        "or tcp:127.0.0.1:5760)")
    p.add_argument("--rate", type=float, default=50.0, help="setpoints per second (default 50)")
    p.add_argument("--altitude", type=float, default=5.0, help="take-off altitude if on the ground [m]")
    p.add_argument("--land", action="store_true", help="land at the end")


def main(args: argparse.Namespace) -> int:
    if not 2.0 < args.rate <= 500.0:
        print("send-trajectory: --rate must be in (2, 500] Hz (PX4 needs more than 2 Hz)", file=sys.stderr)
        return 2
    try:
        client = GroundClient(args.endpoint)
    except OSError as exc:
        print(f"send-trajectory: cannot open {args.endpoint}: {exc}", file=sys.stderr)
        return 2
    try:
        return _fly(client, args)
    except GroundClientError as exc:
        print(f"send-trajectory: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3)  # stop where it is: Hold
        print("send-trajectory: interrupted; vehicle switched to Hold", file=sys.stderr)
        return 130
    finally:
        client.close()


def _fly(client: GroundClient, args: argparse.Namespace) -> int:
    client.connect()
    client.pump(1.2)
    if not client.in_air:
        print(f"send-trajectory: arming and taking off to {args.altitude:g} m", flush=True)
        client.take_off(args.altitude)
    client.wait("a position estimate", lambda: "POSITION_TARGET_LOCAL_NED" in client.latest, 10.0)
    hold = client.latest["POSITION_TARGET_LOCAL_NED"]
    start = (hold.x, hold.y, hold.z)
    axes = AXES[args.trajectory]
    profile = Cubic.paper()
    samples: list[tuple[float, float, float]] = []  # (t, north error, east error) against r(t) here
    positions: dict[int, tuple[float, float, float]] = {}  # fc time [ms] -> (t here, north, east)
    targets: dict[int, tuple[float, float]] = {}
    t0 = [math.inf]

    def record(m, stamp: float) -> None:
        t = stamp - t0[0]
        if not SETTLE_S <= t <= PAPER_T_S:
            return
        if m.get_type() == "LOCAL_POSITION_NED":
            r, _, _, _ = profile.at(t)
            samples.append((t, m.x - (start[0] + axes[0] * r), m.y - (start[1] + axes[1] * r)))
            positions[m.time_boot_ms] = (t, m.x, m.y)
        elif m.get_type() == "POSITION_TARGET_LOCAL_NED":
            targets[m.time_boot_ms] = (m.x, m.y)

    client.on_message = record
    period = 1.0 / args.rate

    def send_at(t: float) -> None:
        r, v, a, _ = profile.at(t)
        client.send(client.mav.set_position_target_local_ned_encode(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, TRAJECTORY_MASK,
            start[0] + axes[0] * r, start[1] + axes[1] * r, start[2] + axes[2] * r,
            axes[0] * v, axes[1] * v, axes[2] * v, axes[0] * a, axes[1] * a, axes[2] * a, 0.0, 0.0))

    for _ in range(int(0.5 * args.rate)):  # the stream must exist before offboard is asked for
        send_at(0.0)
        client.pump(period)
    client.require(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0, what="offboard")
    client.wait("offboard in the heartbeat", lambda: client.custom_mode == PX4_OFFBOARD, 5.0)
    print(f"send-trajectory: offboard; streaming r(t) for {PAPER_T_S:g} s at {args.rate:g} Hz from "
          f"({start[0]:.2f}, {start[1]:.2f}, {start[2]:.2f}) NED", flush=True)
    t0[0] = time.monotonic()
    sent = 0
    end = PAPER_T_S + 2.0  # and hold the end point a little
    while True:
        t = time.monotonic() - t0[0]
        if t > end:
            break
        if client.custom_mode != PX4_OFFBOARD and t > 1.0:
            raise GroundClientError(f"the vehicle left offboard at t = {t:.1f} s: {client.texts[-1:]}")
        send_at(t)
        sent += 1
        client.pump(max(0.0, t0[0] + sent * period - time.monotonic()))
    client.require(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 3, what="hold")
    client.wait("hold", lambda: client.custom_mode == PX4_AUTO_LOITER, 5.0)
    print(f"send-trajectory: sent {sent} setpoints ({sent / end:.1f} Hz)", flush=True)
    paired = [(p[1] - targets[k][0], p[2] - targets[k][1]) for k, p in positions.items() if k in targets]
    for what, e in (("fc tracking (LOCAL_POSITION_NED against POSITION_TARGET_LOCAL_NED)", paired),
                    ("end to end (LOCAL_POSITION_NED against r(t) on arrival)", [(n, e) for _, n, e in samples])):
        if e:
            err = np.hypot(*np.array(e).T)
            print(f"send-trajectory: {what}, t = {SETTLE_S:g}-{PAPER_T_S:g} s, {len(err)} samples: "
                  f"horizontal RMS {math.sqrt(float(np.mean(err ** 2))):.4f} m, max {float(err.max()):.4f} m", flush=True)
    if args.land:
        client.require(mavlink.MAV_CMD_NAV_LAND, what="land")
        client.wait("disarmed after landing", lambda: not client.armed, 90.0)
        print("send-trajectory: landed and disarmed", flush=True)
    return 0
