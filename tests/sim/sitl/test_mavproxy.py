"""MAVProxy (a real GCS process) connects non-interactively, sees the vehicle, changes mode."""

from __future__ import annotations

import asyncio
import contextlib
import shutil
import sys
from pathlib import Path

import pytest

from sim.sitl import Flavour, FleetConfig, Mode, SimFleet
from tests.support.timing import eventually, slow

pytestmark = [pytest.mark.network, pytest.mark.timeout(60)]

MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))


@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy is not installed in this environment")
async def test_mavproxy_connects_changes_mode_and_arms(tmp_path: Path) -> None:
    assert MAVPROXY is not None
    cfg = FleetConfig(ideal=True, n=1, flavour=Flavour.ARDUPILOT, base_port=0, gcs_base_port=0)
    async with SimFleet(cfg) as fleet:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, MAVPROXY, f"--master=udpout:127.0.0.1:{fleet.gcs_ports[0]}",
            "--nowait", "--default-modules=mode,param,wp,fence,cmdlong,arm,battery",
            stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.STDOUT, cwd=tmp_path,
        )  # fmt: skip
        assert proc.stdin is not None
        assert proc.stdout is not None
        lines: list[str] = []

        async def read() -> None:
            assert proc.stdout is not None
            async for raw in proc.stdout:
                lines.append(raw.decode(errors="replace"))

        reader = asyncio.create_task(read())
        try:

            def text() -> str:
                return "".join(lines)

            await eventually(lambda: "online system 1" in text(), 15, "MAVProxy sees system 1")
            await eventually(lambda: "GUIDED" in text(), 5, "MAVProxy shows the mode")
            proc.stdin.write(b"mode LOITER\n")
            await proc.stdin.drain()
            await eventually(lambda: fleet.vehicles[0].mode is Mode.HOLD, 5, "mode change")
            await eventually(lambda: "LOITER" in text(), 5, "MAVProxy shows LOITER")
            count = len(fleet.vehicles[0].params)
            await eventually(lambda: f"Received {count} parameters" in text(), 10, "param download")
            # Arming with ARMING_CHECK = 1 (all checks, ArduCopter's default) known: no
            # "Arming checks disabled" (MAVProxy's arm module says it when it finds neither
            # ARMING_CHECK nor ARMING_SKIPCHK, or a mask with checks off).
            proc.stdin.write(b"arm throttle\n")
            await proc.stdin.drain()
            await eventually(lambda: fleet.vehicles[0].armed, 5, "arming")
            await eventually(lambda: "ARMED" in text(), 5, "MAVProxy sees the vehicle armed")
        finally:
            if proc.returncode is None:
                proc.terminate()
            try:
                await asyncio.wait_for(proc.wait(), slow(5))
            except TimeoutError:
                proc.kill()
                await proc.wait()
            reader.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await reader
        out = "".join(lines).lower()
        assert "fence breach" not in out
        assert "arming checks disabled" not in out
        assert "ftp: request timed out" not in out
