"""``skyform agent`` flies the real ArduCopter SITL, as an operator starts it.

The real autopilot (ArduPilot's own SITL build, see ``tests/support/arducopter.py``) is started
on slot 1's pad of ``tests/wire/short-5.json`` (16 s, its frame turned 30° from north, so
the axes conversion is flown too) and ``skyform agent`` right after it, long before its EKF
uses GNSS, with nothing beyond what docs/companion.md tells a user: ``--fc tcp://…``, the show,
the slot, a start time and ``--set-limits`` (stock ArduCopter's guided limits are below the
show's). The agent must connect, wait for the autopilot's position, pass its pre-flight,
arm, take off, fly, land on its pad and disarm, exit 0, and restore the limits it set.

Asserted with margins, and printed: tracking RMS against the plan where it is above the
take-off floor (from the agent's control log), the share of ticks at a speed limit, the
touchdown on the pad. Printed only: the time from boot to ready, the clock offset and its
uncertainty, and how well the agent's position agrees with the simulator's truth (SIMSTATE,
read on SERIAL1). ``SKYFORM_REALFC_SHOW``, ``SKYFORM_REALFC_CONTROLLER`` and
``SKYFORM_REALFC_GAINS`` fly another show, the ``position`` baseline, or the ``ideal`` gains.
"""

from __future__ import annotations

import asyncio
import csv
import json
import math
import os
import re
import sys
import threading
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from shared.geodesy import GeoOrigin, geodetic_to_local, local_to_geodetic
from shared.show.evaluate import compile_show
from shared.show.load import parse_show
from tests.support import arducopter as realfc
from tests.support.ports import free_udp_ports
from tests.support.shows import SHORT_5
from tests.support.timing import slow

pytestmark = [
    pytest.mark.network,
    pytest.mark.slow,
    pytest.mark.timeout(240),
    pytest.mark.xdist_group("realfc"),
]

REPO = Path(__file__).resolve().parents[2]
SHOW = Path(os.environ.get("SKYFORM_REALFC_SHOW", SHORT_5))
SLOT = 1
INSTANCES = range(0, 6)  # this file's share of the real SITL instances
START_IN_S = 75.0  # EKF convergence (~40 s) + arm + take-off, with a margin
ENV = dict(os.environ)
SHARED_BINARY = Path("/work/shared/ardupilot/arducopter")
# The law flown (a manual comparison: SKYFORM_REALFC_CONTROLLER=position flies the baseline).
CONTROLLER = os.environ.get("SKYFORM_REALFC_CONTROLLER", "smdo-dsc")
# "ideal": the gains tuned on a first-order velocity loop, to measure what the design buys
GAINS = os.environ.get("SKYFORM_REALFC_GAINS", "autopilot")
# Above this the agent's reference is the plan itself: its airborne floor (1.5 m) joins
# the plan within v²/(2·3 m/s²) of it, at most 1.5 m, and short-5 crosses 2.5 m at < 2 m/s.
FLOOR_M = 2.5


def _binary_reason() -> str | None:
    """Why the real SITL cannot run here (None: it can). SKYFORM_ARDUCOPTER names the
    binary; else ``<repo>/../shared/ardupilot/arducopter``, else /work/shared's."""
    if (
        "SKYFORM_ARDUCOPTER" not in os.environ
        and realfc.arducopter_binary() is None
        and SHARED_BINARY.is_file()
    ):
        os.environ["SKYFORM_ARDUCOPTER"] = str(SHARED_BINARY)
    return realfc.skip_reason()


