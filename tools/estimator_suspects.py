"""Issue 13's estimator suspects, each switched alone: `python -m quadsitl.tools.estimator_suspects [--seeds 0,1,2,3,4]`.

Each variant patches one method of fc.estimator.Estimator in this process only (a measurement, not a
mode anyone flies), flies paper-case1 in-process per seed (tools/fly.py flight_metrics) and prints the
steady horizontal RMS. fc/estimator.py's docstring records what it printed.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from typing import Callable

import quadsitl.fc.estimator as est
from quadsitl.common.rotation import quat_multiply, quat_normalize, rotate_body_to_ned

_on_pose, _fuse, _on_imu, _init = est.Estimator.on_pose, est.Estimator._fuse, est.Estimator.on_imu, est.Estimator.__init__


def _a_ned(q: tuple, f_frd: tuple) -> tuple[float, float, float]:
    """R(q) f + g."""
    a = rotate_body_to_ned(q, f_frd)
    return (a[0], a[1], a[2] + est.GRAVITY_M_S2)


def fuse_at_arrival(self, r):
    """No latency compensation: the pose is fused as if sampled at the newest IMU step."""
    return _on_pose(self, r._replace(time_us=self.time_us) if self.time_us >= 0 else r)


def replay_recomputed(self, t_us, corrections, i=-1):
    """Replay with accelerations recomputed from the stored (already corrected) attitudes."""
    h = self.history
    for j, (t, q, x, _, dt, f) in enumerate(h):
        h[j] = (t, q, x, _a_ned(q, f), dt, f)
    return _fuse(self, t_us, corrections, i)


def attitude_interpolated(self, r):
    """The pose's attitude error against the stored attitude interpolated to its sample time."""
    h = self.history
    i = self._rewind(r.time_us)
    if not self.have_pose or i is None or i + 1 >= len(h) or h[i + 1][0] <= h[i][0]:
        return _on_pose(self, r)
    t0, q0, q1 = h[i][0], h[i][1], h[i + 1][1]
    s = (r.time_us - t0) / (h[i + 1][0] - t0)
    qi = quat_normalize(tuple(a + s * (b - a) for a, b in zip(q0, q1)))
    h[i] = (t0, qi) + h[i][2:]
    n = len(h)
    _on_pose(self, r)
    if len(h) == n and h[i][0] == t0:  # the stored entry gets its own attitude back, corrected the same
        w, x, y, z = qi
        h[i] = (t0, quat_normalize(quat_multiply(q0, quat_multiply((w, -x, -y, -z), h[i][1])))) + h[i][2:]


def body_bias(self, r):
    """The accelerometer bias fixed in body axes: the NED bias states turn with the attitude."""
    q_old = self.quat
    _on_imu(self, r)
    if self.quat is not q_old:
        w, x, y, z = q_old
        b_frd = rotate_body_to_ned((w, -x, -y, -z), (self.x[2], self.x[5], self.x[8]))
        self.x[2], self.x[5], self.x[8] = rotate_body_to_ned(self.quat, b_frd)


def pose_noise(scale: float) -> Callable:
    """The pose noise the steady-state gains assume, scaled."""
    def init(self, cfg):
        _init(self, dataclasses.replace(cfg, pose_pos_noise_m=cfg.pose_pos_noise_m * scale,
                                        pose_vel_noise_m_s=cfg.pose_vel_noise_m_s * scale))
    return init


VARIANTS: dict[str, tuple[dict[str, Callable], list[str]]] = {
    "baseline": ({}, []),
    "fuse at arrival": ({"on_pose": fuse_at_arrival}, []),
    "replay recomputed": ({"_fuse": replay_recomputed}, []),
    "attitude interpolated": ({"on_pose": attitude_interpolated}, []),
    "bias in body axes": ({"on_imu": body_bias}, []),
    "pose noise x0.3": ({"__init__": pose_noise(0.3)}, []),
    "pose noise x3": ({"__init__": pose_noise(3.0)}, []),
    "EST_ATT_GAIN 0.02": ({}, ["fc.params.EST_ATT_GAIN=0.02"]),
    "EST_ATT_GAIN 0.2": ({}, ["fc.params.EST_ATT_GAIN=0.2"]),
    "true state (EST_SOURCE 1)": ({}, ["fc.params.EST_SOURCE=1"]),
}


def fly_variant(name: str, scenario: str, seeds: list[int], extra: list[str] = (), timeout_s: float = 900.0) -> list[float]:
    """The steady horizontal tracking RMS (cm) of one variant, per seed (the estimator restored after);
    a flight still up after timeout_s of wall time ends there."""
    from quadsitl.tools.fly import flight_metrics

    patches, overrides = VARIANTS[name]
    for attr, fn in patches.items():
        setattr(est.Estimator, attr, fn)
    try:
        return [100.0 * flight_metrics(scenario, [*overrides, *extra], s, timeout_s)[0]["tracking_rms_m"]["horizontal"]
                for s in seeds]
    finally:
        for attr in patches:
            setattr(est.Estimator, attr, {"on_pose": _on_pose, "_fuse": _fuse, "on_imu": _on_imu, "__init__": _init}[attr])


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m quadsitl.tools.estimator_suspects", description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="0,1,2,3,4")
    p.add_argument("--scenario", default="paper-case1")
    a = p.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    for name in VARIANTS:
        cm = fly_variant(name, a.scenario, seeds)
        mean = sum(cm) / len(cm) if all(math.isfinite(c) for c in cm) else math.nan
        print(f"{name:28s} mean {mean:.3f} cm  ({' '.join(f'{c:.3f}' for c in cm)})", flush=True)


if __name__ == "__main__":
    main()
