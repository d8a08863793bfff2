"""The :class:`~companion.autopilot.Autopilot` over pymavlink's codec and asyncio transports.

Identifies as MAV_TYPE_ONBOARD_CONTROLLER (component 191), detects the flavour from
the first autopilot HEARTBEAT, asks for the streams it needs with
SET_MESSAGE_INTERVAL (falling back to REQUEST_DATA_STREAM on ArduPilot when a
rate is refused or unanswered) as soon as the autopilot's heartbeat is heard — before
waiting for any data: ArduPilot streams nothing on a port until asked — and redoes
that handshake whenever the heartbeat returns after a silence. It measures the
autopilot's clock through TIMESYNC (sent every second, answered by ArduPilot and
PX4), reads and writes parameters, and sends setpoints with velocity, velocity +
acceleration, or position + velocity + acceleration. Every received and sent packet
can be written to a ``.tlog``. What differs between ArduPilot and PX4 comes from
``companion.autopilot_flavours``; what it does with what it receives is
``companion.pymavlink_rx``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import time
from collections.abc import Callable
from typing import Any

from companion.autopilot import (
    LINK_TIMEOUT_S,
    MAV_COMP_ID_ONBOARD_COMPUTER,
    MAV_TYPE_ONBOARD_CONTROLLER,
    FcUrl,
    Flavour,
    LinkHealth,
    Telemetry,
)
from companion.autopilot_flavours import AutopilotFlavour, flavour_of
from companion.fc_requests import ParamClient, TimesyncRequests
from companion.mavframe import (
    POS_VEL_ACC_TYPE_MASK,
    VEL_ACC_TYPE_MASK,
    VELOCITY_TYPE_MASK,
    pack_setpoint,
)
from companion.pymavlink_rx import MavlinkReceiver
from companion.tlog import TlogWriter
from shared.aio import AsyncResource
from shared.autopilot_modes import Mode
from shared.mavlink_dialect import mav
from shared.net.udp import UdpSocket, resolve_ipv4
from shared.rate_limit import TokenBucket

__all__ = [
    "LINK_TIMEOUT_S",
    "POS_VEL_ACC_TYPE_MASK",
    "STREAM_RATES_HZ",
    "VELOCITY_TYPE_MASK",
    "VEL_ACC_TYPE_MASK",
    "PymavlinkAutopilot",
]

log = logging.getLogger("skyform.agent")

# What the agent reads, at the rate it needs it: only the controller's input
# (LOCAL_POSITION_NED) streams at the control rate; the link watch (HEARTBEAT, 2 Hz
# against a 1.5 s timeout), landed state and health at 2 Hz, the rest at 1 Hz. Streams
# the agent never reads are turned off on its link (0 Hz: interval -1), so neither
# the autopilot nor the agent spends a packet on them: ATTITUDE (10 Hz by default)
# GPS_RAW_INT at 1 Hz: the fix type the readiness wait reports.
STREAM_RATES_HZ: dict[int, float] = {
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
    mav.MAVLINK_MSG_ID_HEARTBEAT: 2.0,
    mav.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    mav.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 1.0,  # only its home altitude is read
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mav.MAVLINK_MSG_ID_ATTITUDE: 0.0,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
}
TIMESYNC_PERIOD_S = 1.0
# datagrams a second from senders other than the autopilot's address (UDP), parsed at the
# most: a flood from elsewhere on the network costs a bounded share of the loop
STRANGER_RATE_HZ = 50.0


async def resolve_udp(host: str, port: int, timeout_s: float = 5.0) -> tuple[str, int]:
    """:func:`~shared.net.udp.resolve_ipv4` off the event loop, within ``timeout_s``, so
    that a flight controller's name that does not resolve is not read as one that never
    answers.
    OSError (gaierror, TimeoutError) when it does not resolve."""
    async with asyncio.timeout(timeout_s):
        return await asyncio.to_thread(resolve_ipv4, host, port)


_ZERO = (0.0, 0.0, 0.0)


class PymavlinkAutopilot(MavlinkReceiver, LinkHealth, AsyncResource):
    """Async context manager; ``run()`` must be running for anything to happen. What it
    does with what the autopilot sends: :class:`~companion.pymavlink_rx.MavlinkReceiver`."""

    def __init__(
        self,
        url: FcUrl,
        sysid: int,
        *,
        expect: Flavour | None = None,
        tlog: TlogWriter | None = None,
        monotonic: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
    ) -> None:
        self.url = url
        self.sysid = sysid  # the vehicle's system id; the agent uses the same one
        self.expect = expect
        self.telemetry = Telemetry()
        self.flavour: Flavour | None = None
        self.handshakes = 0
        self.codec: Any = mav.MAVLink(
            None, srcSystem=sysid, srcComponent=MAV_COMP_ID_ONBOARD_COMPUTER
        )
        self.codec.robust_parsing = True
        self._mono = monotonic
        self._wall = wall
        self._tlog = tlog
        self._transport: UdpSocket | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._reader: asyncio.StreamReader | None = None
        self._peer: tuple[str, int] | None = None
        self._serial: Any = None  # pymavlink mavserial
        self._serial_fd = -1
        self.dropped = 0  # writes a full serial buffer refused
        self._acks: dict[int, asyncio.Future[int]] = {}
        self._params = ParamClient(self._request_param, self._send_param)
        self._syncs = TimesyncRequests()
        self._connected = asyncio.Event()
        self._was_ok = False
        self.sent = 0
        self.received = 0
        self.bad = 0
        self.strangers = TokenBucket(STRANGER_RATE_HZ, STRANGER_RATE_HZ)

    # ---- lifecycle ---------------------------------------------------------------------

    @property
    def profile(self) -> AutopilotFlavour:
        """What this link's flavour does differently (:mod:`companion.autopilot_flavours`)."""
        return flavour_of(self.flavour)

    async def aopen(self) -> None:
        u = self.url
        if u.scheme == "udpout":
            self._peer = await resolve_udp(u.host, u.port)
            self._transport = UdpSocket.bind("0.0.0.0", 0, self.on_datagram)
        elif u.scheme == "udpin":
            self._transport = UdpSocket.bind(u.host, u.port, self.on_datagram)
        elif u.scheme == "tcp":
            async with asyncio.timeout(5.0):
                self._reader, self._writer = await asyncio.open_connection(u.host, u.port)
        else:
            self._open_serial()

    def _open_serial(self) -> None:
        """``serial:DEV:BAUD`` through pymavlink's serial support (pyserial underneath);
        the event loop watches the port's descriptor, writes never block the loop."""
        from shared.mavlink_dialect import mavutil

        try:
            self._serial = mavutil.mavserial(
                self.url.device, baud=self.url.baud, source_system=self.sysid,
                source_component=MAV_COMP_ID_ONBOARD_COMPUTER,
            )  # fmt: skip
        except Exception as exc:  # serial.SerialException, OSError
            raise ConnectionError(f"{self.url}: cannot open the serial port ({exc})") from exc
        fd = self._serial.port.fileno()
        os.set_blocking(fd, False)
        self._serial_fd = fd
        asyncio.get_running_loop().add_reader(fd, self._serial_rx)

    def _serial_rx(self) -> None:
        try:
            data = os.read(self._serial_fd, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""  # the port went away (EIO on a closed pty, unplugged adapter)
        if data:
            self.on_datagram(data, ("serial", 0))

    async def aclose(self) -> None:
        if self._transport is not None:
            self._transport.close()
        if self._serial is not None:
            asyncio.get_running_loop().remove_reader(self._serial_fd)
            self._serial.close()
            self._serial = None
        if self._writer is not None:
            self._writer.close()
            with contextlib.suppress(OSError, asyncio.TimeoutError):
                async with asyncio.timeout(1.0):
                    await self._writer.wait_closed()

    @property
    def local_port(self) -> int:
        assert self._transport is not None
        return int(self._transport.get_extra_info("sockname")[1])

    async def run(self) -> None:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._heartbeat_loop(), name="fc-heartbeat")
            tg.create_task(self._watch_loop(), name="fc-watch")
            tg.create_task(self._timesync_loop(), name="fc-timesync")
            if self.url.scheme == "tcp":
                tg.create_task(self._tcp_rx(), name="fc-tcp-rx")

    async def _tcp_rx(self) -> None:
        """Read the TCP link; when the autopilot (or a router between) drops it, the link
        is down (``link_ok`` goes False on the silence, as for UDP) and is dialled again
        with backoff: a dropped TCP link in flight must not end the agent."""
        backoff = 0.5
        while True:
            reader = self._reader
            try:
                data = await reader.read(4096) if reader is not None else b""
            except OSError as exc:
                log.warning("%s: TCP link lost (%s)", self.url, exc)
                data = b""
            if data:
                backoff = 0.5
                self.on_datagram(data, ("tcp", 0))
                continue
            if self._writer is not None:
                self._writer.close()
            self._reader = self._writer = None
            await asyncio.sleep(backoff)
            backoff = min(backoff * 2.0, 5.0)
            try:
                async with asyncio.timeout(5.0):
                    self._reader, self._writer = await asyncio.open_connection(
                        self.url.host, self.url.port
                    )
                log.info("%s: TCP link re-established", self.url)
            except (OSError, TimeoutError):
                pass

    async def _heartbeat_loop(self) -> None:
        while True:
            self._send(
                mav.MAVLink_heartbeat_message(
                    MAV_TYPE_ONBOARD_CONTROLLER,
                    mav.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    mav.MAV_STATE_ACTIVE,
                    3,
                )
            )
            await asyncio.sleep(1.0)

    async def _timesync_loop(self) -> None:
        """A TIMESYNC request every second while the autopilot is heard (ts1: the local
        UTC in ns, which the answer echoes; see Telemetry.record_timesync)."""
        while True:
            if self.heartbeat_ok():
                ts1 = self._syncs.request(self._wall())
                self._send(mav.MAVLink_timesync_message(0, ts1))
            await asyncio.sleep(TIMESYNC_PERIOD_S)

    async def _watch_loop(self) -> None:
        """Handshake (stream requests) as soon as the autopilot's heartbeat is heard, and
        again each time it returns after a silence: the streams are asked for before
        any of them is waited on."""
        while True:
            ok = self.heartbeat_ok()
            if ok and not self._was_ok:
                await self._handshake()
                self.handshakes += 1
                self._connected.set()
            self._was_ok = ok
            if not ok:
                self._connected.clear()
            await asyncio.sleep(0.1)

    async def _handshake(self) -> None:
        refused = False
        extra = self.profile.estimator_streams
        for msg_id, hz in (STREAM_RATES_HZ | extra).items():
            interval = 1e6 / hz if hz > 0 else -1.0  # -1: stream off
            res = await self._command(
                mav.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), interval, tries=2, wait=0.3
            )
            # "off" refused, or a flavour's own estimator message: harmless
            refused |= hz > 0 and msg_id not in extra and res != mav.MAV_RESULT_ACCEPTED
        if refused:
            for stream, hz in self.profile.fallback_streams:
                self._send(mav.MAVLink_request_data_stream_message(self.sysid, 1, stream, hz, 1))

    # ---- send --------------------------------------------------------------------------

    def _send(self, msg: Any) -> None:
        self._write(msg.pack(self.codec))

    def _write(self, buf: bytes) -> None:
        """Send one packed frame (its sequence number is the codec's: advance it)."""
        self.codec.seq = (self.codec.seq + 1) % 256
        if self._tlog is not None:
            self._tlog.write(buf, self._wall())
        if self._transport is not None and self._peer is not None:
            self._transport.sendto(buf, self._peer)
        elif self._writer is not None and not self._writer.is_closing():
            self._writer.write(buf)
        elif self._serial is not None:
            try:
                if os.write(self._serial_fd, buf) < len(buf):
                    self.dropped += 1  # a partial frame: the parser on the far side resyncs
            except (BlockingIOError, InterruptedError):
                self.dropped += 1
            except OSError:
                self.dropped += 1
        self.sent += 1

    async def _command(self, cmd: int, *params: float, tries: int = 3, wait: float = 0.5) -> int:
        """COMMAND_LONG with resends until acknowledged; MAV_RESULT, or -1 when unanswered."""
        p = [*params, *([0.0] * (7 - len(params)))]
        fut: asyncio.Future[int] = asyncio.get_running_loop().create_future()
        self._acks[cmd] = fut
        try:
            for k in range(tries):
                self._send(mav.MAVLink_command_long_message(self.sysid, 1, cmd, k, *p))
                try:
                    async with asyncio.timeout(wait):
                        return await asyncio.shield(fut)
                except TimeoutError:
                    continue
            return -1
        finally:
            if self._acks.get(cmd) is fut:
                del self._acks[cmd]

    async def _ok(self, cmd: int, *params: float) -> bool:
        return bool(await self._command(cmd, *params) == mav.MAV_RESULT_ACCEPTED)

    async def _set_mode(self, mode: Mode) -> bool:
        return await self._ok(mav.MAV_CMD_DO_SET_MODE, *self.profile.mode_request(mode))

    async def arm(self) -> bool:
        """Arm, in the flavour's arming mode first where it has one (ArduPilot GUIDED)."""
        arm_mode = self.profile.arm_mode
        if arm_mode is not None and not await self._set_mode(arm_mode):
            return False
        return await self._ok(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)

    async def takeoff(self, rel_alt: float) -> bool:
        """Climb to ``rel_alt`` [m] above home."""
        params = self.profile.takeoff_params(rel_alt, self.telemetry.home_amsl)
        return await self._ok(mav.MAV_CMD_NAV_TAKEOFF, *params)

    async def start_offboard(self) -> bool:
        """GUIDED (ArduPilot) / OFFBOARD (PX4: only once setpoints stream)."""
        return await self._set_mode(self.profile.guided_mode)

    def send_velocity(self, vel_ned: tuple[float, float, float], yaw: float) -> None:
        """A velocity setpoint, NED [m/s], yaw [rad]."""
        self._setpoint(VELOCITY_TYPE_MASK, _ZERO, vel_ned, _ZERO, yaw)

    def send_setpoint(
        self,
        vel_ned: tuple[float, float, float],
        yaw: float,
        accel_ned: tuple[float, float, float] | None = None,
        pos_ned: tuple[float, float, float] | None = None,
    ) -> None:
        """A setpoint in the autopilot's LOCAL_NED frame: velocity [m/s] with the
        acceleration feed-forward [m/s²] where given, and the position [m] (with
        velocity and acceleration, zero acceleration when none is given) where given."""
        if pos_ned is not None:
            self._setpoint(POS_VEL_ACC_TYPE_MASK, pos_ned, vel_ned, accel_ned or _ZERO, yaw)
        elif accel_ned is not None:
            self._setpoint(VEL_ACC_TYPE_MASK, _ZERO, vel_ned, accel_ned, yaw)
        else:
            self._setpoint(VELOCITY_TYPE_MASK, _ZERO, vel_ned, _ZERO, yaw)

    def _setpoint(
        self,
        mask: int,
        pos: tuple[float, float, float],
        vel: tuple[float, float, float],
        acc: tuple[float, float, float],
        yaw: float,
    ) -> None:
        ms = int(self._mono() * 1000) & 0xFFFFFFFF
        c = self.codec
        if not c.signing.sign_outgoing:  # the common case, framed by hand (mavframe.py)
            self._write(
                pack_setpoint(
                    c.seq, self.sysid, MAV_COMP_ID_ONBOARD_COMPUTER, ms, self.sysid, 1,
                    mav.MAV_FRAME_LOCAL_NED, mask, vel, yaw, pos, acc,
                )
            )  # fmt: skip
            return
        self._send(
            mav.MAVLink_set_position_target_local_ned_message(
                ms, self.sysid, 1, mav.MAV_FRAME_LOCAL_NED, mask,
                pos[0], pos[1], pos[2], vel[0], vel[1], vel[2], acc[0], acc[1], acc[2], yaw, 0,
            )
        )  # fmt: skip

    # ---- parameters --------------------------------------------------------------------

    def _request_param(self, name: str) -> None:
        self._send(mav.MAVLink_param_request_read_message(self.sysid, 1, name.encode(), -1))

    def _send_param(self, name: str, value: float, param_type: int) -> None:
        self._send(mav.MAVLink_param_set_message(self.sysid, 1, name.encode(), value, param_type))

    async def read_params(self, names: list[str]) -> dict[str, float]:
        """The values [the parameter's own units] of those of ``names`` the autopilot
        answered (:meth:`~companion.fc_requests.ParamClient.read`)."""
        return await self._params.read(names)

    async def set_param(self, name: str, value: float) -> bool:
        """True when the autopilot echoed ``value``
        (:meth:`~companion.fc_requests.ParamClient.set`)."""
        return await self._params.set(name, value)

    async def hold(self) -> bool:
        """The flavour's hold (PX4 AUTO.LOITER, ArduCopter BRAKE: then the agent may land)."""
        return await self._set_mode(self.profile.hold_mode)

    async def land(self) -> bool:
        return await self._ok(mav.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)

    async def rtl(self) -> bool:
        return await self._ok(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH)

    def set_led(self, rgb: tuple[int, int, int]) -> None:
        custom = bytes(rgb) + bytes(21)
        self._send(mav.MAVLink_led_control_message(self.sysid, 1, 0, 255, 3, custom))