def _iso(utc: float) -> str:
    """An absolute ``--start-at`` (a relative one would count from when the agent's
    process has parsed it, a second or two after this one chose it)."""
    return (
        datetime.fromtimestamp(utc, UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")
    )


def _pad(cs: Any, slot: int) -> tuple[float, float, float]:
    """Slot ``slot``'s planned home on the globe (lat, lon [deg], alt AMSL [m])."""
    o = cs.show.origin
    home = cs.axes.to_north(cs.homes[slot - 1 : slot].copy())[0]
    home[2] = 0.0
    lat, lon, alt = local_to_geodetic(GeoOrigin(o.lat, o.lon, o.alt_amsl), home)
    return float(lat), float(lon), float(alt)


def _start_on_the_second(run_dir: Path, home: str, *extra: str) -> realfc.Sitl:
    """The SITL started on a whole second, told that second as its UTC (as
    ``start-sitl.sh`` does; its clock is --start-time + time since it started, so a start
    mid-second sets it up to a second wrong, which the agent rightly refuses). The later
    ``--start-time`` on its command line is the one it takes."""
    time.sleep(1.0 - time.time() % 1.0)
    sec = round(time.time())
    return realfc.start_sitl(
        run_dir, candidates=INSTANCES, home=home, extra_args=(*extra, "--start-time", str(sec))
    )


class SimStateWatch:
    """SIMSTATE (the simulator's truth: lat, lng) on a second TCP port, in a thread with
    every receive bounded by a timeout; samples (local UTC [s], lat, lon [deg])."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.samples: list[tuple[float, float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> SimStateWatch:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def _run(self) -> None:
        from shared.mavlink_dialect import mavutil

        m = None
        deadline = time.monotonic() + 30.0
        while m is None and not self._stop.is_set() and time.monotonic() < deadline:
            try:
                m = mavutil.mavlink_connection(
                    f"tcp:127.0.0.1:{self.port}", source_system=250, autoreconnect=False
                )
            except OSError:
                time.sleep(0.5)
        if m is None:
            return
        asked = 0.0
        try:
            while not self._stop.is_set():
                if time.monotonic() - asked > 5.0:  # (again: it may reboot its streams)
                    asked = time.monotonic()
                    m.mav.command_long_send(1, 1, 511, 0, 164, 1e5, 0, 0, 0, 0, 0)
                msg = m.recv_match(type="SIMSTATE", blocking=True, timeout=0.5)
                if msg is not None:
                    self.samples.append((time.time(), msg.lat * 1e-7, msg.lng * 1e-7))
        finally:
            m.close()


def _control_log(path: Path) -> dict[str, np.ndarray]:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    out: dict[str, np.ndarray] = {"phase": np.array([r["phase"] for r in rows])}
    for k in ("t", "x", "y", "z", "nbrs", "cmd_vx", "cmd_vy", "cmd_vz"):
        out[k] = np.array([float(r[k]) for r in rows])
    return out


def _figures(
    log: dict[str, np.ndarray], cs: Any, start_utc: float, truth: list[tuple[float, float, float]]
) -> dict[str, float]:
    """Tracking RMS / p95 / max [m] against the plan over the show (first 2 s not scored),
    share of show ticks with a command at a speed limit and of command steps at the
    acceleration limit, and SIMSTATE − agent horizontal position RMS / max [m]."""
    show = log["phase"] == "show"
    t = log["t"][show]
    pos = np.stack([log["x"][show], log["y"][show], log["z"][show]], axis=1)
    ref = cs.sample(np.clip(t, 0.0, cs.duration)).pos[:, SLOT - 1]
    scored = t >= 2.0
    err = np.linalg.norm(pos - ref, axis=1)[scored]
    # Where the plan is above FLOOR_M the reference the agent flies is the plan itself;
    # below, it is held up at the floor (the drone takes off and lands on its own).
    high = ref[scored, 2] >= FLOOR_M
    err_high = err[high] if high.any() else err
    lim = cs.show.limits
    cmd = np.stack([log["cmd_vx"][show], log["cmd_vy"][show], log["cmd_vz"][show]], axis=1)
    at_xy = np.hypot(cmd[:, 0], cmd[:, 1]) >= 0.98 * lim.max_speed_xy
    at_z = (cmd[:, 2] >= 0.98 * lim.max_speed_up) | (cmd[:, 2] <= -0.98 * lim.max_speed_down)
    steps = np.linalg.norm(np.diff(cmd, axis=0), axis=1)
    dts = np.maximum(np.diff(t), 1e-3)
    at_acc = steps / dts >= 0.98 * lim.max_accel
    out = {
        "rms": float(np.sqrt(np.mean(err**2))),
        "rms_high": float(np.sqrt(np.mean(err_high**2))),
        "p95": float(np.percentile(err, 95)),
        "max": float(err.max()),
        "at_speed_limit": float(np.mean(at_xy | at_z)),
        "at_accel_limit": float(np.mean(at_acc)) if at_acc.size else 0.0,
        "truth_rms": math.nan,
        "truth_max": math.nan,
        "truth_n": 0.0,
        "truth_shift_s": math.nan,
        "truth_rms_shifted": math.nan,
    }
    if truth:
        o = cs.show.origin
        tt = np.array([s[0] for s in truth]) - start_utc
        keep = (tt >= t.min()) & (tt <= t.max())
        if keep.any():
            geo = [
                geodetic_to_local(GeoOrigin(o.lat, o.lon, o.alt_amsl), lat, lon, o.alt_amsl)
                for (_, lat, lon), k in zip(truth, keep, strict=True)
                if k
            ]
            sim_xy = cs.axes.from_north(np.array(geo))[:, :2]
            ag_xy = np.stack([np.interp(tt[keep], t, pos[:, i]) for i in (0, 1)], axis=1)
            d = np.linalg.norm(sim_xy - ag_xy, axis=1)
            # The agent's time stamps against the truth's: the shift that agrees best.
            shifts = np.arange(-1.0, 1.0001, 0.02)
            rms_at = [
                float(np.sqrt(np.mean(np.sum((sim_xy - np.stack(
                    [np.interp(tt[keep] + dt, t, pos[:, i]) for i in (0, 1)], axis=1)) ** 2,
                    axis=1))))
                for dt in shifts
            ]  # fmt: skip
            best = int(np.argmin(rms_at))
            out |= {
                "truth_rms": float(np.sqrt(np.mean(d**2))),
                "truth_max": float(d.max()),
                "truth_n": float(d.size),
                "truth_shift_s": float(shifts[best]),
                "truth_rms_shifted": rms_at[best],
            }
    return out


def _inside(x: float, y: float, poly: list[tuple[float, float]]) -> bool:
    inside = False
    for (x1, y1), (x2, y2) in zip(poly, poly[1:] + poly[:1], strict=True):
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


@pytest.mark.parametrize("api", ["pymavlink", "mavsdk"])
async def test_agent_flies_the_real_arducopter(api: str, tmp_path: Path) -> None:
    reason = _binary_reason()
    if reason is not None:
        print(f"skipped: {reason}")
        pytest.skip(reason)
    text = await asyncio.to_thread(SHOW.read_text)
    cs = compile_show(parse_show(text))
    lat, lon, alt = _pad(cs, SLOT)
    sitl = _start_on_the_second(tmp_path / "sitl", f"{lat:.8f},{lon:.8f},{alt:.2f},0")
    t_boot = time.monotonic()
    logs = tmp_path / "logs"
    agent = None
    text_out = ""
    try:
        with SimStateWatch(sitl.port + 2) as truth:
            start_utc = time.time() + START_IN_S
            args = [
                sys.executable, "-m", "skyform.cli", "agent", "--sysid", "1",
                "--fc", f"tcp://127.0.0.1:{sitl.port}", "--api", api,
                "--show", str(SHOW), "--slot", str(SLOT),
                "--start-at", _iso(start_utc),
                "--bind", "127.0.0.1:0", "--log-dir", str(logs), "--set-limits",
                "--controller", CONTROLLER, "--gains", GAINS,
            ]  # fmt: skip
            agent = await asyncio.create_subprocess_exec(
                *args, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT, env=ENV
            )
            lines: list[tuple[float, str]] = []
            assert agent.stdout is not None

            async def read() -> None:
                assert agent is not None
                assert agent.stdout is not None
                async for raw in agent.stdout:
                    lines.append((time.monotonic(), raw.decode(errors="replace").rstrip()))

            # boot, EKF (~40 s), take-off and landing around the show itself
            await asyncio.wait_for(asyncio.gather(read(), agent.wait()), slow(150 + cs.duration))
            text_out = "\n".join(s for _, s in lines)
    finally:
        if agent is not None and agent.returncode is None:
            agent.terminate()
            await asyncio.wait_for(agent.wait(), slow(10))
        sitl.stop()
    print(f"\n[{api}] command: skyform {' '.join(args[3:])}")
    assert "Traceback" not in text_out, text_out[-4000:]
    assert agent.returncode == 0, text_out[-4000:]
    steps = ("-> preflight", "-> armed", "-> takeoff", "-> show", "-> landing", "-> landed")
    at = [text_out.find(w) for w in steps]
    assert min(at) >= 0, text_out[-4000:]
    assert at == sorted(at), text_out[-4000:]
    assert "waiting for the autopilot's position" in text_out, text_out[-4000:]
    assert "landed and disarmed" in text_out, text_out[-4000:]
    # The limits it raised were put back.
    raised = re.findall(r"autopilot limit set for the show: (\w+) ", text_out)
    restored = re.findall(r"autopilot limit restored after the show: (\w+) ", text_out)
    assert sorted(raised) == sorted(restored), text_out[-4000:]

    ready_at = next((m for m, s in lines if "autopilot ready after" in s), math.nan)
    clock = next((s for _, s in lines if "pre-flight: clock offset" in s), "")
    log = _control_log(logs / f"agent-{1}.control.csv")
    fig = _figures(log, cs, start_utc, truth.samples)
    # Flown, landed on its pad, within the fence all along.
    show_rows = log["phase"] == "show"
    assert show_rows.sum() > 0.5 * cs.duration * 25, "too few show ticks logged"
    poly = (
        [(float(p[0]), float(p[1])) for p in cs.show.geofence.polygon] if cs.show.geofence else []
    )
    if poly:
        assert all(_inside(x, y, poly) for x, y in zip(log["x"], log["y"], strict=True))
    home = cs.homes[SLOT - 1]
    off_pad = float(np.hypot(log["x"][-1] - home[0], log["y"][-1] - home[1]))
    print(
        f"[{api}] boot to ready {ready_at - t_boot:.1f} s; {clock.split('skyform.agent ')[-1]}\n"
        f"[{api}] {CONTROLLER}: tracking rms {fig['rms']:.3f} m, p95 {fig['p95']:.3f} m,"
        f" max {fig['max']:.3f} m (rms {fig['rms_high']:.3f} m where the plan is above"
        f" {FLOOR_M:g} m);"
        f" ticks at a speed limit {fig['at_speed_limit']:.1%},"
        f" command steps at the accel limit {fig['at_accel_limit']:.1%};"
        f" SIMSTATE vs agent (horizontal) rms {fig['truth_rms']:.3f} m,"
        f" max {fig['truth_max']:.3f} m over {fig['truth_n']:.0f} samples"
        f" ({fig['truth_rms_shifted']:.3f} m with the agent's times moved"
        f" {fig['truth_shift_s']:+.2f} s);"
        f" touched down {off_pad:.2f} m from its pad"
    )
    for s in (s for _, s in lines if "waiting for the autopilot" in s or "ready after" in s):
        print(f"[{api}] {s}")
    assert off_pad < 0.5  # landed on its pad (2-3 cm measured)
    if CONTROLLER == "smdo-dsc" and GAINS == "autopilot":
        # The law designed for the autopilot read at pre-flight: short-5 9.8 cm where the
        # plan is above the take-off floor (the default show's slot 1: 2.9 cm), no tick
        # at a speed limit; the gains tuned on a first-order loop cycled at 13 m here.
        assert "law designed for arducopter" in text_out, text_out[-4000:]
        assert fig["rms_high"] < 0.2
        assert fig["at_speed_limit"] < 0.02


async def test_three_agents_fly_three_real_arducopters_together(tmp_path: Path) -> None:
    """Slots 1–3 of short-5, each agent on its own ArduCopter (instances with their own
    pads and MAVLink system ids), exchanging state over the neighbour link: every agent
    hears its neighbours, lands on its pad, and no pair comes under the show's separation
    (from the control logs, on a common time base: the show clock)."""
    reason = _binary_reason()
    if reason is not None:
        print(f"skipped: {reason}")
        pytest.skip(reason)
    slots = (1, 2, 3)
    text = await asyncio.to_thread(SHOW.read_text)
    cs = compile_show(parse_show(text))
    ports = free_udp_ports(len(slots))
    peers = {"peers": [{"slot": s, "sysid": s, "host": "127.0.0.1", "port": p}
                       for s, p in zip(slots, ports, strict=True)]}  # fmt: skip
    peer_file = tmp_path / "peers.json"
    await asyncio.to_thread(peer_file.write_text, json.dumps(peers))
    sitls: list[realfc.Sitl] = []
    agents: list[asyncio.subprocess.Process] = []
    outs: dict[int, list[str]] = {s: [] for s in slots}
    logs = tmp_path / "logs"
    try:
        for s in slots:
            lat, lon, alt = _pad(cs, s)
            home = f"{lat:.8f},{lon:.8f},{alt:.2f},0"
            sitls.append(_start_on_the_second(tmp_path / f"sitl{s}", home, "--sysid", str(s)))
        start_utc = time.time() + START_IN_S
        for s, sitl in zip(slots, sitls, strict=True):
            args = [
                sys.executable, "-m", "skyform.cli", "agent", "--sysid", str(s),
                "--fc", f"tcp://127.0.0.1:{sitl.port}", "--show", str(SHOW), "--slot", str(s),
                "--start-at", _iso(start_utc), "--peers", str(peer_file),
                "--bind", f"127.0.0.1:{ports[s - 1]}", "--log-dir", str(logs), "--set-limits",
            ]  # fmt: skip
            agents.append(
                await asyncio.create_subprocess_exec(
                    *args,
                    stdout=asyncio.subprocess.PIPE,
                    stderr=asyncio.subprocess.STDOUT,
                    env=ENV,
                )
            )

        async def read(s: int, proc: asyncio.subprocess.Process) -> None:
            assert proc.stdout is not None
            async for raw in proc.stdout:
                outs[s].append(raw.decode(errors="replace").rstrip())
            await proc.wait()

        await asyncio.wait_for(
            asyncio.gather(*(read(s, p) for s, p in zip(slots, agents, strict=True))),
            150 + cs.duration,
        )
    finally:
        for p in agents:
            if p.returncode is None:
                p.terminate()
                await asyncio.wait_for(p.wait(), slow(10))
        for sitl in sitls:
            sitl.stop()
    tracks: dict[int, dict[str, np.ndarray]] = {}
    for s, p in zip(slots, agents, strict=True):
        out = "\n".join(outs[s])
        assert "Traceback" not in out, out[-3000:]
        assert p.returncode == 0, out[-3000:]
        assert "landed and disarmed" in out, out[-3000:]
        tracks[s] = _control_log(logs / f"agent-{s}.control.csv")
        nbrs = tracks[s]["nbrs"]
        show_rows = tracks[s]["phase"] == "show"
        # (nearly) every show tick hears both others
        assert np.mean(nbrs[show_rows] == len(slots) - 1) > 0.95, f"slot {s}: {nbrs[show_rows]}"
        home = cs.homes[s - 1]
        assert float(np.hypot(tracks[s]["x"][-1] - home[0], tracks[s]["y"][-1] - home[1])) < 0.5
    # Separation on the show clock, where all three are in the show.
    t0 = max(float(tr["t"][tr["phase"] == "show"].min()) for tr in tracks.values())
    t1 = min(float(tr["t"][tr["phase"] == "show"].max()) for tr in tracks.values())
    ts = np.arange(t0, t1, 0.05)
    pos = {
        s: np.stack([np.interp(ts, tr["t"], tr[k]) for k in ("x", "y", "z")], axis=1)
        for s, tr in tracks.items()
    }
    worst = min(
        float(np.linalg.norm(pos[a] - pos[b], axis=1).min())
        for i, a in enumerate(slots)
        for b in slots[i + 1 :]
    )
    planned = cs.sample(ts).pos[:, [s - 1 for s in slots]]
    plan_worst = min(
        float(np.linalg.norm(planned[:, i] - planned[:, j], axis=1).min())
        for i in range(3)
        for j in range(i + 1, 3)
    )
    print(f"\n[three] min separation flown {worst:.2f} m (planned {plan_worst:.2f} m)")
    assert worst >= cs.show.limits.min_separation
