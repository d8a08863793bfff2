"""The :class:`~companion.autopilot.Autopilot` over MAVSDK-Python 4.x (``mavsdk.asyncio``).

MAVSDK 4 binds the C++ library directly (no ``mavsdk_server``). The agent talks to
the vehicle as a companion computer with the vehicle's own system id and component
191, like the pymavlink back end. Telemetry comes from subscriptions (position and
velocity NED, armed, flight mode, landed state, battery, health, UNIX time, home);
commands from the Action and Offboard plugins. Offboard velocity setpoints are
set before ``offboard.start()`` (MAVSDK refuses otherwise) and MAVSDK repeats the
last one at 20 Hz; leaving offboard is ``offboard.stop()`` (hold) or a mode change
(land / RTL), after which MAVSDK stops streaming.

MAVSDK owns the link, so this back end writes no ``.tlog`` and takes serial links in
MAVSDK's own spelling (``serial:///dev/ttyAMA0:921600``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import AsyncIterator, Callable
from types import TracebackType
from typing import Any

from companion.autopilot import MAV_COMP_ID_ONBOARD_COMPUTER, FcUrl, Flavour, Telemetry

__all__ = ["LINK_TIMEOUT_S", "MavsdkAutopilot", "mode_name"]

log = logging.getLogger("skyform.agent")

LINK_TIMEOUT_S = 1.5  # no position update for this long: the link is lost
POSITION_RATE_HZ = 50.0
# mavsdk.plugins.telemetry.FlightMode values → the flavour-neutral names of Telemetry.mode
# (MANUAL, ALTCTL, POSCTL, ACRO, STABILIZED, RATTITUDE: a pilot's stick modes, "manual")
_MODES = {7: "guided", 3: "hold", 6: "land", 5: "rtl", 2: "takeoff"} | dict.fromkeys(
    range(9, 15), "manual"
)
_LANDED = {1: True, 2: False, 3: False, 4: False}  # LandedState; 0 (unknown) → None


def mode_name(flight_mode: int) -> str:
    """MAVSDK ``FlightMode`` → "guided" / "hold" / "land" / "rtl" / "takeoff" / "manual" /
    "other"."""
    return _MODES.get(int(flight_mode), "other")


async def _probe_tcp(host: str, port: int, timeout_s: float = 5.0) -> None:
    """Dial the autopilot's TCP port once and hang up: MAVSDK's ``tcpout://`` takes a
    refused or unreachable port without an error and dials it in the background, so the
    agent waited out its 15 s connect timeout and reported "no flight-controller link"
    where pymavlink says at once that the link cannot be opened. OSError (refused,
    unreachable, TimeoutError) when it cannot connect."""
    async with asyncio.timeout(timeout_s):
        _, writer = await asyncio.open_connection(host, port)
    writer.close()
    with contextlib.suppress(OSError):
        await writer.wait_closed()


class MavsdkAutopilot:
    """Async context manager; ``run()`` must be running for anything to happen."""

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
        self._sp: Any = None  # the VelocityNedYaw class
        self._connected = asyncio.Event()
        self._setpoint_set = False
        self._offboard = False  # we started offboard and have not left it
        self.sent = 0

    # ---- lifecycle ---------------------------------------------------------------------

    async def __aenter__(self) -> MavsdkAutopilot:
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
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        for plugin in (self._off, self._act, self._tel):
            destroy = getattr(plugin, "destroy", None)
            if destroy is not None:
                with contextlib.suppress(Exception):
                    destroy()
        if self._sdk is not None:
            self._sdk.destroy()
            self._sdk = None

    async def run(self) -> None:
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        system = None
        while system is None:
            system = await self._sdk.first_autopilot(timeout_s=1.0)
        self._system = system
        kind = int(await system.autopilot_type())
        self.flavour = {1: Flavour.PX4, 2: Flavour.ARDUPILOT}.get(kind, self.expect)
        self._tel = TelemetryAsync(system)
        self._act = ActionAsync(system)
        self._off = OffboardAsync(system)
        self._sp = VelocityNedYaw
        tel = self._tel
        async with asyncio.TaskGroup() as tg:
            subs: list[tuple[str, AsyncIterator[Any], Callable[[Any], None]]] = [
                ("pv", tel.subscribe_position_velocity_ned(), self._on_pv),
                ("armed", tel.subscribe_armed(), self._on_armed),
                ("mode", tel.subscribe_flight_mode(), self._on_mode),
                ("landed", tel.subscribe_landed_state(), self._on_landed),
                ("battery", tel.subscribe_battery(), self._on_battery),
                ("health", tel.subscribe_health(), self._on_health),
                ("time", tel.subscribe_unix_epoch_time(), self._on_time),
                ("home", tel.subscribe_home(), self._on_home),
            ]
            for name, gen, fn in subs:
                tg.create_task(self._pump(gen, fn), name=f"fc-{name}")
            tg.create_task(self._watch_loop(), name="fc-watch")

    @staticmethod
    async def _pump(gen: AsyncIterator[Any], fn: Callable[[Any], None]) -> None:
        async for item in gen:
            fn(item)

    async def _watch_loop(self) -> None:
        """Handshake (stream rates) when the autopilot appears, again after each loss."""
        was_ok = False
        while True:
            ok = self.link_ok()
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
        for setter, hz in (
            (tel.set_rate_position_velocity_ned, POSITION_RATE_HZ),
            (tel.set_rate_battery, 1.0),
            (tel.set_rate_landed_state, 2.0),
            (tel.set_rate_unix_epoch_time, 1.0),
        ):
            try:
                await setter(hz)
            except Exception as exc:  # a refused rate is not fatal: defaults still stream
                log.info("MAVSDK stream rate refused: %s", exc)

    async def wait_connected(self) -> None:
        await self._connected.wait()

    def link_ok(self) -> bool:
        return self._mono() - self.telemetry.pos_time < LINK_TIMEOUT_S

    # ---- telemetry callbacks -----------------------------------------------------------

    def _on_pv(self, pv: Any) -> None:
        t = self.telemetry
        p, v = pv.position, pv.velocity
        now = self._mono()
        t.heard(now, LINK_TIMEOUT_S)  # after a silence: the old reports are forgotten
        # MAVSDK gives no sample time: the arrival time stands in (stamp None).
        t.record_position(
            (p.north_m, p.east_m, p.down_m), (v.north_m_s, v.east_m_s, v.down_m_s), now
        )

    def _on_armed(self, armed: bool) -> None:
        self.telemetry.armed = bool(armed)

    def _on_mode(self, mode: Any) -> None:
        self.telemetry.mode = mode_name(mode)
        if self.telemetry.mode != "guided":
            self._offboard = False

    def _on_landed(self, state: Any) -> None:
        self.telemetry.landed = _LANDED.get(int(state))

    def _on_battery(self, b: Any) -> None:
        r = b.remaining_percent
        if math.isfinite(r) and r >= 0:
            self.telemetry.battery = r / 100.0

    def _on_health(self, h: Any) -> None:
        self.telemetry.gps_ok = bool(h.is_global_position_ok and h.is_local_position_ok)

    def _on_time(self, usec: int) -> None:
        if usec > 0:
            self.telemetry.record_fc_time(usec * 1e-6, self._wall())

    def _on_home(self, home: Any) -> None:
        if math.isfinite(home.absolute_altitude_m):
            self.telemetry.home_amsl = float(home.absolute_altitude_m)
            self.telemetry.record_geo(
                float(home.latitude_deg),
                float(home.longitude_deg),
                float(home.absolute_altitude_m),
                home=True,
            )

    # ---- commands ----------------------------------------------------------------------

    async def _try(self, call: Callable[[], Any], what: str) -> bool:
        from mavsdk.asyncio import MavsdkError

        if self._system is None:
            return False
        try:
            await call()
        except MavsdkError as exc:
            log.warning("MAVSDK %s failed: %s", what, exc)
            return False
        return True

    async def arm(self) -> bool:
        return await self._try(lambda: self._act.arm(), "arm")

    async def takeoff(self, rel_alt: float) -> bool:
        if not await self._try(lambda: self._act.set_takeoff_altitude(rel_alt), "takeoff alt"):
            return False
        return await self._try(lambda: self._act.takeoff(), "takeoff")

    async def start_offboard(self) -> bool:
        """PX4 OFFBOARD / ArduPilot GUIDED; a setpoint is always set first."""
        if self._off is None:
            return False
        if not self._setpoint_set:
            self.send_velocity((0.0, 0.0, 0.0), 0.0)
        ok = await self._try(lambda: self._off.start(), "offboard start")
        self._offboard = ok
        return ok

    def send_velocity(self, vel_ned: tuple[float, float, float], yaw: float) -> None:
        if self._off is None:
            return
        sp = self._sp(float(vel_ned[0]), float(vel_ned[1]), float(vel_ned[2]), math.degrees(yaw))
        try:
            self._off._plugin.set_velocity_ned(sp)  # synchronous C call, no network wait
        except Exception as exc:  # never let a setpoint raise into the control loop
            log.debug("MAVSDK setpoint refused: %s", exc)
            return
        self._setpoint_set = True
        self.sent += 1

    async def hold(self) -> bool:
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
