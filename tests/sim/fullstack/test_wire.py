"""Full-stack rehearsal: REST → MQTT → agents → MAVLink → SITL, on a 16 s five-drone show.

Every test flies in real time (about 30 s each). Bands: the airborne tracking error
(plan at or above the agent's 1.5 m floor) of the wire run stays within
``BAND_M`` of the fast rehearsal of the same show and seed; the machine is shared, so
the loop-deadline bound is loose (the figure itself is in every report).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import psutil
import pytest

from shared.show.files import load_show
from sim.fullstack import WireConfig, run_wire
from sim.fullstack.faults import Kill, check_fault_times, parse_clock_offset, parse_kill
from sim.fullstack.procs import ChildError
from tests.support.shows import SHORT_5
from tests.support.timing import slow

# One xdist group: the orphan checks scan every wire worker of this venv, so two wire
# runs side by side would each see the other's workers.
pytestmark = [pytest.mark.network, pytest.mark.timeout(110), pytest.mark.xdist_group("wire")]

SHOW = SHORT_5
BAND_M = 0.10  # |wire − fast| airborne tracking RMS [m]
ROOT = Path(__file__).resolve().parents[3]


def _wire_processes() -> dict[int, str]:
    """This venv's wire worker processes now running, by pid."""
    found = {}
    for p in psutil.process_iter(["cmdline"]):
        argv = p.info["cmdline"] or []
        cmd = " ".join(argv)
        if "-m sim.fullstack." in cmd and argv[0] == sys.executable:  # ours, not another checkout's
            found[p.pid] = cmd
    return found


def _no_wire_children(before: dict[int, str]) -> list[str]:
    """Wire workers that appeared since ``before`` and are still there: orphans of the
    run under test (a worker that outlives its parent is re-parented, so a scan of the
    test's own children would miss exactly those). Workers that were already running —
    a benchmark from the same checkout — are not the test's."""
    return [cmd for pid, cmd in _wire_processes().items() if pid not in before]


def _check_flown(r: dict[str, Any]) -> None:
    assert r["flown"], r.get("start_refused")
    assert r["landed"]["all"], r["landed"]
    assert not r["agents"]["errors"]
    cmp = r["fast_comparison"]
    assert abs(cmp["airborne_rms_delta_m"]) <= BAND_M, cmp
    # Missed control deadlines are a machine's load (bench_wire.py measures them); what a
    # busy machine must still do is fly the plan, which the band above checks.
    assert 0.0 <= r["loop_deadline_misses"]["fraction"] <= 1.0
    assert r["command_latency_ms"]["start"]["max"] < slow(1000)


async def _fly(cfg: WireConfig) -> dict[str, Any]:
    return (await run_wire(load_show(SHOW), SHOW.read_bytes(), cfg)).to_json()


