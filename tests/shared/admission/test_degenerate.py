"""Degenerate shows (huge coordinates, keyframes a hair apart, one-row CSVs) and the
wording of the geofence and headroom findings."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from shared.admission import AdmissionConfig, admit, admit_bytes, admit_files
from shared.admission.findings import Finding
from shared.admission.tracker import Worst
from shared.show import parse_show
from skyform.cli import main
from tests.support.shows import DEFAULT_SHOW, hover

DEFAULT = json.loads(DEFAULT_SHOW.read_text())


def _refuse_constant(name: str) -> Any:
    raise AssertionError(f"not standard JSON: {name}")


def _strict_json(text: str) -> Any:
    """json.loads that refuses Infinity, -Infinity and NaN (Python's reader takes them)."""
    return json.loads(text, parse_constant=_refuse_constant)


def _huge() -> dict[str, Any]:
    d = copy.deepcopy(DEFAULT)
    d["leader"]["keyframes"][2]["pos"] = [1e200, 0, 15]
    return d


def _hair_apart() -> dict[str, Any]:
    """The default show with its climb squeezed into 1e-200 s: speeds overflow to inf."""
    d = copy.deepcopy(DEFAULT)
    d["leader"]["keyframes"][1]["t"] = 1e-200
    return d


def test_a_huge_coordinate_is_a_structure_finding() -> None:
    """Was admitted to the kinematics, which overflowed to inf (a 500 from the GCS)."""
    show, rep = admit_bytes(json.dumps(_huge()).encode(), "huge.json")
    assert show is None
    assert not rep.admitted
    [f] = rep.findings
    assert f.rule == "structure"
    assert f.field == "leader.keyframes[2].pos[0]"
    assert "coordinate out of range" in f.message
    _strict_json(rep.model_dump_json())


def test_keyframes_a_hair_apart_are_rejected_quietly_with_finite_findings() -> None:
    """Speeds of 1e201 m/s and accelerations of inf: rejected, without numpy's overflow
    warnings (pytest makes them errors), and every number in the report finite or null.
    The acceleration's NaN (0 · inf) counts as a breach, not as a pass."""
    show, rep = admit_bytes(json.dumps(_hair_apart()).encode(), "tiny.json")
    assert show is not None
    assert not rep.admitted
    by_rule = {f.rule: f for f in rep.findings}
    assert "kinematics.climb" in by_rule
    accel = by_rule["kinematics.accel"]
    assert accel.value is None  # inf: no JSON number
    assert "inf" in accel.message
    for f in rep.findings:
        for v in (f.t, f.value, f.limit):
            assert v is None or math.isfinite(v), f
    out = _strict_json(json.dumps(rep.model_dump(mode="json"), allow_nan=False))
    assert out["admitted"] is False


def test_finding_numbers_are_finite_or_null() -> None:
    f = Finding(severity="error", rule="r", message="m", t=1.0, value=math.inf, limit=math.nan)
    assert (f.t, f.value, f.limit) == (1.0, None, None)


@pytest.mark.parametrize("below", [False, True])
def test_a_nan_sample_counts_as_a_breach(below: bool) -> None:
    """max() of an array with a NaN is NaN, and NaN > limit is false: the whole chunk,
    breaches and all, passed as fine."""
    w = Worst("rule", 0.5 if below else 8.0, "error", below=below)  # 1, 2, 3 m/s are fine
    vals = np.array([[1.0, np.nan], [2.0, 3.0]])
    w.update(np.array([0.0, 0.1]), vals)
    assert w.count == 1
    assert w.drone == 2
    assert w.t == 0.0


@pytest.mark.parametrize("show", [_huge(), _hair_apart()], ids=["huge", "hair-apart"])
def test_cli_validate_json_is_standard_json_without_warnings(
    show: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``skyform validate --json`` printed ``"value": Infinity`` and numpy's
    RuntimeWarnings on stderr."""
    path = tmp_path / "show.json"
    path.write_text(json.dumps(show))
    assert main(["validate", str(path), "--json"]) == 1
    cap = capsys.readouterr()
    out = _strict_json(cap.out)
    assert out["valid"] is False
    assert out["findings"]
    assert "Warning" not in cap.err


def test_one_row_csv_names_the_file_and_why(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Was ``structure [duration]: duration: Input should be greater than 0``."""
    one = tmp_path / "one.csv"
    one.write_text("Time [msec],x,y,z,Red,Green,Blue\n0,0,0,0,255,0,0\n")
    assert main(["validate", str(one)]) == 2
    err = capsys.readouterr().err
    assert f"CSV file has a single row at {one}: one.csv" in err
    assert "at least two rows" in err
    assert "duration" not in err.split("(")[0]
    show, rep = admit_files({"a.csv": one.read_bytes(), "b.csv": one.read_bytes()}, "fleet")
    assert show is None
    assert "single row at fleet: a.csv" in rep.findings[0].message


def test_geofence_finding_says_outside_by_how_much() -> None:
    """Said "is inside the geofence by -1 m … (negative = outside)" for a drone outside."""
    d = hover(geofence={"polygon": [[-30, -30], [-30, 2], [30, 2], [30, -30]]})
    [f] = [f for f in admit(parse_show(d)).findings if f.rule == "geofence.margin"]
    assert f.message.startswith("drone 2 is outside the geofence by 1 m at t = 0.00 s, ")
    assert "where geofence_margin asks for 2 m inside its edge" in f.message
    assert (f.value, f.limit) == (-1.0, 2.0)  # signed distance to the edge, required margin
    d = hover(geofence={"polygon": [[-30, -30], [-30, 4], [30, 4], [30, -30]]})
    [f] = [f for f in admit(parse_show(d)).findings if f.rule == "geofence.margin"]
    assert f.message.startswith("drone 2 is only 1 m inside the geofence at t = 0.00 s, ")
    assert (f.value, f.limit) == (1.0, 2.0)


def test_headroom_findings_name_the_limit_and_its_share() -> None:
    """Said "above 80% of limits.max_speed_up = 1.36 m/s", 1.36 being the 80 % already."""
    rep = admit(parse_show(hover(limits={"max_speed_up": 1.7})))
    [f] = [f for f in rep.findings if f.rule == "feasibility.climb"]
    assert "above 80 % of limits.max_speed_up (1.7 m/s) = 1.36 m/s" in f.message
    assert f.limit == 1.36
    rep = admit(parse_show(hover()), AdmissionConfig(battery_endurance=40))
    [f] = [f for f in rep.findings if f.rule == "energy.flight_time"]
    assert "above 80 % of battery_endurance (40.0 s) = 32.0 s" in f.message
