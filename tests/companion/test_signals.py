"""``skyform agent`` stopped by a signal (a service manager's SIGTERM, Ctrl-C's SIGINT), as
a real process against SimFleet vehicles over loopback UDP.

Before: SIGTERM ended the process where it stood, the vehicle left in the air with no
one commanding it (PX4 holds, ArduCopter hovers in GUIDED) and both logs empty (their
buffers never flushed); SIGINT kept the logs but left the vehicle in the air too.
"""

from __future__ import annotations

import asyncio
import csv
import os
import re
import signal
import sys
from pathlib import Path

import pytest

from shared.autopilot_modes import Mode
from shared.mavlink_dialect import mavutil
from sim.sitl import SimFleet
from tests.companion.helpers import fleet_config
from tests.support.shows import short_show
from tests.support.timing import slow

pytestmark = [pytest.mark.network, pytest.mark.timeout(90)]

ENV = dict(os.environ)


async def _agent(port: int, show: Path, logs: Path, start: str) -> asyncio.subprocess.Process:
    return await asyncio.create_subprocess_exec(
        sys.executable, "-m", "skyform.cli", "agent", "--sysid", "1",
        "--fc", f"udpout://127.0.0.1:{port}", "--show", str(show), "--slot", "1",
        "--start-at", start, "--bind", "127.0.0.1:0", "--log-dir", str(logs),
        "--max-clock-offset", "1",
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT, env=ENV,
        # Started from a shell's background job, SIGINT would be ignored: not here.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip


def _commands(tlog: Path) -> list[int]:
    m = mavutil.mavlink_connection(str(tlog))
    out = []
    try:
        while (msg := m.recv_match(type="COMMAND_LONG")) is not None:
            out.append(int(msg.command))
    finally:
        m.close()
    return out


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
async def test_a_signal_in_the_air_lands_the_vehicle_and_keeps_the_logs(
    tmp_path: Path, sig: signal.Signals
) -> None:
    text = short_show(30.0, drones=1)
    show = tmp_path / "show.json"
    show.write_text(text)
    logs = tmp_path / "logs"
    async with SimFleet(fleet_config(text)) as fleet:
        vehicle = fleet.vehicles[0]
        agent = await _agent(fleet.api_ports[0], show, logs, "+8")
        try:
            async with asyncio.timeout(slow(40)):
                while not (vehicle.mode is Mode.GUIDED and vehicle.armed):  # noqa: ASYNC110
                    await asyncio.sleep(0.05)
            await asyncio.sleep(1.5)  # under offboard control, in the air
            assert vehicle.armed
            assert fleet.positions()[0, 2] > 1.0
            agent.send_signal(sig)
            out, _ = await asyncio.wait_for(agent.communicate(), slow(10))
            assert vehicle.mode is Mode.LAND, vehicle.mode  # landing, not left hovering
        finally:
            if agent.returncode is None:
                agent.kill()
                await agent.wait()
    text_out = out.decode(errors="replace")
    assert agent.returncode == 128 + sig, text_out[-2000:]
    assert "Traceback" not in text_out
    assert re.search(rf"stopped by {sig.name} in (takeoff|show): landing", text_out), text_out
    # Both logs complete up to the stop: the land and its acknowledgement in the .tlog.
    assert _commands(logs / "agent-1.tlog")[-1] == mavutil.mavlink.MAV_CMD_NAV_LAND
    with (logs / "agent-1.control.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert {r["phase"] for r in rows} & {"takeoff", "show"}


async def test_a_signal_on_the_ground_commands_nothing(tmp_path: Path) -> None:
    """Waiting on the pad for a start far ahead: the vehicle is left alone (no land,
    no arm), the agent exits 143 with its logs closed."""
    text = short_show(30.0, drones=1)
    show = tmp_path / "show.json"
    show.write_text(text)
    logs = tmp_path / "logs"
    async with SimFleet(fleet_config(text)) as fleet:
        agent = await _agent(fleet.api_ports[0], show, logs, "+600")
        try:
            assert agent.stdout is not None
            async with asyncio.timeout(slow(30)):
                while b"-> preflight" not in await agent.stdout.readline():
                    pass
            await asyncio.sleep(2.0)  # connected, handshake done
            agent.send_signal(signal.SIGTERM)
            out, _ = await asyncio.wait_for(agent.communicate(), slow(10))
        finally:
            if agent.returncode is None:
                agent.kill()
                await agent.wait()
        assert not fleet.vehicles[0].armed
    assert agent.returncode == 143, out.decode(errors="replace")[-2000:]
    assert "left as it is" in out.decode(errors="replace")
    cmds = _commands(logs / "agent-1.tlog")
    assert cmds  # the handshake's
    assert mavutil.mavlink.MAV_CMD_NAV_LAND not in cmds
