"""The agent's small autopilot interface, the telemetry it needs, and ``--fc`` URLs.

Two implementations sit behind :class:`Autopilot`: ``companion.pymavlink_fc``
(default, asyncio transport + pymavlink codec) and ``companion.mavsdk_fc``
(MAVSDK-Python 4.x); what differs between ArduPilot and PX4 is
``companion.autopilot_flavours``. Everything is NED at this edge; the agent converts.
"""

from __future__ import annotations

import asyncio
import math
import re
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Protocol

import numpy as np

from companion.autopilot_flavours import AutopilotFlavour, flavour_of
from shared.autopilot_modes import Flavour, flavour_from_heartbeat
from shared.errors import ConfigError
from shared.geodesy import GeoOrigin, local_to_geodetic

Geo = tuple[float, float, float]

__all__ = [
    "APPLIED_LIMITS",
    "GNSS_CLOCK_LAG_S",
    "LIMIT_PARAMS",
    "LINK_TIMEOUT_S",
    "Autopilot",
    "AutopilotFlavour",
    "ClockEstimate",
    "FcUrl",
    "Flavour",
    "LinkHealth",
    "Telemetry",
    "flavour_from_heartbeat",
    "flavour_of",
    "parse_fc_url",
]

MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_COMP_ID_ONBOARD_COMPUTER = 191

# How late an autopilot's UTC (SYSTEM_TIME) may run behind true UTC because it is set
# from its GNSS receiver without compensating the fix's latency [s], per flavour
# (AutopilotFlavour.clock_lag_s). The agent accepts (system − autopilot) in
# [−max_clock_offset, max_clock_offset + this]; PX4 compensates, so it gets none.
GNSS_CLOCK_LAG_S: dict[Flavour | None, float] = {
    f: flavour_of(f).clock_lag_s for f in (Flavour.ARDUPILOT, Flavour.PX4)
}

# The guided/offboard limits the pre-flight reads, per flavour: parameter → (what it
# bounds, its scale to SI), shared.control.autopilot.LIMIT_PARAMS by this link's flavour.
LIMIT_PARAMS: dict[Flavour, dict[str, tuple[str, float]]] = {
    f: flavour_of(f).limit_params for f in (Flavour.ARDUPILOT, Flavour.PX4)
}
# Of those, the kinds the flavour applies to a guided / offboard setpoint (the others are
# read for the law's design, never refused nor raised): shared.control.autopilot.
APPLIED_LIMITS: dict[Flavour, frozenset[str]] = {
    f: flavour_of(f).applied_limits for f in (Flavour.ARDUPILOT, Flavour.PX4)
}


@dataclass(frozen=True)
class ClockEstimate:
    """Local UTC minus the autopilot's UTC [s], ± ``uncertainty`` [s], and how it was
    measured: "timesync" (SYSTEM_TIME's own boot time placed on the local clock
    through TIMESYNC round trips, so the link's delay is measured, not assumed) or
    "arrival" (SYSTEM_TIME's arrival time; the delay only ever adds, so the least of
    the recent samples is kept and the true offset is at most that: the uncertainty is
    the window's spread, an indication only)."""

    offset: float
    uncertainty: float
    source: str


