"""Foxglove's well-known schemas beside the MAVLink channels, so the 3D, Map and Plot panels show a run as it is.

Made from what the recorder already reads (tools/recorder.py) with the Foxglove SDK's typed messages
(`foxglove.messages`, protobuf-encoded, their schemas from the SDK):

- `/tf` foxglove.FrameTransform: world -> vehicle (ground truth, /plant/truth) and world -> vehicle_estimate
  (the fc's estimate, /fc/internals), 50 Hz;
- `/reference` foxglove.PoseInFrame: the reference position in world, 50 Hz;
- `/vehicle/location` foxglove.LocationFix: the true position as latitude, longitude and altitude (from the
  simulator's HIL_STATE_QUATERNION), 10 Hz;
- `/planned_path` foxglove.SceneUpdate: the reference's path as one line, written when the run is finished.

Frames: quadsitl works in NED / FRD; Foxglove's 3D panel expects z up, so `world` is ENU (x east, y north,
z up) and the vehicle frames are FLU. tools/foxglove-layout.json is a layout (3D following the vehicle, the
map, plots of tracking error, sliding variable and rotor controls) that opens on any run's MCAP.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

from quadsitl.common.rotation import quat_from_euler, quat_multiply

WORLD = "world"
NAN = math.nan  # a field the capture lacks (an older or partial one): that message is left out
SQRT_HALF = math.sqrt(0.5)
TF_PERIOD_US = 20_000  # 50 Hz
FIX_PERIOD_US = 100_000  # 10 Hz
PATH_EVERY_US = 100_000  # one path point per 0.1 s of reference


class Out(NamedTuple):
    """One Foxglove message to write: topic, schema name, schema (protobuf FileDescriptorSet), data, time."""

    topic: str
    schema_name: str
    schema: bytes
    data: bytes
    time_us: int


def enu_of_ned(p: tuple[float, float, float]) -> tuple[float, float, float]:
    return (p[1], p[0], -p[2])


Q_ENU_NED = (0.0, SQRT_HALF, SQRT_HALF, 0.0)  # NED axes in ENU: a rotation by pi about (1, 1, 0)/sqrt(2)
Q_FRD_FLU = (0.0, 1.0, 0.0, 0.0)  # pi about x


def flu_to_enu(q_frd_to_ned: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """The attitude quaternion [w, x, y, z] of a body FLU frame in ENU, from the FRD -> NED one."""
    return quat_multiply(quat_multiply(Q_ENU_NED, q_frd_to_ned), Q_FRD_FLU)


class FoxgloveView:
    """Turns truth, internals and simulator messages into Foxglove messages, decimated; `emit(Out)` writes one."""

    def __init__(self, emit: Callable[[Out], None]) -> None:
        import foxglove.messages as fm  # the SDK: typed messages and their schemas

        self.fm = fm
        self.emit = emit
        self._schemas = {}
        self._last: dict[str, int] = {}
        self.path: list[tuple[float, float, float]] = []
        self._path_t: int | None = None
        self._last_path_us = -(10**12)

    def _schema(self, cls) -> tuple[str, bytes]:
        s = self._schemas.get(cls)
        if s is None:
            sch = cls.get_schema()
            s = self._schemas[cls] = (sch.name, bytes(sch.data))
        return s

    def _out(self, topic: str, msg, t_us: int) -> None:
        name, schema = self._schema(type(msg))
        self.emit(Out(topic, name, schema, bytes(msg.encode()), t_us))

    def _due(self, key: str, t_us: int, period_us: int) -> bool:
        last = self._last.get(key)
        if last is not None and 0 <= t_us - last < period_us:
            return False
        self._last[key] = t_us
        return True

    def _stamp(self, t_us: int):
        return self.fm.Timestamp(sec=t_us // 1_000_000, nsec=(t_us % 1_000_000) * 1000)

    def _transform(self, child: str, p_ned, q_frd_ned, t_us: int) -> None:
        fm = self.fm
        x, y, z = enu_of_ned(p_ned)
        w, qx, qy, qz = flu_to_enu(q_frd_ned)
        self._out("/tf", fm.FrameTransform(timestamp=self._stamp(t_us), parent_frame_id=WORLD, child_frame_id=child,
                                           translation=fm.Vector3(x=x, y=y, z=z),
                                           rotation=fm.Quaternion(x=qx, y=qy, z=qz, w=w)), t_us)

    def truth(self, fields: tuple[str, ...], values: tuple[float, ...], t_us: int) -> None:
        """A /plant/truth sample (plant/server.py TRUTH_FIELDS)."""
        if not self._due("truth", t_us, TF_PERIOD_US):
            return
        g = dict(zip(fields, values)).get
        p, q = (g("p_n", NAN), g("p_e", NAN), g("p_d", NAN)), (g("q_w", NAN), g("q_x", NAN), g("q_y", NAN), g("q_z", NAN))
        if all(math.isfinite(c) for c in (*p, *q)):
            self._transform("vehicle", p, q, t_us)

    def internals(self, fields: tuple[str, ...], values: tuple[float, ...], t_us: int) -> None:
        """An /fc/internals sample (fc/core.py INTERNAL_FIELDS): the estimate and the reference."""
        g = dict(zip(fields, values)).get
        ref = (g("ref_n", NAN), g("ref_e", NAN), g("ref_d", NAN))
        if all(math.isfinite(c) for c in ref) and t_us - self._last_path_us >= PATH_EVERY_US:
            self._last_path_us = t_us
            self.path.append(ref)
            if self._path_t is None:
                self._path_t = t_us
        if not self._due("internals", t_us, TF_PERIOD_US):
            return
        fm = self.fm
        est = (g("est_n", NAN), g("est_e", NAN), g("est_d", NAN))
        att = (g("roll", NAN), g("pitch", NAN), g("yaw", NAN))
        if all(math.isfinite(c) for c in (*est, *att)):
            self._transform("vehicle_estimate", est, quat_from_euler(*att), t_us)
        if all(math.isfinite(c) for c in ref):
            x, y, z = enu_of_ned(ref)
            self._out("/reference", fm.PoseInFrame(
                timestamp=self._stamp(t_us), frame_id=WORLD,
                pose=fm.Pose(position=fm.Vector3(x=x, y=y, z=z), orientation=fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))),
                t_us)

    def state_message(self, msg, t_us: int) -> None:
        """A HIL_STATE_QUATERNION from the simulator: where the vehicle truly is on the globe."""
        if not self._due("fix", t_us, FIX_PERIOD_US):
            return
        lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3  # ints on the wire: always finite
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)) or (lat == 0.0 and lon == 0.0):
            return
        fm = self.fm
        self._out("/vehicle/location", fm.LocationFix(
            timestamp=self._stamp(t_us), frame_id="vehicle", latitude=lat, longitude=lon, altitude=alt,
            position_covariance_type=fm.LocationFixPositionCovarianceType.Unknown), t_us)

    def finish(self) -> None:
        """The planned path (the reference seen over the run) as one line in world."""
        if len(self.path) < 2 or self._path_t is None:
            return
        fm = self.fm
        points = [fm.Point3(x=x, y=y, z=z) for x, y, z in (enu_of_ned(p) for p in self.path)]
        line = fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip,
                                pose=fm.Pose(position=fm.Vector3(x=0.0, y=0.0, z=0.0),
                                             orientation=fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
                                thickness=2.0, scale_invariant=True, points=points,
                                color=fm.Color(r=0.2, g=0.6, b=1.0, a=1.0))
        entity = fm.SceneEntity(timestamp=self._stamp(self._path_t), frame_id=WORLD, id="planned_path",
                                lines=[line], frame_locked=True)
        self._out("/planned_path", fm.SceneUpdate(entities=[entity]), self._path_t)
