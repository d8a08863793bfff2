"""Show model: validation messages name the field; evaluation is exact."""

from __future__ import annotations

import copy
import json
from typing import Any

import numpy as np
import pytest

from shared.errors import ShowError
from shared.show import compile_show, parse_show
from shared.show.files import load_show
from shared.show.generate import KINDS, generate
from shared.show.load import MAX_SHOW_BYTES
from shared.show.model import MAX_COORDINATE_M
from tests.support.shows import hover_show, line_show


def _err(doc: object) -> ShowError:
    with pytest.raises(ShowError) as ei:
        parse_show(doc if isinstance(doc, str) else json.dumps(doc))
    return ei.value


@pytest.mark.parametrize("kind", KINDS)
def test_generated_shows_validate(kind: str) -> None:
    show = parse_show(generate(kind, 12))
    assert show.drones == 12


def test_example_shows_load() -> None:
    for name in ("default", "ring", "grid-100"):
        show = load_show(f"shows/{name}.json")
        assert show.format == "skyform-show/1"
    assert load_show("shows/grid-100.json").drones >= 100


def test_wrong_offset_count_names_the_keyframe() -> None:
    doc = line_show(n=3)
    doc["formations"]["keyframes"][0]["offsets"].pop()
    e = _err(doc)
    assert any(
        "formations.keyframes[0].offsets has 2 entries but drones = 3" in d for d in e.details
    )


def test_nan_and_missing_fields_named() -> None:
    doc = line_show()
    doc["leader"]["keyframes"][1]["pos"][2] = float("nan")
    del doc["duration"]
    e = _err(json.dumps(doc).replace("NaN", "NaN"))
    joined = "\n".join(e.details)
    assert "leader.keyframes[1].pos[2]" in joined
    assert "duration: Field required" in joined


def test_times_must_increase_and_fit_duration() -> None:
    doc = line_show()
    doc["leader"]["keyframes"][2]["t"] = 1.0
    assert "leader.keyframes[2].t = 1.0 is not after" in "\n".join(_err(doc).details)
    doc = line_show()
    doc["leader"]["keyframes"][3]["t"] = 99.0
    assert "after the show's duration" in "\n".join(_err(doc).details)


def test_colour_range_and_unknown_field() -> None:
    doc = hover_show()
    doc["lights"] = {"keyframes": [{"t": 0, "colors": [[0, 0, 256]] * 4}]}
    doc["bogus"] = 1
    joined = "\n".join(_err(doc).details)
    assert "lights.keyframes[0].colors[0][2]" in joined
    assert "bogus: Extra inputs are not permitted" in joined


def test_not_json_and_not_object() -> None:
    assert "not valid JSON" in _err("{nope").message
    assert "must be a JSON object" in _err("[1, 2]").message


def test_missing_file_is_a_clear_error(tmp_path) -> None:
    with pytest.raises(ShowError, match="not found"):
        load_show(tmp_path / "nope.json")
    with pytest.raises(ShowError, match="no CSV files"):  # a folder is a Skybrush CSV show
        load_show(tmp_path)
    big = tmp_path / "big.json"
    with big.open("wb") as fh:  # sparse: the size is refused before anything is read
        fh.truncate(MAX_SHOW_BYTES + 1)
    with pytest.raises(ShowError, match="too large"):
        load_show(big)


@pytest.mark.parametrize("kind", ["demo", "ring"])
def test_derivatives_match_finite_differences(kind: str) -> None:
    cs = compile_show(parse_show(generate(kind, 8)))
    ts = np.linspace(0.5, cs.duration - 0.5, 157)
    h = 1e-4
    s, sp, sm = cs.sample(ts), cs.sample(ts + h), cs.sample(ts - h)
    np.testing.assert_allclose((sp.pos - sm.pos) / (2 * h), s.vel, atol=2e-5)
    np.testing.assert_allclose((sp.vel - sm.vel) / (2 * h), s.acc, atol=2e-4)


def test_offsets_rotate_with_heading() -> None:
    doc = line_show(heading_deg=90.0, n=1)
    doc["formations"]["keyframes"][0]["offsets"] = [[2.0, 1.0, 0.5]]  # forward, right, up
    cs = compile_show(parse_show(doc))
    s = cs.sample(0.0)
    # Facing east, forward is +y (east) and right is -x (south).
    np.testing.assert_allclose(s.offset[0], [-1.0, 2.0, 0.5], atol=1e-12)


def test_home_is_planned_position_at_t0_and_lights() -> None:
    cs = compile_show(load_show("shows/default.json"))
    np.testing.assert_allclose(cs.homes, cs.sample(0.0).pos)
    assert np.all(cs.homes[:, 2] == 0.0)
    c = cs.colors(np.array([0.0, cs.duration / 2]))
    assert c.shape == (2, cs.n, 3)
    assert c.dtype == np.uint8


def test_scalar_and_vector_evaluation_agree() -> None:
    cs = compile_show(parse_show(generate("grid", 20)))
    ts = np.array([3.0, 17.5])
    vec = cs.sample(ts).pos
    for k, t in enumerate(ts):
        np.testing.assert_allclose(cs.sample(float(t)).pos, vec[k])


def test_corrupting_a_copy_leaves_original_valid() -> None:
    doc = hover_show()
    bad = copy.deepcopy(doc)
    bad["drones"] = 0
    _err(bad)
    parse_show(doc)


