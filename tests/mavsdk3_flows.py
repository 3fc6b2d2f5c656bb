"""PX4 users' MAVSDK-Python 3.x flows against `quadsitl up`, run by the venv tests/mavsdk3_env.py makes.

Run as `python mavsdk3_flows.py UDP_PORT GRPC_PORT FLOW...`; prints one JSON object per flow with what it
saw (the pytest side, tests/test_mavsdk_python.py, judges it). This file imports only the standard library
and mavsdk 3.x (the gRPC API, `from mavsdk import System`), so it runs outside the project's environment.
"""

from __future__ import annotations

import asyncio
import json
import math
import sys
import time


async def wait_for(what: str, predicate, timeout_s: float):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = await predicate()
        if value:
            return value
        await asyncio.sleep(0.1)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")


async def first(stream):
    async for value in stream:
        return value


async def flow_info(drone) -> dict:
    v = await drone.info.get_version()
    ident = await drone.info.get_identification()
    return {"flight_sw": [v.flight_sw_major, v.flight_sw_minor, v.flight_sw_patch],
            "flight_sw_version_type": str(v.flight_sw_version_type), "hardware_uid": ident.hardware_uid}


async def flow_params(drone) -> dict:
    before = await drone.param.get_param_float("MPC_XY_VEL_MAX")
    await drone.param.set_param_float("MPC_XY_VEL_MAX", 4.0)
    after = await drone.param.get_param_float("MPC_XY_VEL_MAX")
    await drone.param.set_param_float("MPC_XY_VEL_MAX", before)
    refused = ""
    try:
        await drone.param.set_param_float("MPC_XY_VEL_MAX", 1e6)
    except Exception as exc:  # ParamError: the value is out of range
        refused = type(exc).__name__ + ": " + str(exc)[:120]
    everything = await drone.param.get_all_params()
    return {"before": before, "after": after, "refused": refused,
            "count": len(everything.float_params) + len(everything.int_params)}


async def flow_telemetry(drone) -> dict:
    await drone.telemetry.set_rate_imu(50.0)
    imu = await first(drone.telemetry.imu())
    battery = await first(drone.telemetry.battery())
    health = await first(drone.telemetry.health())
    return {"accel_frd": [imu.acceleration_frd.forward_m_s2, imu.acceleration_frd.right_m_s2,
                          imu.acceleration_frd.down_m_s2],
            "battery_remaining_percent": battery.remaining_percent, "battery_voltage_v": battery.voltage_v,
            "global_ok": health.is_global_position_ok, "home_ok": health.is_home_position_ok,
            "armable": health.is_armable}


async def _ready(drone) -> None:
    async def ok():
        h = await first(drone.telemetry.health())
        return h.is_global_position_ok and h.is_home_position_ok and h.is_armable

    await wait_for("health ok and armable", ok, 30.0)


async def _take_off(drone, altitude_m: float) -> None:
    await drone.action.set_takeoff_altitude(altitude_m)
    await drone.action.arm()
    await drone.action.takeoff()

    async def up():
        return abs((await first(drone.telemetry.position())).relative_altitude_m - altitude_m) < 0.3

    await wait_for(f"{altitude_m:g} m up", up, 30.0)


async def flow_mission(drone) -> dict:
    from mavsdk.mission import MissionItem, MissionPlan

    await _ready(drone)
    await drone.param.set_param_float("RTL_RETURN_ALT", 5.0)  # PX4's 60 m default: a long climb for a test
    home = await first(drone.telemetry.home())
    lat0, lon0 = home.latitude_deg, home.longitude_deg
    north = 10.0 / 111_111.0  # 10 m in degrees of latitude

    def item(dlat: float, dlon: float, speed: float, loiter: float = math.nan) -> MissionItem:
        return MissionItem(lat0 + dlat, lon0 + dlon, 3.0, speed, math.isnan(loiter), math.nan, math.nan,
                           MissionItem.CameraAction.NONE, loiter, math.nan, 1.0, math.nan, math.nan,
                           MissionItem.VehicleAction.NONE)

    plan = MissionPlan([item(north, 0.0, 2.0), item(north, north * 0.5, 1.0, 2.0), item(0.0, 0.0, 2.0)])
    await drone.mission.set_return_to_launch_after_mission(True)
    await drone.mission.upload_mission(plan)
    back = await drone.mission.download_mission()
    await drone.action.arm()
    await drone.mission.start_mission()
    progress, speeds = [[0, len(plan.mission_items)]], []  # speeds: (the item flown to, horizontal speed)
    end = time.monotonic() + 120.0

    async def watch_speed():
        async for pv in drone.telemetry.position_velocity_ned():
            speeds.append((progress[-1][0], math.hypot(pv.velocity.north_m_s, pv.velocity.east_m_s)))

    speed_task = asyncio.ensure_future(watch_speed())
    try:
        async for p in drone.mission.mission_progress():
            progress.append([p.current, p.total])
            if p.current == p.total or time.monotonic() > end:
                break
    finally:
        speed_task.cancel()

    async def landed():
        return not await first(drone.telemetry.in_air())

    await wait_for("landed after the mission's return", landed, 90.0)
    finished = await drone.mission.is_mission_finished()
    return {"uploaded": len(plan.mission_items), "downloaded": len(back.mission_items),
            "download_speeds": [i.speed_m_s for i in back.mission_items],
            "progress": progress[1:], "finished": finished,
            "max_speed_per_leg": [max((v for i, v in speeds if i == leg), default=None) for leg in range(3)]}


