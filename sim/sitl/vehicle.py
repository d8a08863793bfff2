"""One simulated vehicle's autopilot: modes, arming, commands, setpoints, failsafes, battery.

Sans-io: :meth:`Vehicle.handle` takes a typed inbound message and the simulated
time and returns the replies; :meth:`Vehicle.control` takes the vehicle's true
kinematics and returns the velocity setpoint for the plant; :meth:`Vehicle.telemetry`
returns the messages due on one link. No sockets, no clocks read here.

The vehicle is built in layers, one module each:

- :mod:`sim.sitl.state`: :class:`VehicleState`, its fields and the queries on them;
- :mod:`sim.sitl.flight`: :class:`FlightControl`, the flight-state machine (arming,
  modes, takeoff, failsafes) and the control step;
- :mod:`sim.sitl.downlink`: :class:`Downlink`, the telemetry it sends;
- this module: :class:`Vehicle`, the messages it takes (commands, SET_MODE,
  parameters, missions, time sync, LEDs) and the replies it gives.

Frames: the fleet's local frame (x north, y east, z up, m) for kinematics; the
vehicle's MAVLink local frame is NED around its own home (its EKF origin), as on
PX4 and ArduPilot.
"""

from __future__ import annotations

import math

from shared.autopilot_modes import CUSTOM_MODE_ENABLED, Flavour, Mode
from sim.sitl import telemetry as tm
from sim.sitl.codes import (
    ACCEPTED,
    CMD_ARM_DISARM,
    CMD_DO_CHANGE_SPEED,
    CMD_DO_REPOSITION,
    CMD_DO_SET_MODE,
    CMD_GET_HOME_POSITION,
    CMD_GET_MESSAGE_INTERVAL,
    CMD_NAV_LAND,
    CMD_NAV_LOITER_UNLIM,
    CMD_NAV_RTL,
    CMD_NAV_TAKEOFF,
    CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    CMD_REQUEST_MESSAGE,
    CMD_REQUEST_PROTOCOL_VERSION,
    CMD_SET_MESSAGE_INTERVAL,
    DENIED,
    FAILED,
    FORCE_ARM_MAGIC_APM,
    FORCE_MAGIC,
    INT_NAN_BITS,
    MISSION_ACCEPTED,
    MISSION_UNSUPPORTED,
    MSG_SET_MODE,
    TEMPORARILY_REJECTED,
    UNSUPPORTED,
    param_int,
)
from sim.sitl.downlink import Downlink
from sim.sitl.flight import FlightControl
from sim.sitl.inbound import (
    CommandIn,
    FtpIn,
    GcsHeartbeat,
    Inbound,
    LedControlIn,
    MissionIn,
    ParamIn,
    PingIn,
    RequestStreamIn,
    SetModeIn,
    SetpointIn,
    TimesyncIn,
)
from sim.sitl.params import MAV_PARAM_TYPE_REAL32
from sim.sitl.state import Kinematics, Reply, VehicleConfig
from sim.sitl.streams import STREAMABLE

__all__ = ["Kinematics", "Reply", "Vehicle", "VehicleConfig"]

# The commands that ask for one message (the legacy ones stand for REQUEST_MESSAGE of it).
_REQUESTS = {
    CMD_REQUEST_MESSAGE: -1,
    CMD_GET_HOME_POSITION: tm.HOME_POSITION,
    CMD_REQUEST_AUTOPILOT_CAPABILITIES: tm.AUTOPILOT_VERSION,
    CMD_REQUEST_PROTOCOL_VERSION: tm.PROTOCOL_VERSION,
}


