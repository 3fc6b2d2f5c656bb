"""The same PX4 users' flows as tests/mavsdk3_flows.py, flown with MAVSDK 4 (the native PyPI binding).

Run as `python mavsdk4_flows.py UDP_PORT FLOW...` in the project's environment (the `test` extra installs
mavsdk 4); prints one JSON object per flow, as mavsdk3_flows.py does. The flows are written once, against
MAVSDK-Python 3's `System` (plugins as attributes, telemetry as streams); `Drone` below gives MAVSDK 4's
plugins that shape: a name with a `subscribe_` form answers its stream (MAVSDK 3's `telemetry.position()`
is a stream, MAVSDK 4's a poll), and `mavsdk.mission` & co. name MAVSDK 4's plugin modules.
"""

from __future__ import annotations

import asyncio
import importlib
import pathlib
import sys

PLUGINS = ("action", "failure", "geofence", "info", "mission", "mission_raw", "offboard", "param", "telemetry")


class _Plugin:
    """One MAVSDK 4 plugin with MAVSDK 3's call shapes."""

    def __init__(self, plugin) -> None:
        self._plugin = plugin

    def __getattr__(self, name: str):
        stream = getattr(self._plugin, "subscribe_" + name, None)
        return stream if stream is not None else getattr(self._plugin, name)


class Drone:
    """MAVSDK 4's plugins as MAVSDK 3's attributes, each made when first used (MAVSDK 4's Failure plugin reads
    SYS_FAILURE_EN once, when it is made: a flow that enables failures first must make it after, as a user does)."""

    def __init__(self, system) -> None:
        self._system = system

    def __getattr__(self, name: str):
        if name not in PLUGINS:
            raise AttributeError(name)
        module = importlib.import_module(f"mavsdk.asyncio.plugins.{name}")
        cls = next(getattr(module, c) for c in dir(module) if c.endswith("Async"))
        plugin = _Plugin(cls(self._system))
        setattr(self, name, plugin)
        return plugin


def _alias_plugin_modules() -> None:
    """`from mavsdk.mission import MissionItem` (MAVSDK 3's spelling) finds MAVSDK 4's classes."""
    for name in PLUGINS:
        sys.modules[f"mavsdk.{name}"] = importlib.import_module(f"mavsdk.asyncio.plugins.{name}")


async def main(udp_port: int, flows: list[str]) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    sys.path.insert(0, str(pathlib.Path(__file__).parent))
    import mavsdk3_flows

    _alias_plugin_modules()
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{udp_port}")
        system = await sdk.first_autopilot(timeout_s=20.0)
        if system is None:
            raise SystemExit("no autopilot within 20 s")
        await mavsdk3_flows.fly_and_report(Drone(system), flows)


if __name__ == "__main__":
    asyncio.run(main(int(sys.argv[1]), sys.argv[2:]))