async def flow_goto_rtl(drone) -> dict:
    await _ready(drone)
    await drone.param.set_param_float("RTL_RETURN_ALT", 5.0)
    home = await first(drone.telemetry.home())
    await _take_off(drone, 3.0)
    target_lat = home.latitude_deg + 8.0 / 111_111.0
    await drone.action.goto_location(target_lat, home.longitude_deg, home.absolute_altitude_m + 4.0, 0.0)

    async def there():
        p = await first(drone.telemetry.position())
        return abs(p.latitude_deg - target_lat) * 111_111.0 < 0.5 and abs(p.relative_altitude_m - 4.0) < 0.5

    started = time.monotonic()
    await wait_for("the goto location", there, 40.0)
    stages = {"goto_s": round(time.monotonic() - started, 1)}
    # orbit a centre 5 m east of the goto point, radius 5 m at 1 m/s, facing the centre
    from mavsdk.action import OrbitYawBehavior

    centre_lon = home.longitude_deg + 5.0 / (111_111.0 * math.cos(math.radians(home.latitude_deg)))
    await drone.action.do_orbit(5.0, 1.0, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER, target_lat, centre_lon,
                                home.absolute_altitude_m + 4.0)
    await asyncio.sleep(6.0)  # to the circle (the goto point is on it) and up to speed
    radii, heights, modes = [], [], set()
    end = time.monotonic() + 6.0
    while time.monotonic() < end:
        p = await first(drone.telemetry.position())
        dn = (p.latitude_deg - target_lat) * 111_111.0
        de = (p.longitude_deg - centre_lon) * 111_111.0 * math.cos(math.radians(p.latitude_deg))
        radii.append(math.hypot(dn, de))
        heights.append(p.relative_altitude_m)
        modes.add((await first(drone.telemetry.flight_mode())).name)
        await asyncio.sleep(0.2)
    stages["orbit_s"] = round(time.monotonic() - started, 1)
    await drone.action.return_to_launch()

    async def landed():
        return not await first(drone.telemetry.in_air())

    await wait_for("landed", landed, 60.0)
    stages["landed_s"] = round(time.monotonic() - started, 1)
    p = await first(drone.telemetry.position())  # the estimate's (GPS-grade on this plant: decimetres)
    miss = math.hypot((p.latitude_deg - home.latitude_deg) * 111_111.0,
                      (p.longitude_deg - home.longitude_deg) * 111_111.0 * math.cos(math.radians(p.latitude_deg)))
    return {"ok": True, "orbit_radius": [min(radii), max(radii)], "orbit_height": [min(heights), max(heights)],
            "orbit_modes": sorted(modes), "stages": stages,
            "home_miss_m": miss}


async def flow_gps_failure(drone) -> dict:
    from mavsdk.failure import FailureType, FailureUnit

    await _ready(drone)
    await drone.param.set_param_int("SYS_FAILURE_EN", 1)
    await _take_off(drone, 3.0)
    texts: list[str] = []

    async def listen():
        async for t in drone.telemetry.status_text():
            texts.append(t.text)

    listener = asyncio.ensure_future(listen())
    await drone.failure.inject(FailureUnit.SENSOR_GPS, FailureType.OFF, 0)
    modes: list[str] = []

    async def failsafe():
        modes.append((await first(drone.telemetry.flight_mode())).name)
        return modes[-1] in ("LAND", "RETURN_TO_LAUNCH") or not await first(drone.telemetry.in_air())

    try:
        await wait_for("the GPS failsafe", failsafe, 30.0)
        await asyncio.sleep(1.0)
    finally:
        listener.cancel()
    return {"texts": texts, "modes": sorted(set(modes))}


async def _offboard_start(drone, set_first) -> None:
    await set_first()  # PX4's order: a setpoint first, then the mode
    await drone.offboard.start()


async def _mean_velocity(drone, seconds: float) -> tuple[float, float, float]:
    vs = []
    end = time.monotonic() + seconds
    async for pv in drone.telemetry.position_velocity_ned():
        vs.append((pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s))
        if time.monotonic() > end:
            break
    return tuple(sum(v[i] for v in vs) / len(vs) for i in range(3))


