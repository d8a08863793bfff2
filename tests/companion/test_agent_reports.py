"""What the agent reports (link quality, refused neighbour packets, link recovery), its
run binding, a restarted autopilot's stale state, and two command-line refusals."""

from __future__ import annotations

import asyncio
import logging
import math
import socket
from collections.abc import AsyncIterator
from types import SimpleNamespace

import pytest

from companion.agent import Agent, AgentConfig, show_id_of
from companion.autopilot import parse_fc_url
from companion.ground_link import LoadShow, StartAt
from companion.lifecycle import Phase
from companion.neighbours import Peer
from companion.status import log_run_summary
from shared.neighbour_packet import NeighbourPacket, encode
from skyform.cli import main
from tests.companion.helpers import KEY, FakeAutopilot, GcsLink, agent_tasks, into_show
from tests.support.clocks import Clocks
from tests.support.shows import short_show
from tests.support.timing import slow

SHOW = short_show(8.0)
DT = 0.02
Rig = tuple[Agent, FakeAutopilot, Clocks]


@pytest.fixture
async def rig() -> AsyncIterator[Rig]:
    """An agent with a show loaded (slot 1 of 3), an in-memory autopilot and clocks."""
    clocks = Clocks()
    cfg = AgentConfig(
        sysid=1, fc=parse_fc_url("udpout://127.0.0.1:9"), peers=None,
        max_clock_offset_s=math.inf,
    )  # fmt: skip
    fake = FakeAutopilot()
    agent = Agent(cfg, GcsLink(), fake, wall=lambda: clocks.wall, monotonic=lambda: clocks.mono)
    await agent.open()
    async with agent_tasks(agent):
        await agent.apply(LoadShow("load", SHOW, 1, KEY, show_id_of(SHOW)))
        agent.set_peers({s: Peer(s, s, "127.0.0.1", 9) for s in (1, 2, 3)})
        yield agent, fake, clocks


async def _tick(agent: Agent, clocks: Clocks, n: int = 1) -> None:
    for _ in range(n):
        clocks.advance(DT)
        agent.tick(DT)
        await asyncio.sleep(0)


def _packet(agent: Agent, sysid: int, seq: int, t: float, start: float) -> bytes:
    assert agent.show is not None
    pkt = NeighbourPacket(sysid, agent.show.show_id, seq, t, (0, 0, 5), (0, 0, 0), start=start)
    return encode(pkt, KEY)


async def test_a_start_binds_the_neighbour_link_to_its_run(rig: Rig) -> None:
    agent, fake, clocks = rig
    fake.telemetry.record_fc_time(clocks.wall, clocks.wall)  # clock in sync
    start = clocks.wall + 120.0
    assert await agent.apply(StartAt("start", start)) == "starting"
    assert agent.nlink is not None
    assert agent.nlink.start_utc == start
    agent.nlink.on_datagram(_packet(agent, 2, 1, -110.0, start))
    agent.nlink.on_datagram(_packet(agent, 2, 900, 18.0, start - 600.0))  # an earlier run
    assert agent.nlink.accepted == 1
    assert agent.show is not None
    assert agent.show.table.rejected == {"another run": 1}


async def test_a_second_load_keeps_the_neighbour_socket(rig: Rig) -> None:
    """Loaded again (the GCS re-sends the show), the agent still hears its neighbours on
    the port they know, over a real loopback socket: what feeds the control log's nbrs."""
    agent, _, _ = rig
    port = agent.neighbour_port
    await agent.apply(LoadShow("load-2", SHOW, 1, KEY, show_id_of(SHOW)))
    assert agent.neighbour_port == port
    assert agent.nlink is not None
    assert agent.show is not None
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for k in range(1, 6):
            s.sendto(_packet(agent, 2, k, 0.04 * k, 0.0), ("127.0.0.1", port))
        async with asyncio.timeout(slow(5.0)):
            while agent.nlink.accepted < 5:  # noqa: ASYNC110
                await asyncio.sleep(0.01)
    assert 2 in agent.show.table.entries


