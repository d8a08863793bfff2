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
can be written to a ``.tlog``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any

from companion.autopilot import (
    MAV_COMP_ID_ONBOARD_COMPUTER,
    MAV_TYPE_ONBOARD_CONTROLLER,
    FcUrl,
    Flavour,
    Telemetry,
    flavour_from_heartbeat,
)
from companion.mavframe import decode_local_position, pack_setpoint
from companion.tlog import TlogWriter
from companion.udp import UdpSocket, resolve_ipv4
from shared.mavlink_dialect import mav
from shared.mavlink_frame import frames_fit, parse_datagram
from shared.rate_limit import TokenBucket

__all__ = [
    "FLAVOUR_STREAMS_HZ",
    "LINK_TIMEOUT_S",
    "POS_VEL_ACC_TYPE_MASK",
    "STREAM_RATES_HZ",
    "VELOCITY_TYPE_MASK",
    "VEL_ACC_TYPE_MASK",
    "PymavlinkAutopilot",
    "decode_mode",
]

log = logging.getLogger("skyform.agent")

LINK_TIMEOUT_S = 1.5  # no HEARTBEAT/position for this long: the link is lost
REBOOT_STEP_S = 1.0  # a position sample's boot time this far back [s]: a restart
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
# The estimator's health, per flavour (the other flavour does not know the message; a
# refusal of one of these is no reason for the REQUEST_DATA_STREAM fallback).
FLAVOUR_STREAMS_HZ: dict[Flavour, dict[int, float]] = {
    Flavour.ARDUPILOT: {mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 2.0},
    Flavour.PX4: {mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 1.0},
}
# SET_POSITION_TARGET_LOCAL_NED type_mask bits set = fields ignored: position 0x7,
# velocity 0x38, acceleration 0x1C0, yaw 0x400, yaw rate 0x800. Yaw always used (see
# README, yaw policy), yaw rate never.
VELOCITY_TYPE_MASK = 0x7 | 0x1C0 | 0x800  # velocity only
VEL_ACC_TYPE_MASK = 0x7 | 0x800  # velocity + acceleration feed-forward
POS_VEL_ACC_TYPE_MASK = 0x800  # position + velocity + acceleration
TIMESYNC_PERIOD_S = 1.0
# datagrams a second from senders other than the autopilot's address (UDP), parsed at the
# most: a flood from elsewhere on the network costs a bounded share of the loop
STRANGER_RATE_HZ = 50.0
PARAM_TIMEOUT_S = 0.7  # one PARAM_REQUEST_READ / PARAM_SET round, then asked again
LED_VALUE_NAME = "LED_RGB"  # NAMED_VALUE_INT the vehicle reports its LED colour in, 0xRRGGBB
# "manual": a mode the pilot flies on the sticks, which neither the agent nor an
# autopilot failsafe ever selects (ArduCopter STABILIZE, ACRO, ALT_HOLD, LOITER, DRIFT,
# SPORT, FLIP, AUTOTUNE, POSHOLD, FLOWHOLD, ZIGZAG, TURTLE; the agent's hold is BRAKE):
# the autopilot found in one means a pilot took the vehicle over (see Agent._tick).
_APM_MODES = {4: "guided", 17: "hold", 6: "rtl", 9: "land"} | dict.fromkeys(
    (0, 1, 2, 5, 11, 13, 14, 15, 16, 22, 24, 28), "manual"
)
_PX4_MODES = {(6, 0): "guided", (4, 3): "hold", (4, 5): "rtl", (4, 6): "land", (4, 2): "takeoff"}
# PX4 main modes MANUAL, ALTCTL, POSCTL (and its ORBIT), ACRO, STABILIZED, RATTITUDE.
_PX4_MANUAL = frozenset((1, 2, 3, 5, 7, 8))


def decode_mode(flavour: Flavour | None, custom_mode: int) -> str:
    """HEARTBEAT.custom_mode → "guided" / "hold" / "land" / "rtl" / "takeoff" /
    "manual" (a pilot's stick mode) / "other"."""
    if flavour is Flavour.ARDUPILOT:
        return _APM_MODES.get(custom_mode, "other")
    if flavour is Flavour.PX4:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        if main in _PX4_MANUAL:
            return "manual"
        return _PX4_MODES.get((main, sub if main == 4 else 0), "other")
    return "other"


