"""What the pymavlink back end does with what the autopilot sends.

:class:`MavlinkReceiver` is the receive half of
:class:`~companion.pymavlink_fc.PymavlinkAutopilot`: datagrams and stream reads in,
frames decoded (the control loop's LOCAL_POSITION_NED framed by hand,
:mod:`companion.mavframe`), and each message of the vehicle's autopilot (its system
id, component 1) applied to the :class:`~companion.autopilot.Telemetry`, the pending
command acknowledgements, the parameter reads and the TIMESYNC requests.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import Any

from companion.autopilot import (
    LINK_TIMEOUT_S,
    MAV_TYPE_ONBOARD_CONTROLLER,
    FcUrl,
    Flavour,
    Telemetry,
)
from companion.autopilot_flavours import flavour_of
from companion.fc_requests import ParamClient, TimesyncRequests
from companion.mavframe import decode_local_position
from companion.tlog import TlogWriter
from shared.autopilot_modes import flavour_from_heartbeat
from shared.mavlink_dialect import mav
from shared.mavlink_frame import frames_fit, parse_datagram
from shared.net.udp import UdpSocket
from shared.rate_limit import TokenBucket

__all__ = ["LED_VALUE_NAME", "LINK_TIMEOUT_S", "REBOOT_STEP_S", "MavlinkReceiver"]

log = logging.getLogger("skyform.agent")

REBOOT_STEP_S = 1.0  # a position sample's boot time this far back [s]: a restart
LED_VALUE_NAME = "LED_RGB"  # NAMED_VALUE_INT the vehicle reports its LED colour in, 0xRRGGBB


class MavlinkReceiver:
    """The receive half of the pymavlink back end (a mixin: the attributes below are the
    back end's)."""

    url: FcUrl
    sysid: int
    expect: Flavour | None
    flavour: Flavour | None
    telemetry: Telemetry
    codec: Any
    strangers: TokenBucket
    received: int
    bad: int
    _transport: UdpSocket | None
    _peer: tuple[str, int] | None
    _tlog: TlogWriter | None
    _mono: Callable[[], float]
    _wall: Callable[[], float]
    _acks: dict[int, asyncio.Future[int]]
    _params: ParamClient
    _syncs: TimesyncRequests

    def _send(self, msg: Any) -> None:
        raise NotImplementedError

    def on_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        """Bytes from the autopilot's link (a UDP datagram from ``addr``, or what a serial
        or TCP read returned): the telemetry they carry is taken in."""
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
            t.mode = flavour_of(self.flavour).decode_mode(m.custom_mode)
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
            self._params.on_value(name, float(m.param_value), int(m.param_type))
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
        sent = self._syncs.answered(ts1)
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
