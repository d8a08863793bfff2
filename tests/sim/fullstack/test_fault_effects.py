"""The --wire report's figures from a recorded track (no processes): ``collect`` over a
synthetic SITL recording of tests/wire/short-5.json, as the orchestrator hands it over.

The track flies the plan exactly, held at the agents' 1.5 m floor where the plan is
below it (take-off and touchdown are the autopilot's), so every error figure over the
scored samples is 0; anything else is the landing (or a fault) counted as error."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from shared.show.evaluate import CompiledShow, compile_show
from shared.show.files import load_show
from sim.fullstack.collect import collect, realtime_factor
from sim.fullstack.config import WireConfig
from sim.fullstack.scoring import AIR_FLOOR_M
from tests.support.shows import SHORT_5

SHOW = SHORT_5
START_UTC = 1_800_000_000.0  # the show's t = 0, UTC [s]
HZ = 25.0  # the SITL's recording rate


def _agent(sysid: int, connects: int = 1) -> dict[str, Any]:
    return {
        "sysid": sysid,
        "commands": [],
        "nbr_sent": 100,
        "nbr_accepted": 100,
        "nbr_stale": 0,
        "loss_seen": 100,
        "loss_dropped": 0,
        "ticks": 800,
        "missed": 0,
        "skipped": 0,
        "worst_late_ms": 0.0,
        "loop": None,
        "miss_by_s": {},
        "miss_at": [],
        "phase": "landed",
        "failsafes": [],
        "mqtt_connects": connects,
    }


def _perfect(cs: CompiledShow, t: np.ndarray, lead_s: float = 0.0) -> np.ndarray:
    """(T, N, 3) show frame: the plan at show time t + ``lead_s``, at least 1.5 m up
    within the show, then 3 s down to the ground at the last planned place."""
    dur = cs.duration
    pos = cs.sample(np.clip(t + lead_s, 0.0, dur)).pos.copy()
    pos[..., 2] = np.maximum(pos[..., 2], AIR_FLOOR_M)
    after = t > dur
    pos[after, :, 2] = AIR_FLOOR_M * np.clip(1.0 - (t[after] - dur) / 3.0, 0.0, 1.0)[:, None]
    return pos


def _collect(
    tmp_path: Path,
    *,
    pos_fn: Any = None,
    faults: list[dict[str, Any]] | None = None,
    connects: dict[int, int] | None = None,
    interrupted_at_s: float | None = None,
    sim_rate: float = 1.0,
    **cfg: Any,
) -> dict[str, Any]:
    """``collect`` over a recording from show time -3 s to 3.5 s after the end (every
    vehicle down and disarmed); ``sim_rate``: simulated seconds per host second."""
    show = load_show(SHOW)
    cs = compile_show(show)
    t = np.arange(-3.0, cs.duration + 3.5, 1.0 / HZ)
    pos = (pos_fn or _perfect)(cs, t)
    armed = np.repeat((pos[:, :, 2] > 0.05)[:, :], 1, axis=0)
    armed[t > cs.duration + 3.0] = False
    wall = START_UTC + t
    track = tmp_path / "track.npz"
    np.savez(
        track,
        t=(t - t[0]) * sim_rate,
        utc=wall,  # the SITL's UTC follows the host clock (SimFleet re-anchors it)
        wall=wall,
        pos=cs.axes.to_north(pos),  # recorded in the SITL's north-aligned frame
        vel=np.zeros_like(pos),
        armed=armed,
    )
    run = SimpleNamespace(
        show=show,
        cs=cs,
        cfg=WireConfig(**{"compare_fast": False, **cfg}),
        n=cs.n,
        start_utc=START_UTC,
        faults=faults or [],
        refused=None,
        interrupted=interrupted_at_s is not None,
        interrupted_utc=None if interrupted_at_s is None else START_UTC + interrupted_at_s,
        t_load_post=0.0,
        t_start_post=0.0,
        rest_ms={},
        events=[],
    )
    c = connects or {}
    worker = {
        "agents": [_agent(s, c.get(s, 1)) for s in range(1, cs.n + 1)],
        "errors": [],
        "cpu_s": 1.0,
    }
    return collect(
        run,  # type: ignore[arg-type]
        track,
        {"ticks": 1, "late_ticks": 0, "dropped_steps": 0, "cpu_s": 1.0},
        [worker],
        cpu={"main_s": 0.1, "broker_s": None, "sitl0_s": 0.0, "workers0_s": [0.0]},
        wall={"total_s": 30.0, "flight_s": 20.0},
    ).report.to_json()


def _held_from(at_s: float, row: int) -> Any:
    """The perfect track, drone ``row`` held where it was at show time ``at_s`` until the
    show's end (its agent killed: the autopilot's setpoint timeout holds it)."""

    def pos_fn(cs: Any, t: np.ndarray) -> np.ndarray:
        pos = _perfect(cs, t)
        k = int(np.searchsorted(t, at_s))
        hold = (t >= at_s) & (t <= cs.duration)
        pos[hold, row] = pos[k, row]
        return pos

    return pos_fn


def test_a_killed_agents_figures_leave_out_the_landing_below_the_floor(tmp_path: Path) -> None:
    """A track that tracks perfectly read others 0.83 m 'after' the kill and the killed
    one 1.5 m of drift: the touchdown under the 1.5 m floor counted as error, where the
    report's tracking error (floor-masked) said 0."""
    r = _collect(tmp_path, faults=[{"kind": "kill-agent", "sysid": 3, "at_s": 7.0}])
    assert r["tracking_error_m"]["rms"] == 0.0
    (f,) = r["faults"]
    assert f["others_tracking_rms_before_m"] == 0.0
    assert f["others_tracking_rms_after_m"] == 0.0  # was 0.83
    assert f["killed_drift_max_m"] == 0.0  # was 1.5
    assert f["killed_landed"]
    assert "others' tracking rms 0.000 m before, 0.000 m after" in f["effect"]


