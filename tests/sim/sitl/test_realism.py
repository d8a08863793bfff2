"""By default the SITL's vehicles behave as the real autopilots of their flavour do.

One test per difference from the ideal vehicle (``FleetConfig(ideal=True)``, ``skyform sim
--ideal``), each checked against the ideal one where that tells them apart: the boot mode,
no streams until asked (ArduPilot), a position only after the EKF converges, SYSTEM_TIME
from the GNSS with its lag, and the take-off and landing times of the real ArduCopter
(sim.sitl.realism), and its failsafes when a companion's setpoints, then the companion,
stop. Over loopback UDP with real MAVLink bytes. Times are read from the
vehicle's own stamps (time_boot_ms, simulated seconds), so they hold whatever the machine's
load; the SITL runs ``SPEEDUP`` times faster than real time and every wall-clock wait is
the simulated span over it.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from typing import Any

from sim.sitl import Flavour, FleetConfig, SimFleet
from sim.sitl.realism import APM_GNSS_TIME_LAG_S
from sim.sitl.telemetry import (
    EKF_CONVERGED,
    EKF_STATUS_REPORT,
    EKF_WAITING_GNSS,
    ESTIMATOR_STATUS,
    LOCAL_POSITION_NED,
    SYS_STATUS,
)
from tests.support.sitl_client import Client

SPEEDUP = 4.0
ACCEPTED, FAILED = 0, 4
SET_INTERVAL, ARM, TAKEOFF, LAND, DO_SET_MODE = 511, 400, 22, 21, 176
APM_STABILIZE, APM_GUIDED = 0, 4
EPOCH = 1.7e9
# The real ArduCopter (stock parameters, sim.sitl.realism) [s]: NAV_TAKEOFF 1.5 m right
# after the arming ack to 5 cm up and to 1.4 m; NAV_LAND at 1.5 m to touchdown, to disarmed.
REAL_LIFT_S, REAL_AT_1_4_S, REAL_TOUCHDOWN_S, REAL_DISARM_S = 3.7, 5.4, 3.3, 3.2


def _wall(sim_s: float) -> float:
    """A wall-clock wait for ``sim_s`` simulated seconds, with a margin for a busy machine."""
    return 2.0 + 2.0 * sim_s / SPEEDUP


@contextlib.asynccontextmanager
async def _vehicle(flavour: Flavour, **kw: Any) -> AsyncIterator[tuple[SimFleet, Client]]:
    cfg = FleetConfig(
        n=1, flavour=flavour, base_port=0, gcs_base_port=0, speedup=SPEEDUP, unix_epoch=EPOCH,
        **kw,
    )  # fmt: skip
    async with SimFleet(cfg) as fleet:
        c = Client(fleet.api_ports[0])
        try:
            c.hello()
            await c.recv("HEARTBEAT", _wall(2.0))
            yield fleet, c
        finally:
            c.close()


async def _stream(c: Client, msg_id: int, hz: float) -> None:
    assert await c.command(SET_INTERVAL, msg_id, 1e6 / hz, within=_wall(2.0)) == ACCEPTED


async def test_boot_mode_is_the_real_autopilots() -> None:
    """ArduCopter boots in STABILIZE; PX4 (no RC) in MANUAL and in Hold once it has a
    position; the ideal vehicle in the modes a show flies from at once."""
    async with _vehicle(Flavour.ARDUPILOT) as (_, c):
        hb = await c.recv("HEARTBEAT", _wall(2.0))
        assert hb.custom_mode == APM_STABILIZE
        assert not hb.base_mode & 128
    async with _vehicle(Flavour.PX4, ekf_converge_s=2.0) as (_, c):
        hb = await c.recv("HEARTBEAT", _wall(2.0))
        assert (hb.custom_mode >> 16) & 0xFF == 1  # MANUAL
        hb = await c.recv("HEARTBEAT", _wall(4.0), lambda m: (m.custom_mode >> 16) & 0xFF != 1)
        assert hb.custom_mode == 4 << 16 | 3 << 24  # AUTO.LOITER
    async with _vehicle(Flavour.ARDUPILOT, ideal=True) as (_, c):
        assert (await c.recv("HEARTBEAT", _wall(2.0))).custom_mode == APM_GUIDED


async def test_ardupilot_streams_nothing_until_asked() -> None:
    """ArduPilot sends only HEARTBEAT until a client asks: REQUEST_DATA_STREAM for a group,
    SET_MESSAGE_INTERVAL for one message. PX4 streams its default set at once."""
    async with _vehicle(Flavour.ARDUPILOT, ekf_converge_s=0.0) as (_, c):
        await c.none("SYS_STATUS", _wall(2.0))
        c.pump()
        assert {m.get_type() for m in c.inbox} <= {"HEARTBEAT"}
        c.send(c.mav.request_data_stream_encode(1, 1, 12, 4, 1))  # EXTRA3
        await c.recv("SYSTEM_TIME", _wall(1.0))
        await c.recv("EKF_STATUS_REPORT", _wall(1.0))
        await c.none("SYS_STATUS", _wall(1.0))
        await _stream(c, SYS_STATUS, 2.0)
        await c.recv("SYS_STATUS", _wall(1.0))
        c.send(c.mav.request_data_stream_encode(1, 1, 12, 0, 0))  # EXTRA3 stopped
        await c.recv("SYS_STATUS", _wall(1.0))
        c.inbox.clear()
        await c.none("SYSTEM_TIME", _wall(1.5))
    async with _vehicle(Flavour.PX4) as (_, c):
        await c.recv("SYS_STATUS", _wall(2.0))


async def test_position_only_after_the_ekf_converges() -> None:
    """No LOCAL_POSITION_NED before ``ekf_converge_s``, EKF_STATUS_REPORT saying why, and
    no GUIDED and no arming in it; after it the position streams and the flags say so."""
    async with _vehicle(Flavour.ARDUPILOT, ekf_converge_s=3.0) as (_, c):
        await _stream(c, LOCAL_POSITION_NED, 10.0)
        await _stream(c, EKF_STATUS_REPORT, 4.0)
        ekf = await c.recv("EKF_STATUS_REPORT", _wall(1.0))
        assert ekf.flags == EKF_WAITING_GNSS
        assert await c.command(DO_SET_MODE, 1, APM_GUIDED, within=_wall(1.0)) == FAILED
        assert await c.command(ARM, 1, within=_wall(1.0)) == ACCEPTED  # STABILIZE needs none
        assert await c.command(ARM, 0, within=_wall(1.0)) == ACCEPTED
        lpn = await c.recv("LOCAL_POSITION_NED", _wall(4.0))
        assert lpn.time_boot_ms >= 3000
        ekf = await c.recv("EKF_STATUS_REPORT", _wall(1.0))
        assert ekf.flags == EKF_CONVERGED
        assert await c.command(DO_SET_MODE, 1, APM_GUIDED, within=_wall(1.0)) == ACCEPTED
    async with _vehicle(Flavour.PX4, ekf_converge_s=3.0) as (_, c):
        await _stream(c, ESTIMATOR_STATUS, 4.0)
        assert (await c.recv("ESTIMATOR_STATUS", _wall(1.0))).flags == EKF_WAITING_GNSS
        assert (await c.recv("LOCAL_POSITION_NED", _wall(4.0))).time_boot_ms >= 3000
        # ArduPilot's own report is not PX4's
        assert await c.command(SET_INTERVAL, EKF_STATUS_REPORT, 2.5e5, within=_wall(1.0)) != 0


async def test_system_time_comes_from_the_gnss_with_its_lag() -> None:
    """ArduPilot's SYSTEM_TIME: 0 before the GNSS fix, then 190 ms behind UTC (the ideal
    vehicle's: exact)."""
    lag = {}
    for ideal in (False, True):
        async with _vehicle(Flavour.ARDUPILOT, gps_delay_s=2.0, ideal=ideal) as (_, c):
            await _stream(c, 2, 5.0)  # SYSTEM_TIME
            st = await c.recv("SYSTEM_TIME", _wall(1.0))
            if not ideal:
                assert st.time_boot_ms < 2000
                assert st.time_unix_usec == 0
            st = await c.recv("SYSTEM_TIME", _wall(3.0), lambda m: m.time_boot_ms >= 2000)
            lag[ideal] = EPOCH + st.time_boot_ms / 1e3 - st.time_unix_usec / 1e6
    assert abs(lag[False] - APM_GNSS_TIME_LAG_S) < 0.002, lag
    assert abs(lag[True]) < 0.002, lag


