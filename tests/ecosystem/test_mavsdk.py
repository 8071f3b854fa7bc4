"""MAVSDK-Python (the gRPC API with its bundled ``mavsdk_server``) flies quad-autopilot.

quad-sitl and quad-autopilot run as processes on free loopback ports; the autopilot's API link
points at the test's MAVSDK port (``--gcs udpout:127.0.0.1:PORT``, MAVSDK listening with
``udpin://``), as PX4's SITL points at 14540.  ``mavsdk_server`` is started by the test (a free
gRPC port on 127.0.0.1, its log captured, ended by PID).  The flight: connection, telemetry
(attitude, position, armed, flight mode by name, health with is_armable, in_air, landed state),
Param (get and set a float, checked against an independent pymavlink client), Action
(set_takeoff_altitude, arm, takeoff, hold, land, disarm), FollowMe.start (our TRACK) and back.
Ground truth for the take-off height comes from the SITL's simulation-control link.

The package is a test dependency: if it is missing the import fails and so does the test.
"""
from __future__ import annotations

import asyncio
import gc
import math
import threading
import time
from importlib import resources

import mavsdk_grpc  # noqa: F401  (a missing package is a failure, not a skip)
import pytest
from mavsdk_grpc import System
from mavsdk_grpc.telemetry import FlightMode, LandedState

from autopilot.params import ParamTable
from mavio.link import mavlink
from tests.integration.conftest import console_command, free_udp_ports, sitl_command
from tests.integration.flight_helpers import AP, HOLD, SIM, TRACK, Station

from .conftest import free_tcp_port

pytestmark = pytest.mark.integration

STEP_TIMEOUT = 15.0      # wall seconds for any one step (lockstep runs at several x real time)


class Watcher(threading.Thread):
    """Pumps pymavlink stations in the background (truth from the SITL, our own view of the
    autopilot), so the asyncio MAVSDK code can read their latest messages."""

    def __init__(self, *stations: Station):
        super().__init__(daemon=True)
        self.stations = stations
        self.stop = False

    def run(self) -> None:
        while not self.stop:
            for s in self.stations:
                s.pump(0.01)


async def first(stream, timeout: float = STEP_TIMEOUT):
    """The first item of a MAVSDK telemetry stream."""
    async def get():
        async for item in stream:
            return item
    return await asyncio.wait_for(get(), timeout)


async def until(stream, predicate, what: str, timeout: float = STEP_TIMEOUT):
    """Items of a MAVSDK stream until one satisfies ``predicate``; returns it."""
    async def get():
        async for item in stream:
            if predicate(item):
                return item
    try:
        return await asyncio.wait_for(get(), timeout)
    except asyncio.TimeoutError:
        raise AssertionError(f"MAVSDK: timed out after {timeout} s waiting for {what}") from None


def step(coro, timeout: float = STEP_TIMEOUT):
    return asyncio.wait_for(coro, timeout)