def test_a_held_drones_drift_is_measured_against_the_airborne_plan(tmp_path: Path) -> None:
    r = _collect(
        tmp_path,
        pos_fn=_held_from(7.0, 2),
        faults=[{"kind": "kill-agent", "sysid": 3, "at_s": 7.0}],
    )
    # the largest distance from where it is held to the plan 2 s on, while that is at
    # or above the floor (show-frame plan of short-5, its 16 s)
    cs = compile_show(load_show(SHOW))
    t = np.arange(-3.0, cs.duration + 3.5, 1.0 / HZ)
    plan3 = cs.sample(np.clip(t, 0.0, cs.duration)).pos[:, 2]  # drone 3's plan
    held = _perfect(cs, t)[int(np.searchsorted(t, 7.0)), 2]
    m = (t >= 9.0) & (t <= cs.duration) & (plan3[:, 2] >= AIR_FLOOR_M)
    want = float(np.linalg.norm(plan3[m] - held, axis=-1).max())
    (f,) = r["faults"]
    assert f["killed_drift_max_m"] == pytest.approx(want, abs=1e-3)
    assert want > 2.0  # the picture moved on from it (4.5 m): not the 1.5 m floor
    assert f["others_tracking_rms_after_m"] == 0.0


def test_a_restart_counts_who_reconnected_among_the_agents_running(tmp_path: Path) -> None:
    """The effect said '...and reconnected' whatever the counts."""
    restart = {"kind": "restart-gcs", "at_s": 8.0, "down_s": 0.6}
    r = _collect(tmp_path, faults=[restart], connects={1: 2, 2: 2, 3: 1, 4: 2, 5: 2})
    (f,) = r["faults"]
    assert (f["agents_running"], f["agents_reconnected"]) == (5, 4)
    assert f["effect"].startswith("4 of 5 running agents reconnected, 1 did not")
    assert f["tracking_rms_before_m"] == 0.0
    assert f["tracking_rms_after_m"] == 0.0
    # agent 3 killed before the restart: it is not expected back
    kill = {"kind": "kill-agent", "sysid": 3, "at_s": 5.0}
    r = _collect(tmp_path, faults=[kill, restart], connects={1: 2, 2: 2, 3: 1, 4: 2, 5: 2})
    f = r["faults"][1]
    assert (f["agents_running"], f["agents_reconnected"]) == (4, 4)
    assert f["effect"].startswith("4 of 4 running agents reconnected;")


def test_a_clock_offset_reports_that_drones_tracking_against_the_others(
    tmp_path: Path,
) -> None:
    """It said 'flew 30 ms off the fleet's clock' and no error figure."""

    def ahead(cs: Any, t: np.ndarray) -> np.ndarray:
        pos = _perfect(cs, t)
        pos[:, 1] = _perfect(cs, t, lead_s=0.030)[:, 1]  # drone 2 flies the plan 30 ms early
        return pos

    r = _collect(tmp_path, pos_fn=ahead, clock_offsets_ms=((2, 30.0),))
    (f,) = r["faults"]
    assert f["kind"] == "clock-offset"
    assert f["others_tracking_rms_m"] == 0.0
    # 30 ms along a plan flown at ≈ 1-3 m/s: a few cm, all of the fleet's error
    assert 0.01 < f["tracking_rms_m"] < 0.1
    assert f["tracking_rms_m"] > r["tracking_error_m"]["rms"] > 0.0
    assert f"tracking rms {f['tracking_rms_m']:.3f} m against 0.000 m" in f["effect"]


def test_loss_is_compared_with_the_fast_rehearsal_without_it(tmp_path: Path) -> None:
    """It gave the formation rms alone, no baseline."""
    # in wind (the same spec and seed as the wire run's) the fast run's drones meet
    # different gusts: a formation error (in still air all err alike, and it is 0)
    r = _collect(tmp_path, loss=0.2, compare_fast=True, wind="moderate")
    (f,) = [x for x in r["faults"] if x["kind"] == "loss"]
    fast = r["fast_comparison"]["airborne_formation_error_m"]["fast"]
    assert f["formation_rms_m"] == r["formation_error_m"]["rms"] == 0.0
    assert f["fast_formation_rms_m"] == fast["rms"]
    assert fast["rms"] > 0.0
    assert f"against {fast['rms']:.3f} m in the fast rehearsal without loss" in f["effect"]
    r = _collect(tmp_path, loss=0.2)  # no fast comparison: said so, not a made-up figure
    (f,) = r["faults"]
    assert f["fast_formation_rms_m"] is None
    assert "no baseline" in f["effect"]