async def _speed_and_turn(drone, seconds: float) -> tuple[float, float]:
    """Mean horizontal speed [m/s] and rate of turn of the velocity's direction [deg/s] over `seconds`."""
    samples = []
    end = time.monotonic() + seconds
    async for pv in drone.telemetry.position_velocity_ned():
        samples.append((time.monotonic(), pv.velocity.north_m_s, pv.velocity.east_m_s))
        if time.monotonic() > end:
            break
    speed = sum(math.hypot(n, e) for _, n, e in samples) / len(samples)
    turned = sum(math.remainder(math.atan2(b[2], b[1]) - math.atan2(a[2], a[1]), math.tau)
                 for a, b in zip(samples, samples[1:]))
    return speed, math.degrees(turned) / (samples[-1][0] - samples[0][0])


async def flow_offboard(drone) -> dict:
    """Offboard as the MAVSDK examples fly it: position, position + velocity then Hold, velocity NED and body,
    attitude, the body-velocity circle; at PX4's default MPC_ACC_HOR (3 m/s^2)."""
    from mavsdk.offboard import Attitude, PositionNedYaw, VelocityBodyYawspeed, VelocityNedYaw

    await _ready(drone)
    await _take_off(drone, 3.0)
    out = {}
    await _offboard_start(drone, lambda: drone.offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -3.0, 0.0)))

    async def pv():
        return await first(drone.telemetry.position_velocity_ned())

    # position + velocity 50 m ahead for 3 s, then Hold: it stops near where it was, not at the reference
    await drone.offboard.set_position_velocity_ned(PositionNedYaw(50.0, 0.0, -3.0, 0.0), VelocityNedYaw(3.0, 0.0, 0.0, 0.0))

    async def at_speed():  # under way (not a fixed sleep: a busy machine may take longer to get there)
        p = await pv()
        return p if math.hypot(p.velocity.north_m_s, p.velocity.east_m_s) > 2.6 else None

    at_hold = await wait_for("under way at 2.6 m/s", at_speed, 20.0)
    await drone.action.hold()

    async def stopped():
        p = await pv()
        return math.hypot(p.velocity.north_m_s, p.velocity.east_m_s) < 0.1 and (await first(drone.telemetry.flight_mode())).name == "HOLD"

    await wait_for("stopped in Hold", stopped, 20.0)
    await asyncio.sleep(1.0)
    end = await pv()
    out["hold_speed"] = math.hypot(at_hold.velocity.north_m_s, at_hold.velocity.east_m_s)
    out["hold_stop_m"] = math.hypot(end.position.north_m - at_hold.position.north_m, end.position.east_m - at_hold.position.east_m)
    # velocity NED, then body: the mean over the last 2 of 6 s
    await _offboard_start(drone, lambda: drone.offboard.set_velocity_ned(VelocityNedYaw(0.0, 1.0, 0.0, 0.0)))
    await asyncio.sleep(4.0)
    out["velocity_ned"] = await _mean_velocity(drone, 2.0)
    await drone.offboard.set_velocity_body(VelocityBodyYawspeed(-1.0, 0.0, 0.0, 0.0))  # backwards: heading 0, so south
    await asyncio.sleep(4.0)
    out["velocity_body"] = await _mean_velocity(drone, 2.0)
    # attitude: pitch 3 deg nose up at about hover thrust, for 2 s
    hover = out["hover_thrust"] = await _hover_thrust(drone)
    await drone.offboard.set_attitude(Attitude(0.0, 3.0, 0.0, hover))
    await asyncio.sleep(2.0)
    att = await first(drone.telemetry.attitude_euler())
    out["attitude_deg"] = [att.roll_deg, att.pitch_deg]
    await drone.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    await asyncio.sleep(3.0)
    # MAVSDK's offboard_velocity_body example: 5 m/s forward turning at 30 deg/s (a circle of radius 9.55 m)
    await drone.offboard.set_velocity_body(VelocityBodyYawspeed(5.0, 0.0, 0.0, 30.0))
    await asyncio.sleep(6.0)
    out["circle"] = await _speed_and_turn(drone, 3.0)
    await drone.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
    await asyncio.sleep(4.0)
    await drone.offboard.stop()
    await drone.action.land()

    async def landed():
        return not await first(drone.telemetry.in_air())

    await wait_for("landed", landed, 40.0)
    return out


async def _hover_thrust(drone) -> float:
    """What a MAVSDK user would set: PX4's MPC_THR_HOVER if the vehicle has it, else a guess of 0.5."""
    try:
        return await drone.param.get_param_float("MPC_THR_HOVER")
    except Exception:
        return 0.5