async def _takeoff_and_land(ideal: bool) -> tuple[float, float, float, float]:
    """ArduCopter: GUIDED, arm, NAV_TAKEOFF 1.5 m, NAV_LAND once there. Simulated seconds
    from the takeoff command to leaving the ground and to 1.4 m, from the land command
    to touchdown, and from touchdown to disarmed."""
    async with _vehicle(Flavour.ARDUPILOT, ekf_converge_s=0.5, ideal=ideal) as (_, c):
        await _stream(c, LOCAL_POSITION_NED, 25.0)
        await _stream(c, 0, 25.0)  # HEARTBEAT: disarm seen within 40 ms
        await c.recv("LOCAL_POSITION_NED", _wall(2.0))
        assert await c.command(DO_SET_MODE, 1, APM_GUIDED, within=_wall(1.0)) == ACCEPTED
        assert await c.command(ARM, 1, within=_wall(1.0)) == ACCEPTED
        t0 = (await c.recv("LOCAL_POSITION_NED", _wall(1.0))).time_boot_ms / 1e3
        assert await c.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 1.5, within=_wall(1.0)) == ACCEPTED
        up = await c.recv("LOCAL_POSITION_NED", _wall(10.0), lambda m: -m.z > 0.05)
        at = await c.recv("LOCAL_POSITION_NED", _wall(10.0), lambda m: -m.z > 1.4)
        await c.recv("LOCAL_POSITION_NED", _wall(5.0), lambda m: abs(m.vz) < 0.05)
        t1 = (await c.recv("LOCAL_POSITION_NED", _wall(1.0))).time_boot_ms / 1e3
        assert await c.command(LAND, within=_wall(1.0)) == ACCEPTED
        down = await c.recv("LOCAL_POSITION_NED", _wall(10.0), lambda m: -m.z < 0.02)
        hb = await c.recv("HEARTBEAT", _wall(10.0), lambda m: not m.base_mode & 128)
        lpn = await c.recv("LOCAL_POSITION_NED", _wall(1.0))
        del hb
        return (
            up.time_boot_ms / 1e3 - t0,
            at.time_boot_ms / 1e3 - t0,
            down.time_boot_ms / 1e3 - t1,
            lpn.time_boot_ms / 1e3 - down.time_boot_ms / 1e3,
        )


