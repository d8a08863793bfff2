"""N simulated vehicles in one asyncio process, one vectorised plant for all of them.

>>> async with SimFleet(FleetConfig(n=3, base_port=0, gcs_base_port=0)) as fleet:
...     fleet.api_ports, fleet.gcs_ports      # where to send (udpout://127.0.0.1:PORT)
...     fleet.positions()                     # true local positions (N, 3), z up

The tick loop runs every vehicle's autopilot at ``tick_hz`` simulated Hz and sends the
telemetry due. Each tick is ``substeps`` sub-ticks (2 at the default 25 Hz): at each the
plant steps by ``sub_dt`` under the autopilots' last setpoints, and streams faster than
the tick are sent from that true state, stamped with its time; so a stream reaches
``max_stream_hz`` (``MAX_STREAM_HZ``, 50 Hz, or the tick rate when faster) whatever the
tick. Simulated time runs ``speedup`` times faster than the event loop's clock. Inbound
datagrams are handled as they arrive.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Protocol

import numpy as np

from shared.autopilot_modes import Flavour
from shared.control.types import Command, FleetState
from shared.errors import ConfigError
from shared.frames import F64, polar_from_velocity
from shared.geodesy import GeoOrigin, local_to_geodetic
from shared.sensors import SensorSpec, parse_sensor
from sim.physics.autopilot_model import AutopilotParams, AutopilotPlant
from sim.physics.plant import PLANT_ALIASES, MultirotorPlant, PaperPlant
from sim.physics.sensors import SensorModel
from sim.physics.wind import parse_wind
from sim.sitl.inbound import SetpointIn, decode
from sim.sitl.link import Addr, MavlinkEndpoint, open_endpoint
from sim.sitl.realism import DEFAULT_EKF_CONVERGE_S, realistic
from sim.sitl.streams import MAX_STREAM_HZ
from sim.sitl.vehicle import Kinematics, Reply, Vehicle, VehicleConfig

__all__ = ["FleetConfig", "FleetStats", "SimFleet", "grid_homes"]


MAX_VEHICLES = 254  # system ids 1..254 on one MAVLink network; 255 is the GCS's
DEFAULT_ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)  # PX4 SITL's default home


class WindField(Protocol):
    def velocity(self, t: float, pos: F64) -> F64: ...


class _NoWind:
    def velocity(self, t: float, pos: F64) -> F64:
        return np.zeros_like(pos)


def grid_homes(n: int, spacing: float) -> F64:
    """Homes on a square-ish grid, rows northwards, columns eastwards, z = 0 [m]."""
    cols = max(1, math.ceil(math.sqrt(n)))
    i = np.arange(n)
    return np.stack(((i // cols) * spacing, (i % cols) * spacing, np.zeros(n)), axis=-1)


def load_wind(spec: str | None, n: int, seed: int) -> WindField:
    """``sim.physics.wind.parse_wind`` of ``spec``; zero wind without one (no ``--wind``).

    A malformed spec, an empty one included, raises :class:`shared.errors.ConfigError`.
    """
    if spec is None:
        return _NoWind()
    model: WindField = parse_wind(spec, n, seed)
    return model


_CLOCK_SLACK_S = 0.002
"""Re-anchor the vehicles' UTC when it strays this far from the wall clock (s)."""


@dataclass(frozen=True)
class FleetConfig:
    """What ``skyform sim`` runs. Ports 0 mean OS-chosen (tests)."""

    n: int = 1
    flavour: Flavour = Flavour.PX4
    base_port: int = 14540
    gcs_base_port: int = 14640
    host: str = "127.0.0.1"
    origin: GeoOrigin = DEFAULT_ORIGIN
    homes: F64 | None = None  # (N, 3) local; default a 3 m grid
    # None: "autopilot" (the flavour's identified guided response), "multirotor" when ideal
    plant: str | None = None
    speedup: float = 1.0
    tick_hz: float = 25.0  # the autopilots' rate [Hz]; telemetry sub-ticks make ≥ 50 Hz
    rate_scale: float = 1.0
    wind: str | None = None
    seed: int = 0
    gcs_out: Addr | None = None
    signing_key: bytes | None = None
    gps_delay_s: float = 0.0
    gcs_link: bool = True
    params: dict[str, float] = field(default_factory=dict)  # overrides for every vehicle
    unix_epoch: float | None = None  # UTC [s] at sim time 0 (SYSTEM_TIME, GPS); None: now
    # What the vehicles' LOCAL_POSITION_NED reports (shared.sensors: a preset or spec, the
    # fast rehearsal's model applied to the truth; "none": the truth). The autopilots fly
    # on the truth, as the rehearsal's plant does: the sensor is the companion's view.
    sensor: str = "none"
    # The vehicles behave as the real autopilots of their flavour (sim.sitl.realism); ideal:
    # ready for a show at once (boot mode, streams, position, exact clock, instant take-off).
    ideal: bool = False
    ekf_converge_s: float = DEFAULT_EKF_CONVERGE_S  # boot to a position, unless ideal [s]

    @property
    def plant_kind(self) -> str:
        """The plant flown: ``plant``, or the default for ``ideal``."""
        if self.plant is not None:
            return PLANT_ALIASES.get(self.plant, self.plant)
        return "multirotor" if self.ideal else "autopilot"


