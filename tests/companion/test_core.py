"""The agent core alone: commands and telemetry in, typed actions out (no runner, no
task, no socket; the time is whatever the test passes)."""

from __future__ import annotations

import math

import pytest

from companion import actions as act
from companion.agent_config import AgentConfig, show_id_of
from companion.autopilot import Flavour, Telemetry, parse_fc_url
from companion.core import AgentCore
from companion.failsafes import (
    Response,
    disarmed_under_us,
    ground_link_lost,
    land_stalled,
    low_battery,
    pilot_took_over,
    touchdown,
)
from companion.ground_link import Hold, LoadShow, StartAt
from companion.lifecycle import Phase
from companion.preflight import FcView, Inputs
from shared.errors import Refusal
from tests.companion.helpers import KEY
from tests.support.shows import short_show

SHOW = short_show(8.0)
WALL = 1.75e9


def hovering() -> Telemetry:
    return Telemetry(
        pos_ned=(0.0, 0.0, -3.0), vel_ned=(0.0, 0.0, 0.0), armed=True, mode="guided",
        landed=False, battery=0.9, gps_ok=True,
    )  # fmt: skip


def inputs(tel: Telemetry, now: float, wall: float, *, gcs: bool = True) -> Inputs:
    return Inputs(now, wall, FcView(tel, True, 1, Flavour.PX4), gcs)


def flying_core(tel: Telemetry) -> AgentCore:
    """A core loaded, started 1 s ago and airborne, as the start sequence leaves it."""
    cfg = AgentConfig(sysid=1, fc=parse_fc_url("udpout://127.0.0.1:9"), peers=None,
                      max_clock_offset_s=math.inf)  # fmt: skip
    core = AgentCore(cfg)
    detail, acts = core.on_command(
        LoadShow("l", SHOW, 1, KEY, show_id_of(SHOW)), inputs(tel, 0, WALL)
    )
    assert (detail, acts) == ("slot 1 loaded", [])
    detail, acts = core.on_command(StartAt("s", WALL - 1.0), inputs(tel, 0.0, WALL))
    assert detail == "starting"
    assert acts == [act.BindRun(WALL - 1.0), act.BeginStart("s")]
    core.armed(0.1)
    core.airborne(2.5, 0.2)
    assert core.life.phase is Phase.TAKEOFF
    return core


def test_a_tick_in_the_show_sends_a_setpoint_its_state_and_enters_offboard() -> None:
    tel = hovering()
    core = flying_core(tel)
    acts = core.step(inputs(tel, 0.3, WALL), 0.02)
    assert core.life.phase is Phase.SHOW  # t = 0 passed: the take-off is the show
    kinds = [type(a) for a in acts]
    assert kinds[0] is act.LogClock
    assert act.Setpoint in kinds
    assert act.SendState in kinds
    assert kinds[-1] is act.EnterOffboard
    assert act.FlightCommand not in kinds
    acts = core.step(inputs(tel, 0.32, WALL + 0.02), 0.02)
    assert act.EnterOffboard not in [type(a) for a in acts]  # once


def test_a_low_battery_lands_in_the_tick_with_no_setpoint() -> None:
    tel = hovering()
    core = flying_core(tel)
    core.step(inputs(tel, 0.3, WALL), 0.02)
    tel.battery = 0.1
    acts = core.step(inputs(tel, 0.32, WALL + 0.02), 0.02)
    assert acts == [act.FlightCommand("land")]
    assert core.life.phase is Phase.LANDING
    assert core.failsafe == "low battery 10%"
    assert core.step(inputs(tel, 0.34, WALL + 0.04), 0.02) == []  # landing: nothing more


def test_a_disarm_in_flight_ends_a_one_shot_run() -> None:
    tel = hovering()
    core = flying_core(tel)
    core.step(inputs(tel, 0.3, WALL), 0.02)  # seen armed
    tel.armed = False
    assert core.step(inputs(tel, 0.32, WALL + 0.02), 0.02) == [act.Finish()]
    assert core.life.phase is Phase.LANDED
    assert core.failsafe == "disarmed in show, in the air (not commanded)"


def test_a_hold_from_the_ground_is_a_hold_command() -> None:
    tel = hovering()
    core = flying_core(tel)
    detail, acts = core.on_command(Hold("h"), inputs(tel, 0.3, WALL))
    assert (detail, acts) == ("hold", [act.FlightCommand("hold")])


def test_a_start_that_is_late_is_a_refusal() -> None:
    tel = hovering()
    cfg = AgentConfig(sysid=1, fc=parse_fc_url("udpout://127.0.0.1:9"), peers=None)
    core = AgentCore(cfg)
    core.on_command(LoadShow("l", SHOW, 1, KEY, show_id_of(SHOW)), inputs(tel, 0.0, WALL))
    with pytest.raises(Refusal, match="start too late"):
        core.on_command(StartAt("s", WALL - 10.0), inputs(tel, 0.0, WALL))
    assert core.life.phase is Phase.LOADED


def test_the_failsafe_predicates() -> None:
    tel = hovering()
    assert low_battery(tel, 0.2) is None
    tel.battery = 0.15
    trip = low_battery(tel, 0.2)
    assert trip is not None
    assert (trip.reason, trip.response) == ("low battery 15%", Response.LAND)
    assert ground_link_lost(None, 10.0, 5.0, "land") is None
    assert ground_link_lost(6.0, 10.0, 5.0, "land") is None  # 4 s: not yet
    assert ground_link_lost(4.0, 10.0, 5.0, "continue") is None
    lost = ground_link_lost(4.0, 10.0, 5.0, "hold")
    assert lost is not None
    assert lost.response is Response.HOLD
    assert pilot_took_over("guided", Phase.SHOW, False) is None
    assert pilot_took_over("manual", Phase.ARMED, False) is None  # the pad's own mode
    assert pilot_took_over("manual", Phase.SHOW, True) is None  # already standing off
    took = pilot_took_over("manual", Phase.SHOW, False)
    assert took is not None
    assert took.response is Response.STAND_OFF
    tel.armed = False
    assert disarmed_under_us(tel, Phase.SHOW, False, 1.0, 0.5) is None  # never seen armed
    dis = disarmed_under_us(tel, Phase.SHOW, True, 1.0, 0.5)
    assert dis is not None
    assert dis.reason == "disarmed in show, in the air (not commanded)"
    assert touchdown(Phase.LANDING, tel, 1.0, 0.5) == ""  # landed False: in the air
    tel.landed = True
    assert touchdown(Phase.LANDING, tel, 1.0, 0.5) == "landed and disarmed"
    assert touchdown(Phase.SHOW, tel, 1.0, 0.5) == ""
    tel.mode, tel.landed = "guided", False
    assert land_stalled(tel, 0.0, 3.0, 3.0)
    assert not land_stalled(tel, 1.0, 3.0, 3.0)
    tel.mode = "land"
    assert not land_stalled(tel, 0.0, 9.0, 3.0)