async def test_takeoff_and_landing_take_the_real_arducopters_time() -> None:
    """Measured on the real ArduCopter: off the ground 3.7 s after NAV_TAKEOFF, 1.4 m at
    5.4 s; NAV_LAND from 1.5 m touches down after 3.3 s and disarms 3.2 s later. The ideal
    vehicle: at 1.4 m within 2 s, disarmed 1 s after touchdown."""
    lift, climb, sink, disarm = await _takeoff_and_land(ideal=False)
    print(f"lift {lift:.2f} s, 1.4 m {climb:.2f} s, touchdown {sink:.2f} s, disarm {disarm:.2f} s")
    assert abs(lift - REAL_LIFT_S) < 0.4, lift
    assert abs(climb - REAL_AT_1_4_S) < 0.8, climb
    assert abs(sink - REAL_TOUCHDOWN_S) < 1.0, sink
    assert abs(disarm - REAL_DISARM_S) < 0.4, disarm
    lift, climb, _, disarm = await _takeoff_and_land(ideal=True)
    assert lift < 0.5, lift
    assert climb < 2.5, climb
    assert disarm < 1.5, disarm


class _Watch:
    """The vehicle's mode, armed state and last LOCAL_POSITION_NED as a client sees them."""

    def __init__(self, c: Client, fleet: SimFleet) -> None:
        self.c, self.fleet, self.mode, self.armed, self.lpn = c, fleet, -1, False, None

    async def run(self, sim_s: float, *, beat: bool, until: Any = None) -> float | None:
        """Receive for ``sim_s`` simulated seconds (its stamps), a heartbeat every 0.1 s of
        wall time if ``beat``; the simulated time at which ``until()`` first held."""
        c = self.c
        t0 = self.fleet.sim_time  # the vehicle's clock (its stamps count from its boot, 0)
        for _ in range(int(_wall(sim_s) / 0.05)):
            if beat:
                c.hello()
            c.pump()
            for m in c.inbox:
                if m.get_type() == "LOCAL_POSITION_NED":
                    self.lpn = m
                elif m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                    self.mode, self.armed = int(m.custom_mode), bool(m.base_mode & 128)
            c.inbox.clear()
            if self.lpn is not None:
                now = self.lpn.time_boot_ms / 1e3
                if until is not None and until():
                    return now
                if now - t0 >= sim_s:
                    return None
            await asyncio.sleep(0.05)
        return None