async def test_the_status_reports_link_quality_and_refused_packets(
    rig: Rig, caplog: pytest.LogCaptureFixture
) -> None:
    """The GCS's "link %" column (``link_quality``, 0..1) was never filled by the real
    agent, and the refused packets were counted but never reported."""
    caplog.set_level(logging.INFO, logger="skyform.agent")
    agent, fake, clocks = rig
    await into_show(agent, fake, clocks)
    assert agent.nlink is not None
    assert agent.show is not None
    start = agent.show.start_utc
    assert start is not None
    agent.nlink.bind_run(start)
    assert "link_quality" not in agent.status().extra  # nothing heard yet: unknown
    for k in range(1, 101):  # two neighbours at 25 Hz; slot 3 loses every other packet
        clocks.advance(0.04)
        agent.nlink.on_datagram(_packet(agent, 2, k, 0.04 * k, start))
        if k % 2:
            agent.nlink.on_datagram(_packet(agent, 3, k, 0.04 * k, start))
    agent.nlink.on_datagram(b"\x00" * 9)
    agent.nlink.on_datagram(_packet(agent, 2, 500, 18.0, start - 600.0))
    extra = agent.status().extra
    assert abs(extra["link_quality"] - 0.75) < 0.02  # (1 + 0.5) / 2
    assert extra["neighbour_rejected"] == {"size": 1, "another run": 1}
    agent.log_rejected()
    agent.nlink.on_datagram(b"\x00" * 9)
    agent.log_rejected()  # changed, but within REJECTED_LOG_S of the last line
    clocks.advance(10.0)
    agent.log_rejected()
    said = [r.getMessage() for r in caplog.records if "rejected" in r.getMessage()]
    assert said == [
        "neighbour packets rejected: 1 another run, 1 size",
        "neighbour packets rejected: 1 size",
    ]
    log_run_summary(agent.loop_stats, agent.show, agent.nlink)
    assert any(
        r.getMessage() == "neighbour packets: 150 accepted, rejected 1 another run, 2 size"
        for r in caplog.records
    ), caplog.text


async def test_link_recovery_names_the_handshake_that_restored_it(
    rig: Rig, caplog: pytest.LogCaptureFixture
) -> None:
    """It said "(handshake 1)": logged before the re-handshake had run."""
    caplog.set_level(logging.INFO, logger="skyform.agent")
    agent, fake, clocks = rig
    await into_show(agent, fake, clocks)
    await _tick(agent, clocks, 2)
    fake.ok = False
    await _tick(agent, clocks, 5)
    fake.ok = True  # heard again, the re-handshake still running
    await _tick(agent, clocks, 3)
    fake.handshakes = 2
    await _tick(agent, clocks, 2)
    said = [r.getMessage() for r in caplog.records if "link back" in r.getMessage()]
    assert said == ["flight-controller link back (handshake 2)"], said


def _vehicle_frames() -> tuple[bytes, bytes, bytes]:
    from shared.mavlink_dialect import mav

    v = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    armed = mav.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3).pack(v)
    in_air = mav.MAVLink_extended_sys_state_message(0, mav.MAV_LANDED_STATE_IN_AIR).pack(v)
    disarmed = mav.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3).pack(v)
    return armed, in_air, disarmed


def test_an_autopilot_heard_again_after_a_silence_is_not_taken_as_in_the_air() -> None:
    """The SITL killed mid-show and restarted: the vehicle sat disarmed on its pad, and
    the agent, on the old session's landed state, reported "disarmed in show, in the air"."""
    from companion.autopilot import LINK_TIMEOUT_S
    from companion.pymavlink_fc import PymavlinkAutopilot

    now = [50.0]
    fc = PymavlinkAutopilot(parse_fc_url("tcp://127.0.0.1:9"), 1, monotonic=lambda: now[0])
    armed, in_air, disarmed = _vehicle_frames()
    fc.on_datagram(armed + in_air, ("tcp", 0))
    fc.telemetry.battery = 0.8
    assert fc.telemetry.landed is False
    now[0] += LINK_TIMEOUT_S + 0.5  # the old autopilot gone; the new one heard
    fc.on_datagram(disarmed, ("tcp", 0))
    assert fc.telemetry.armed is False
    assert fc.telemetry.landed is None  # unknown until its own EXTENDED_SYS_STATE
    assert fc.telemetry.battery is None


