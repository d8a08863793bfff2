"""Fast rehearsal: the whole fleet in simulated time, faster than real time.

The same controller objects the agent runs (``shared.control``) close the loop
around a vectorised plant (``sim.physics.plant``) with a zero-order hold at the control
rate and a finer RK4 inner step. Between plant and controller sit the sensor
and link model (:mod:`sim.physics.sensors`) and, unless the sensor is perfect, a position
estimator (:mod:`shared.control.estimator`: velocity propagation, each
fix fused at its own sample time): every controller and every neighbour sum is fed
its estimate, never the raw fix, so that controllers are compared on the same
information; the controller's delay model (``Gains.delay_s``) is given the latency of
the velocity it sees. The disturbance the plant feels is the
wind field (:mod:`sim.physics.wind`: steady + shear, Dryden turbulence, 1-cosine gusts,
…) plus neighbour downwash (:mod:`sim.physics.downwash`) as one air velocity (N, 3).
Actuator time constants are spread across the fleet (``tau_spread``).

Hot path: no Python loop over drones. The show is evaluated in blocks of
steps (one vectorised call per block; a rigid formation as broadcast views),
the consensus sums are one sparse product, errors and per-step maxima are
stored per step and reduced (norms, edge differences, histograms) once per
batch of steps, the planned separation is computed once per show
(:func:`planned_separation`, shareable across a comparison) and the flown one
at ``separation_hz`` (10 Hz; None: every control step), each check the
closest approach along the straight segments since the previous one, from
candidate pairs kept while the fleet's relative geometry holds
(:class:`sim.rehearsal.metrics.SeparationTracker`). A pair counts unless both drones are on
the ground. Metrics stream; positions are recorded decimated for plots.

Speed conventions. Fleet arrays (N, 3) are column-major (F-order: the plant's
state, the show samples, the controller's working arrays, the wind buffer), so
that per-axis operations and (N, 1) broadcasts run over contiguous memory; a
C-order (N, 3) operand in the mix makes numpy fall back to short strided loops
(2–5× slower per operation). The plant is stepped in place and read without
copies (``state(copy=False)``). No BLAS call is left in the loop (einsum
instead of matmul/dot): on a small shared machine a multithreaded BLAS's
spinning worker threads cost more than these small products gain. Pass
``phases`` to :func:`rehearse` for the CPU time per phase.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from shared.admission.geofence import is_convex
from shared.control.autopilot import LIMIT_PARAMS, raised_for_show
from shared.control.design import autopilot_gains, noisy_velocity_gains
from shared.control.estimator import Estimator, EstimatorParams
from shared.control.factory import CONTROLLER_ALIASES, make_controller
from shared.control.gains import CommandLimits, Gains
from shared.control.types import FleetState
from shared.sensors import velocity_delay_s
from shared.show.evaluate import CompiledShow, compile_show
from shared.show.model import Show
from shared.show.reference import ReferenceBlocks
from shared.topology import build_graph
from sim.physics.autopilot_model import AutopilotPlant
from sim.physics.downwash import DownwashModel
from sim.physics.plant import PLANT_ALIASES, MultirotorPlant, make_plant
from sim.physics.sensors import SensorModel, sensor_spec
from sim.physics.wind import parse_wind
from sim.rehearsal.metrics import SeparationTracker, outside_fence, round_down, round_up
from sim.rehearsal.observer import observed_disturbance, observer_channel, observer_error
from sim.rehearsal.planned import (
    AIRBORNE_Z,
    PlannedSeparation,
    block_steps,
    footprint,
    planned_separation,
)
from sim.rehearsal.stats import ErrorRows, Laps, StepStats
from sim.rehearsal.summary import RehearsalReport

__all__ = ["RehearsalConfig", "RehearsalResult", "rehearse"]

Progress = Callable[[float], None]


@dataclass(frozen=True)
class RehearsalConfig:
    """One rehearsal run. Rates in Hz, times in s, ``tau_spread`` a fraction (0.3 = ±30 %)."""

    controller: str = "smdo-dsc"
    plant: str = "multirotor"
    wind: str = "none"
    rate: float = 50.0  # Hz, control rate
    substeps: int = 2  # plant RK4 steps per control period
    seed: int = 0
    settle_s: float = 2.0  # s, errors before this are not scored
    # Flown separation checks per second, each the closest approach along the straight
    # moves since the last: exact for straight moves, within a_rel·dt²/8 otherwise (1 cm
    # for two drones each at 4 m/s², at 10 Hz), at a fifth of the cost of checking every
    # 50 Hz step. None: every step.
    separation_hz: float | None = 10.0
    breach_hz: float = 5.0  # geofence / max-altitude breach counting
    record_hz: float = 10.0
    max_record_values: int = 30_000_000
    tau_spread: float = 0.0  # actuator time constants uniform in [1-s, 1+s]× nominal
    sensor: str = "none"  # a preset (none, ekf, rtk, rtk-10hz, gps) or a spec (sim.physics.sensors)
    latency_s: float | None = None  # overrides the sensor preset's latency
    downwash: bool = True
    record: bool = True

    def __post_init__(self) -> None:
        # a deprecated name flies, and is reported, as the name it stands for
        object.__setattr__(
            self, "controller", CONTROLLER_ALIASES.get(self.controller, self.controller)
        )
        object.__setattr__(self, "plant", PLANT_ALIASES.get(self.plant, self.plant))


@dataclass
class RehearsalResult:
    # the scored run; None for a recording without one (a full-stack run's flown paths)
    report: RehearsalReport | None
    times: np.ndarray = field(repr=False)
    positions: np.ndarray = field(repr=False)  # (T, N, 3) float32, flown
    planned: np.ndarray = field(repr=False)  # (T, N, 3) float32
    colors: np.ndarray = field(repr=False)  # (T, N, 3) uint8
    tracking_rms_t: np.ndarray = field(repr=False)  # (T,) fleet RMS tracking error over time
    estimates: np.ndarray = field(repr=False)  # (T, 6) observer estimate ω̂ of drone 0
    # (T, 3) drone 0's true disturbance in the channel the wind enters (observer_channel),
    # show frame (x along its heading, y to the right, z up): zero on the ground, where
    # the plants feel no wind
    disturbance: np.ndarray = field(repr=False)
    air: np.ndarray = field(repr=False)  # (T, 3) air velocity at drone 0 (wind + downwash)
    # (T, 3) the observer's estimate of ``disturbance``, same frame and units; (0, 3) when
    # no observer runs (dsc, pd) or its estimates are not known (a --wire run's)
    observed: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    # "velocity" (m/s², the multirotor plant: the drag c_d (W − V) plus the autopilot's
    # velocity integral), "position" (m/s, the
    # paper plant: the air velocity W in its kinematics) or None (no observer)
    observer_channel: str | None = None
    airborne: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool), repr=False)

    def scored(self) -> RehearsalReport:
        """The report; a ValueError for a recording without one."""
        if self.report is None:
            raise ValueError("a recording without a report (a full-stack run's flown paths)")
        return self.report


def rehearse(
    show: Show,
    cfg: RehearsalConfig = RehearsalConfig(),
    *,
    planned: PlannedSeparation | None = None,
    progress: Progress | None = None,
    phases: dict[str, float] | None = None,
) -> RehearsalResult:
    """Fly ``show`` in simulation and score it.

    ``planned`` reuses a :func:`planned_separation` already computed for this show;
    ``progress`` is called with the fraction done (0..1) about a hundred times;
    ``phases``, when given, receives the CPU seconds (``time.process_time``) spent per
    phase of the loop (reference, control, wind, plant, metrics, separation) and in
    the set-up before it (``setup``).
    """
    wall0 = time.perf_counter()
    cpu0 = time.process_time()
    cs: CompiledShow = compile_show(show)
    n = cs.n
    model: Literal["multirotor", "paper"] = "paper" if cfg.plant == "paper" else "multirotor"
    gains = Gains.for_vehicle(model).with_overrides(show.controller)
    limits = CommandLimits.from_show(show.limits)
    graph = build_graph(show.topology, cs.homes, cs.leader(0.0).pos)
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0xFA17]))
    spread = (
        rng.uniform(1.0 - cfg.tau_spread, 1.0 + cfg.tau_spread, n) if cfg.tau_spread > 0 else None
    )
    raised: dict[str, float] = {}
    if cfg.plant in LIMIT_PARAMS:
        # The autopilot at stock values, with the limits below the show's raised to them
        # as `skyform agent --set-limits` raises them before the show (without it the
        # agent refuses such a show): a stock ArduCopter climbs at 1 m/s² where shows ask
        # 2.4, and lags a metre behind.
        lim = show.limits
        raised = raised_for_show(
            {},
            cfg.plant,
            max_speed_xy=lim.max_speed_xy,
            max_speed_up=lim.max_speed_up,
            max_speed_down=lim.max_speed_down,
            max_accel=lim.max_accel,
        )
    plant = make_plant(cfg.plant, cs.homes, spread, params=raised or None)
    dt = 1.0 / cfg.rate
    sensors = SensorModel(sensor_spec(cfg.sensor, cfg.latency_s), n, dt, rng)
    est = _estimator(sensors, n, dt)
    # The controller sees the estimate: a position current at the loop time, and the
    # velocity as late as its samples plus half their hold (where held past a step).
    delay_s = velocity_delay_s(sensors.spec, dt) if est is not None else 0.0
    if isinstance(plant, AutopilotPlant):
        # The law designed for the autopilot flown (shared.control.design), as the agent
        # designs it from the parameters it reads; the show's overrides still win.
        designed = autopilot_gains(
            plant.params,
            delay_s=0.0,  # the estimate's position is current at the loop time
            control_period_s=dt,
            vel_noise_mps=sensors.spec.vel_white if est is not None else 0.0,
        )
        gains = designed.with_overrides(show.controller)
    elif est is not None and isinstance(plant, MultirotorPlant):
        gains = noisy_velocity_gains(gains, sensors.spec.vel_white)
    elif est is not None:
        gains = replace(gains, delay_s=delay_s)
    ctrl = make_controller(cfg.controller, n, gains, limits)
    lo, hi, z_max = footprint(cs)
    # Turbulence is modelled up to two lattice layers above the highest planned drone.
    wind = parse_wind(
        cfg.wind, n, cfg.seed, bounds=(lo, hi), top=z_max + 16.0, heading_deg=cs.axes.heading_deg
    )
    wash = DownwashModel(max_speed=show.limits.max_speed_xy) if cfg.downwash else None
    drag = plant.params.drag if isinstance(plant, MultirotorPlant) else 0.0
    integ = plant.integ if isinstance(plant, MultirotorPlant) else None
    if planned is None:
        planned = planned_separation(cs)  # once per show: its own finer step
    steps = math.ceil(show.duration * cfg.rate)
    sep_every = 1 if cfg.separation_hz is None else max(1, round(cfg.rate / cfg.separation_hz))
    breach_every = max(1, round(cfg.rate / cfg.breach_hz))
    rec_every = max(1, round(cfg.rate / cfg.record_hz))
    n_rec = steps // rec_every + 1
    if n_rec * n * 3 > cfg.max_record_values:
        rec_every = max(rec_every, math.ceil(steps * n * 3 / cfg.max_record_values))
        n_rec = steps // rec_every + 1
    if not cfg.record:
        n_rec = 0
    rec_t = np.zeros(n_rec)
    # Axis-major (T, 3, N) memory seen as (T, N, 3): a column-major fleet row copies in
    # (and casts to float32) contiguously.
    rec_p = np.zeros((n_rec, 3, n), dtype=np.float32).transpose(0, 2, 1)
    rec_r = np.zeros((n_rec, 3, n), dtype=np.float32).transpose(0, 2, 1)
    rec_rms = np.zeros(n_rec)
    rec_est = np.zeros((n_rec, 6))
    rec_dist = np.zeros((n_rec, 3))
    rec_air = np.zeros((n_rec, 3))
    rec_vel = np.zeros((n_rec, 3))  # drone 0's own velocity state (m/s)
    rec_up = np.zeros(n_rec, dtype=bool)  # drone 0 in the air, its disturbance recorded
    min_sep = (math.inf, -1, -1, 0.0)
    t_sep = 0.0
    sep_limit = show.limits.min_separation
    sep_violations = 0
    fence = None if show.geofence is None else np.asarray(show.geofence.polygon, dtype=np.float64)
    convex = fence is not None and is_convex(fence)
    fence_breaches = alt_breaches = 0
    edges = graph.edges
    rows = block_steps(n)
    blocks = ReferenceBlocks(cs, dt, rows)
    stats = StepStats(n, rows, dt, cs.homes, limits)
    floor_sq = est_sq = 0.0  # Σ |fix − truth|², Σ |estimate − truth|² in the window
    floor_n = est_n = 0
    errors = ErrorRows(n, rows, edges)
    sep = SeparationTracker()
    tick = max(1, steps // 100)
    r = 0
    max_alt = show.limits.max_altitude
    w = np.zeros((n, 3), order="F")  # air velocity, rewritten every step
    clock = time.process_time if phases is not None else None
    lap = Laps(phases, clock)
    if phases is not None:
        phases["setup"] = phases.get("setup", 0.0) + time.process_time() - cpu0
    for k in range(steps + 1):
        t = k * dt
        lap.start()
        ref = blocks.at_step(k)
        lap("reference")
        st = plant.state(copy=False)  # the plant's own arrays, valid until its next step
        pos, vel = st.pos, st.vel
        if t >= cfg.settle_s:
            errors.add(pos, ref.pos)
        flying = pos[:, 2] > AIRBORNE_Z
        stats.add(pos, vel)
        lap("metrics")
        if k % sep_every == 0 or k == steps:
            # closest approach since the last check, the drones on straight lines
            d, i, j, s = sep.sweep(pos, flying)
            if d < min_sep[0]:
                min_sep = (d, i, j, t_sep + s * (t - t_sep))
            if d < sep_limit:
                sep_violations += 1
            t_sep = t
            lap("separation")
        if k % breach_every == 0:
            if fence is not None:
                fence_breaches += outside_fence(pos[flying, :2], fence, convex)
            alt_breaches += int(np.count_nonzero(pos[:, 2] > max_alt))
            lap("separation")
        if k == steps:
            if r < n_rec and k % rec_every == 0:
                r = _record(
                    r, t, pos, ref.pos, ctrl.estimates[0], rec_t, rec_p, rec_r, rec_rms, rec_est, n
                )
            break
        scored = t >= cfg.settle_s
        reading = sensors.read(t, st)
        meas = reading.state
        if reading.fix_error is not None and scored:
            floor_sq += float(np.einsum("ij,ij->", reading.fix_error, reading.fix_error))
            floor_n += n
        if est is not None:
            pos_e, vel_e = est.update(meas.vel, reading.vel_t, meas.pos, reading.fix_t, t)
            meas = FleetState(pos_e, vel_e, meas.on_ground, meas.air_vel)
            if scored:
                de = pos_e - pos
                est_sq += float(np.einsum("ij,ij->", de, de))
                est_n += n
        nb = graph.fleet_inputs(meas.pos, meas.vel, ref.pos, ref.vel)
        cmd = ctrl.step(meas, ref, nb, dt)
        vc = cmd.velocity()
        lap("control")
        stats.add_cmd(vc, scored, ref.vel)
        wind.velocity(t, pos, out=w)
        if wash is not None:
            wash.add_to(w, t, pos, flying)
        lap("wind")
        if r < n_rec and k % rec_every == 0:
            grounded = st.on_ground is not None and bool(st.on_ground[0])
            # the wind acts through the drag on the multirotor, in the kinematics of the
            # paper plant; on the ground on neither. On the multirotor the autopilot's
            # velocity integral acts beside it, which the observer's first-order model has
            # not either: what it should estimate is their sum (0 in a steady wind, once
            # the integral has taken the drag out).
            if not grounded:
                if drag:
                    rec_dist[r] = drag * (w[0] - vel[0])
                    if integ is not None:
                        rec_dist[r] += integ[0]
                else:
                    rec_dist[r] = w[0]
            rec_up[r] = not grounded
            rec_air[r] = w[0]
            rec_vel[r] = st.own_vel[0]
            r = _record(
                r, t, pos, ref.pos, ctrl.estimates[0], rec_t, rec_p, rec_r, rec_rms, rec_est, n
            )
            lap("metrics")
        plant.step(dt, cmd, w, cfg.substeps)
        lap("plant")
        if progress is not None and k % tick == 0:
            progress(k / steps)
    lap.start()
    errors.flush()
    track, form = errors.track, errors.form
    stats.flush()
    lap("metrics")
    max_speed_xy, max_up, max_down = stats.max_speed_xy, stats.max_up, stats.max_down
    max_acc, alt_max, cmd_tv = stats.max_acc, stats.alt_max, stats.cmd_tv
    if progress is not None:
        progress(1.0)
    wall = time.perf_counter() - wall0
    colors = cs.colors(rec_t[:r]) if r else np.zeros((0, n, 3), dtype=np.uint8)
    channel = observer_channel(cfg.controller, cfg.plant)
    observed = observed_disturbance(cfg.controller, channel, rec_est[:r], rec_vel[:r])
    obs_err = observer_error(observed, rec_dist[:r], rec_up[:r])
    report = RehearsalReport(
        show=show.name,
        drones=n,
        duration_s=float(show.duration),
        controller=cfg.controller,
        plant=cfg.plant,
        wind=wind.spec,
        sensor=cfg.sensor,
        latency_s=round(sensors.latency_s, 6),  # applied: whole control steps
        # the measurement error itself, each fix against the truth at its sample time
        sensor_floor_m=0.0 if est is None else _rms(floor_sq, floor_n),
        # what the controllers are fed: the truth itself with a perfect sensor
        estimate_error_m=0.0 if est is None else _rms(est_sq, est_n),
        downwash=cfg.downwash,
        # the autopilot model flies its identified response, not a spread of lags: None
        tau_spread=None if isinstance(plant, AutopilotPlant) else cfg.tau_spread,
        # the autopilot model's limit parameters raised for the show (its own units)
        autopilot_params={k: _round(v, 3) for k, v in raised.items()},
        seed=cfg.seed,
        rate_hz=cfg.rate,
        tracking_error_m=track.summary(),
        formation_error_m=form.summary(),
        observer_error_mps2=obs_err if channel == "velocity" else None,
        observer_error_mps=obs_err if channel == "position" else None,
        min_separation_m=_round(min_sep[0]),
        min_separation_pair=[min_sep[1] + 1, min_sep[2] + 1],
        min_separation_t_s=round(min_sep[3], 2),
        planned_min_separation_m=_round(planned.distance),
        separation_limit_m=sep_limit,
        separation_violations=sep_violations,
        geofence_breaches=fence_breaches,
        altitude_breaches=alt_breaches,
        window_s=[cfg.settle_s, float(show.duration)],
        # maxima rounded up and minima down: a number past its limit stays past it
        max_speed_xy_mps=round_up(max_speed_xy, 3),
        max_climb_mps=round_up(max_up, 3),
        max_descent_mps=round_up(max_down, 3),
        max_accel_mps2=round_up(max_acc, 3),
        max_altitude_m=round_up(alt_max, 3),
        min_altitude_m=_round(stats.alt_min, 3),
        command_tv_mps=round(cmd_tv / n, 3),
        ticks_at_limit=_share(stats.ticks_at_limit, stats.cmd_ticks),
        accel_over=_share(stats.accel_over, stats.cmd_steps),
        wall_s=round(wall, 3),
        realtime_factor=round(show.duration / wall, 2) if wall > 0 else None,
    )
    return RehearsalResult(
        report=report,
        times=rec_t[:r],
        positions=rec_p[:r],
        planned=rec_r[:r],
        colors=colors,
        tracking_rms_t=rec_rms[:r],
        estimates=rec_est[:r],
        disturbance=rec_dist[:r],
        air=rec_air[:r],
        observed=observed,
        observer_channel=channel,
        airborne=rec_up[:r],
    )


def _estimator(sensors: SensorModel, n: int, dt: float) -> Estimator | None:
    """The estimator for ``sensors``' figures (:meth:`EstimatorParams.for_sensor`, as the
    agent builds its own); None for a perfect sensor (the truth is passed on as it is,
    so a calm rehearsal's figures are the law's own)."""
    if sensors.perfect:
        return None
    params = EstimatorParams.for_sensor(sensors.spec, dt)
    return None if params is None else Estimator(n, params)


def _rms(sum_sq: float, count: int) -> float | None:
    """√(sum_sq / count) (m) to 0.1 mm; None without a sample."""
    return round(math.sqrt(sum_sq / count), 4) if count else None


def _share(k: int, total: int) -> float:
    """k / total to 1e-5 (0 without a sample)."""
    return round(k / total, 5) if total else 0.0


def _record(
    r: int,
    t: float,
    pos: np.ndarray,
    ref_pos: np.ndarray,
    est0: np.ndarray,
    rec_t: np.ndarray,
    rec_p: np.ndarray,
    rec_r: np.ndarray,
    rec_rms: np.ndarray,
    rec_est: np.ndarray,
    n: int,
) -> int:
    rec_t[r] = t
    rec_p[r] = pos
    rec_r[r] = ref_pos
    e = pos - ref_pos
    rec_rms[r] = math.sqrt(float(np.einsum("ij,ij->", e, e)) / n)
    m = min(6, est0.size)
    rec_est[r, :m] = est0[:m]
    return r + 1


def _round(x: float, digits: int = 4) -> float | None:
    """A minimum (m) for the report: None when there was none, else rounded down."""
    return None if math.isinf(x) else round_down(x, digits)