def test_the_realtime_factor_is_measured_from_the_samples(tmp_path: Path) -> None:
    """It was the configured --speedup, whatever the SITL managed."""
    assert _collect(tmp_path)["realtime_factor"] == 1.0
    assert _collect(tmp_path, sim_rate=0.9)["realtime_factor"] == 0.9
    t = np.arange(-1.0, 5.0, 0.04)
    sim = np.where(t < 2.0, t, 2.0 + (t - 2.0) * 0.5)  # fell behind halfway
    assert realtime_factor(t, sim, t + 100.0, 4.0) == pytest.approx(0.75, abs=0.01)
    assert realtime_factor(t, sim, t, -5.0) is None  # no sample in the show


def test_an_interrupted_run_is_scored_up_to_the_interrupt(tmp_path: Path) -> None:
    """Ctrl-C at 4 s, the fleet landed: scored over [2, 16] that landing read 3 m of
    tracking error."""
    ctrl_c = 4.0

    def landed_at_interrupt(cs: Any, t: np.ndarray) -> np.ndarray:
        pos = _perfect(cs, t)
        k = int(np.searchsorted(t, ctrl_c))
        after = t >= ctrl_c
        pos[after] = pos[k]
        pos[after, :, 2] = (
            pos[k, :, 2] * np.clip(1.0 - (t[after] - ctrl_c) / 4.0, 0.0, 1.0)[:, None]
        )
        return pos

    r = _collect(tmp_path, pos_fn=landed_at_interrupt, interrupted_at_s=ctrl_c)
    assert r["window_s"] == [2.0, ctrl_c]
    assert r["interrupted_at_s"] == ctrl_c
    assert r["tracking_error_m"]["rms"] == 0.0
    assert r["formation_error_m"]["rms"] == 0.0
    assert r["realtime_factor"] == 1.0
    from sim.fullstack.cli import format_wire, judge_wire

    r["verdict"] = judge_wire(r, load_show(SHOW).limits)
    text = format_wire(r)
    assert "stopped at t=4.0 s" in text
    assert "errors scored to the interrupt (2.0–4.0 s)" in text
    assert "scored window    2.0–4.0 s" in text


def test_the_sitl_records_its_host_clock_beside_its_simulated_time(tmp_path: Path) -> None:
    """What realtime_factor divides by: the SITL's utc() follows the host clock only
    while its epoch is re-anchored, so the recording carries the host clock itself."""
    import time

    from sim.fullstack.sitl_worker import Recorder

    fleet = SimpleNamespace(
        sim_time=0.0,
        utc=lambda: 0.0,
        positions=lambda: np.zeros((2, 3)),
        velocities=lambda: np.zeros((2, 3)),
        vehicles=[SimpleNamespace(armed=True)] * 2,
    )
    rec = Recorder(fleet, 25.0)  # type: ignore[arg-type]
    t0 = time.time()
    rec.sample()
    fleet.sim_time = 0.04
    rec.sample()
    rec.save(str(tmp_path / "track.npz"))
    d = np.load(tmp_path / "track.npz")
    assert d["wall"].shape == (2,)
    assert t0 <= d["wall"][0] <= d["wall"][1] <= time.time()
    assert list(d["t"]) == [0.0, 0.04]


_KEYS = [
    "mode",
    "show",
    "drones",
    "duration_s",
    "controller",
    "plant",
    "wind",
    "sensor",
    "downwash",
    "tau_spread",
    "seed",
    "rate_hz",
    "api",
    "tracking_error_m",
    "formation_error_m",
    "min_separation_m",
    "min_separation_pair",
    "min_separation_t_s",
    "planned_min_separation_m",
    "separation_limit_m",
    "separation_violations",
    "geofence_breaches",
    "altitude_breaches",
    "window_s",
    "max_speed_xy_mps",
    "max_climb_mps",
    "max_descent_mps",
    "max_accel_mps2",
    "max_altitude_m",
    "min_altitude_m",
    "observer_error_mps2",
    "observer_error_mps",
    "latency_s",
    "command_tv_mps",
    "wall_s",
    "realtime_factor",
    "flown",
    "start_refused",
    "interrupted",
    "interrupted_at_s",
    "landed",
    "loop_deadline_misses",
    "neighbour_packets",
    "command_latency_ms",
    "agents",
    "faults",
    "sitl",
    "cpu",
    "fast_comparison",
    "events",
]


def test_the_json_report_keeps_its_keys_and_their_order(tmp_path: Path) -> None:
    """The typed report's JSON is the one the rehearsal wrote: the same keys, in the same
    order, and no fast comparison key without a fast comparison."""
    assert list(_collect(tmp_path, compare_fast=True)) == _KEYS
    assert list(_collect(tmp_path)) == [k for k in _KEYS if k != "fast_comparison"]