@dataclass
class FleetStats:
    """Ticks run (the autopilots' steps); late and dropped count the loop's sub-ticks."""

    ticks: int = 0
    late_ticks: int = 0
    dropped_steps: int = 0


class SimFleet:
    """Async context manager running the fleet (see module docstring)."""

    def __init__(self, config: FleetConfig, *, wind: WindField | None = None) -> None:
        if not 1 <= config.n <= MAX_VEHICLES:
            raise ValueError(f"a fleet has 1..{MAX_VEHICLES} vehicles (MAVLink system ids)")
        self.config = config
        homes = config.homes if config.homes is not None else grid_homes(config.n, 3.0)
        self.homes = np.asarray(homes, dtype=np.float64).reshape(config.n, 3)
        self.plant: MultirotorPlant | PaperPlant | AutopilotPlant
        kind = config.plant_kind
        if kind == "paper":
            self.plant = PaperPlant(self.homes.copy())
        elif kind == "autopilot":
            # The identified guided response of the flavour flown, from the parameters the
            # vehicles start with (their names as the real autopilot's; absent: stock).
            kind = "px4" if config.flavour is Flavour.PX4 else "arducopter"
            self.plant = AutopilotPlant(
                self.homes.copy(), AutopilotParams.from_params(config.params, kind)
            )
        else:
            self.plant = MultirotorPlant(self.homes.copy())
        self.wind = wind if wind is not None else load_wind(config.wind, config.n, config.seed)
        self.dt = 1.0 / config.tick_hz
        # Telemetry sub-ticks per tick, so that a stream can be sent at MAX_STREAM_HZ (the
        # companion agent asks for LOCAL_POSITION_NED at 50 Hz); the autopilots still run
        # once per tick. With 2 sub-ticks the plant takes the same two 20 ms substeps of a
        # 25 Hz tick as before, one per sub-tick: the flight is the same, sampled twice as often.
        self.substeps = max(1, math.ceil(MAX_STREAM_HZ / config.tick_hz - 1e-9))
        self.sub_dt = self.dt / self.substeps
        self.max_stream_hz = config.tick_hz * self.substeps
        self._plant_substeps = 2 if self.substeps == 1 else 1
        self._sub = 0  # sub-ticks of the current tick done
        self._wind = np.zeros((config.n, 3))
        self.sim_time = 0.0
        self.stats = FleetStats()
        epoch = time.time() if config.unix_epoch is None else config.unix_epoch
        self.epoch = epoch  # UTC at sim time 0 (see utc())
        vcfg = VehicleConfig(
            flavour=config.flavour,
            feedforward=isinstance(self.plant, AutopilotPlant),
            gps_delay_s=config.gps_delay_s,
            rate_scale=config.rate_scale,
            max_stream_hz=self.max_stream_hz,
            unix_epoch=epoch,
        )
        if not config.ideal:
            vcfg = realistic(vcfg, config.ekf_converge_s)
        n_links = 2 if config.gcs_link else 1
        self.sensor = _telemetry_sensor(config, self.sub_dt)
        self.vehicles = [
            Vehicle(i + 1, tuple(self.homes[i].tolist()), config.origin, vcfg, 0.0, n_links)
            for i in range(config.n)
        ]
        hlat, hlon, halt = local_to_geodetic(config.origin, self.homes)
        for i, v in enumerate(self.vehicles):
            v.set_home_geo(float(hlat[i]), float(hlon[i]), float(halt[i]))
            for name, value in config.params.items():
                v.params.set(name, value)
            v.retune()
        self.links: list[list[MavlinkEndpoint]] = []
        self._sp = np.zeros((config.n, 3))
        self._ff = np.zeros((config.n, 3))  # acceleration feed-forward, AutopilotPlant only
        self._prev_vel = np.zeros((config.n, 3))
        self._prev_time = 0.0
        self._task: asyncio.Task[None] | None = None
        self._tg: asyncio.TaskGroup | None = None
        self._update_kinematics()

    # ---- public view -----------------------------------------------------------------------

    @property
    def api_ports(self) -> list[int]:
        return [links[0].port for links in self.links]

    @property
    def gcs_ports(self) -> list[int]:
        return [links[1].port for links in self.links if len(links) > 1]

    def positions(self) -> F64:
        """True local positions (N, 3): x north, y east, z up [m]."""
        return np.array(self.plant.state(copy=False).pos, dtype=np.float64, copy=True)

    def velocities(self) -> F64:
        return np.array(self.plant.state(copy=False).vel, dtype=np.float64, copy=True)

    # ---- lifecycle ---------------------------------------------------------------------------

    async def __aenter__(self) -> SimFleet:
        """Bind every link (OSError when a port is taken), then start the tick loop in a
        TaskGroup: if the loop fails, the body of ``async with`` is cancelled and the
        failure is raised from the ``async with`` (in an ExceptionGroup)."""
        await self._bind()
        tg = asyncio.TaskGroup()
        try:
            await tg.__aenter__()
        except BaseException:
            self._close_links()
            raise
        self._tg = tg
        self._task = tg.create_task(self._run(), name="sitl-fleet")
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        tg, task = self._tg, self._task
        self._tg = self._task = None
        try:
            if task is not None:
                task.cancel()
            if tg is not None:
                await tg.__aexit__(exc_type, exc, tb)
        finally:
            self._close_links()

    async def _bind(self) -> None:
        cfg = self.config
        try:
            for i, v in enumerate(self.vehicles):
                links = []
                ports = [cfg.base_port]
                if cfg.gcs_link:
                    ports.append(cfg.gcs_base_port)
                for k, base in enumerate(ports):
                    port = base + i if base else 0
                    push = cfg.gcs_out if k == 1 else None
                    ep = await open_endpoint(
                        cfg.host, port, v.sysid, self._receiver(i, k), push, cfg.signing_key, k
                    )
                    links.append(ep)
                self.links.append(links)
        except BaseException:
            self._close_links()
            raise

    def _close_links(self) -> None:
        for links in self.links:
            for ep in links:
                ep.close()
        self.links = []

    async def wait(self) -> None:
        """Run until cancelled (the CLI); returns early only if the tick loop ends."""
        assert self._task is not None, "use `async with SimFleet(...)`"
        await asyncio.shield(self._task)

    # ---- inbound -----------------------------------------------------------------------------

    def _receiver(self, i: int, link: int) -> Callable[[Any, Addr], None]:
        vehicle = self.vehicles[i]

        def on_message(raw: Any, addr: Addr) -> None:
            msg = raw if isinstance(raw, SetpointIn) else decode(raw)
            if msg is None:
                return
            self._dispatch(i, vehicle.handle(msg, link, self.sim_time))

        return on_message

    def _dispatch(self, i: int, replies: list[Reply]) -> None:
        links = self.links[i]
        for r in replies:
            if r.link is None:
                for ep in links:
                    ep.send(r.message)
            else:
                links[r.link].send(r.message)

    # ---- the tick loop -----------------------------------------------------------------------

    def utc(self) -> float:
        """The vehicles' UTC now (SYSTEM_TIME): the epoch plus the simulated time."""
        return self.epoch + self.sim_time

    def _set_epoch(self, epoch: float) -> None:
        self.epoch = epoch
        for v in self.vehicles:
            v.unix_epoch = epoch

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        cfg = self.config
        wall_dt = self.sub_dt / cfg.speedup  # one sub-tick
        drop_after = 5 * self.substeps * wall_dt
        free = cfg.unix_epoch is None and cfg.speedup == 1.0
        if free:
            # The clock starts with the tick loop, not when the fleet was built: binding
            # a large fleet takes long enough to put SYSTEM_TIME beyond the agents' ±50 ms.
            self._set_epoch(time.time() - self.sim_time)
        t0 = loop.time()
        k = 0
        while True:
            k += 1
            target = t0 + k * wall_dt
            delay = target - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            else:
                self.stats.late_ticks += 1
                if delay < -drop_after:  # 5 ticks behind: drop steps rather than spiral
                    skipped = int(-delay / wall_dt)
                    self.stats.dropped_steps += skipped
                    k += skipped
                await asyncio.sleep(0)
            self.substep()
            if free:
                # SYSTEM_TIME is GPS time, i.e. UTC, whatever the tick loop's lateness:
                # a busy machine delays ticks, never the vehicles' clocks.
                drift = time.time() - (self.epoch + self.sim_time)
                if abs(drift) > _CLOCK_SLACK_S:
                    self._set_epoch(self.epoch + drift)

    def step(self) -> None:
        """One tick (``dt`` s): its ``substeps`` sub-ticks at once (public so that tests and
        benchmarks can drive the fleet by hand)."""
        for _ in range(self.substeps - self._sub):
            self.substep()

    def substep(self) -> None:
        """One sub-tick (``sub_dt`` s): plant → (at the tick's end) autopilots → telemetry."""
        h = self.sub_dt
        plant = self.plant
        if self._sub == 0:  # the wind is sampled once per tick, not per sub-tick
            self._wind = self.wind.velocity(self.sim_time, plant.state(copy=False).pos)
        ps = self._plant_substeps
        if isinstance(plant, MultirotorPlant):
            plant.step_velocity(h, self._sp, self._wind, ps)
        elif isinstance(plant, AutopilotPlant):
            cmd = Command.from_velocity(self._sp.copy(), np.zeros(len(self.vehicles)))
            plant.step(h, cmd.with_targets(accel=self._ff.copy()), self._wind, ps)
        else:
            speed, gamma, chi = polar_from_velocity(self._sp)
            plant.step(h, Command(speed, gamma, chi), self._wind, ps)
        self.sim_time += h
        self._sub += 1
        now = self.sim_time
        if self.sensor is not None:
            self._measure(now)
        tick = self._sub == self.substeps
        if tick:  # the tick's end: the autopilots run on its state
            self._sub = 0
            self.stats.ticks += 1
            kins = self._update_kinematics()
            sp = self._sp
            ff = self._ff
            for i, v in enumerate(self.vehicles):
                sp[i] = v.control(now, self.dt, kins[i])
                ff[i] = v.accel_ff
        if not self.links:
            return
        # Between ticks only streams faster than the tick are due (the others keep the
        # tick's timing): the state is observed anew only when one of them is.
        faster_than = 0.0 if tick else self.dt
        observed = tick
        for v, eps in zip(self.vehicles, self.links, strict=True):
            active = tuple(k for k, ep in enumerate(eps) if ep.has_peers)
            if not active:
                continue
            dues = v.due_links(now, active, faster_than)
            if not any(dues):
                continue
            if not observed:
                self._update_kinematics()  # every vehicle's, vectorised, once a sub-tick
                observed = True
            for k, msgs in zip(active, v.build_links(now, dues), strict=True):
                ep = eps[k]
                for m in msgs:
                    ep.send(m)

    def _measure(self, now: float) -> None:
        """The sensor's reading of the truth at ``now``, handed to each vehicle's position
        telemetry (local frame, sample time in sim s)."""
        assert self.sensor is not None
        plant = self.plant
        st = plant.state(copy=False)
        r = self.sensor.read(now, FleetState(st.pos, st.vel, plant.on_ground))
        pos, vel = r.state.pos.tolist(), r.state.vel.tolist()
        for i, v in enumerate(self.vehicles):
            v.measured = (tuple(pos[i]), tuple(vel[i]), r.fix_t)

    def _update_kinematics(self) -> list[Kinematics]:
        plant = self.plant
        st = plant.state(copy=False)
        pos, vel = st.pos, st.vel
        if isinstance(plant, MultirotorPlant):
            acc = plant.accel
        else:  # since the last update: a sub-tick, or a tick when no link needs sub-ticks
            span = self.sim_time - self._prev_time
            acc = (vel - self._prev_vel) / span if span > 0 else np.zeros_like(vel)
        self._prev_vel = np.array(vel, copy=True)
        self._prev_time = self.sim_time
        lat, lon, alt = local_to_geodetic(self.config.origin, pos)
        ground = plant.on_ground.tolist()
        kins = [
            Kinematics(tuple(p), tuple(v), tuple(a), g, la, lo, al)
            for p, v, a, g, la, lo, al in zip(
                pos.tolist(),
                vel.tolist(),
                acc.tolist(),
                ground,
                lat.tolist(),
                lon.tolist(),
                alt.tolist(),
                strict=True,
            )
        ]
        for v, kin in zip(self.vehicles, kins, strict=True):
            v.observe(kin)
        return kins


