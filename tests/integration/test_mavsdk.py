"""A real MAVSDK (4.x native binding, `mavsdk.asyncio`) connects to one simulated flight controller.

Skipped when `mavsdk` >= 4 is not installed (`pip install mavsdk`; the 4.x wheel bundles libcmavsdk,
so no mavsdk_server binary or network access is needed). Checks that what a third-party ground
station library makes of our MAVLink agrees with the twin: discovery as an autopilot, position
(GLOBAL_POSITION_INT georeferenced from the area origin), health (SYS_STATUS bits, HOME_POSITION),
armed state (HEARTBEAT) and battery (BATTERY_STATUS), while an agent flies the vehicle.
"""

from __future__ import annotations

import asyncio
import threading
from typing import Any

import pytest

from core.config import Scenario
from protocol import mavlink as pm
from twin.flight_controller import FlightControllerBank
from twin.mavlink_endpoint import MavlinkEndpoint, serve

mavsdk = pytest.importorskip("mavsdk", reason="mavsdk (>= 4, native binding) is not installed: pip install mavsdk")
if int(str(getattr(mavsdk, "__version__", "0")).split(".")[0] or 0) < 4:  # pragma: no cover
    pytest.skip("mavsdk < 4 is the gRPC wrapper (needs mavsdk_server); this test uses the 4.x native API",
                allow_module_level=True)

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

from agents.mavlink_link import FlightControllerLink  # noqa: E402


async def _first(gen: Any, predicate: Any, timeout_s: float) -> Any:
    async def run() -> Any:
        async for item in gen:
            if predicate(item):
                return item
        return None

    return await asyncio.wait_for(run(), timeout_s)


async def _session(port: int, fly: Any) -> dict[str, Any]:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpout://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK found no autopilot"
        out: dict[str, Any] = {"system_id": await system.get_system_id()}
        tel = TelemetryAsync(system)
        out["position"] = await _first(tel.subscribe_position(), lambda p: True, 10.0)
        out["health"] = await _first(tel.subscribe_health(),
                                     lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable, 10.0)
        out["armed"] = await _first(tel.subscribe_armed(), lambda a: True, 10.0)
        out["battery"] = await _first(tel.subscribe_battery(), lambda b: True, 10.0)
        fly()
        out["moved"] = await _first(tel.subscribe_position(), lambda p: p.latitude_deg > out["position"].latitude_deg
                                    + 1e-5, 10.0)
        return out


def test_mavsdk_reads_position_and_health() -> None:
    scn = Scenario().with_(fleet={"count": 1})
    bank = FlightControllerBank.from_scenario(scn)
    bank.teleport([[100.0, 50.0]], 80.0)
    bank.set_edge_power([22.2])  # 1 A at 22.2 V
    stop = threading.Event()
    with MavlinkEndpoint(bank, base_port=0) as ep:
        thread = threading.Thread(target=serve, args=(ep,), kwargs={"stop": stop, "tick_s": 0.01})
        thread.start()
        try:
            with FlightControllerLink(1, ("127.0.0.1", ep.ports[1])) as agent:
                agent.start()  # the agent shares the vehicle port with MAVSDK
                assert agent.wait_for(lambda lk: lk.position_m is not None, 5.0)
                got = asyncio.run(asyncio.wait_for(_session(ep.ports[1], lambda: agent.goto(130.0, 50.0, 80.0)), 40.0))
                assert agent.position_m is not None and agent.position_m[0] > 100.0
        finally:
            stop.set()
            thread.join(timeout=5)
    assert got["system_id"] == 1
    lat, lon, alt = pm.ned_to_geodetic(pm.GeoOrigin.from_area(scn.area), 100.0, 50.0, -80.0)
    pos = got["position"]
    assert pos.latitude_deg == pytest.approx(lat, abs=1e-7)
    assert pos.longitude_deg == pytest.approx(lon, abs=1e-7)
    assert pos.relative_altitude_m == pytest.approx(80.0, abs=1e-3)
    assert pos.absolute_altitude_m == pytest.approx(alt, abs=1e-3)
    h = got["health"]
    assert h.is_gyrometer_calibration_ok and h.is_accelerometer_calibration_ok and h.is_local_position_ok
    assert got["armed"] is True
    b = got["battery"]
    assert b.voltage_v == pytest.approx(22.2, abs=1e-3) and b.current_battery_a == pytest.approx(1.0, abs=0.01)
    assert 0.0 <= b.remaining_percent <= 100.0
    assert got["moved"] is not None
