"""What a real autopilot needs of the agent, without one: the readiness wait's wording,
the clock through TIMESYNC and ArduPilot's GNSS-time lag, the guided-limit check and
``--set-limits``, and setpoints with acceleration feed-forward and position."""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from companion.actions import setpoint_of
from companion.agent import Agent, AgentConfig, show_id_of
from companion.autopilot import Flavour, Telemetry, parse_fc_url
from companion.ground_link import LoadShow
from companion.mavframe import pack_setpoint
from companion.pymavlink_fc import POS_VEL_ACC_TYPE_MASK, VEL_ACC_TYPE_MASK, VELOCITY_TYPE_MASK
from companion.start import wait_ready
from shared.control.types import Command
from shared.mavlink_dialect import mav
from tests.companion.helpers import KEY, FakeAutopilot, GcsLink

SHOW = json.dumps(
    {
        "format": "skyform-show/1", "name": "turned", "drones": 1, "duration": 10.0,
        "origin": {"lat": 47.0, "lon": 8.0, "alt_amsl": 400.0, "heading_deg": 30.0},
        "leader": {"keyframes": [{"t": 0.0, "pos": [0, 0, 0]}, {"t": 4.0, "pos": [6, 0, 8]},
                                 {"t": 10.0, "pos": [0, 0, 0]}]},
        "formations": {"keyframes": [{"t": 0.0, "offsets": [[2.0, 1.0, 0.0]]}]},
        "lights": {"keyframes": [{"t": 0.0, "colors": [[255, 255, 255]]}]},
        "limits": {"max_speed_xy": 8, "max_speed_up": 4, "max_speed_down": 3, "max_accel": 4},
        "topology": {"kind": "complete", "pinned": "all"},
    }
)  # fmt: skip


class Clock:
    def __init__(self) -> None:
        self.mono = 100.0
        self.wall = 1.8e9


class ParamAutopilot(FakeAutopilot):
    """A fake autopilot with ArduCopter's stock guided limits as parameters."""

    def __init__(self, params: dict[str, float], refuse: frozenset[str] = frozenset()) -> None:
        super().__init__()
        self.flavour = Flavour.ARDUPILOT
        self.params = dict(params)
        self.refuse = refuse
        self.sets: list[tuple[str, float]] = []
        self.full: list[tuple[object, ...]] = []

    async def read_params(self, names: list[str]) -> dict[str, float]:
        return {n: self.params[n] for n in names if n in self.params}

    async def set_param(self, name: str, value: float) -> bool:
        self.sets.append((name, value))
        if name in self.refuse:
            return False
        self.params[name] = value
        return True

    def send_setpoint(
        self,
        vel_ned: tuple[float, float, float],
        yaw: float,
        accel_ned: tuple[float, float, float] | None = None,
        pos_ned: tuple[float, float, float] | None = None,
    ) -> None:
        self.full.append((vel_ned, accel_ned, pos_ned))


STOCK = {
    "WPNAV_SPEED": 1000.0, "WPNAV_SPEED_UP": 250.0, "WPNAV_SPEED_DN": 150.0,
    "WPNAV_ACCEL": 250.0, "WPNAV_ACCEL_Z": 100.0, "PSC_JERK_XY": 5.0, "PSC_JERK_Z": 5.0,
}  # fmt: skip


_OPEN: list[Agent] = []


@pytest.fixture(autouse=True)
def _close_sockets() -> Iterator[None]:
    yield
    while _OPEN:
        a = _OPEN.pop()
        a.close()


async def _agent(fake: FakeAutopilot, **kw: object) -> tuple[Agent, Clock]:
    """An agent on ``fake`` with SHOW loaded (slot 1), no clock bound unless given."""
    clock = Clock()
    kw.setdefault("max_clock_offset_s", math.inf)
    cfg = AgentConfig(sysid=1, fc=parse_fc_url("udpout://127.0.0.1:9"), peers=None, **kw)  # type: ignore[arg-type]
    agent = Agent(cfg, GcsLink(), fake, wall=lambda: clock.wall, monotonic=lambda: clock.mono)
    await agent.open()
    _OPEN.append(agent)
    await agent.apply(LoadShow("load", SHOW, 1, KEY, show_id_of(SHOW)))
    return agent, clock


# ---- readiness ----------------------------------------------------------------------