class Vehicle(FlightControl, Downlink):
    """Autopilot behaviour of one vehicle (system id ``sysid``, component 1)."""

    # ---- inbound -----------------------------------------------------------------------

    def accepts(self, msg: Inbound) -> bool:
        """Whether ``msg`` is for this vehicle (target system 0 = broadcast)."""
        if isinstance(msg, GcsHeartbeat | TimesyncIn):
            return True
        if msg.target_system not in (0, self.sysid):
            return False
        return msg.target_component in (0, 1) or isinstance(msg, SetModeIn)

    def handle(self, msg: Inbound, link: int, now: float) -> list[Reply]:
        """React to one inbound message; the replies go back on ``link`` unless marked all."""
        self._now = now
        if not self.accepts(msg):
            return []
        match msg:
            case CommandIn():
                return self._command(msg, link, now)
            case SetpointIn():
                self._setpoint(msg, now)
                return []
            case SetModeIn():
                return [self._set_mode_msg(msg, link, now)]
            case ParamIn():
                return self._param(msg, link)
            case MissionIn():
                return self._mission(msg, link)
            case TimesyncIn():
                if msg.tc1 == 0:
                    tc = int((now - self.boot_time) * 1e9)
                    return [Reply(tm.timesync(tc, msg.ts1), link)]
                return []
            case PingIn():
                if msg.target_system == 0:
                    ping = tm.ping(msg.time_usec, msg.seq, msg.src_system, msg.src_component)
                    return [Reply(ping, link)]
                return []
            case LedControlIn():
                self._led(msg)
                return []
            case FtpIn():
                opens = msg.opcode in (4, 6, 7)
                err = tm.FTP_ERR_FILE_NOT_FOUND if opens else tm.FTP_ERR_UNKNOWN_COMMAND
                nak = tm.ftp_nak(
                    msg.seq, msg.session, msg.opcode, err, msg.src_system, msg.src_component
                )
                return [Reply(nak, link)]
            case RequestStreamIn():
                self.schedules[link].request_stream(msg.stream_id, msg.rate_hz, msg.start)
                return []
            case GcsHeartbeat():
                if msg.src_system == self.tuning.gcs_sysid:
                    self._gcs_seen = now
                return []
        return []

    def _set_mode_msg(self, msg: SetModeIn, link: int, now: float) -> Reply:
        """SET_MODE (message 11). ArduPilot (GCS_Common.cpp handle_set_mode) takes it only
        with CUSTOM_MODE_ENABLED in base_mode (else DENIED) and acks it as command 11.
        PX4 (mavlink_receiver.cpp) turns it into MAV_CMD_DO_SET_MODE and acks that (176)."""
        if self.flavour is Flavour.ARDUPILOT:
            if not msg.base_mode & CUSTOM_MODE_ENABLED:
                return self._ack(MSG_SET_MODE, DENIED, msg, link)
            mode = self.codec.decode_custom(msg.custom_mode)
            result = self._set_mode(mode, now)
            # ArduPilot answers FAILED when set_mode refuses (unknown mode included).
            result = FAILED if result in (DENIED, UNSUPPORTED) else result
            return self._ack(MSG_SET_MODE, result, msg, link)
        result = self._refusal(self._set_mode(self.codec.decode_custom(msg.custom_mode), now))
        return self._ack(CMD_DO_SET_MODE, result, msg, link)

    def _refusal(self, result: int) -> int:
        """A refused arm, disarm or mode change acked as the flavour acks it: PX4's commander
        answers TEMPORARILY_REJECTED (Commander.cpp, ``TRANSITION_DENIED``), ArduPilot FAILED
        (GCS_Common.cpp handle_command_component_arm_disarm, _set_mode_common)."""
        if result != DENIED:
            return result
        return TEMPORARILY_REJECTED if self.flavour is Flavour.PX4 else FAILED

    def _ack(self, command: int, result: int, msg: Inbound, link: int) -> Reply:
        return Reply(tm.command_ack(command, result, msg.src_system, msg.src_component), link)

    def _led(self, msg: LedControlIn) -> None:
        # ArduPilot's convention: pattern 255 (custom) with 3 bytes = R, G, B; pattern 0 = off.
        if msg.pattern == 0:
            self.led_rgb = 0
        elif len(msg.custom) >= 3:
            r, g, b = msg.custom[0], msg.custom[1], msg.custom[2]
            self.led_rgb = r << 16 | g << 8 | b

    def _command(self, c: CommandIn, link: int, now: float) -> list[Reply]:
        p = c.params
        cmd = c.command
        out: list[Reply] = []
        if c.is_int and self.flavour is Flavour.PX4 and p[4] == p[5] == INT_NAN_BITS:
            # PX4 (mavlink_receiver.cpp): x and y that are a float NaN's bits sent as int32
            # ("NAN was by accident sent as int") → DENIED before the command is looked at.
            return [self._ack(cmd, DENIED, c, link)]
        if cmd == CMD_ARM_DISARM:
            arm = math.isfinite(p[0]) and p[0] > 0.5
            magic = param_int(p[1])
            apm_force = arm and self.flavour is Flavour.ARDUPILOT and magic == FORCE_ARM_MAGIC_APM
            result = self._refusal(self._arm(arm, magic == FORCE_MAGIC or apm_force, now))
        elif cmd == CMD_NAV_TAKEOFF:
            result = self._takeoff(p[6], now)
        elif cmd == CMD_NAV_LAND:
            result = self._refusal(self._set_mode(Mode.LAND, now))
        elif cmd == CMD_NAV_RTL:
            result = self._refusal(self._set_mode(Mode.RTL, now))
        elif cmd == CMD_NAV_LOITER_UNLIM:
            result = self._refusal(self._set_mode(Mode.HOLD, now))
        elif cmd == CMD_DO_SET_MODE:
            result = self._set_mode(self.codec.decode_do_set_mode(p[0], p[1], p[2]), now)
            if self.flavour is Flavour.ARDUPILOT and result != ACCEPTED:
                # GCS_Common.cpp _set_mode_common: DENIED without CUSTOM_MODE_ENABLED,
                # FAILED when set_mode refuses (an unknown mode included), as for SET_MODE.
                base = param_int(p[0])
                result = FAILED if base > 0 and base & CUSTOM_MODE_ENABLED else DENIED
            else:
                result = self._refusal(result)
        elif cmd == CMD_DO_CHANGE_SPEED:
            self._speed_limit = p[1] if math.isfinite(p[1]) and p[1] > 0 else None
            result = ACCEPTED
        elif cmd == CMD_DO_REPOSITION:
            result = self._reposition(c, now)
        elif cmd in _REQUESTS:
            mid = param_int(p[0]) if cmd == CMD_REQUEST_MESSAGE else _REQUESTS[cmd]
            one = self.build(mid)
            result = ACCEPTED if one is not None else UNSUPPORTED
            if mid in tm.POSITION_MESSAGES and not self.positioned(now):
                result, one = ACCEPTED, None  # no position yet: nothing to send
            out.append(self._ack(cmd, result, c, link))
            if one is not None:
                out.append(Reply(one, link))
            return out
        elif cmd == CMD_SET_MESSAGE_INTERVAL:
            mid = param_int(p[0])
            ok = self.offers(mid) and self.schedules[link].set_interval(
                mid, p[1] if math.isfinite(p[1]) else 0.0
            )
            result = ACCEPTED if ok else UNSUPPORTED
        elif cmd == CMD_GET_MESSAGE_INTERVAL:
            # MESSAGE_INTERVAL on this link, as both autopilots answer: the interval in µs,
            # -1 for a stream turned off, 0 for a message this vehicle does not stream.
            mid = param_int(p[0])
            iv = self.schedules[link].interval(mid)
            us = round(iv * 1e6) if iv > 0 else (-1 if mid in STREAMABLE else 0)
            out.append(self._ack(cmd, ACCEPTED, c, link))
            out.append(Reply(tm.message_interval(mid, us), link))
            return out
        else:
            result = UNSUPPORTED
        return [self._ack(cmd, result, c, link)]

    def _param(self, p: ParamIn, link: int) -> list[Reply]:
        store = self.params
        count = len(store)
        if p.kind == "list":
            return [
                Reply(tm.param_value(n, v, count, i), link)
                for i, (n, v) in enumerate(store.items())
            ]
        if p.kind == "read":
            hit = store.by_index(p.index) if p.index >= 0 else None
            if hit is None and p.name in store:
                hit = (p.name, store.get(p.name))
            if hit is None:
                return []
            return [Reply(tm.param_value(hit[0], hit[1], count, store.index(hit[0])), link)]
        if self.flavour is Flavour.PX4:
            # PX4 (mavlink_parameters.cpp): an unknown name or a type other than the
            # parameter's (all REAL32 here: an INT32 write would carry an int's bytes) is
            # refused with a STATUSTEXT and no PARAM_VALUE; nothing changes.
            if p.name not in store:
                return [Reply(tm.statustext(f"[pm] unknown param: {p.name}"), link)]
            if p.param_type != MAV_PARAM_TYPE_REAL32:
                text = f"[pm] param types mismatch param: {p.name}"
                return [Reply(tm.statustext(text), link)]
            if math.isfinite(p.value) and not store.admits(p.name, p.value):
                # Outside the documented range (the firmware leaves it to the GCS; this SITL
                # refuses it as it refuses the wrong type): a STATUSTEXT, no PARAM_VALUE.
                r = store.range(p.name)
                span = f" ({r.lo:g}..{r.hi:g})" if r is not None else ""
                text = f"[pm] param out of range: {p.name}{span}"
                return [Reply(tm.statustext(text), link)]
        # ArduPilot (GCS_Param.cpp handle_param_set) takes the float whatever the type;
        # NaN/inf and (here) a value outside the documented range: no PARAM_VALUE.
        if not math.isfinite(p.value) or not store.set(p.name, p.value):
            return []
        self.retune()
        msg = tm.param_value(p.name, store.get(p.name), count, store.index(p.name))
        return [Reply(msg, None)]

    def _mission(self, m: MissionIn, link: int) -> list[Reply]:
        if m.kind == "list":
            return [Reply(tm.mission_count(m.src_system, m.src_component, m.mission_type), link)]
        if m.kind == "clear" or (m.kind == "count" and m.count == 0):
            ack = tm.mission_ack(m.src_system, m.src_component, MISSION_ACCEPTED, m.mission_type)
            return [Reply(ack, link)]
        if m.kind in ("count", "request"):
            ack = tm.mission_ack(m.src_system, m.src_component, MISSION_UNSUPPORTED, m.mission_type)
            return [Reply(ack, link)]
        return []
