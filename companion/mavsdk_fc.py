"""The :class:`~companion.autopilot.Autopilot` over MAVSDK-Python 4.x (``mavsdk.asyncio``).

MAVSDK 4 binds the C++ library directly (no ``mavsdk_server``). The agent talks to
the vehicle as a companion computer with the vehicle's own system id and component
191, like the pymavlink back end. Telemetry comes from subscriptions (position and
velocity NED, armed, flight mode, landed state, battery, health, home); what the
Telemetry plugin does not carry (HEARTBEAT for the link watch, EKF_STATUS_REPORT /
ESTIMATOR_STATUS and GPS_RAW_INT for the readiness wait, SYSTEM_TIME with its boot
time and TIMESYNC for the clock, PARAM_VALUE) from the MavlinkDirect plugin. The
streams are asked for (SET_MESSAGE_INTERVAL through the Telemetry plugin's set_rate_*
and MavlinkDirect; REQUEST_DATA_STREAM on an ArduPilot that refuses) as soon as the
autopilot's heartbeat is heard, before anything is waited on: ArduPilot streams
nothing on a port until asked, so a link that waited for a position first would never
come up. Commands from the Action and Offboard plugins; what differs between ArduPilot
and PX4 from ``companion.autopilot_flavours``.

Setpoints: velocity through Offboard's set_velocity_ned, position + velocity +
acceleration through set_position_velocity_acceleration_ned. Offboard has no velocity
+ acceleration setpoint, so those go out as raw SET_POSITION_TARGET_LOCAL_NED through
MavlinkDirect (~45 µs each); once the first setpoint went that way every later one
does, and offboard/GUIDED is entered with a raw DO_SET_MODE, so that Offboard's own
20 Hz repeat of its last setpoint never interleaves. Offboard setpoints are set before
``offboard.start()`` (MAVSDK refuses otherwise) and MAVSDK repeats the last one at 20
Hz; leaving offboard is ``offboard.stop()`` (hold) or a mode change (land / RTL),
after which MAVSDK stops streaming.

MAVSDK owns the link, so this back end writes no ``.tlog`` and takes serial links in
MAVSDK's own spelling (``serial:///dev/ttyAMA0:921600``).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
import logging
import math
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any

from companion.autopilot import (
    LINK_TIMEOUT_S,
    MAV_COMP_ID_ONBOARD_COMPUTER,
    FcUrl,
    Flavour,
    LinkHealth,
    Telemetry,
)
from companion.autopilot_flavours import AutopilotFlavour, flavour_from_mavsdk, flavour_of
from companion.fc_requests import ParamClient, TimesyncRequests
from companion.mavframe import POS_VEL_ACC_TYPE_MASK, VEL_ACC_TYPE_MASK, VELOCITY_TYPE_MASK
from companion.mavsdk_feed import MavsdkFeed, mode_name
from shared.aio import AsyncResource
from shared.autopilot_modes import Mode

__all__ = ["LINK_TIMEOUT_S", "MavsdkAutopilot", "mode_name"]

log = logging.getLogger("skyform.agent")

POSITION_RATE_HZ = 50.0
TIMESYNC_PERIOD_S = 1.0
# s, the longest a MAVSDK call blocking a worker thread is awaited (MAVSDK answers an
# unacknowledged command itself after its retries, ~1.5 s); teardown waits as long for it
BLOCKING_CALL_S = 10.0
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_DO_SET_MODE = 176
# Streams asked for through MavlinkDirect (the Telemetry plugin has no set_rate for
# them): message id → Hz, and the flavour's estimator streams (AutopilotFlavour).
DIRECT_STREAMS_HZ = {0: 2.0, 1: 2.0}  # HEARTBEAT (link watch), SYS_STATUS (health)


async def _probe_tcp(host: str, port: int, timeout_s: float = 5.0) -> None:
    """Dial the autopilot's TCP port once and hang up: MAVSDK's ``tcpout://`` takes a
    refused or unreachable port without an error and dials it in the background, so
    without this the agent would wait out its 15 s connect timeout to report "no
    flight-controller link", where pymavlink says at once that the link cannot be
    opened. OSError (refused, unreachable, TimeoutError) when it cannot connect."""
    async with asyncio.timeout(timeout_s):
        _, writer = await asyncio.open_connection(host, port)
    writer.close()
    with contextlib.suppress(OSError):
        await writer.wait_closed()


_ZERO = (0.0, 0.0, 0.0)


class MavsdkAutopilot(MavsdkFeed, LinkHealth, AsyncResource):
    """Async context manager; ``run()`` must be running for anything to happen. What it
    does with the telemetry MAVSDK hands it: :class:`~companion.mavsdk_feed.MavsdkFeed`."""

    def __init__(
        self,
        url: FcUrl,
        sysid: int,
        *,
        expect: Flavour | None = None,
        monotonic: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
    ) -> None:
        self.url = url
        self.sysid = sysid
        self.expect = expect
        self.telemetry = Telemetry()
        self.flavour: Flavour | None = None
        self.handshakes = 0
        self._mono = monotonic
        self._wall = wall
        self._sdk: Any = None
        self._system: Any = None
        self._tel: Any = None
        self._act: Any = None
        self._off: Any = None
        self._md: Any = None  # MavlinkDirectAsync
        self._msg: Any = None  # the MavlinkMessage class
        self._sp: Any = None  # the VelocityNedYaw class
        self._pos: Any = None  # PositionNedYaw
        self._acc: Any = None  # AccelerationNed
        self._connected = asyncio.Event()
        self._setpoint_set = False  # Offboard holds a setpoint (and repeats it)
        self._raw = False  # setpoints go out raw through MavlinkDirect (see the module doc)
        self._offboard = False  # we started offboard and have not left it
        self._params = ParamClient(self._request_param, self._send_param)
        self._syncs = TimesyncRequests()
        # MAVSDK calls that block a worker thread until the autopilot answers: the plugins
        # must outlive them (destroyed under a thread still inside one, teardown hangs).
        self._blocking: set[asyncio.Future[Any]] = set()
        self.sent = 0

    # ---- lifecycle ---------------------------------------------------------------------

    @property
    def profile(self) -> AutopilotFlavour:
        """What this link's flavour does differently (:mod:`companion.autopilot_flavours`)."""
        return flavour_of(self.flavour)

    async def aopen(self) -> None:
        from mavsdk.asyncio import Configuration, Mavsdk

        if self.url.scheme == "tcp":
            await _probe_tcp(self.url.host, self.url.port)
        cfg = Configuration.create_manual(self.sysid, MAV_COMP_ID_ONBOARD_COMPUTER, True)
        self._sdk = Mavsdk(cfg)
        try:
            await self._sdk.add_any_connection(self.url.mavsdk())
        except Exception as exc:
            self._sdk.destroy()
            self._sdk = None
            raise ConnectionError(f"{self.url}: MAVSDK could not open the link ({exc})") from exc

    async def aclose(self) -> None:
        if self._blocking:
            # bounded: MAVSDK gives up on an unanswered command after its own retries
            await asyncio.wait(self._blocking, timeout=BLOCKING_CALL_S)
        for plugin in (self._md, self._off, self._act, self._tel):
            destroy = getattr(plugin, "destroy", None)
            if destroy is not None:
                with contextlib.suppress(Exception):
                    destroy()
        if self._sdk is not None:
            self._sdk.destroy()
            self._sdk = None

    async def run(self) -> None:
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
        from mavsdk.asyncio.plugins.offboard import (
            AccelerationNed,
            OffboardAsync,
            PositionNedYaw,
            VelocityNedYaw,
        )
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        system = None
        while system is None:
            system = await self._sdk.first_autopilot(timeout_s=1.0)
        self._system = system
        kind = int(await system.autopilot_type())
        self.flavour = flavour_from_mavsdk(kind) or self.expect
        self._tel = TelemetryAsync(system)
        self._act = ActionAsync(system)
        self._off = OffboardAsync(system)
        self._md = MavlinkDirectAsync(system)
        self._msg = MavlinkMessage
        self._sp, self._pos, self._acc = VelocityNedYaw, PositionNedYaw, AccelerationNed
        tel, md = self._tel, self._md
        async with asyncio.TaskGroup() as tg:
            subs: list[tuple[str, AsyncIterator[Any], Callable[[Any], None]]] = [
                ("pv", tel.subscribe_position_velocity_ned(), self.on_position_velocity),
                ("armed", tel.subscribe_armed(), self._on_armed),
                ("mode", tel.subscribe_flight_mode(), self._on_mode),
                ("landed", tel.subscribe_landed_state(), self.on_landed_state),
                ("battery", tel.subscribe_battery(), self._on_battery),
                ("health", tel.subscribe_health(), self._on_health),
                ("home", tel.subscribe_home(), self._on_home),
            ]
            for name, gen, fn in subs:
                tg.create_task(self._pump(gen, fn), name=f"fc-{name}")
            for name in (
                "HEARTBEAT", "SYSTEM_TIME", "TIMESYNC", "EKF_STATUS_REPORT",
                "ESTIMATOR_STATUS", "GPS_RAW_INT", "PARAM_VALUE",
            ):  # fmt: skip
                tg.create_task(
                    self._pump(md.subscribe_message(name), self._on_direct), name=f"fc-{name}"
                )
            tg.create_task(self._watch_loop(), name="fc-watch")
            tg.create_task(self._timesync_loop(), name="fc-timesync")

    async def _call(self, call: Callable[[], Awaitable[Any]]) -> Any:
        """Await a MAVSDK call that runs in a worker thread, within BLOCKING_CALL_S
        (TimeoutError past it); cancelling the caller leaves the call to finish on its own,
        and teardown waits for it."""
        fut = asyncio.ensure_future(call())
        self._blocking.add(fut)
        fut.add_done_callback(self._blocking.discard)
        async with asyncio.timeout(BLOCKING_CALL_S):
            return await asyncio.shield(fut)

    @staticmethod
    async def _pump(gen: AsyncIterator[Any], fn: Callable[[Any], None]) -> None:
        async for item in gen:
            fn(item)

    async def _watch_loop(self) -> None:
        """Handshake (stream rates) as soon as the autopilot's heartbeat is heard, again
        each time it returns after a silence."""
        was_ok = False
        while True:
            ok = self.heartbeat_ok()
            if ok and not was_ok:
                await self._handshake()
                self.handshakes += 1
                self._connected.set()
            elif not ok:
                self._connected.clear()
            was_ok = ok
            await asyncio.sleep(0.1)

    async def _handshake(self) -> None:
        tel = self._tel
        refused = False
        for setter, hz in (
            (tel.set_rate_position_velocity_ned, POSITION_RATE_HZ),  # LOCAL_POSITION_NED
            (tel.set_rate_position, 1.0),  # GLOBAL_POSITION_INT
            (tel.set_rate_battery, 1.0),
            (tel.set_rate_landed_state, 2.0),  # EXTENDED_SYS_STATE
            (tel.set_rate_unix_epoch_time, 1.0),  # SYSTEM_TIME
            (tel.set_rate_gps_info, 1.0),  # GPS_RAW_INT
        ):
            try:
                await self._call(functools.partial(setter, hz))
            except Exception as exc:  # a refused rate is not fatal: defaults still stream
                log.info("MAVSDK stream rate refused: %s", exc)
                refused = True
        extra = self.profile.estimator_streams
        for msg_id, hz in (DIRECT_STREAMS_HZ | extra).items():
            res = await self._command(MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), 1e6 / hz)
            refused |= msg_id not in extra and res != 0
        if refused:
            for stream, hz in self.profile.fallback_streams:
                self._direct(
                    "REQUEST_DATA_STREAM",
                    {"target_system": self.sysid, "target_component": 1, "req_stream_id": stream,
                     "req_message_rate": hz, "start_stop": 1},
                )  # fmt: skip

    async def _timesync_loop(self) -> None:
        """A TIMESYNC request every second while the autopilot is heard (ts1: the local
        UTC in ns, echoed by the answer; see Telemetry.record_timesync). MAVSDK's own
        timesync answers carry its ts1, not ours, and are not taken."""
        while True:
            if self.heartbeat_ok() and self._md is not None:
                ts1 = self._syncs.request(self._wall())
                self._direct(
                    "TIMESYNC",
                    {"tc1": 0, "ts1": ts1, "target_system": self.sysid, "target_component": 1},
                )
            await asyncio.sleep(TIMESYNC_PERIOD_S)

    def _direct(self, name: str, fields: dict[str, Any]) -> bool:
        """Send one message through MavlinkDirect (a synchronous C call that queues it,
        no network wait); False when it was refused."""
        if self._md is None:
            return False
        msg = self._msg(
            name, self.sysid, MAV_COMP_ID_ONBOARD_COMPUTER, self.sysid, 1, json.dumps(fields)
        )
        try:
            self._md._plugin.send_message(msg)
        except Exception as exc:  # never let a send raise into the caller
            log.debug("MAVSDK direct %s refused: %s", name, exc)
            return False
        return True

    async def _command(self, cmd: int, *params: float) -> int:
        """COMMAND_LONG through MavlinkDirect (resent by MAVSDK until acknowledged):
        MAV_RESULT, or -1 when unanswered or refused locally."""
        p = [*params, *([0.0] * (7 - len(params)))]
        fields = {"target_system": self.sysid, "target_component": 1, "command": cmd,
                  "confirmation": 0} | {f"param{i + 1}": v for i, v in enumerate(p)}  # fmt: skip
        msg = self._msg(
            "COMMAND_LONG", self.sysid, MAV_COMP_ID_ONBOARD_COMPUTER, self.sysid, 1,
            json.dumps(fields),
        )  # fmt: skip
        try:
            async with asyncio.timeout(5.0):
                ack = await self._md.send_command(msg)
            return int(json.loads(ack.fields_json or "{}").get("result", -1))
        except Exception as exc:  # MavlinkDirectError, TimeoutError, a bad JSON answer
            log.debug("MAVSDK command %d: %s", cmd, exc)
            return -1

    # ---- commands ----------------------------------------------------------------------

    async def _try(self, call: Callable[[], Any], what: str) -> bool:
        from mavsdk.asyncio import MavsdkError

        if self._system is None:
            return False
        try:
            await self._call(call)
        except (MavsdkError, TimeoutError) as exc:
            log.warning("MAVSDK %s failed: %s", what, exc or "no answer")
            return False
        return True

    async def arm(self) -> bool:
        return await self._try(lambda: self._act.arm(), "arm")

    async def takeoff(self, rel_alt: float) -> bool:
        if not await self._try(lambda: self._act.set_takeoff_altitude(rel_alt), "takeoff alt"):
            return False
        return await self._try(lambda: self._act.takeoff(), "takeoff")

    @property
    def _raw_profile(self) -> AutopilotFlavour:
        """The flavour raw mode changes are asked in (PX4's numbers when none is known)."""
        return flavour_of(self.flavour or Flavour.PX4)

    async def _set_mode(self, mode: Mode) -> bool:
        """A raw DO_SET_MODE for ``mode`` (see the module docstring); True when accepted."""
        return await self._command(MAV_CMD_DO_SET_MODE, *self._raw_profile.mode_request(mode)) == 0

    async def start_offboard(self) -> bool:
        """PX4 OFFBOARD / ArduPilot GUIDED; a setpoint is always set first (raw
        setpoints: a raw DO_SET_MODE, see the module docstring)."""
        if self._off is None:
            return False
        if self._raw:
            ok = await self._set_mode(self._raw_profile.guided_mode)
            self._offboard = ok
            return ok
        if not self._setpoint_set:
            self.send_velocity((0.0, 0.0, 0.0), 0.0)
        ok = await self._try(lambda: self._off.start(), "offboard start")
        self._offboard = ok
        return ok

    def send_velocity(self, vel_ned: tuple[float, float, float], yaw: float) -> None:
        """A velocity setpoint, NED [m/s], yaw [rad]."""
        if self._off is None:
            return
        if self._raw:
            self._raw_setpoint(VELOCITY_TYPE_MASK, _ZERO, vel_ned, _ZERO, yaw)
            return
        sp = self._sp(float(vel_ned[0]), float(vel_ned[1]), float(vel_ned[2]), math.degrees(yaw))
        try:
            self._off._plugin.set_velocity_ned(sp)  # synchronous C call, no network wait
        except Exception as exc:  # never let a setpoint raise into the control loop
            log.debug("MAVSDK setpoint refused: %s", exc)
            return
        self._setpoint_set = True
        self.sent += 1

    def send_setpoint(
        self,
        vel_ned: tuple[float, float, float],
        yaw: float,
        accel_ned: tuple[float, float, float] | None = None,
        pos_ned: tuple[float, float, float] | None = None,
    ) -> None:
        """A setpoint in the autopilot's LOCAL_NED frame: velocity [m/s] with the
        acceleration feed-forward [m/s²] where given, and the position [m] (with
        velocity and acceleration, zero acceleration when none is given) where given.
        Velocity + acceleration has no Offboard call: raw (see the module docstring),
        unless Offboard already streams, when the acceleration is dropped."""
        if self._off is None:
            return
        if pos_ned is not None:
            if self._raw:
                self._raw_setpoint(POS_VEL_ACC_TYPE_MASK, pos_ned, vel_ned, accel_ned or _ZERO, yaw)
                return
            a = accel_ned or _ZERO
            deg = math.degrees(yaw)
            try:  # synchronous C calls, no network wait
                self._off._plugin.set_position_velocity_acceleration_ned(
                    self._pos(float(pos_ned[0]), float(pos_ned[1]), float(pos_ned[2]), deg),
                    self._sp(float(vel_ned[0]), float(vel_ned[1]), float(vel_ned[2]), deg),
                    self._acc(float(a[0]), float(a[1]), float(a[2])),
                )
            except Exception as exc:  # never let a setpoint raise into the control loop
                log.debug("MAVSDK setpoint refused: %s", exc)
                return
            self._setpoint_set = True
            self.sent += 1
            return
        if accel_ned is not None and (self._raw or not self._setpoint_set):
            self._raw = True
            self._raw_setpoint(VEL_ACC_TYPE_MASK, _ZERO, vel_ned, accel_ned, yaw)
            return
        self.send_velocity(vel_ned, yaw)

    def _raw_setpoint(
        self,
        mask: int,
        pos: tuple[float, float, float],
        vel: tuple[float, float, float],
        acc: tuple[float, float, float],
        yaw: float,
    ) -> None:
        fields = {
            "time_boot_ms": int(self._mono() * 1000) & 0xFFFFFFFF,
            "target_system": self.sysid, "target_component": 1, "coordinate_frame": 1,
            "type_mask": mask, "x": pos[0], "y": pos[1], "z": pos[2],
            "vx": vel[0], "vy": vel[1], "vz": vel[2], "afx": acc[0], "afy": acc[1],
            "afz": acc[2], "yaw": yaw, "yaw_rate": 0.0,
        }  # fmt: skip
        if self._direct("SET_POSITION_TARGET_LOCAL_NED", fields):
            self.sent += 1

    # ---- parameters --------------------------------------------------------------------

    def _request_param(self, name: str) -> None:
        self._direct(
            "PARAM_REQUEST_READ",
            {"target_system": self.sysid, "target_component": 1, "param_id": name,
             "param_index": -1},
        )  # fmt: skip

    def _send_param(self, name: str, value: float, param_type: int) -> None:
        self._direct(
            "PARAM_SET",
            {"target_system": self.sysid, "target_component": 1, "param_id": name,
             "param_value": value, "param_type": param_type},
        )  # fmt: skip

    async def read_params(self, names: list[str]) -> dict[str, float]:
        """The values [the parameter's own units] of those of ``names`` the autopilot
        answered, through MavlinkDirect (:meth:`~companion.fc_requests.ParamClient.read`)."""
        if self._md is None:
            return {}
        return await self._params.read(names)

    async def set_param(self, name: str, value: float) -> bool:
        """True when the autopilot echoed ``value``
        (:meth:`~companion.fc_requests.ParamClient.set`)."""
        return await self._params.set(name, value)

    async def hold(self) -> bool:
        if self._raw:
            self._offboard = False
            return await self._set_mode(self._raw_profile.hold_mode)
        if self._offboard:
            self._offboard = False
            if await self._try(lambda: self._off.stop(), "offboard stop"):
                return True  # MAVSDK's stop is PX4 AUTO.LOITER / ArduPilot BRAKE
        return await self._try(lambda: self._act.hold(), "hold")

    async def land(self) -> bool:
        self._offboard = False
        return await self._try(lambda: self._act.land(), "land")

    async def rtl(self) -> bool:
        self._offboard = False
        return await self._try(lambda: self._act.return_to_launch(), "rtl")

    def set_led(self, rgb: tuple[int, int, int]) -> None:
        return  # no LED plugin in MAVSDK; the pymavlink back end sends LED_CONTROL