def check_telemetry_sensor(text: str) -> SensorSpec:
    """The sensor ``text`` (:func:`shared.sensors.parse_sensor`) if the SITL can report
    through it, else a ConfigError saying why.

    One LOCAL_POSITION_NED carries a position and a velocity under one sample time, so a
    spec whose fixes and velocity differ in rate or latency (``rtk-10hz``, ``gps``: the
    autopilot's own velocity beside a slower receiver's fix) cannot be sent as one."""
    spec = parse_sensor(text)
    if spec.vel_rate != spec.rate_hz or spec.vel_latency != spec.latency_s:
        raise ConfigError(
            f"sensor {text!r} cannot be the SITL's position telemetry",
            where="--sensor",
            why="LOCAL_POSITION_NED carries its fix and velocity under one sample time: "
            "they need one rate and one latency (none, ekf, rtk, or a spec without vel_rate"
            " / vel_lat)",
        )
    return spec


def _telemetry_sensor(config: FleetConfig, dt: float) -> SensorModel | None:
    """The sensor model of ``config.sensor`` stepped every ``dt`` s, or None for the truth."""
    spec = check_telemetry_sensor(config.sensor)
    if spec == SensorSpec():
        return None
    rng = np.random.default_rng([config.seed, 0x5E5])
    return SensorModel(spec, config.n, dt, rng)