def test_make_rehearse_wire_end_to_end(tmp_path: Path) -> None:
    """The README's command: ``make rehearse SHOW=… REHEARSE_ARGS=…`` (--wire by default)."""
    out = tmp_path / "r.json"
    before = _wire_processes()
    env = dict(os.environ)
    png = tmp_path / "flown.png"
    args = f"--lead 6 --json {out} --plot {png}"
    proc = subprocess.run(
        ["make", "-s", "rehearse", f"SHOW={SHOW}", f"REHEARSE_ARGS={args}"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=100,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "Skyform rehearsal (--wire)" in proc.stdout
    r = json.loads(out.read_text())
    _check_flown(r)
    fast_keys = {"show", "drones", "duration_s", "controller", "plant", "wind", "seed"}
    fast_keys |= {"tracking_error_m", "formation_error_m", "min_separation_m"}
    fast_keys |= {"planned_min_separation_m", "window_s", "wall_s", "realtime_factor"}
    assert fast_keys <= set(r)
    assert r["agents"]["autopilot_links"] == ["PymavlinkAutopilot"]  # the default --api
    # The flown swarm drawn as the fast rehearsal draws its own (it was a bar chart of two
    # RMS figures): views, tracking over time for wire and fast, the fast run's observer.
    from PIL import Image

    with Image.open(png) as im:
        assert im.size == (1260, 1200), im.size  # four rows: the fast run has its observer
    assert r["neighbour_packets"]["loss"] < 0.05
    assert r["formation_error_m"]["rms"] < 0.15
    assert r["command_latency_ms"]["load"]["p50"] > 0
    assert _no_wire_children(before) == []


async def test_twenty_percent_neighbour_loss_and_a_gcs_restart() -> None:
    r = await _fly(WireConfig(loss=0.2, lead_s=6.0, seed=3, restart_gcs_s=5.0))
    _check_flown(r)
    nb = r["neighbour_packets"]
    assert 0.15 < nb["dropped_fraction"] < 0.25, nb
    assert nb["loss"] >= 0.15
    assert r["formation_error_m"]["rms"] < 0.2
    restart, loss = r["faults"]
    assert loss["kind"] == "loss"
    # measured against the fast rehearsal of the same show and seed without loss
    fast_form = r["fast_comparison"]["airborne_formation_error_m"]["fast"]["rms"]
    assert loss["fast_formation_rms_m"] == fast_form
    assert loss["formation_rms_m"] == r["formation_error_m"]["rms"]
    # The GCS came back over the same database and broker port and found everything:
    # the show, and every agent (reconnected over MQTT) online on it, still flying.
    assert restart["kind"] == "restart-gcs"
    assert restart["show_found"], restart
    assert restart["vehicles_found"] == 5, restart
    assert restart["agents_reconnected"] == 5, restart
    assert restart["agents_running"] == 5, restart
    assert restart["effect"].startswith("5 of 5 running agents reconnected;"), restart
    assert not any(r["agents"]["failsafes"].values()), r["agents"]["failsafes"]


async def test_agents_fly_through_mavsdk() -> None:
    """``--api mavsdk``: every agent commands its vehicle through MAVSDK-Python 4.x (it
    was refused as 'not available in the agent yet', though the agent has it)."""
    r = await _fly(WireConfig(api="mavsdk", lead_s=6.0))
    _check_flown(r)
    assert r["api"] == "mavsdk"
    assert r["agents"]["autopilot_links"] == ["MavsdkAutopilot"], r["agents"]
    assert not any(r["agents"]["failsafes"].values()), r["agents"]["failsafes"]


def _ports(pids: list[int]) -> set[tuple[str, int]]:
    out = set()
    for pid in pids:
        with contextlib.suppress(psutil.Error):
            for c in psutil.Process(pid).net_connections(kind="inet"):
                if c.laddr:
                    out.add(("udp" if c.type == socket.SOCK_DGRAM else "tcp", c.laddr.port))
    return out


def _held() -> set[tuple[str, int]]:
    """Ports some process holds (a socket in TIME_WAIT belongs to none)."""
    return {
        ("udp" if c.type == socket.SOCK_DGRAM else "tcp", c.laddr.port)
        for c in psutil.net_connections(kind="inet")
        if c.pid is not None and c.laddr
    }


def test_ctrl_c_lands_everyone_and_leaves_nothing(tmp_path: Path) -> None:
    """SIGINT to the orchestrator in flight: POST /fleet/land, every vehicle down,
    every child gone, every port it had free again; exit 130, and the verdict is no
    pass (it was 'verdict PASS' over the few seconds flown)."""
    before = _wire_processes()
    env = dict(os.environ)
    rep = tmp_path / "r.json"
    cmd = [sys.executable, "-m", "skyform.cli", "rehearse", str(SHOW), "--wire", "--lead", "4"]
    cmd += ["--json", str(rep)]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    err: list[str] = []
    try:
        assert proc.stderr is not None
        for line in proc.stderr:
            err.append(line)
            if "show started" in line:
                break
        time.sleep(2.0)  # airborne, in the show
        kids = [c.pid for c in psutil.Process(proc.pid).children(recursive=True)]
        ports = _ports([proc.pid, *kids])
        assert len(kids) >= 3, ("".join(err), proc.poll())
        assert ports
        proc.send_signal(signal.SIGINT)
        out, rest = proc.communicate(timeout=75)
        err += [rest, out]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pipe in (proc.stdout, proc.stderr):  # a failed assert must not leak them
            if pipe is not None:
                pipe.close()
    text = "".join(err)
    assert proc.returncode == 130, text[-3000:]
    assert "interrupted: landing every vehicle" in text
    assert "every vehicle landed and disarmed" in text, text[-2000:]
    assert "INTERRUPTED" in text
    assert "verdict          FAIL" in text
    r = json.loads(rep.read_text())
    assert r["interrupted"]
    # scored to the interrupt, a few s into the 16 s show: the landing after it read
    # 3.09 m of tracking error over [2, 16]
    assert 0.0 < r["interrupted_at_s"] < 10.0, r["interrupted_at_s"]
    assert r["window_s"] == [2.0, r["interrupted_at_s"]]
    assert r["tracking_error_m"]["rms"] < 0.5, r["tracking_error_m"]
    assert r["verdict"]["pass"] is False
    assert r["verdict"]["findings"][0] == "interrupted"
    assert [p for p in kids if psutil.pid_exists(p)] == []
    assert ports & _held() == set()
    assert _no_wire_children(before) == []


async def test_killed_agent_is_held_and_landed_by_its_autopilot() -> None:
    """Agent 3 killed at 7 s, then the GCS restarted at 8 s: the GCS finds the four
    agents still running (it waited for all five, the killed one too, and timed out),
    and the neighbour figures count no loss for what the others sent the dead one."""
    cfg = WireConfig(
        kills=(Kill(3, 7.0),), restart_gcs_s=8.0, lead_s=6.0, sitl_params={"SIM_SP_LAND_T": 2.0}
    )
    r = await _fly(cfg)
    assert r["flown"]
    assert r["landed"]["all"], r["landed"]  # the killed one too: hold, then LAND
    f, restart = r["faults"]
    assert restart["kind"] == "restart-gcs"
    assert restart["vehicles_expected"] == 4, restart
    assert restart["vehicles_found"] == 4, restart
    assert restart["show_found"], restart
    assert restart["found_after_s"] is not None, restart  # found, not timed out
    nb = r["neighbour_packets"]
    assert nb["sent_to_killed"] > 0, nb
    assert nb["loss"] < 0.05, nb  # no loss injected: the dead one's share is not a loss
    assert f["kind"] == "kill-agent"
    assert f["killed_landed"]
    assert r["agents"]["phases"]["3"] != "landed"  # its agent never saw the touchdown
    # the others kept the picture: their airborne error stays the fleet's (≈ 0.1 m),
    # where the landing under the floor, counted, read 0.82 m
    assert f["others_tracking_rms_after_m"] < 0.3, f
    assert f["others_tracking_rms_before_m"] < 0.3, f
    assert r["tracking_error_m"]["rms"] < 0.3


def test_fault_specs() -> None:
    assert parse_kill("3@20") == Kill(3, 20.0)
    assert parse_clock_offset("2=-30") == (2, -30.0)
    from shared.errors import ConfigError

    for bad in ("3", "x@1", "0@1", "2@-1"):
        with pytest.raises(ConfigError):
            parse_kill(bad)
    with pytest.raises(ConfigError):
        parse_clock_offset("2:30")
    check_fault_times((Kill(2, 15.9),), 0.0, 16.0)
    for kills, restart in (((Kill(2, 100.0),), None), ((), math.nan), ((), math.inf), ((), 16.0)):
        with pytest.raises(ConfigError, match="fault outside the show"):
            check_fault_times(kills, restart, 16.0)


WIRE_BAD_INPUT = [
    (["--wind", "steady=fast"], "wind item steady='fast' is malformed"),
    (["--log-dir", "{tmp}/file/logs"], "cannot write the log folder at --log-dir"),
    (["--plot", "p.txt"], "unknown plot format '.txt'"),
    (["--plot", "{tmp}"], "unknown plot format '(none)'"),
    (["--plot", "{tmp}/d.png"], "expected a file, got a directory at --plot"),
    (["--json", "/proc/no/such.json"], "cannot write the output at --json"),
    (["--kill-agent", "2@100"], "fault outside the show at --kill-agent 2@100"),
    (["--restart-gcs", "nan"], "fault outside the show at --restart-gcs nan"),
    (["--restart-gcs", "inf"], "fault outside the show at --restart-gcs inf"),
    # fast-rehearsal options that --wire ignored without a word
    (["--compare"], "--compare is a fast-rehearsal option at --compare"),
    (["--controller", "pd"], "--controller is a fast-rehearsal option"),
    (["--plant", "seed"], "--plant is a fast-rehearsal option"),
    (["--sensor", "gps"], "sensor 'gps' cannot be the SITL's position telemetry at --sensor"),
    (["--sensor", "rtk,wat=1"], "unknown sensor key 'wat' at --sensor item 2"),
    (["--latency", "0.1"], "--latency is a fast-rehearsal option"),
]


@pytest.mark.parametrize(("extra", "expected"), WIRE_BAD_INPUT)
def test_bad_wire_input_is_refused_before_anything_starts(
    extra: list[str], expected: str, tmp_path: Path, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    """Each was a traceback or a silently dropped fault after the whole stack had run."""
    import sim.fullstack.orchestrator as orch
    from skyform.cli import main

    def no_run(*_: Any, **__: Any) -> None:
        raise AssertionError("the stack was started")

    monkeypatch.setattr(orch, "run_wire", no_run)
    (tmp_path / "file").write_text("")
    (tmp_path / "d.png").mkdir()
    argv = ["rehearse", str(SHOW), "--wire", *(a.replace("{tmp}", str(tmp_path)) for a in extra)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"skyform rehearse: error: {expected}" in err
    assert "Traceback" not in err


def test_a_dying_worker_is_one_line_not_a_traceback(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import sim.fullstack.orchestrator as orch
    from skyform.cli import main

    async def dies(*_: Any, **__: Any) -> None:
        raise ChildError("agents-0 exited: PermissionError")

    monkeypatch.setattr(orch, "run_wire", dies)
    assert main(["rehearse", str(SHOW), "--wire", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "skyform rehearse: error: the full-stack rehearsal failed at --wire" in err
    assert "agents-0 exited: PermissionError" in err


def test_bad_wire_option_is_one_line_exit_2() -> None:
    env = dict(os.environ)
    proc = subprocess.run(
        [sys.executable, "-m", "skyform.cli", "rehearse", str(SHOW), "--wire", "--kill-agent", "x"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2, proc.stderr
    assert "--kill-agent" in proc.stderr or "bad --kill-agent" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_make_rehearse_fast_is_still_there(tmp_path: Path) -> None:
    env = dict(os.environ)
    for target, args in (("rehearse-fast", ""), ("rehearse", "--fast")):
        proc = subprocess.run(
            ["make", "-s", target, f"SHOW={SHOW}", f"REHEARSE_ARGS={args}"],
            cwd=ROOT, env=env, capture_output=True, text=True, timeout=100, check=False,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert "Skyform rehearsal —" in proc.stdout
        assert "(--wire)" not in proc.stdout


def test_a_start_refused_for_a_clock_offset_is_a_not_flown_verdict(tmp_path: Path) -> None:
    """Agent 2's clock 80 ms off (the limit is 50 ms): the GCS refuses the start naming
    that check, and the report is a verdict and a JSON file, exit 1, not a traceback."""
    out = tmp_path / "r.json"
    env = dict(os.environ)
    argv = ["rehearse", str(SHOW), "--wire", "--clock-offset", "2=80", "--json", str(out)]
    proc = subprocess.run(
        [sys.executable, "-m", "skyform.cli", *argv],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=100, check=False,
    )  # fmt: skip
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    r = json.loads(out.read_text())
    assert r["flown"] is False
    assert "fast_comparison" not in r
    findings = r["verdict"]["findings"]
    assert findings[0] == "not flown (start refused by the GCS)"
    # the offset as measured: 80 ms and the link's lag, with TIMESYNC's uncertainty if it had one
    assert findings[1].startswith("vehicle 2: pre-flight: clock not synced: offset "), findings
    assert findings[1].endswith(" > 50 ms"), findings
    assert list(r["start_refused"]["not_ready"]) == ["2"]
    # the text report gives no flight figures for a flight that did not happen
    assert "the show was not flown" in proc.stdout
    assert "tracking error" not in proc.stdout