def test_row_subset_matches_the_fleet() -> None:
    cs = compile_show(parse_show(generate("demo", 10)))
    sub = cs.rows([6, 2])
    for t in (0.0, 17.3, cs.duration / 2):
        full, part = cs.sample(t), sub.sample(t)
        np.testing.assert_allclose(part.pos, full.pos[[6, 2]])
        np.testing.assert_allclose(part.vel, full.vel[[6, 2]])
        np.testing.assert_array_equal(sub.colors(t), cs.colors(t)[[6, 2]])
    np.testing.assert_allclose(sub.homes, cs.homes[[6, 2]])


def test_coordinates_beyond_100_km_are_refused_naming_the_field() -> None:
    """A finite but huge coordinate (1e200) overflowed the admission rules to inf (a 500
    from the GCS): every position, offset, fence vertex and the origin's altitude is held
    to ±MAX_COORDINATE_M, with a message naming the field."""
    doc = line_show(n=2)
    doc["leader"]["keyframes"][2]["pos"] = [1e200, 0, 15]
    doc["formations"]["keyframes"][0]["offsets"][1] = [0.0, -2e5, 0.0]
    doc["geofence"] = {"polygon": [[-1e6, 0], [0, 50], [50, 0]]}
    doc["origin"] = {"lat": 47.0, "lon": 8.0, "alt_amsl": 1e308}
    details = _err(doc).details
    for where, got in [
        ("leader.keyframes[2].pos[0]", "1e+200"),
        ("formations.keyframes[0].offsets[1][1]", "-200000.0"),
        ("geofence.polygon[0][0]", "-1000000.0"),
        ("origin.alt_amsl", "1e+308"),
    ]:
        line = next((d for d in details if d.startswith(f"{where}: ")), None)
        assert line is not None, (where, details)
        assert "coordinate out of range: |value| ≤ 100000 m" in line
        assert f"(got {got})" in line
    assert len(details) == 4, details
    edge = line_show(n=1)
    edge["leader"]["keyframes"][2]["pos"] = [MAX_COORDINATE_M, -MAX_COORDINATE_M, 15]
    assert parse_show(edge).leader.keyframes[2].pos[:2] == (1e5, -1e5)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        (("leader", "keyframes", 2, "pos"), ["1", "2", "15"], "Input should be a valid number"),
        (("leader", "keyframes", 2, "pos"), [True, False, 15], "Input should be a valid number"),
        (("duration",), "30", "Input should be a valid number"),
        (("drones",), 1.0, "Input should be a valid integer"),
        (("drones",), True, "Input should be a valid integer"),
        (("topology", "k"), "2", "Input should be a valid integer"),
        (("name",), 5, "Input should be a valid string"),
    ],
)
def test_numbers_must_be_json_numbers(field: tuple[Any, ...], value: Any, message: str) -> None:
    """Strict types: pydantic's lax mode took "1" and true as coordinates, 1.0 as a drone
    count; an integer where a float is asked for stays fine."""
    doc = line_show(n=1)
    parent: Any = doc
    for key in field[:-1]:
        parent = parent[key]
    parent[field[-1]] = value
    path = ".".join(str(k) for k in field).replace(".2.", "[2].")
    details = _err(doc).details
    assert any(d.startswith(path) and message in d for d in details), (path, details)
    # the same document decoded by hand (an importer's dict) is held to the same types
    with pytest.raises(ShowError):
        parse_show(doc)
    ints = line_show(n=1)
    assert isinstance(ints["leader"]["keyframes"][0]["t"], int)  # JSON integers, as floats
    assert parse_show(json.dumps(ints)).leader.keyframes[0].t == 0.0


def test_duplicate_keys_are_refused_naming_the_key() -> None:
    """Python's JSON reader kept the last of two equal keys, silently; other readers keep
    the first: a show meaning two things is refused."""
    text = json.dumps(line_show(n=1))
    twice = text.replace('"duration": 30.0', '"duration": 30.0, "duration": 3000.0', 1)
    assert twice != text
    e = _err(twice)
    assert "duplicate key 'duration'" in e.message
    nested = text.replace('"t": 3,', '"t": 3, "t": 4,', 1)
    assert "duplicate key 't'" in _err(nested).message


@pytest.mark.parametrize(
    ("topology", "lines"),
    [
        (
            {"kind": "edges", "edges": [[1, 2, -1.0]], "pinned": "all"},
            ["topology.edges[0][2]: Input should be greater than 0 (got -1.0)"],
        ),
        (
            {"kind": "knn", "k": 4, "pinned": "some"},
            [
                "topology.pinned: Input should be 'all' or 'nearest'; or: Input should be a "
                "valid list (got 'some')"
            ],
        ),
        (
            {"kind": "knn", "k": 4, "pinned": [0, "x"]},
            [
                "topology.pinned[0]: Input should be greater than or equal to 1 (got 0)",
                "topology.pinned[1]: Input should be a valid integer (got 'x')",
            ],
        ),
    ],
)
def test_topology_problems_name_the_users_path(topology: dict[str, Any], lines: list[str]) -> None:
    """The union's tag is left out of the path, not the field that shares its name
    ('topology[0][2]' for an edge's weight), and a value no branch of a union takes is one
    problem in the user's words, not one per branch with pydantic's branch labels
    ('topology.pinned.literal[...]', 'topology.pinned.list[constrained-int]')."""
    doc = hover_show()
    doc["topology"] = topology
    with pytest.raises(ShowError) as exc:
        parse_show(json.dumps(doc))
    assert str(exc.value).splitlines()[1:] == [f"  - {line}" for line in lines]