def test_an_autopilot_whose_boot_clock_went_back_restarted() -> None:
    """Restarted within the link timeout: the position's boot time tells."""
    from companion.pymavlink_fc import PymavlinkAutopilot
    from shared.mavlink_dialect import mav

    fc = PymavlinkAutopilot(parse_fc_url("tcp://127.0.0.1:9"), 1, monotonic=lambda: 10.0)
    v = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    armed, in_air, _ = _vehicle_frames()
    pos = mav.MAVLink_local_position_ned_message(80_000, 0, 0, -5, 0, 0, 0).pack(v)
    fc.on_datagram(armed + in_air + pos, ("tcp", 0))
    assert fc.telemetry.landed is False
    rebooted = mav.MAVLink_local_position_ned_message(900, 0, 0, 0, 0, 0, 0).pack(v)
    fc.on_datagram(rebooted, ("tcp", 0))
    assert fc.telemetry.landed is None
    assert fc.telemetry.pos_ned == (0.0, 0.0, 0.0)


def test_mavsdk_forgets_the_landed_state_over_a_silence() -> None:
    from companion.autopilot import LINK_TIMEOUT_S
    from companion.mavsdk_fc import MavsdkAutopilot

    now = [5.0]
    fc = MavsdkAutopilot(parse_fc_url("udpin://0.0.0.0:14540"), 1, monotonic=lambda: now[0])
    ned = SimpleNamespace(north_m=0.0, east_m=0.0, down_m=-5.0)
    vel = SimpleNamespace(north_m_s=0.0, east_m_s=0.0, down_m_s=0.0)
    pv = SimpleNamespace(position=ned, velocity=vel)
    fc.on_position_velocity(pv)
    fc.on_landed_state(2)  # in air
    now[0] += 0.1
    fc.on_position_velocity(pv)
    assert fc.telemetry.landed is False
    now[0] += LINK_TIMEOUT_S + 0.5
    fc.on_position_velocity(pv)
    assert fc.telemetry.landed is None


async def test_a_disarm_after_a_restart_reads_on_the_ground(rig: Rig) -> None:
    agent, fake, clocks = rig
    await into_show(agent, fake, clocks)
    fake.telemetry.heard(clocks.mono, 1.5)
    await _tick(agent, clocks, 3)
    assert fake.telemetry.landed is False
    fake.telemetry.pos_ned = (0.05, 0.0, -0.02)  # its new session: on the pad
    fake.telemetry.vel_ned = (0.0, 0.0, 0.0)
    fake.telemetry.heard(clocks.mono + 2.0, 1.5)  # heard after a silence
    fake.telemetry.armed = False
    await _tick(agent, clocks, 1)
    assert agent.life.phase is Phase.LANDED
    assert agent.failsafe == "disarmed in show, on the ground (not commanded)"


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_mavsdk_with_a_refused_tcp_link_is_a_clean_error(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """MAVSDK took the refused port and dialled it in the background: the agent waited
    15 s and exited 1 ("no flight-controller link"); pymavlink said so at once, exit 2."""
    fc = f"tcp://127.0.0.1:{_closed_port()}"
    args = ["agent", "--sysid", "1", "--api", "mavsdk", "--fc", fc, "--bind", "127.0.0.1:0"]
    code = main([*args, "--show", "shows/default.json", "--slot", "1", "--start-at", "+20"])
    assert code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert f"skyform agent: error: cannot open the flight-controller link at {fc}" in err


@pytest.mark.parametrize("spec", ["+1e300", "+86401", "9999-01-01T00:00:00Z"])
def test_a_start_more_than_a_day_ahead_is_a_clean_error(
    spec: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """It was a refusal at run time (exit 1), its 300-digit lead in three log lines."""
    fc = "udpout://127.0.0.1:9"
    code = main(
        ["agent", "--sysid", "1", "--fc", fc, "--show", "shows/default.json", "--slot", "1",
         "--start-at", spec]
    )  # fmt: skip
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"skyform agent: error: --start-at is too far ahead at {spec}")
    assert "at most 86400 s" in err[0]
    assert max(map(len, err[0].split())) < 40  # no 300-digit numbers
