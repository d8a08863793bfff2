"""The agent's small autopilot interface, the telemetry it needs, and ``--fc`` URLs.

Two implementations sit behind :class:`Autopilot`: ``companion.pymavlink_fc``
(default, asyncio transport + pymavlink codec) and ``companion.mavsdk_fc``
(MAVSDK-Python 4.x). Everything is NED at this edge; the agent converts.
"""

from __future__ import annotations

import enum
import math
import re
from collections import deque
from dataclasses import dataclass, field
from types import TracebackType
from typing import Protocol

import numpy as np

from shared.errors import ConfigError
from shared.geodesy import GeoOrigin, local_to_geodetic

Geo = tuple[float, float, float]

__all__ = ["Autopilot", "FcUrl", "Flavour", "Telemetry", "flavour_from_heartbeat", "parse_fc_url"]

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_COMP_ID_ONBOARD_COMPUTER = 191


class Flavour(enum.StrEnum):
    ARDUPILOT = "ardupilot"
    PX4 = "px4"


def flavour_from_heartbeat(autopilot: int) -> Flavour | None:
    """HEARTBEAT.autopilot (MAV_AUTOPILOT) → flavour; None for anything else."""
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return Flavour.ARDUPILOT
    if autopilot == MAV_AUTOPILOT_PX4:
        return Flavour.PX4
    return None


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
        link was lost: cut, or the autopilot restarted) what it said before is no longer
        taken as its state: :meth:`new_session`. True when that happened."""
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

    def record_fc_time(self, fc_unix: float, local_unix: float) -> None:
        """One SYSTEM_TIME sample: the autopilot's UTC and the local UTC when it arrived."""
        self.fc_unix = fc_unix
        self.fc_unix_at = local_unix
        self.offsets.append(local_unix - fc_unix)

    def clock_offset(self) -> float | None:
        """Local clock minus autopilot clock [s].

        Each sample arrives late by the link and scheduling delay, which only ever
        adds to (local − autopilot); the smallest of the last 8 samples is the best
        estimate (the NTP minimum filter), so one delayed message does not read as
        a clock step.
        """
        if self.offsets:
            return min(self.offsets)
        if self.fc_unix is None or self.fc_unix <= 0:
            return None
        return self.fc_unix_at - self.fc_unix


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

    async def hold(self) -> bool: ...

    async def land(self) -> bool: ...

    async def rtl(self) -> bool: ...

    def set_led(self, rgb: tuple[int, int, int]) -> None: ...