@dataclass
class Telemetry:
    """Latest autopilot state. NED [m, m/s] relative to the autopilot's home."""

    pos_ned: tuple[float, float, float] | None = None
    vel_ned: tuple[float, float, float] | None = None
    pos_time: float = -1e18  # monotonic s when pos_ned arrived
    pos_seq: int = 0  # position samples received (0: this back end does not count them)
    pos_stamp: float | None = None  # the sample's own time [s] (autopilot time_boot_ms)
    armed: bool = False
    # flavour-neutral: "guided", "hold", "land", "rtl", "takeoff", "manual" (a pilot's
    # stick mode: position, altitude, stabilised, acro, ArduCopter LOITER), "other"
    mode: str = ""
    landed: bool | None = None  # EXTENDED_SYS_STATE on ground (None: unknown)
    battery: float | None = None  # remaining 0..1
    gps_ok: bool = False
    home_amsl: float | None = None  # m, from GLOBAL_POSITION_INT (alt - relative_alt)
    global_pos: Geo | None = None  # GLOBAL_POSITION_INT: lat, lon [deg], alt AMSL [m]
    home_geo: Geo | None = None  # HOME_POSITION: lat, lon [deg], alt AMSL [m]
    fc_unix: float | None = None  # s, SYSTEM_TIME.time_unix_usec
    fc_unix_at: float = 0.0  # local unix s when fc_unix arrived
    heartbeat_time: float = -1e18  # monotonic s of the last autopilot HEARTBEAT
    led_rgb: tuple[int, int, int] | None = None  # LED colour the vehicle reports (None: never)

    bad_positions: int = 0  # samples refused as not finite (no estimate yet, a fault)
    offsets: deque[float] = field(default_factory=lambda: deque(maxlen=8))
    # The autopilot's estimate, for the readiness wait: EKF_STATUS_REPORT.flags
    # (ArduPilot), ESTIMATOR_STATUS.flags (PX4), GPS_RAW_INT.fix_type; None: never seen.
    ekf_flags: int | None = None
    estimator_flags: int | None = None
    gps_fix: int | None = None
    # TIMESYNC round trips: (rtt [s], local UTC − autopilot boot time [s]), the last 5
    # (one a second): a boot clock that runs off the local one (a loaded SITL's simulated
    # time; a crystal's ppm are nothing over seconds) is followed within seconds.
    syncs: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=5))
    fc_boot: float | None = None  # SYSTEM_TIME.time_boot_ms [s] of the fc_unix sample
    boot_offset: float | None = None  # local UTC − autopilot boot time [s], quickest sync
    # How late position samples arrive [s]: local arrival − (their time_boot_ms placed on
    # the local clock by TIMESYNC), the last 50.
    latencies: deque[float] = field(default_factory=lambda: deque(maxlen=50))

    def record_position(
        self,
        pos_ned: tuple[float, float, float],
        vel_ned: tuple[float, float, float],
        now: float,
        stamp: float | None = None,
    ) -> bool:
        """One position + velocity sample, arrived at monotonic ``now`` [s].

        A sample with a NaN or infinite component (an autopilot without an estimate
        sends NaN) is counted and dropped: fed to the observers it would poison their
        state for the rest of the flight. Without fresh finite samples the link reads
        as lost, so the agent stops commanding and the autopilot's own failsafe acts.
        """
        if not all(map(math.isfinite, (*pos_ned, *vel_ned))):
            self.bad_positions += 1
            return False
        self.pos_ned, self.vel_ned, self.pos_time = pos_ned, vel_ned, now
        self.pos_stamp = stamp
        self.pos_seq += 1
        return True

    def heard(self, now: float, silence_s: float) -> bool:
        """The autopilot heard at monotonic ``now`` [s] (a HEARTBEAT, or the position
        stream where that stands in for it). After a silence of ``silence_s`` or more (the
        link was lost: cut, or the autopilot restarted) what it said before is not taken
        as its state: :meth:`new_session`. True when that happened."""
        gap = self.heartbeat_time > -1e17 and now - self.heartbeat_time >= silence_s
        self.heartbeat_time = now
        if gap:
            self.new_session()
        return gap

    def new_session(self) -> None:
        """Forget the state an autopilot reported before a link loss or a restart: its
        landed state (a restarted vehicle sits on its pad while the last report said "in
        the air"), battery, global position and LED, each streamed again within a second
        (the landed state at 2 Hz; until it comes the agent's touchdown test falls back
        to disarmed, low and still). Armed and mode come with each HEARTBEAT and the
        position is fresh whenever the link reads up. Kept: the home (sent once, not
        streamed; a restart keeps the pad), the fix flag (pre-flight only) and the clock
        offsets (UTC is one clock across a restart, and ``--clock fc`` runs on them)."""
        self.landed = None
        self.battery = None
        self.global_pos = None
        self.led_rgb = None

    def record_geo(self, lat: float, lon: float, alt_amsl: float, *, home: bool = False) -> None:
        """A geodetic fix (or, ``home``, the autopilot's home); (0, 0) and non-finite
        values are what an autopilot without a fix sends, and are ignored."""
        if not all(map(math.isfinite, (lat, lon, alt_amsl))) or (lat == 0.0 and lon == 0.0):
            return
        if abs(lat) > 90.0 or abs(lon) > 180.0:
            return
        if home:
            self.home_geo = (lat, lon, alt_amsl)
        else:
            self.global_pos = (lat, lon, alt_amsl)

    def geodetic(self) -> Geo | None:
        """Where the vehicle is on the globe (lat, lon [deg], alt AMSL [m]): the autopilot's
        global position, else its home moved by its local NED position; None without
        either. What the GCS assigns slots from before a show gives a common frame."""
        if self.global_pos is not None:
            return self.global_pos
        if self.home_geo is None or self.pos_ned is None:
            return None
        n, e, d = self.pos_ned
        lat, lon, alt = local_to_geodetic(GeoOrigin(*self.home_geo), np.array([n, e, -d]))
        return (float(lat), float(lon), float(alt))

    def record_fc_time(
        self, fc_unix: float, local_unix: float, fc_boot: float | None = None
    ) -> None:
        """One SYSTEM_TIME sample: the autopilot's UTC [s], the local UTC when it arrived
        [s] and, where the message carries it, the autopilot's boot time of the sample
        [s] (time_boot_ms: the same instant as its UTC)."""
        self.fc_unix = fc_unix
        self.fc_unix_at = local_unix
        self.fc_boot = fc_boot
        self.offsets.append(local_unix - fc_unix)

    def record_timesync(self, sent_local: float, fc_time: float, got_local: float) -> None:
        """One TIMESYNC round trip: sent and answered at local UTC ``sent_local`` /
        ``got_local`` [s], the autopilot's clock (tc1, its boot time on ArduPilot, PX4
        and the project's SITL) ``fc_time`` [s] when it answered, taken as the middle
        of the round trip (± half of it)."""
        rtt = got_local - sent_local
        if 0.0 <= rtt < 1.0:
            self.syncs.append((rtt, 0.5 * (sent_local + got_local) - fc_time))
            self.boot_offset = min(self.syncs)[1]

    def record_latency(self, stamp: float, arrived_local: float) -> None:
        """A position sample of autopilot boot time ``stamp`` [s] arrived at local UTC
        ``arrived_local`` [s]: its latency, once TIMESYNC placed the boot clock."""
        if self.boot_offset is not None:
            self.latencies.append(arrived_local - (stamp + self.boot_offset))

    def sample_age(self) -> float | None:
        """How old the latest position sample was when it arrived [s]: its own latency
        (≥ 0; a sample re-sent unchanged keeps its sample time, so it ages), None before
        TIMESYNC placed the boot clock or for a sample without its time."""
        if self.boot_offset is None or self.pos_stamp is None or not self.latencies:
            return None
        return max(0.0, self.latencies[-1])

    def position_latency(self) -> float | None:
        """Median latency of the recent position samples [s] (sample time to arrival,
        the autopilot's estimate age excluded), at least 0: over loopback it is below
        TIMESYNC's own uncertainty (a few ms), and read −3..−1 ms on ArduCopter's SITL;
        None before TIMESYNC or samples."""
        if not self.latencies:
            return None
        return max(0.0, float(sorted(self.latencies)[len(self.latencies) // 2]))

    def clock_estimate(self) -> ClockEstimate | None:
        """Local UTC minus the autopilot's UTC (see :class:`ClockEstimate`); None before
        any SYSTEM_TIME. Through TIMESYNC: the autopilot's UTC at its boot time B is the
        sample's U, and B is local time B + (local − boot) from the quickest recent
        round trip, so the offset is (B + boot offset) − U, ± half that round trip plus
        time_boot_ms's 1 ms. A TIMESYNC answer on another clock than time_boot_ms
        (more than a second below the latest sample's arrival offset, or above it) is
        not trusted and the arrival estimate is used. (Against the latest arrival, not the
        window's least: a clock step at a GNSS lock leaves the window stale for 8 s.)"""
        if self.fc_unix is None or self.fc_unix <= 0:
            return None
        arrival = min(self.offsets) if self.offsets else self.fc_unix_at - self.fc_unix
        spread = max(self.offsets) - arrival if self.offsets else 0.0
        if self.syncs and self.fc_boot is not None:
            rtt, boot_off = min(self.syncs)
            unc = 0.5 * rtt + 0.001
            off = self.fc_boot + boot_off - self.fc_unix
            latest = self.fc_unix_at - self.fc_unix  # ≥ the true offset, by its delay
            if latest - 1.0 <= off <= latest + unc + 0.002:
                return ClockEstimate(off, unc, "timesync")
        return ClockEstimate(arrival, spread, "arrival")

    def clock_offset(self) -> float | None:
        """Local clock minus autopilot clock [s]: :meth:`clock_estimate`'s offset.

        Without TIMESYNC each sample arrives late by the link and scheduling delay,
        which only ever adds to (local − autopilot); the smallest of the last 8
        samples is the best estimate (the NTP minimum filter), so one delayed message
        does not read as a clock step.
        """
        est = self.clock_estimate()
        return None if est is None else est.offset


@dataclass(frozen=True)
class FcUrl:
    """A parsed ``--fc``: scheme udpin / udpout / tcp / serial."""

    scheme: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def mavsdk(self) -> str:
        """The same link in MAVSDK's spelling."""
        if self.scheme == "serial":
            return f"serial://{self.device}:{self.baud}"
        if self.scheme == "tcp":
            return f"tcpout://{self.host}:{self.port}"
        return f"{self.scheme}://{self.host}:{self.port}"

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.scheme}://{self.host}:{self.port}"


_NET = re.compile(r"^(udpin|udpout|tcp)://(\[[^\]]+\]|[^:/]*):(\d{1,5})$")
_SERIAL = re.compile(r"^serial:(/[^:]+)(?::(\d+))?$")


def parse_fc_url(url: str) -> FcUrl:
    """``udpin://HOST:PORT``, ``udpout://HOST:PORT``, ``tcp://HOST:PORT`` or
    ``serial:/dev/ttyAMA0:921600``; anything else is a :class:`ConfigError`."""
    m = _NET.match(url.strip())
    if m:
        scheme, host, port = m.group(1), m.group(2).strip("[]"), int(m.group(3))
        if not 0 <= port <= 65535 or (scheme != "udpin" and port == 0):
            raise ConfigError(f"bad port {port}", where=f"--fc {url}", why="0..65535")
        if not host:
            host = "0.0.0.0" if scheme == "udpin" else "127.0.0.1"
        return FcUrl(scheme, host, port)
    m = _SERIAL.match(url.strip())
    if m:
        baud = int(m.group(2) or 57600)
        if baud <= 0:
            raise ConfigError("bad baud rate", where=f"--fc {url}")
        return FcUrl("serial", device=m.group(1), baud=baud)
    raise ConfigError(
        "unrecognised flight-controller URL",
        where=f"--fc {url}",
        why="expected udpin://HOST:PORT, udpout://HOST:PORT, tcp://HOST:PORT or serial:DEV[:BAUD]",
    )


LINK_TIMEOUT_S = 1.5  # no heartbeat / position update for this long: the link is lost


class LinkHealth:
    """What a back end says of its link, from the :class:`Telemetry` it keeps: both back
    ends inherit it, so that "the link is up" means one thing whichever flies."""

    telemetry: Telemetry
    _mono: Callable[[], float]  # the monotonic clock [s]
    _connected: asyncio.Event  # set once the heartbeat is heard and streams asked for

    async def wait_connected(self) -> None:
        """Until the autopilot's heartbeat is heard and its streams were asked for."""
        await self._connected.wait()

    def heartbeat_ok(self) -> bool:
        """The autopilot's HEARTBEAT heard within LINK_TIMEOUT_S (with or without data)."""
        return self._mono() - self.telemetry.heartbeat_time < LINK_TIMEOUT_S

    def link_ok(self) -> bool:
        """Heartbeat and position both fresh: what flying on this link needs."""
        return self.heartbeat_ok() and self._mono() - self.telemetry.pos_time < LINK_TIMEOUT_S


class Autopilot(Protocol):
    """What the agent asks of a flight controller. Commands return True when accepted.

    ``run()`` owns the link (receive, heartbeat, handshake and re-handshake after a
    loss) until cancelled; the agent runs it in its task group. ``send_velocity``
    never blocks (fire and forget, the agent streams at its control rate).
    """

    telemetry: Telemetry
    flavour: Flavour | None
    handshakes: int  # completed handshakes (1 after connect, +1 per link recovery)

    async def __aenter__(self) -> Autopilot: ...

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...

    async def run(self) -> None: ...

    def link_ok(self) -> bool: ...

    async def wait_connected(self) -> None: ...

    async def arm(self) -> bool: ...

    async def takeoff(self, rel_alt: float) -> bool: ...

    async def start_offboard(self) -> bool: ...

    def send_velocity(self, vel_ned: tuple[float, float, float], yaw: float) -> None: ...

    def send_setpoint(
        self,
        vel_ned: tuple[float, float, float],
        yaw: float,
        accel_ned: tuple[float, float, float] | None = None,
        pos_ned: tuple[float, float, float] | None = None,
    ) -> None: ...

    async def hold(self) -> bool: ...

    async def land(self) -> bool: ...

    async def rtl(self) -> bool: ...

    def set_led(self, rgb: tuple[int, int, int]) -> None: ...