async def resolve_udp(host: str, port: int, timeout_s: float = 5.0) -> tuple[str, int]:
    """:func:`~companion.udp.resolve_ipv4` off the event loop, within ``timeout_s``: a
    flight controller's name that did not resolve read as one that never answered.
    OSError (gaierror, TimeoutError) when it does not resolve."""
    async with asyncio.timeout(timeout_s):
        return await asyncio.to_thread(resolve_ipv4, host, port)


_ZERO = (0.0, 0.0, 0.0)


class PymavlinkAutopilot:
    """Async context manager; ``run()`` must be running for anything to happen."""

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
        self._params: dict[str, asyncio.Future[tuple[float, int]]] = {}
        self._param_types: dict[str, int] = {}
        self._sync_sent: dict[int, float] = {}  # TIMESYNC ts1 [ns] → local UTC sent [s]
        self._connected = asyncio.Event()
        self._was_ok = False
        self.sent = 0
        self.received = 0
        self.bad = 0
        self.strangers = TokenBucket(STRANGER_RATE_HZ, STRANGER_RATE_HZ)

    # ---- lifecycle ---------------------------------------------------------------------

    async def __aenter__(self) -> PymavlinkAutopilot:
        u = self.url
        if u.scheme == "udpout":
            self._peer = await resolve_udp(u.host, u.port)
            self._transport = UdpSocket.bind("0.0.0.0", 0, self._on_datagram)
        elif u.scheme == "udpin":
            self._transport = UdpSocket.bind(u.host, u.port, self._on_datagram)
        elif u.scheme == "tcp":
            async with asyncio.timeout(5.0):
                self._reader, self._writer = await asyncio.open_connection(u.host, u.port)
        else:
            self._open_serial()
        return self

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
            self._on_datagram(data, ("serial", 0))

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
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
                self._on_datagram(data, ("tcp", 0))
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
                now = self._wall()
                ts1 = int(now * 1e9)
                self._sync_sent[ts1] = now
                while len(self._sync_sent) > 8:
                    del self._sync_sent[next(iter(self._sync_sent))]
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
        extra = FLAVOUR_STREAMS_HZ.get(self.flavour, {}) if self.flavour is not None else {}
        for msg_id, hz in (STREAM_RATES_HZ | extra).items():
            interval = 1e6 / hz if hz > 0 else -1.0  # -1: stream off
            res = await self._command(
                mav.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), interval, tries=2, wait=0.3
            )
            # "off" refused, or a flavour's own estimator message: harmless
            refused |= hz > 0 and msg_id not in extra and res != mav.MAV_RESULT_ACCEPTED
        if refused and self.flavour is Flavour.ARDUPILOT:
            for stream, hz in ((mav.MAV_DATA_STREAM_POSITION, 50), (mav.MAV_DATA_STREAM_ALL, 4)):
                self._send(mav.MAVLink_request_data_stream_message(self.sysid, 1, stream, hz, 1))

    async def wait_connected(self) -> None:
        """Until the autopilot's heartbeat is heard and its streams were asked for."""
        await self._connected.wait()

    def heartbeat_ok(self) -> bool:
        """The autopilot's HEARTBEAT heard within LINK_TIMEOUT_S (with or without data)."""
        return self._mono() - self.telemetry.heartbeat_time < LINK_TIMEOUT_S

    def link_ok(self) -> bool:
        """Heartbeat and position both fresh: what flying on this link needs."""
        return self.heartbeat_ok() and self._mono() - self.telemetry.pos_time < LINK_TIMEOUT_S

    # ---- receive -----------------------------------------------------------------------

    def _on_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        if self._transport is not None:  # UDP: a datagram holds whole frames
            if (
                self._peer is not None
                and addr != self._peer
                and not self.strangers.take(self._mono())
            ):
                return  # from elsewhere, past its share (counted in strangers.refused)
            lp = decode_local_position(data, self.sysid)
            if lp is not None:  # the control loop's input, framed by hand (mavframe.py)
                if self.url.scheme == "udpin":
                    self._peer = addr
                self.received += 1
                if self._tlog is not None:
                    self._tlog.write(data, self._wall())
                self._position(*lp)
                return
            if not frames_fit(data):  # not whole frames: refused before pymavlink
                self.bad += 1
                return
        try:
            msgs = (
                parse_datagram(self.codec, data)  # drops what a bad datagram left behind
                if self._transport is not None
                else self.codec.parse_buffer(data)  # TCP, serial: frames span reads
            )
        except mav.MAVError:
            self.bad += 1
            return
        for m in msgs or ():
            if m.get_type() == "BAD_DATA" or m.get_srcSystem() != self.sysid:
                continue
            if self.url.scheme == "udpin":
                self._peer = addr
            self.received += 1
            if self._tlog is not None:
                self._tlog.write(m.get_msgbuf(), self._wall())
            self._handle(m)

    def _handle(self, m: Any) -> None:
        t = self.telemetry
        typ = m.get_type()
        if typ == "LOCAL_POSITION_NED":
            self._position(m.time_boot_ms, m.x, m.y, m.z, m.vx, m.vy, m.vz)
        elif typ == "HEARTBEAT":
            if m.get_srcComponent() != 1 or m.type in (
                mav.MAV_TYPE_GCS,
                MAV_TYPE_ONBOARD_CONTROLLER,
            ):
                return
            if self.flavour is None:
                self.flavour = flavour_from_heartbeat(m.autopilot) or self.expect
            t.heard(self._mono(), LINK_TIMEOUT_S)
            t.armed = bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            t.mode = decode_mode(self.flavour, m.custom_mode)
        elif typ == "EXTENDED_SYS_STATE":
            t.landed = m.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
        elif typ == "SYS_STATUS":
            if m.battery_remaining >= 0:
                t.battery = m.battery_remaining / 100.0
            t.gps_ok = bool(m.onboard_control_sensors_health & mav.MAV_SYS_STATUS_SENSOR_GPS)
        elif typ == "BATTERY_STATUS":
            if m.battery_remaining >= 0:
                t.battery = m.battery_remaining / 100.0
        elif typ == "GLOBAL_POSITION_INT":
            if m.lat != 0 or m.lon != 0:
                t.home_amsl = (m.alt - m.relative_alt) * 1e-3
                t.record_geo(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)
        elif typ == "SYSTEM_TIME":
            if m.time_unix_usec > 0:
                t.record_fc_time(m.time_unix_usec * 1e-6, self._wall(), m.time_boot_ms * 1e-3)
        elif typ == "TIMESYNC":
            self._timesync(m.tc1, m.ts1)
        elif typ == "EKF_STATUS_REPORT":
            t.ekf_flags = int(m.flags)
        elif typ == "ESTIMATOR_STATUS":
            t.estimator_flags = int(m.flags)
        elif typ == "GPS_RAW_INT":
            t.gps_fix = int(m.fix_type)
        elif typ == "PARAM_VALUE":
            name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else ""
            self._param_types[name] = int(m.param_type)
            pf = self._params.get(name)
            if pf is not None and not pf.done():
                pf.set_result((float(m.param_value), int(m.param_type)))
        elif typ == "NAMED_VALUE_INT":
            if m.name.rstrip("\x00") == LED_VALUE_NAME:
                v = m.value & 0xFFFFFF
                t.led_rgb = (v >> 16, (v >> 8) & 0xFF, v & 0xFF)
        elif typ == "COMMAND_ACK":
            fut = self._acks.get(m.command)
            if fut is not None and not fut.done() and m.result != mav.MAV_RESULT_IN_PROGRESS:
                fut.set_result(int(m.result))

    def _timesync(self, tc1: int, ts1: int) -> None:
        """An answer to one of our TIMESYNC requests (ts1 ours), or the autopilot's own
        request (tc1 0), answered with the local UTC in ns."""
        if tc1 == 0:
            self._send(mav.MAVLink_timesync_message(int(self._wall() * 1e9), ts1))
            return
        sent = self._sync_sent.pop(ts1, None)
        if sent is not None:
            self.telemetry.record_timesync(sent, tc1 * 1e-9, self._wall())

    def _position(
        self, time_boot_ms: int, x: float, y: float, z: float, vx: float, vy: float, vz: float
    ) -> None:
        t = self.telemetry
        stamp = time_boot_ms * 1e-3
        if t.pos_stamp is not None and stamp < t.pos_stamp - REBOOT_STEP_S:
            # Its boot clock went back: the autopilot restarted (perhaps quicker than the
            # link timeout, so no silence told it). Its old reports are not its state.
            log.warning("autopilot restarted (boot time %.1f s → %.1f s)", t.pos_stamp, stamp)
            t.new_session()
        if t.record_position((x, y, z), (vx, vy, vz), self._mono(), stamp):
            t.record_latency(stamp, self._wall())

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

    async def arm(self) -> bool:
        if self.flavour is Flavour.ARDUPILOT and not await self._set_mode_apm(4):
            return False
        return await self._ok(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)

    async def takeoff(self, rel_alt: float) -> bool:
        if self.flavour is Flavour.PX4:
            home = self.telemetry.home_amsl
            alt = home + rel_alt if home is not None else math.nan
            return await self._ok(
                mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, alt
            )
        return await self._ok(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, rel_alt)

    async def _set_mode_apm(self, custom: int) -> bool:
        return await self._ok(
            mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom
        )

    async def start_offboard(self) -> bool:
        """GUIDED (ArduPilot) / OFFBOARD (PX4: only once setpoints stream)."""
        if self.flavour is Flavour.PX4:
            return await self._ok(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0)
        return await self._set_mode_apm(4)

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

    async def read_params(self, names: list[str]) -> dict[str, float]:
        """PARAM_REQUEST_READ for each name, asked together and again for the missing
        ones (2 rounds of PARAM_TIMEOUT_S): the values [the parameter's own units] of
        those the autopilot answered; a name it does not know is left out."""
        loop = asyncio.get_running_loop()
        got: dict[str, float] = {}
        for _ in range(2):
            missing = [n for n in names if n not in got]
            if not missing:
                break
            futs = {n: loop.create_future() for n in missing}
            self._params.update(futs)
            try:
                for n in missing:
                    self._send(
                        mav.MAVLink_param_request_read_message(self.sysid, 1, n.encode(), -1)
                    )
                await asyncio.wait(futs.values(), timeout=PARAM_TIMEOUT_S)
            finally:
                for n, f in futs.items():
                    if self._params.get(n) is f:
                        del self._params[n]
            got |= {n: f.result()[0] for n, f in futs.items() if f.done()}
        return got

    async def set_param(self, name: str, value: float) -> bool:
        """PARAM_SET, resent until the autopilot's PARAM_VALUE echoes ``value`` (3 tries);
        True when it did."""
        ptype = self._param_types.get(name, mav.MAV_PARAM_TYPE_REAL32)
        loop = asyncio.get_running_loop()
        for _ in range(3):
            fut: asyncio.Future[tuple[float, int]] = loop.create_future()
            self._params[name] = fut
            try:
                self._send(
                    mav.MAVLink_param_set_message(self.sysid, 1, name.encode(), value, ptype)
                )
                try:
                    async with asyncio.timeout(PARAM_TIMEOUT_S):
                        echoed, _ = await fut
                except TimeoutError:
                    continue
            finally:
                if self._params.get(name) is fut:
                    del self._params[name]
            return math.isclose(echoed, value, rel_tol=1e-5, abs_tol=1e-6)
        return False

    async def hold(self) -> bool:
        if self.flavour is Flavour.PX4:
            return await self._ok(mav.MAV_CMD_DO_SET_MODE, 1, 4, 3)
        return await self._set_mode_apm(17)  # BRAKE, then the agent may land

    async def land(self) -> bool:
        return await self._ok(mav.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)

    async def rtl(self) -> bool:
        return await self._ok(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH)

    def set_led(self, rgb: tuple[int, int, int]) -> None:
        custom = bytes(rgb) + bytes(21)
        self._send(mav.MAVLink_led_control_message(self.sysid, 1, 0, 255, 3, custom))