async def test_readiness_names_what_the_autopilot_lacks() -> None:
    fake = FakeAutopilot()
    agent, clock = await _agent(fake)
    t = fake.telemetry
    fake.ok = False  # heartbeat and no position
    t.heartbeat_time = clock.mono - 0.2
    t.gps_fix = 1
    assert agent.not_ready() == "position: no 3D GNSS fix yet (GPS_RAW_INT fix type 1)"
    t.gps_fix = 3
    t.ekf_flags = 0xA7  # ArduCopter before it uses GNSS: const-pos mode, no absolute position
    why = agent.not_ready()
    assert why.startswith("position: EKF not using GNSS yet (EKF_STATUS_REPORT flags 0xa7")
    assert "no absolute horizontal position" in why
    assert "constant-position mode" in why
    # Heartbeats flow: the refusal names the estimate, not the link.
    assert agent.preflight_problem().startswith("autopilot not ready: no position: EKF not")
    t.ekf_flags = 0x33F  # using GNSS (measured on ArduCopter SITL once converged)
    assert agent.not_ready() == "position: no LOCAL_POSITION_NED from the autopilot yet"
    fake.ok = True
    assert agent.not_ready() == ""
    # No heartbeat at all: only then "no flight-controller link".
    fake.ok = False
    t.heartbeat_time = clock.mono - 10.0
    assert agent.not_ready().startswith("heartbeat:")
    assert agent.preflight_problem() == "no flight-controller link"


async def test_the_start_waits_for_the_estimate_and_says_so() -> None:
    fake = FakeAutopilot()
    agent, clock = await _agent(fake, connect_timeout_s=0.3)
    fake.telemetry.ekf_flags = 0xA7
    fake.telemetry.fc_unix, fake.telemetry.fc_unix_at = clock.wall, clock.wall
    await wait_ready(agent)  # gives up at the deadline; the pre-flight names it
    assert "EKF not using GNSS yet" in agent.preflight_problem()
    assert agent.readiness == ""


# ---- clock --------------------------------------------------------------------------


def test_timesync_measures_the_offset_and_its_uncertainty() -> None:
    t = Telemetry()
    boot0 = 1.8e9 - 30.0  # local UTC when the autopilot booted
    lag = 0.185  # its UTC lags (GNSS time, uncompensated)
    for k, rtt in enumerate((0.006, 0.0006, 0.004)):
        sent = boot0 + 20.0 + k
        t.record_timesync(sent, sent + rtt / 2 - boot0, sent + rtt)
    # SYSTEM_TIME at boot time 25 s, arriving 40 ms late (which TIMESYNC sees through)
    t.record_fc_time(boot0 + 25.0 - lag, boot0 + 25.04, 25.0)
    est = t.clock_estimate()
    assert est is not None
    assert est.source == "timesync"
    assert est.offset == pytest.approx(lag, abs=1e-6)
    assert est.uncertainty == pytest.approx(0.0003 + 0.001, abs=1e-6)
    # Without TIMESYNC the arrival delay reads as offset.
    t2 = Telemetry()
    t2.record_fc_time(boot0 + 25.0 - lag, boot0 + 25.04, 25.0)
    est2 = t2.clock_estimate()
    assert est2 is not None
    assert est2.source == "arrival"
    assert est2.offset == pytest.approx(lag + 0.04)


def test_a_timesync_on_another_clock_is_not_trusted() -> None:
    t = Telemetry()
    t.record_timesync(1000.0, 5.0, 1000.001)  # tc1 on a clock unrelated to time_boot_ms
    t.record_fc_time(1.8e9, 1.8e9 + 0.01, 25.0)
    est = t.clock_estimate()
    assert est is not None
    assert est.source == "arrival"


@pytest.mark.parametrize(
    ("flavour", "offset", "refused"),
    [
        (Flavour.ARDUPILOT, 0.185, ""),  # a healthy ArduCopter: GNSS time ~190 ms late
        (Flavour.ARDUPILOT, 0.45, "clock not synced: offset 450 ms > 300 ms"),
        (Flavour.ARDUPILOT, -0.2, "clock not synced: offset -200 ms < -50 ms"),
        (Flavour.PX4, 0.185, "clock not synced: offset 185 ms > 50 ms"),
    ],
)
async def test_the_clock_bound_allows_ardupilots_gnss_lag_only(
    flavour: Flavour, offset: float, refused: str
) -> None:
    fake = FakeAutopilot()
    fake.flavour = flavour
    agent, clock = await _agent(fake, max_clock_offset_s=0.05)
    fake.telemetry.pos_ned = (0.0, 0.0, 0.0)
    fake.telemetry.fc_unix = clock.wall - offset
    fake.telemetry.fc_unix_at = clock.wall
    problem = agent.preflight_problem()
    assert problem.startswith(refused) if refused else problem == "", problem


