"""The README's standalone flight, as an operator types it: ``skyform sim`` and
``skyform agent --show … --slot … --start-at +S`` as two processes on real sockets.

The agent must take off, fly the show, land, exit 0 on its own, and leave a .tlog that
pymavlink reads and a control log whose rows cover the show.
"""

from __future__ import annotations

import asyncio
import csv
import os
import socket
import sys
from pathlib import Path

import pytest

from shared.mavlink_dialect import mavutil
from tests.support.shows import short_show
from tests.support.timing import slow

pytestmark = pytest.mark.timeout(120)

ENV = dict(os.environ)


def _free_udp_base() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return min(s.getsockname()[1], 65000)


async def test_standalone_agent_flies_lands_and_exits(tmp_path: Path) -> None:
    show = tmp_path / "one.json"
    show.write_text(short_show(duration=6.0, drones=1))
    logs = tmp_path / "logs"
    base = _free_udp_base()
    sim = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "skyform.cli", "sim", "-n", "1", "--autopilot", "px4",
        "--base-port", str(base), "--gcs-base-port", str(base + 10), "--show", str(show),
        "--param", "MPC_TKO_SPEED=3", "--param", "MPC_LAND_SPEED=2",
        "--param", "COM_DISARM_LAND=0.3", "--duration", "90",
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, env=ENV,
    )  # fmt: skip
    agent = None
    try:
        assert sim.stdout is not None
        assert b"1 px4 vehicle(s)" in await asyncio.wait_for(sim.stdout.readline(), slow(15))
        agent = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "skyform.cli", "agent", "--sysid", "1",
            "--fc", f"udpout://127.0.0.1:{base}", "--show", str(show), "--slot", "1",
            "--start-at", "+12", "--bind", "127.0.0.1:0", "--log-dir", str(logs),
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT, env=ENV,
        )  # fmt: skip
        out, _ = await asyncio.wait_for(agent.communicate(), slow(80))
        text = out.decode(errors="replace")
        assert agent.returncode == 0, text[-3000:]
    finally:
        for p in (agent, sim):
            if p is not None and p.returncode is None:
                p.terminate()
                await asyncio.wait_for(p.wait(), slow(10))
    assert "Traceback" not in text
    # The lifecycle, each transition logged, in order.
    steps = ("-> preflight", "-> armed", "-> takeoff", "-> show", "-> landing", "-> landed")
    at = [text.find(w) for w in steps]
    assert min(at) >= 0, text[-3000:]
    assert at == sorted(at), text[-3000:]
    # The clock offset (pre-flight and at t = 0), the loop's timing and the neighbour
    # packets refused were measured but never reported standalone.
    for said in (
        "pre-flight: clock offset (system − autopilot) ",
        "show start: clock offset (system − autopilot) ",
        "bound ±50 ms",
        "control loop: jitter p50 ",
        "neighbour packets: 0 accepted, rejected none",
    ):
        assert said in text, (said, text[-3000:])
    tlog = logs / "agent-1.tlog"
    m = mavutil.mavlink_connection(str(tlog))
    kinds = set()
    try:
        while (msg := m.recv_match()) is not None:
            kinds.add(msg.get_type())
    finally:
        m.close()
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "SET_POSITION_TARGET_LOCAL_NED"} <= kinds
    with (logs / "agent-1.control.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    shown = [r for r in rows if r["phase"] == "show"]
    assert shown, {r["phase"] for r in rows}
    ts = [float(r["t"]) for r in shown]
    assert min(ts) < 0.5  # the whole 6 s show was flown under control
    assert max(ts) > 5.5
    assert all(r["clock_offset_ms"] for r in shown)  # known throughout the show
    assert max(abs(float(r["clock_offset_ms"])) for r in shown) < 50.0
    err = max(abs(float(r["z"]) - 2.5) for r in shown if float(r["t"]) < 0.5)
    assert err < 0.5  # at the show's start position by t = 0