async def flow_plan_and_fence(drone) -> dict:
    """A QGroundControl .plan (mission, fence, rally points) imported by MissionRaw and uploaded; then the
    Geofence plugin's own upload; each read back."""
    import os
    import tempfile

    from mavsdk.geofence import Circle, FenceType, GeofenceData, Point, Polygon

    await _ready(drone)
    home = await first(drone.telemetry.home())
    lat0, lon0, alt0 = home.latitude_deg, home.longitude_deg, home.absolute_altitude_m
    m = 1.0 / 111_111.0  # degrees of latitude per metre (and near enough of longitude for a fence)

    def wp(n, e, alt, command=16, jump=1):
        return {"AMSLAltAboveTerrain": None, "Altitude": alt, "AltitudeMode": 1, "autoContinue": True,
                "command": command, "doJumpId": jump, "frame": 3,
                "params": [0, 0, 0, None, lat0 + n * m, lon0 + e * m, alt], "type": "SimpleItem"}

    plan = {
        "fileType": "Plan", "groundStation": "QGroundControl", "version": 1,
        "mission": {"cruiseSpeed": 15, "firmwareType": 12, "hoverSpeed": 5, "vehicleType": 2, "version": 2,
                    "plannedHomePosition": [lat0, lon0, alt0],
                    "items": [wp(0, 0, 3, 22, 1), wp(10, 0, 3, 16, 2), wp(10, 10, 3, 16, 3), wp(0, 0, 0, 20, 4)]},
        "geoFence": {"version": 2, "circles": [{"circle": {"center": [lat0, lon0], "radius": 60.0}, "inclusion": True,
                                                 "version": 1}],
                     "polygons": [{"inclusion": False, "version": 1,
                                   "polygon": [[lat0 + 30 * m, lon0 + 30 * m], [lat0 + 30 * m, lon0 + 40 * m],
                                               [lat0 + 40 * m, lon0 + 40 * m], [lat0 + 40 * m, lon0 + 30 * m]]}]},
        "rallyPoints": {"version": 2, "points": [[lat0 + 20 * m, lon0, alt0 + 5], [lat0 - 20 * m, lon0, alt0 + 5]]},
    }
    fd, path = tempfile.mkstemp(suffix=".plan")
    with os.fdopen(fd, "w") as f:
        json.dump(plan, f)
    try:
        data = await drone.mission_raw.import_qgroundcontrol_mission(path)
    finally:
        os.unlink(path)
    await drone.mission_raw.upload_mission(data.mission_items)
    await drone.mission_raw.upload_geofence(data.geofence_items)
    await drone.mission_raw.upload_rally_points(data.rally_items)
    out = {"imported": [len(data.mission_items), len(data.geofence_items), len(data.rally_items)]}
    out["downloaded"] = [len(await drone.mission_raw.download_mission()), len(await drone.mission_raw.download_geofence()),
                         len(await drone.mission_raw.download_rallypoints())]
    # the Geofence plugin: an inclusion square and an exclusion circle, read back
    square = [Point(lat0 + a * m, lon0 + b * m) for a, b in ((25, 25), (25, -25), (-25, -25), (-25, 25))]
    await drone.geofence.upload_geofence(GeofenceData([Polygon(square, FenceType.INCLUSION)],
                                                      [Circle(Point(lat0 + 10 * m, lon0), 3.0, FenceType.EXCLUSION)]))
    back = await drone.geofence.download_geofence()
    out["geofence_back"] = [len(back.polygons), len(back.circles), len(back.polygons[0].points) if back.polygons else 0]
    await drone.geofence.clear_geofence()
    out["cleared"] = len(await drone.mission_raw.download_geofence())
    return out


FLOWS = {"info": flow_info, "params": flow_params, "telemetry": flow_telemetry, "mission": flow_mission,
         "goto_rtl": flow_goto_rtl, "gps_failure": flow_gps_failure, "offboard": flow_offboard,
         "plan_and_fence": flow_plan_and_fence}


async def main(udp_port: int, grpc_port: int, flows: list[str]) -> None:
    from mavsdk import System

    drone = System(port=grpc_port)
    await drone.connect(system_address=f"udpin://127.0.0.1:{udp_port}")
    async for state in drone.core.connection_state():
        if state.is_connected:
            break
    await fly_and_report(drone, flows)


async def fly_and_report(drone, flows: list[str]) -> None:
    """Fly each flow in turn; print what it saw (or its error) as one JSON line, for the judge."""
    for name in flows:
        started = time.monotonic()
        try:
            out = await FLOWS[name](drone)
            out["error"] = ""
        except Exception as exc:  # reported to the judge, which fails with it
            out = {"error": f"{type(exc).__name__}: {exc}"}
        out["flow"], out["wall_s"] = name, round(time.monotonic() - started, 2)
        print(json.dumps(out), flush=True)


if __name__ == "__main__":
    asyncio.run(main(int(sys.argv[1]), int(sys.argv[2]), sys.argv[3:]))