# ---- guided limits ------------------------------------------------------------------


async def test_stock_limits_below_the_plan_refuse_the_show_naming_the_parameter() -> None:
    fake = ParamAutopilot(STOCK)
    agent, _ = await _agent(fake, autopilot_limits="check")
    await agent.check_limits()
    assert agent.autopilot_limits["speed_up"] == pytest.approx(2.5)
    assert agent.autopilot_limits["accel_up"] == pytest.approx(1.0)
    assert agent.autopilot_limits["jerk_xy"] == pytest.approx(5.0)
    problem = agent.preflight_problem()
    assert problem.startswith("autopilot limit below the show: ")
    # Named with its value and what the show needs (its limit and what its plan reaches).
    assert "WPNAV_SPEED_UP = 250 (2.50 m/s) < the show's limit 4 m/s (its plan reaches" in problem
    assert fake.sets == []


async def test_set_limits_raises_them_for_the_show_and_restores_them() -> None:
    fake = ParamAutopilot(STOCK)
    agent, _ = await _agent(fake, autopilot_limits="set")
    await agent.check_limits()
    assert agent.preflight_problem() == ""
    assert dict(fake.sets) == {
        "WPNAV_SPEED_UP": 400.0, "WPNAV_SPEED_DN": 300.0, "WPNAV_ACCEL": 400.0,
        "WPNAV_ACCEL_Z": 400.0,
    }  # fmt: skip
    assert agent.autopilot_limits["accel_xy"] == pytest.approx(4.0)
    await agent.restore_params()
    assert fake.params == STOCK


async def test_a_refused_set_refuses_the_show() -> None:
    fake = ParamAutopilot(STOCK, refuse=frozenset({"WPNAV_ACCEL_Z"}))
    agent, _ = await _agent(fake, autopilot_limits="set")
    await agent.check_limits()
    assert "WPNAV_ACCEL_Z = 100" in agent.preflight_problem()
    assert "setting it to 400 was refused" in agent.preflight_problem()


async def test_warn_only_logs_a_gap() -> None:
    fake = ParamAutopilot(STOCK)
    agent, _ = await _agent(fake)  # in-process default: "warn"
    await agent.check_limits()
    assert agent.preflight_problem() == ""
    assert agent.status().extra["autopilot_limits"]["speed_down"] == pytest.approx(1.5)


# ---- setpoints ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("mask", "pos", "acc"),
    [
        (VELOCITY_TYPE_MASK, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        (VEL_ACC_TYPE_MASK, (0.0, 0.0, 0.0), (0.5, -0.25, 1.0)),
        (POS_VEL_ACC_TYPE_MASK, (3.0, -2.0, -4.5), (0.5, -0.25, 1.0)),
    ],
)
def test_setpoint_frames_decode_with_the_fields_the_mask_uses(
    mask: int, pos: tuple[float, float, float], acc: tuple[float, float, float]
) -> None:
    buf = pack_setpoint(
        5, 1, 191, 1234, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask, (1.0, 2.0, -0.5), 0.3, pos, acc
    )
    m = mav.MAVLink(None).decode(bytearray(buf))
    assert m.type_mask == mask
    assert (m.x, m.y, m.z) == pytest.approx(pos)
    assert (m.vx, m.vy, m.vz) == pytest.approx((1.0, 2.0, -0.5))
    assert (m.afx, m.afy, m.afz) == pytest.approx(acc)
    ref = mav.MAVLink_set_position_target_local_ned_message(
        1234, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask, *pos, 1.0, 2.0, -0.5, *acc, 0.3, 0.0
    )
    codec = mav.MAVLink(None, srcSystem=1, srcComponent=191)
    codec.seq = 5
    assert ref.pack(codec) == buf
    # position ignored unless sent; acceleration used whenever sent; yaw rate never
    assert bool(mask & 0x7) == (mask != POS_VEL_ACC_TYPE_MASK)
    assert bool(mask & 0x1C0) == (mask == VELOCITY_TYPE_MASK)
    assert mask & 0x800


