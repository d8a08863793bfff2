"""The real ArduCopter's own failsafes when the companion's setpoints stop, then the companion.

One boot of ArduPilot's SITL build (``tests/support/arducopter.py``). The companion here
speaks as the agent does on the wire: the vehicle's system id, component 191,
MAV_TYPE_ONBOARD_CONTROLLER heartbeats at 2 Hz, velocity setpoints in GUIDED. The autopilot
is set as docs/companion.md tells an operator: ``MAV_GCS_SYSID`` (``SYSID_MYGCS`` before
ArduPilot 4.7) = the companion's system id, ``FS_GCS_ENABLE`` 5 (land). Then:

1. the setpoint stream stops, the heartbeats go on: after ``GUID_TIMEOUT`` (3 s) ArduCopter
   stops and holds where it is, still in GUIDED (no landing, no mode change);
2. the companion dies (nothing more is sent): after ``FS_GCS_TIMEOUT`` (5 s) its GCS failsafe
   switches to LAND, and it lands and disarms.

Waits are the autopilot's own timeouts, read from it, plus margins for a loaded machine.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import pytest

from companion.autopilot import MAV_COMP_ID_ONBOARD_COMPUTER, MAV_TYPE_ONBOARD_CONTROLLER
from tests.support import arducopter as realfc
from tests.support.arducopter import Sitl
from tests.support.timing import slow

pytestmark = [
    pytest.mark.network,
    pytest.mark.slow,
    pytest.mark.timeout(200),
    pytest.mark.xdist_group("realfc"),
]

SYSID = 1  # the agent speaks with the vehicle's own system id
GUIDED, LAND = 4, 9
ALT_M = 3.0
VEL_ONLY = 1 | 2 | 4 | 64 | 128 | 256 | 1024 | 2048  # type_mask: velocity only
ARMED = 128


class Companion:
    """A pymavlink link to the autopilot with the agent's identity; ``watch`` records the
    autopilot's mode changes and the latest position while it sends what it is told to."""

    def __init__(self, sitl: Sitl) -> None:
        from shared.mavlink_dialect import mavutil

        self.mav = mavutil.mavlink
        self.m: Any = mavutil.mavlink_connection(
            sitl.url, source_system=SYSID, source_component=MAV_COMP_ID_ONBOARD_COMPUTER
        )
        if self.m.wait_heartbeat(timeout=slow(30)) is None:
            raise TimeoutError("no heartbeat from the real SITL")
        self.mode = -1
        self.armed = True
        self.lpn: Any = None
        self.changes: list[tuple[float, int]] = []
        self._beat_at = 0.0

    def close(self) -> None:
        self.m.close()

    def beat(self) -> None:
        if time.monotonic() >= self._beat_at:
            self.m.mav.heartbeat_send(MAV_TYPE_ONBOARD_CONTROLLER, 8, 0, 0, 0)
            self._beat_at = time.monotonic() + 0.5

    def setpoint(self, vn: float) -> None:
        self.m.mav.set_position_target_local_ned_send(
            0, SYSID, 1, self.mav.MAV_FRAME_LOCAL_NED, VEL_ONLY,
            0, 0, 0, vn, 0, 0, 0, 0, 0, 0, 0,
        )  # fmt: skip

    def watch(
        self,
        seconds: float,
        *,
        beat: bool,
        setpoints: bool = False,
        until: Callable[[], bool] | None = None,
    ) -> float:
        """Receive for up to ``seconds`` (heartbeats and 20 Hz setpoints if asked); the
        seconds it took ``until`` to hold (``seconds`` when it never did)."""
        t0 = time.monotonic()
        next_sp = t0
        while (now := time.monotonic()) - t0 < seconds:
            if beat:
                self.beat()
            if setpoints and now >= next_sp:
                self.setpoint(0.5)
                next_sp = now + 0.05
            msg = self.m.recv_match(
                type=["HEARTBEAT", "LOCAL_POSITION_NED"], blocking=True, timeout=0.05
            )
            if msg is not None and msg.get_type() == "LOCAL_POSITION_NED":
                self.lpn = msg
            elif msg is not None and msg.get_srcSystem() == SYSID and msg.get_srcComponent() == 1:
                self.armed = bool(msg.base_mode & ARMED)
                if msg.custom_mode != self.mode:
                    self.mode = int(msg.custom_mode)
                    self.changes.append((now, self.mode))
            if until is not None and until():
                return time.monotonic() - t0
        return seconds


def test_setpoints_stop_then_the_companion_dies(arducopter_sitl: Sitl) -> None:
    c = Companion(arducopter_sitl)
    try:
        p = realfc.read_params(
            c.m, ["GUID_TIMEOUT", "FS_GCS_TIMEOUT", "MAV_GCS_SYSID", "SYSID_MYGCS"]
        )
        guid_timeout, gcs_timeout = p["GUID_TIMEOUT"], p["FS_GCS_TIMEOUT"]
        gcs_sysid = "MAV_GCS_SYSID" if "MAV_GCS_SYSID" in p else "SYSID_MYGCS"
        realfc.wait_local_position(c.m)
        realfc.set_param(c.m, gcs_sysid, SYSID)
        realfc.set_param(c.m, "FS_GCS_ENABLE", 5)  # land
        realfc.request_stream(c.m, c.mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10.0)
        realfc.request_stream(c.m, c.mav.MAVLINK_MSG_ID_HEARTBEAT, 4.0)
        realfc.guided_takeoff(c.m, ALT_M)

        c.watch(2.0, beat=True, setpoints=True)  # flying on the companion's setpoints
        assert c.mode == GUIDED
        moving = c.lpn.vx
        c.changes.clear()
        c.watch(guid_timeout + 3.0, beat=True)  # 1. setpoints stopped, heartbeats go on
        vel = f"({c.lpn.vx:.2f}, {c.lpn.vy:.2f}, {c.lpn.vz:.2f})"
        print(f"setpoints stopped: {moving:.2f} m/s north before, then mode changes {c.changes},")
        print(f"  velocity {vel} m/s at {-c.lpn.z:.2f} m")
        assert moving > 0.3
        assert c.changes == []  # still GUIDED: ArduCopter only stops
        assert abs(c.lpn.vx) < 0.15
        assert abs(c.lpn.vz) < 0.15
        assert abs(-c.lpn.z - ALT_M) < 0.5

        t_land = c.watch(gcs_timeout + 4.0, beat=False, until=lambda: c.mode == LAND)
        print(f"companion gone: LAND after {t_land:.1f} s (FS_GCS_TIMEOUT {gcs_timeout:g} s)")
        assert c.mode == LAND
        assert gcs_timeout - 1.0 < t_land < gcs_timeout + 4.0
        t_down = c.watch(30.0, beat=False, until=lambda: not c.armed)
        print(f"landed and disarmed {t_down:.1f} s later")
        assert not c.armed
        assert -c.lpn.z < 0.3
    finally:
        c.close()
