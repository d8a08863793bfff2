"""Rehearsal end to end: reproducibility, --compare ordering in wind, pictures, fleet scale."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from shared.show import parse_show
from shared.show.files import load_show
from sim.rehearsal import RehearsalConfig, rehearse
from skyform.cli import main

DEFAULT = Path(__file__).resolve().parents[3] / "shows" / "default.json"


def _hover_show(n: int, duration: float = 12.0) -> dict[str, Any]:
    cols = int(np.ceil(np.sqrt(n)))
    k = np.arange(n)
    grid = np.column_stack(((k // cols) * 2.5, (k % cols) * 2.5, np.zeros(n))).round(3).tolist()
    # Climb at about 0.8 m/s, but hold at 40 m: a long benchmark show stays inside its
    # own altitude limit and the turbulence lattice.
    alt = round(min(0.4 * duration, 40.0), 3)
    return {
        "format": "skyform-show/1",
        "name": f"hover {n}",
        "drones": n,
        "duration": duration,
        "origin": {"lat": 47.3977, "lon": 8.5456, "alt_amsl": 488.0, "heading_deg": 0.0},
        "leader": {
            "interp": "smooth",
            "orientation": "keyframes",
            "keyframes": [
                {"t": 0.0, "pos": [0, 0, 0], "heading_deg": 0},
                {"t": min(duration / 2, alt / 0.8), "pos": [0, 0, alt], "heading_deg": 0},
                {"t": duration, "pos": [0, 0, alt], "heading_deg": 0},
            ],
        },
        "formations": {"interp": "smooth", "keyframes": [{"t": 0.0, "offsets": grid}]},
        "limits": {"min_separation": 1.0, "max_altitude": 120.0},
        "topology": {"kind": "knn", "k": 4, "pinned": "all"},
    }


def test_same_seed_same_report() -> None:
    show = parse_show(_hover_show(30))
    cfg = RehearsalConfig(wind="moderate", sensor="rtk", tau_spread=0.3, seed=5)
    a, b = rehearse(show, cfg).report.to_json(), rehearse(show, cfg).report.to_json()
    for r in (a, b):
        r.pop("wall_s")
        r.pop("realtime_factor")
    assert a == b
    c = rehearse(show, RehearsalConfig(wind="moderate", sensor="rtk", tau_spread=0.3, seed=6))
    assert c.report.tracking_error_m != a["tracking_error_m"]


def test_compare_in_wind_orders_controllers_and_draws(tmp_path: Path) -> None:
    out, png, gif = tmp_path / "r.json", tmp_path / "r.png", tmp_path / "r.gif"
    code = main(
        ["rehearse", str(DEFAULT), "--compare", "--wind", "moderate", "--rate", "10",
         "--quiet", "--json", str(out), "--plot", str(png), "--animate", str(gif)]
    )  # fmt: skip
    doc = json.loads(out.read_text())
    rows = {r["controller"]: r for r in doc["runs"]}
    assert list(rows) == ["smdo-dsc", "dsc", "pd", "position", "paper"]
    keys = set(rows["smdo-dsc"])
    assert all(set(r) == keys for r in rows.values())
    rms = {k: r["tracking_error_m"]["rms"] for k, r in rows.items()}
    assert rms["smdo-dsc"] < 0.05
    assert rms["smdo-dsc"] * 1.3 < rms["dsc"] < rms["pd"]
    assert rms["smdo-dsc"] * 2 < rms["pd"]
    assert rms["smdo-dsc"] * 2 < rms["position"]  # the plan streamed to the autopilot
    assert doc["verdict"]["judged_on"] == "smdo-dsc"
    assert code == (0 if doc["verdict"]["pass"] else 1)
    assert rows["smdo-dsc"]["observer_error_mps2"] is not None
    assert png.stat().st_size > 50_000
    assert gif.stat().st_size > 20_000
    with Image.open(png) as im:
        assert im.size[0] >= 1000
        assert im.size[1] >= 1000
        assert np.asarray(im.convert("L")).std() > 20  # not blank
    with Image.open(gif) as im:
        assert im.n_frames >= 20


def test_single_run_json_and_verdict_fail(tmp_path: Path) -> None:
    out = tmp_path / "one.json"
    doc = _hover_show(8)
    doc["limits"]["max_altitude"] = 3.0  # the show climbs to 4.8 m: must fail
    p = tmp_path / "tight.json"
    p.write_text(json.dumps(doc))
    code = main(["rehearse", str(p), "--quiet", "--json", str(out), "--rate", "20"])
    rep = json.loads(out.read_text())
    assert code == 1
    assert rep["verdict"]["pass"] is False
    assert rep["altitude_breaches"] > 0
    assert main(["rehearse", str(DEFAULT), "--wind", "turb=bogus", "--quiet"]) == 2


def test_thousand_drones_hold_a_hover_in_moderate_wind() -> None:
    """The fleet scale works (speed is bench/bench_rehearsal.py's to measure)."""
    show = parse_show(_hover_show(1000, duration=6.0))
    res = rehearse(show, RehearsalConfig(wind="moderate", tau_spread=0.3, record_hz=2.0))
    rep = res.report.to_json()
    assert rep["drones"] == 1000
    assert rep["separation_violations"] == 0
    assert rep["tracking_error_m"]["rms"] < 0.10
    assert res.positions.shape[1] == 1000


def test_default_show_loads() -> None:
    assert load_show(str(DEFAULT)).drones == 10


@pytest.mark.parametrize("sensor", ["rtk", "gps"])
def test_sensor_noise_reaches_the_controller(sensor: str) -> None:
    show = parse_show(_hover_show(6, duration=8.0))
    rep = rehearse(show, RehearsalConfig(sensor=sensor, rate=20)).report.to_json()
    clean = rehearse(show, RehearsalConfig(rate=20)).report.to_json()
    assert rep["tracking_error_m"]["rms"] > clean["tracking_error_m"]["rms"]
    if sensor == "gps":
        assert rep["tracking_error_m"]["rms"] > 0.2