async def test_accel_and_position_go_out_in_the_autopilots_ned() -> None:
    fake = ParamAutopilot(STOCK)
    agent, _ = await _agent(fake)
    show = agent.show
    assert show is not None
    axes = show.cs.axes  # the show's x is 30° east of north
    v = (1.0, 0.0, 0.5)
    acc = np.array([[0.0, 2.0, -1.0]])
    pos = np.array([[show.home_t[0] + 1.0, show.home_t[1], 3.0]])
    base = Command.from_velocity(np.array([v]), np.array([0.0]))
    await agent.perform([setpoint_of(base, v, show.cs.axes, show.home_t)])
    assert fake.setpoints[-1] == pytest.approx(axes.to_ned(v))
    await agent.perform([setpoint_of(base.with_targets(accel=acc), v, show.cs.axes, show.home_t)])
    vel_ned, a_ned, p_ned = fake.full[-1]
    assert vel_ned == pytest.approx(axes.to_ned(v))
    assert a_ned == pytest.approx(axes.to_ned((0.0, 2.0, -1.0)))
    assert p_ned is None
    cmd = base.with_targets(accel=acc, position=pos)
    await agent.perform([setpoint_of(cmd, v, show.cs.axes, show.home_t)])
    _, _, p_ned = fake.full[-1]
    # one metre along the show's x from the pad, 3 m up: north-east of the pad, z down
    c, s = math.cos(math.radians(30.0)), math.sin(math.radians(30.0))
    assert p_ned == pytest.approx((c, s, -3.0))
    # the same point own_state() reads back from that NED position
    fake.telemetry.pos_ned = p_ned  # type: ignore[assignment]
    st = agent.own_state()
    assert st is not None
    assert st[0] == pytest.approx(pos[0])


def test_a_law_without_estimates_logs_full_rows(tmp_path: Path) -> None:
    """The position baseline has no observer: its control-log rows keep the header's
    columns (empty estimates), so a CSV reader reads them."""
    import csv

    from companion.control_log import ControlLog

    log = ControlLog(tmp_path / "c.csv")
    z = np.zeros(3)
    log.row(1.0, "show", z, z, 0, np.zeros(0), np.array([1.0, 2.0, 3.0]), 0.001, 0.19)
    log.close()
    with (tmp_path / "c.csv").open() as f:
        (row,) = list(csv.DictReader(f))
    assert row["w_px"] == ""
    assert row["cmd_vz"] == "3.000"
    assert row["clock_offset_ms"] == "190.00"


def test_position_latency_from_the_boot_clock() -> None:
    t = Telemetry()
    assert t.position_latency() is None
    boot0 = 1.8e9 - 30.0
    t.record_timesync(boot0 + 10.0, 10.0005, boot0 + 10.001)  # boot clock placed, ± 0.5 ms
    for k in range(5):
        t.record_latency(20.0 + k * 0.02, boot0 + 20.0 + k * 0.02 + 0.012)
    lat = t.position_latency()
    assert lat is not None
    assert lat == pytest.approx(0.012, abs=1e-6)


async def test_the_law_design_parameters_are_read_with_the_limits() -> None:
    fake = ParamAutopilot(STOCK | {"PSC_VELXY_P": 2.0, "ANGLE_MAX": 3000.0})
    agent, _ = await _agent(fake)
    await agent.check_limits()
    assert agent.autopilot_params["PSC_VELXY_P"] == 2.0
    assert agent.autopilot_params["ANGLE_MAX"] == 3000.0
    assert "PSC_VELXY_P" not in agent.autopilot_limits


async def test_the_law_is_designed_from_the_parameters_read() -> None:
    """After the pre-flight (limits raised for the show), the law is rebuilt for the
    autopilot: its shaping lag (A/J) and limits, its own loop closing step 2, k1 for the
    phase margin; ``design_law`` off keeps the gains tuned on a first-order loop."""
    fake = ParamAutopilot(STOCK | {"PSC_ACCZ_I": 1.0})
    agent, _ = await _agent(fake, autopilot_limits="set", design_law=True)
    await agent.check_limits()
    agent.design_law()
    assert agent.show is not None
    g = agent.show.controller.g  # type: ignore[attr-defined]
    assert g.k2 == 0.0
    assert g.feedforward
    assert g.accel_xy == pytest.approx(4.0)  # WPNAV_ACCEL raised to the show's 4 m/s²
    assert g.tau_v == pytest.approx(0.8)  # 4 m/s² over PSC_JERK_XY 5 m/s³
    assert g.k1 == pytest.approx(2.5)  # the horizontal loop leaves the cap
    assert g.k1_z == pytest.approx(1.23, abs=0.01)  # the throttle loop: its own margin
    plain, _ = await _agent(ParamAutopilot(STOCK), autopilot_limits="set")
    await plain.check_limits()
    plain.design_law()
    assert plain.show is not None
    assert plain.show.controller.g.k2 == 6.0  # type: ignore[attr-defined]