async def test_setpoints_stop_then_the_companion_is_gone() -> None:
    """As the real ArduCopter (tests/realfc/test_failsafes_arducopter.py): setpoints that stop
    leave it hovering in GUIDED after GUID_TIMEOUT; with MAV_GCS_SYSID = the companion's id
    and FS_GCS_ENABLE 5, the companion's heartbeats stopping land it FS_GCS_TIMEOUT later."""
    async with _vehicle(Flavour.ARDUPILOT, ekf_converge_s=0.5) as (fleet, gcs):
        gcs.close()
        c = Client(fleet.api_ports[0], sysid=1)  # the agent's system id: the vehicle's
        try:
            await _companion_flight(c, fleet)
        finally:
            c.close()


async def _companion_flight(c: Client, fleet: SimFleet) -> None:
    c.hello()
    w = _Watch(c, fleet)
    for name, value in (("MAV_GCS_SYSID", 1.0), ("FS_GCS_ENABLE", 5.0)):
        c.send(c.mav.param_set_encode(1, 1, name.encode(), value, 9))
        await c.recv("PARAM_VALUE", _wall(1.0), lambda m, n=name: m.param_id == n)
    await _stream(c, LOCAL_POSITION_NED, 25.0)
    await _stream(c, 0, 10.0)
    assert await c.command(DO_SET_MODE, 1, APM_GUIDED, within=_wall(1.0)) == ACCEPTED
    assert await c.command(ARM, 1, within=_wall(1.0)) == ACCEPTED
    assert await c.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0, within=_wall(1.0)) == ACCEPTED
    assert await w.run(12.0, beat=True, until=lambda: -w.lpn.z > 2.9) is not None
    for _ in range(int(_wall(2.0) / 0.05)):  # 1 m/s north, then the stream stops
        c.hello()
        c.send(c.mav.set_position_target_local_ned_encode(
            0, 1, 1, 1, 0xDC7, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0))  # fmt: skip
        await asyncio.sleep(0.05)
    await w.run(6.0, beat=True)  # GUID_TIMEOUT 3 s, then stopped
    assert w.mode == APM_GUIDED
    assert abs(w.lpn.vx) < 0.1
    assert abs(-w.lpn.z - 3.0) < 0.3
    t0 = fleet.sim_time
    t_land = await w.run(10.0, beat=False, until=lambda: w.mode == 9)
    assert t_land is not None
    assert 4.5 < t_land - t0 < 6.0  # FS_GCS_TIMEOUT 5 s
    assert await w.run(20.0, beat=False, until=lambda: not w.armed) is not None
