"""``skyform sim`` on the command line: bad input is a clean error (exit 2), never a traceback."""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import sys
from pathlib import Path

import numpy as np
import pytest

from shared.errors import Refusal
from sim.sitl.cli import build_config
from skyform.cli import build_parser, main
from tests.support.ports import free_udp_ports
from tests.support.sitl_client import Client
from tests.support.timing import slow

pytestmark = pytest.mark.timeout(60)


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--vehicles", "0"], "--vehicles"),
        (["--vehicles", "300"], "--vehicles"),
        (["--origin", "north,east"], "--origin"),
        (["--origin", "95,0,0"], "latitude"),
        (["--base-port", "14540", "--gcs-base-port", "14541", "-n", "3"], "overlap"),
        (["--base-port", "65535", "-n", "2"], "--base-port"),
        (["--speedup", "0"], "--speedup"),
        (["--ekf-time", "-1"], "--ekf-time"),
        (["--ekf-time", "nan"], "--ekf-time"),
        (["--home-grid", "-1"], "--home-grid"),
        (["--gcs-out", "nowhere"], "--gcs-out"),
        (["--gcs-out", "nohost.invalid:14550"], "at --gcs-out ("),
        (["--param", "COM_OF_LOSS_T=-5"], "COM_OF_LOSS_T takes 0..60"),
        (["--autopilot", "ardupilot", "--param", "FENCE_ENABLE=2"], "--param"),
        (["--signing-key", "abc"], "--signing-key"),
        (["--param", "RTL_ALT"], "--param"),
        (["--wind", "gale=9"], "--wind"),
        (["--wind", ""], "--wind"),  # empty is malformed, not calm
        (["--show", "/nonexistent/show.json"], "show"),
    ],
)
def test_bad_input_is_a_clean_error(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["sim", *argv, "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("skyform sim: error:")
    assert needle in err
    assert "Traceback" not in err


def test_busy_port_is_a_clean_error(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        code = main(["sim", "--base-port", str(port), "--gcs-base-port", str(port + 100),
                     "--duration", "0.2"])  # fmt: skip
    assert code == 2
    assert "in use" in capsys.readouterr().err


def test_busy_port_is_a_refusal() -> None:
    """The command line is well formed; the world refuses it (the port is taken)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        args = build_parser().parse_args(
            ["sim", "--base-port", str(port), "--gcs-base-port", str(port + 100),
             "--duration", "0.2"]
        )  # fmt: skip
        with pytest.raises(Refusal, match="cannot bind"):
            args.func(args)


async def test_cli_process_serves_its_ports() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        base = s.getsockname()[1]
    base = min(base, 65000)
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "skyform.cli", "sim", "--ideal", "-n", "2",
        "--autopilot", "ardupilot", "--base-port", str(base), "--gcs-base-port", str(base + 10),
        "--duration", "20",
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
        env=dict(os.environ),
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        banner = await asyncio.wait_for(proc.stdout.readline(), slow(15))
        assert b"2 ardupilot vehicle(s)" in banner
        for port, sysid in ((base + 1, 2), (base + 11, 2), (base, 1)):
            c = Client(port)
            try:
                c.hello()
                hb = await c.recv("HEARTBEAT", within=5)
                assert hb.get_srcSystem() == sysid
                assert hb.autopilot == 3
            finally:
                c.close()
    finally:
        proc.terminate()
        await asyncio.wait_for(proc.wait(), slow(10))


async def test_ctrl_c_stops_it_when_started_as_a_background_job() -> None:
    """A shell starts a background job (``skyform sim … &``) with SIGINT ignored; the
    simulator still stops on Ctrl-C / SIGINT, as the agents and the GCS do."""
    base = free_udp_ports(2)
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "skyform.cli", "sim", "--ideal", "-n", "1",
        "--base-port", str(base[0]), "--gcs-base-port", str(base[1]),
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        assert proc.stderr is not None
        banner = await asyncio.wait_for(proc.stdout.readline(), slow(15))
        assert b"1 px4 vehicle(s)" in banner
        proc.send_signal(signal.SIGINT)
        assert await asyncio.wait_for(proc.wait(), slow(10)) in (0, 130)
        assert b"interrupted" in await proc.stderr.read()
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()


SHOW = Path(__file__).resolve().parents[3] / "shows" / "default.json"


@pytest.mark.skipif(not SHOW.exists(), reason="no example show")
def test_homes_from_a_show(capsys: pytest.CaptureFixture[str]) -> None:
    from shared.show import compile_show
    from shared.show.files import load_show

    show = load_show(SHOW)
    args = build_parser().parse_args(["sim", "-n", str(show.drones), "--show", str(SHOW)])
    cfg = build_config(args)
    assert cfg.homes is not None
    expected = compile_show(show).homes
    if show.origin is not None and show.origin.heading_deg == 0.0:
        np.testing.assert_allclose(cfg.homes[:, :2], expected[:, :2])
        assert cfg.origin.lat == show.origin.lat
    assert np.all(cfg.homes[:, 2] == 0.0)
    assert main(["sim", "-n", str(show.drones + 1), "--show", str(SHOW)]) == 2
    assert "--vehicles" in capsys.readouterr().err


def test_gcs_out_host_is_resolved_once_at_start_up() -> None:
    """The name becomes the address ``sendto`` gets (no lookup per datagram)."""
    args = build_parser().parse_args(["sim", "--gcs-out", "localhost:14550"])
    assert build_config(args).gcs_out == ("127.0.0.1", 14550)


SHORT_5 = Path(__file__).resolve().parents[2] / "wire" / "short-5.json"


def test_a_show_faster_than_the_vehicles_limits_is_noted() -> None:
    """``skyform sim --show``: stock PX4 descends at most MPC_Z_VEL_MAX_DN 1.5 m/s and the
    show at 1.88: the note names the parameter and the --param that allows it; none once the
    vehicle allows it, nor for ArduPilot's flavour at its defaults here."""
    from sim.sitl.cli import limit_notes

    def notes(*argv: str) -> list[str]:
        base = ["sim", "-n", "5", "--show", str(SHORT_5)]
        return limit_notes(build_parser().parse_args([*base, *argv]))

    (note,) = notes("--autopilot", "px4")
    assert "descends at 1.88 m/s, above MPC_Z_VEL_MAX_DN 1.5" in note
    assert "--param MPC_Z_VEL_MAX_DN=1.88" in note
    assert "--set-limits" in note
    assert notes("--autopilot", "px4", "--param", "MPC_Z_VEL_MAX_DN=1.9") == []
    (note,) = notes("--autopilot", "ardupilot")
    assert "WPNAV_SPEED_DN 150" in note
    assert "--param WPNAV_SPEED_DN=188" in note