async def poll(predicate, what: str, timeout: float = STEP_TIMEOUT):
    """Wait (without blocking the event loop) until ``predicate()`` holds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        await asyncio.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def test_mavsdk_connects_reads_telemetry_and_flies(start_process):
    sim_port, ctl_port, api_port, gcs_port = free_udp_ports(4)
    grpc_port = free_tcp_port()
    start_process(sitl_command(sim_port, ctl_port), name="quad-sitl")
    start_process(console_command("quad-autopilot", "autopilot.app")
                  + ["--sim", f"udpout:127.0.0.1:{sim_port}", "--gcs", f"udpout:127.0.0.1:{api_port}",
                     "--gcs", f"udpin:127.0.0.1:{gcs_port}"], name="quad-autopilot")
    with resources.as_file(resources.files("mavsdk_grpc.bin") / "mavsdk_server") as server:
        start_process([server, "-p", str(grpc_port), f"udpin://127.0.0.1:{api_port}"], name="mavsdk_server")
    truth = Station(f"udpout:127.0.0.1:{ctl_port}")
    ours = Station(f"udpout:127.0.0.1:{gcs_port}")
    watcher = Watcher(truth, ours)
    watcher.start()
    defaults = ParamTable()
    origin = (defaults.definition("ORIGIN_LAT").default, defaults.definition("ORIGIN_LON").default)

    def height() -> float:
        m = truth.msg(SIM, "LOCAL_POSITION_NED")
        return math.nan if m is None else -m.z

    async def fly():
        drone = System(mavsdk_server_address="127.0.0.1", port=grpc_port)
        try:
            await flight(drone)
        finally:
            del drone
            gc.collect()   # System.__del__ imports: run it now, not at interpreter exit

    async def flight(drone):
        await step(drone.connect())
        await until(drone.core.connection_state(), lambda s: s.is_connected, "connection")

        # --- telemetry on the ground
        assert await first(drone.telemetry.flight_mode()) == FlightMode.READY      # STANDBY = AUTO.READY
        assert await first(drone.telemetry.armed()) is False
        assert await first(drone.telemetry.landed_state()) == LandedState.ON_GROUND
        assert await first(drone.telemetry.in_air()) is False
        att = await first(drone.telemetry.attitude_euler())
        assert abs(att.roll_deg) < 3.0 and abs(att.pitch_deg) < 3.0
        pos = await first(drone.telemetry.position())
        assert pos.latitude_deg == pytest.approx(origin[0], abs=1e-6)
        assert pos.longitude_deg == pytest.approx(origin[1], abs=1e-6)
        assert abs(pos.relative_altitude_m) < 0.1
        health = await until(drone.telemetry.health(), lambda h: h.is_armable, "is_armable (pre-arm checks)")
        assert health.is_home_position_ok and health.is_local_position_ok

        # --- Param: a float read and written, and seen by another client
        name = "MPC_XY_P"
        assert await step(drone.param.get_param_float(name)) == pytest.approx(defaults[name], rel=1e-6)
        new = round(defaults[name] * 1.1, 3)
        await step(drone.param.set_param_float(name, new))
        assert await step(drone.param.get_param_float(name)) == pytest.approx(new, rel=1e-6)
        assert ours.param_get(name).param_value == pytest.approx(new, rel=1e-6)
        await step(drone.param.set_param_float(name, defaults[name]))

        # --- Action: take-off height (MIS_TAKEOFF_ALT alias), arm, take-off (NaN altitude)
        tko = 1.3
        await step(drone.action.set_takeoff_altitude(tko))
        assert await step(drone.action.get_takeoff_altitude()) == pytest.approx(tko, abs=1e-3)
        assert ours.param_get("TKO_HEIGHT").param_value == pytest.approx(tko, abs=1e-3)
        await step(drone.action.arm())
        await until(drone.telemetry.armed(), lambda a: a, "armed")
        await step(drone.action.takeoff())
        await until(drone.telemetry.flight_mode(), lambda m: m == FlightMode.TAKEOFF, "TAKEOFF")
        await until(drone.telemetry.flight_mode(), lambda m: m == FlightMode.HOLD, "HOLD after take-off", 25.0)
        assert await first(drone.telemetry.in_air()) is True
        assert await first(drone.telemetry.landed_state()) == LandedState.IN_AIR
        assert abs(height() - tko) < 0.15, f"truth height {height():.3f} m after a take-off to {tko} m"
        pos = await first(drone.telemetry.position())
        assert abs(pos.relative_altitude_m - height()) < 0.15   # the autopilot's estimate, over MAVSDK

        # --- FollowMe -> TRACK (AUTO.FOLLOW_TARGET), then Action.hold
        await step(drone.follow_me.start())
        await until(drone.telemetry.flight_mode(), lambda m: m == FlightMode.FOLLOW_ME, "FOLLOW_ME")
        await poll(lambda: ours.msg(AP, "HEARTBEAT").custom_mode == TRACK, "TRACK in our own client's HEARTBEAT")
        await step(drone.action.hold())
        await until(drone.telemetry.flight_mode(), lambda m: m == FlightMode.HOLD, "HOLD")
        await poll(lambda: ours.msg(AP, "HEARTBEAT").custom_mode == HOLD, "HOLD in our own client's HEARTBEAT")

        # --- land, disarm
        await step(drone.action.land())
        await until(drone.telemetry.flight_mode(), lambda m: m == FlightMode.LAND, "LAND")
        await until(drone.telemetry.landed_state(), lambda s: s == LandedState.ON_GROUND, "on the ground", 25.0)
        assert height() < 0.1
        await step(drone.action.disarm())   # accepted whether or not touchdown disarmed already
        await until(drone.telemetry.armed(), lambda a: not a, "disarmed")
        await poll(lambda: not ours.msg(AP, "HEARTBEAT").base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
                   "disarmed in our own client's HEARTBEAT")

    try:
        start = time.monotonic()
        asyncio.run(asyncio.wait_for(fly(), 55.0))
        assert time.monotonic() - start < 60.0
    finally:
        watcher.stop = True
        watcher.join(2.0)
        truth.close()
        ours.close()
