"""The autopilot model (sim.physics.autopilot_model): shaping limits, loops, parameters, ground
contact, and one flight on the real ArduCopter SITL that the model must reproduce within 10 %
RMS."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.control.types import Command
from sim.physics.autopilot_model import AutopilotModel, AutopilotParams, AutopilotPlant
from sim.physics.plant import make_plant
from tests.support import arducopter as sitl
from tests.support.arducopter import arducopter_sitl  # noqa: F401  (the fixture)

DT = 0.02
STOCK = AutopilotParams()


def fly(params: AutopilotParams, vel: np.ndarray, acc: np.ndarray | None = None, n: int = 1):
    """Run the model (one drone at 20 m) through a (K, 3) setpoint; its kinematic target's
    acceleration (K, 3), achieved velocity (K, 3) and position (K, 3)."""
    m = AutopilotModel(params, np.tile([0.0, 0.0, 20.0], (n, 1)), substeps=4)
    a_des, v, p = [], [], []
    for k in range(vel.shape[0]):
        m.step(DT, np.tile(vel[k], (n, 1)), None if acc is None else np.tile(acc[k], (n, 1)))
        a_des.append(m.acc_des[0].copy())
        v.append(m.vel[0].copy())
        p.append(m.pos[0].copy())
    return np.array(a_des), np.array(v), np.array(p)


def steps(seconds: float, value: tuple[float, float, float]) -> np.ndarray:
    return np.tile(value, (round(seconds / DT), 1))


@pytest.mark.parametrize(
    ("params", "cmd"),
    [
        (STOCK, (3.0, -2.0, 0.0)),
        (STOCK, (0.0, 0.0, 2.0)),
        (STOCK, (0.0, 0.0, -1.5)),
        (AutopilotParams(accel_xy=5.0, accel_up=2.5, accel_down=2.5, jerk_xy=10.0), (6, 0, 3)),
    ],
)
def test_shaped_acceleration_and_jerk_stay_within_the_limits(params, cmd) -> None:
    vel = np.vstack([steps(6.0, cmd), steps(6.0, (0.0, 0.0, 0.0))])
    a, _, _ = fly(params, vel)
    axy = np.hypot(a[:, 0], a[:, 1])
    assert axy.max() <= params.accel_xy * (1 + 1e-9)
    assert a[:, 2].max() <= params.accel_up * (1 + 1e-9)
    assert a[:, 2].min() >= -params.accel_down * (1 + 1e-9)
    # Jerk per control step (the inner steps' limit J·h summed over the step).
    j = np.diff(a, axis=0) / DT
    assert np.hypot(j[:, 0], j[:, 1]).max() <= params.jerk_xy * (1 + 1e-6)
    assert np.abs(j[:, 2]).max() <= params.jerk_z * (1 + 1e-6)
    # The saturated step really uses the limit.
    if cmd[0]:
        assert axy.max() > 0.99 * params.accel_xy


@pytest.mark.parametrize(("axis", "dv", "a_lim", "j_lim"), [(0, 3.0, 2.5, 5.0), (2, 2.0, 1.0, 5.0)])
def test_a_step_reaches_the_setpoint_in_the_time_the_limits_imply(axis, dv, a_lim, j_lim) -> None:
    cmd = [0.0, 0.0, 0.0]
    cmd[axis] = dv
    _, v, _ = fly(STOCK, steps(8.0, tuple(cmd)))
    # Jerk-limited to A, held, jerk-limited back: A/J + Δv/A to reach the setpoint.
    t_ideal = a_lim / j_lim + dv / a_lim
    t = np.arange(1, v.shape[0] + 1) * DT
    t95 = t[np.argmax(v[:, axis] >= 0.95 * dv)]
    assert t_ideal - 0.3 < t95 < t_ideal + 0.5
    assert abs(v[-1, axis] - dv) < 0.03
    assert v[:, axis].max() < dv * 1.08  # the square-root shaping closes without overshoot


def test_acceleration_feed_forward_removes_the_lag_of_a_ramp() -> None:
    slope = 0.5
    t = np.arange(round(8.0 / DT)) * DT
    vel = np.zeros((t.size, 3))
    vel[:, 0] = slope * t
    acc = np.zeros_like(vel)
    acc[:, 0] = slope
    _, v_plain, _ = fly(STOCK, vel)
    _, v_ff, _ = fly(STOCK, vel, acc)
    late = t > 5.0
    lag_plain = np.mean(vel[late, 0] - v_plain[late, 0]) / slope
    lag_ff = np.mean(vel[late, 0] - v_ff[late, 0]) / slope
    assert lag_plain > 0.4  # without: behind by about A/J + the loops' lag
    assert abs(lag_ff) < 0.1 * lag_plain


def test_position_target_mode_converges() -> None:
    m = AutopilotModel(STOCK, np.array([[0.0, 0.0, 10.0], [5.0, 5.0, 10.0]]))
    target = np.array([[10.0, -4.0, 15.0], [5.0, 5.0, 8.0]])
    zero = np.zeros((2, 3))
    for _ in range(round(25.0 / DT)):
        m.step(DT, zero, zero, target)
    assert np.abs(m.pos - target).max() < 0.05
    assert np.abs(m.vel).max() < 0.05


def test_from_params_converts_ardupilot_units() -> None:
    p = AutopilotParams.from_params(
        {
            "WPNAV_ACCEL": 500.0,
            "WPNAV_ACCEL_Z": 250.0,
            "PSC_JERK_XY": 10.0,
            "WPNAV_SPEED_UP": 400.0,
            "WPNAV_SPEED_DN": 300.0,
            "PSC_VELXY_IMAX": 1000.0,
            "ANGLE_MAX": 4500.0,
            "PSC_VELXY_P": 3.0,
        }
    )
    assert (p.accel_xy, p.accel_up, p.accel_down) == (5.0, 2.5, 2.5)
    assert (p.jerk_xy, p.jerk_z) == (10.0, STOCK.jerk_z)
    assert (p.speed_up, p.speed_down, p.vel_imax_xy) == (4.0, 3.0, 10.0)
    assert p.tilt_max == pytest.approx(math.radians(45.0))
    assert p.vel_p_xy == 3.0
    assert p.hold_position
    assert not AutopilotParams.from_params({"GUID_OPTIONS": 16}).hold_position
    # Names the autopilot did not report keep the stock values, in SI.
    assert AutopilotParams.from_params({}) == STOCK
    px4 = AutopilotParams.from_params({"MPC_TILTMAX_AIR": 30.0, "MPC_XY_VEL_P_ACC": 2.0}, "px4")
    assert px4.tilt_max == pytest.approx(math.radians(30.0))
    assert px4.vel_p_xy == 2.0
    assert not px4.shape_setpoint
    with pytest.raises(ValueError, match="flavour"):
        AutopilotParams.from_params({}, "inav")


def test_px4_offboard_velocity_is_not_jerk_limited() -> None:
    px4 = AutopilotParams.from_params({}, "px4")
    _, v_px4, _ = fly(px4, steps(4.0, (3.0, 0.0, 0.0)))
    _, v_apm, _ = fly(STOCK, steps(4.0, (3.0, 0.0, 0.0)))
    t = np.arange(1, v_px4.shape[0] + 1) * DT
    t63_px4 = t[np.argmax(v_px4[:, 0] >= 0.63 * 3)]
    t63_apm = t[np.argmax(v_apm[:, 0] >= 0.63 * 3)]
    assert t63_px4 < 0.75 * t63_apm


def _cmd(vel: np.ndarray) -> Command:
    chi = np.arctan2(vel[:, 1], vel[:, 0])
    return Command.from_velocity(np.array(vel, dtype=float), chi)


@pytest.mark.parametrize("kind", ["arducopter", "px4"])
def test_plant_ground_contact_take_off_and_landing(kind) -> None:
    plant = make_plant(kind, np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]]))
    assert isinstance(plant, AutopilotPlant)
    wind = np.tile([5.0, 0.0, 0.0], (2, 1))
    # Parked in wind, nothing commanded: the pad holds both drones.
    for _ in range(100):
        plant.step(DT, _cmd(np.zeros((2, 3))), wind)
    s = plant.state()
    assert plant.on_ground.all()
    assert np.abs(s.vel).max() == 0
    assert np.abs(s.pos[:, :2] - [[0, 0], [3, 0]]).max() == 0
    # Drone 0 climbs, drone 1 stays.
    up = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    for _ in range(200):
        plant.step(DT, _cmd(up), np.zeros((2, 3)))
    s = plant.state()
    assert s.pos[0, 2] > 1.5
    assert not plant.on_ground[0]
    assert plant.on_ground[1]
    # Descending into the ground: it stops at z = 0 and is landed, never below.
    down = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
    zmin = np.inf
    for _ in range(600):
        plant.step(DT, _cmd(down), np.zeros((2, 3)))
        zmin = min(zmin, plant.state(copy=False).pos[:, 2].min())
    assert zmin >= 0.0
    assert plant.on_ground.all()
    assert np.abs(plant.state().vel).max() == 0


def test_plant_reads_the_commands_feed_forward_and_position() -> None:
    plant = AutopilotPlant(np.array([[0.0, 0.0, 10.0]]))
    target = np.array([[4.0, 0.0, 10.0]])
    zero = np.zeros((1, 3))
    for _ in range(round(15.0 / DT)):
        plant.step(DT, _cmd(zero).with_targets(zero.copy(), target.copy()), zero)
    assert np.abs(plant.state().pos - target).max() < 0.05


# ---------------------------------------------------------------- the real autopilot


def test_model_matches_the_real_arducopter_within_ten_percent(arducopter_sitl) -> None:  # noqa: F811
    """A short profile (a 3 m/s step north, a 2 m/s climb) on the
    real SITL, replayed through the model with the parameters read from the autopilot."""
    from bench import identify_autopilot as ident  # the flight and replay code

    master = sitl.connect(arducopter_sitl)
    try:
        sitl.wait_local_position(master, timeout=90.0)
        params = sitl.read_params(master, ident.ARDUCOPTER_PARAM_NAMES)
        sitl.guided_takeoff(master, 5.0, timeout=40.0)
        doc = ident.fly_on(master, params, ["step x 3", "step z +2"], "stock")
    finally:
        master.close()
    rows = ident.analyse(doc)
    print(ident.report(doc, rows))
    for r in rows:
        assert r["rms_pct"] < 10.0, r
