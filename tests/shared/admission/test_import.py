"""Skybrush .skyc and CSV import, CSV export, and hostile uploads."""

from __future__ import annotations

import io
import itertools
import json
import math
import struct
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from shared.admission import admit_bytes, admit_files
from shared.importers import export_csv, import_show
from shared.importers.lights import decode_light_program
from shared.show import compile_show, parse_show
from skyform.cli import main
from tests.support.shows import hover, light_program, skyc_bytes, skyc_show, zip_bytes


def bezier_reference(points: list[Any], ts: np.ndarray) -> np.ndarray:
    """A .skyc trajectory at show times ts (K,) → NWU positions (K, 3), evaluated here.

    Each point ``[t, pos, controls]`` ends a Bézier segment from the point before; its
    Bernstein coefficients are that point's position, the controls, then ``pos``:
    B(u) = Σ_i C(n, i) (1 − u)^(n − i) u^i P_i, u = (t − t0) / (t1 − t0). Before the
    first point and after the last the drone stays where it is.
    """
    out = np.empty((len(ts), 3))
    out[:] = points[0][1]
    for (t0, p0, _), (t1, p1, ctrl) in itertools.pairwise(points):
        inside = (ts >= t0) & (ts <= t1)
        u = (ts[inside] - t0) / (t1 - t0)
        coeffs = np.array([p0, *ctrl, p1], dtype=np.float64)
        n = len(coeffs) - 1
        basis = [math.comb(n, i) * (1 - u) ** (n - i) * u**i for i in range(n + 1)]
        out[inside] = sum(b[:, None] * c for b, c in zip(basis, coeffs, strict=True))
    out[ts > points[-1][0]] = points[-1][1]
    return out


def test_skyc_converts_validates_and_stays_within_1cm() -> None:
    show, rep = admit_bytes(skyc_bytes(), "test.skyc")
    assert show is not None, rep.findings
    assert rep.format == "skyc"
    assert rep.admitted, [f.message for f in rep.findings if f.severity == "error"]
    assert show.limits.max_altitude == 50
    assert show.limits.min_separation == 1.5
    # measured against the Bernstein sums of the file's own control points, not against
    # the importer's evaluator, which would agree with itself whatever it got wrong
    drones = skyc_show()["swarm"]["drones"]
    ts = np.linspace(0.0, show.duration, 20_001)
    got = compile_show(show).sample(ts).pos
    want = np.stack(
        [bezier_reference(d["settings"]["trajectory"]["points"], ts) for d in drones], axis=1
    )
    want[..., 1] *= -1  # NWU → local east
    err = float(np.linalg.norm(got - want, axis=-1).max())
    assert err < 0.01, f"converted path deviates {err * 100:.2f} cm from the Bézier"
    # NWU y = +west → local east is negative for drones placed west
    assert compile_show(show).homes[1, 1] == pytest.approx(-3.0)
    assert any("JUMP" in n for n in rep.notes)


def test_light_program_decoding() -> None:
    tr = decode_light_program(light_program(), 100.0, "t")
    cols = {c for _, c in tr.points}
    assert {(255, 0, 0), (0, 0, 255), (0, 255, 0)} <= cols
    fade_end = next(t for t, c in tr.points if c == (0, 0, 255))
    assert fade_end == pytest.approx(2.0 + 3.0)  # 100 ticks set + 150 ticks fade
    assert tr.skipped == {"JUMP": 1}


def test_csv_round_trip(tmp_path: Path) -> None:
    src = parse_show(hover())
    files = export_csv(src, "nwu", dt=0.1)
    show, rep = admit_bytes(zip_bytes(files), "show.zip")
    assert show is not None, rep.findings
    assert rep.admitted, rep.findings
    assert rep.format == "csv-zip"
    ts = np.linspace(0, src.duration, 801)
    a, b = compile_show(src).sample(ts).pos, compile_show(show).sample(ts).pos
    assert np.abs(a - b).max() < 0.02
    ned = export_csv(src, "ned")
    row = ned["drone_0001.csv"].decode().splitlines()[200].split(",")
    assert float(row[3]) < 0  # NED: z down while airborne
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    show2, rep2 = admit_files({p.name: p.read_bytes() for p in tmp_path.iterdir()}, str(tmp_path))
    assert show2 is not None
    assert rep2.admitted


def test_cli_validate_import_export(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    skyc = tmp_path / "s.skyc"
    skyc.write_bytes(skyc_bytes())
    assert main(["validate", str(skyc), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["valid"]
    assert out["format"] == "skyc"
    assert main(["import", str(skyc), "--out", str(tmp_path / "s.json")]) == 0
    assert main(["export", str(tmp_path / "s.json"), "--out", str(tmp_path / "csv")]) == 0
    assert main(["validate", str(tmp_path / "csv")]) == 0
    assert main(["validate", str(tmp_path / "nope.skyc")]) == 2


def _zip_with_declared_size(size: int) -> bytes:
    data = bytearray(zip_bytes({"show.json": b"{}"}, zipfile.ZIP_STORED))
    # patch the central directory's uncompressed size (offset 24 in the CD header)
    cd = data.rfind(b"PK\x01\x02")
    data[cd + 24 : cd + 28] = struct.pack("<I", size)
    return bytes(data)


_CSV_INF = b"Time [msec],x,y,z,Red,Green,Blue\n0,0,0,inf,0,0,0\n"
_NO_POINTS = {"swarm": {"drones": [{"settings": {"trajectory": {"points": []}}}]}}
_ONE = skyc_show(1)
_ONE["swarm"]["drones"][0]["settings"]["lights"] = {"version": 1, "data": "@@@"}

HOSTILE = {
    "zip bomb": (zip_bytes({"a.csv": b"0" * (300 * 1024 * 1024)}), "ZIP bomb"),
    "path traversal": (zip_bytes({"../../etc/x.csv": b"x"}), "unsafe member name"),
    "2 GB declared": (_zip_with_declared_size(2_000_000_000), "too large"),
    "not a zip": (b"PK\x03\x04garbage", "not a readable ZIP"),
    "NaN in json": (json.dumps(hover()).replace("10]", "NaN]", 1).encode(), "finite"),
    "Inf in csv": (zip_bytes({"d1.csv": _CSV_INF}), "finite"),
    "empty csv": (zip_bytes({"d1.csv": b""}), "empty"),
    "no drones": (skyc_bytes({"swarm": {"drones": []}}), "no drones"),
    "empty points": (skyc_bytes(_NO_POINTS), "no points"),
    "wrong count": (json.dumps({**hover(), "drones": 5}).encode(), "but drones = 5"),
    "unicode name ctrl": (zip_bytes({"dr\u202eone\x07.csv": b"x"}), "unsafe member name"),
    "bad base64": (skyc_bytes(_ONE), "base64"),
    "truncated json": (b'{"format": "skyform-show/1", ', "not valid JSON"),
    "empty": (b"", "empty"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_hostile_input_gives_clear_error(case: str) -> None:
    data, expect = HOSTILE[case]
    show, rep = admit_bytes(data, f"{case}.zip" if data[:2] == b"PK" else f"{case}.json")
    assert show is None
    assert not rep.admitted
    text = " ".join(f.message for f in rep.findings)
    assert expect.lower() in text.lower(), text
    assert "Traceback" not in text


def test_unicode_csv_names_are_fine() -> None:
    files = {
        f"Drohne_ü_{i}.csv": b
        for i, b in enumerate(export_csv(parse_show(hover()), "nwu").values())
    }
    show, rep = admit_bytes(zip_bytes(files), "ünï.zip")
    assert show is not None, rep.findings
    assert rep.admitted, rep.findings


def test_skyc_needs_zip() -> None:
    with pytest.raises(Exception, match="must be a ZIP"):
        import_show(b"{}", "x.skyc")
    assert io  # keep import for readers of this module


def _csv_50fps(y: float, spike_at: float | None = None) -> bytes:
    """A 50 fps Skybrush CSV: climb to 10 m, hover, land at y (NWU, m); one frame off by −4 m."""
    rows = []
    for k in range(40 * 50 + 1):
        s = k / 50
        z = 0.0 if s < 2 or s > 32 else min(10.0, s - 2) if s < 20 else max(0.0, 30 - s)
        dy = -4.0 if spike_at is not None and abs(s - spike_at) < 1e-9 else 0.0
        rows.append(f"{k * 20},0.0000,{y + dy:.4f},{z:.4f},255,255,255")
    return "\n".join(["Time [msec],x,y,z,Red,Green,Blue", *rows, ""]).encode()


def test_csv_one_frame_jump_between_samples_is_rejected() -> None:
    """A 20 ms jump onto the neighbour at 15.04 s, between the 0.1 s samples, is seen."""
    show, rep = admit_bytes(
        zip_bytes({"d1.csv": _csv_50fps(0.0), "d2.csv": _csv_50fps(-4.0)}), "z.zip"
    )
    assert show is not None
    assert rep.admitted, rep.errors
    data = zip_bytes({"d1.csv": _csv_50fps(0.0, spike_at=15.04), "d2.csv": _csv_50fps(-4.0)})
    show, rep = admit_bytes(data, "z.zip")
    assert show is not None
    bad = {f.rule: f for f in rep.errors}
    assert bad["kinematics.speed_xy"].value == pytest.approx(200.0)  # 4 m in 20 ms
    assert bad["separation.min_distance"].t == pytest.approx(15.04)
    assert bad["separation.min_distance"].drones == [1, 2]


def _skyc_with_points(points: list[list[object]]) -> bytes:
    obj = skyc_show(2)
    obj["swarm"]["drones"][0]["settings"]["trajectory"]["points"] = points
    return skyc_bytes(obj)


def test_skyc_jump_at_one_time_is_rejected_naming_drone_and_time() -> None:
    up = [[0.0, [0, 0, 0], []], [8.0, [0, 0, 10], []]]
    end = [[16.0, [0, 0, 10], []], [36.0, [0, 0, 0], []]]
    # a repeated point (same time, same place) is harmless
    show, rep = admit_bytes(_skyc_with_points([*up, [8.0, [0, 0, 10], []], *end]), "s.skyc")
    assert show is not None, rep.findings
    assert rep.admitted, rep.errors
    show, rep = admit_bytes(_skyc_with_points([*up, [8.0, [5, 0, 10], []], *end]), "s.skyc")
    assert show is None
    (f,) = rep.errors
    assert "drone 1" in f.message
    assert "t = 8 s" in f.message
    assert "swarm.drones[0].settings.trajectory.points[2]" in f.message


@pytest.mark.parametrize(
    ("body", "line", "n"),
    [
        (b"0,0,0,0,0,0,0,9\n10000,0,0,0,0,0,0\n", 2, 8),  # what loadtxt's usecols let through
        (b"0,0,0,0,0,0,0\n10000,0,0,0,0,0,0,9\n", 3, 8),
        (b"0,0,0,0,0,0,0\r\n\r\n10000,0,0,0,0,0,0,0\r\n", 4, 8),  # line-by-line path
        (b"0,0,0,0,0,0,0\n10000,0,0,0,0,0\n", 3, 6),
    ],
)
def test_csv_rows_need_exactly_7_columns(body: bytes, line: int, n: int) -> None:
    head = b"Time [msec],x,y,z,Red,Green,Blue\n"
    show, rep = admit_bytes(zip_bytes({"d1.csv": head + body}), "c.zip")
    assert show is None
    (f,) = rep.errors
    assert f"has {n} columns, expected 7" in f.message
    assert f"c.zip: d1.csv:{line}" in f.message
    ok = b"0,0,0,0,0,0,0\n10000,0,0,0,0,0,0\n"
    show, rep = admit_bytes(zip_bytes({"d1.csv": head + ok}), "c.zip")
    assert show is not None, rep.findings
    show, _ = admit_bytes(zip_bytes({"d1.csv": head.replace(b"Blue", b"Blue,Yaw") + ok}), "c.zip")
    assert show is None


_ROWS7 = b"0,0,0,0,10,20,30\n10000,0,0,0,10,20,30\n"
_RGB = [10, 20, 30]
_WHITE = [255, 255, 255]


@pytest.mark.parametrize(
    ("head", "rows", "rgb"),
    [
        (b"Time_msec,x_m,y_m,z_m,Red,Green,Blue\n", _ROWS7, _RGB),  # Skybrush's own spelling
        (b"Time [ms],x [m],y [m],z [m],R,G,B\n", _ROWS7, _RGB),
        (b'"Time [msec]","x","y","z","Red","Green","Blue"\n', _ROWS7, _RGB),  # quoted names
        (b"time [s],x,y,z,red,green,blue\n", b"0,0,0,0,10,20,30\n10,0,0,0,10,20,30\n", _RGB),
        (b"", _ROWS7, _RGB),  # no header: ms, as Skybrush writes it
        (b"Time_msec,x_m,y_m,z_m\n", b"0,0,0,0\n10000,0,0,0\n", _WHITE),  # no lights: white
        (b"", b"0,0,0,0\r\n\r\n10000,0,0,0\r\n", _WHITE),  # line-by-line path
    ],
)
def test_csv_headers_as_exporters_write_them(head: bytes, rows: bytes, rgb: list[int]) -> None:
    from shared.importers.csvfmt import parse_csv_files

    tr = parse_csv_files({"d1.csv": head + rows, "d2.csv": head + rows}, "c.zip")
    assert tr.ts.tolist() == [0.0, 10.0]
    assert tr.colors[-1, 1].tolist() == rgb


@pytest.mark.parametrize(
    ("head", "rows", "says", "line"),
    [
        (b"Time [h],x,y,z,Red,Green,Blue\n", _ROWS7, "first column must be the time", 1),
        (b"Time [msec],x,y,alt,Red,Green,Blue\n", _ROWS7, "column 4 must be 'z' in metres", 1),
        (b"Time [msec],x [ft],y,z,Red,Green,Blue\n", _ROWS7, "column 2 must be 'x' in metres", 1),
        (b"Time [msec],x,y,z,Red,Green\n", _ROWS7, "6 columns, expected 4 or 7", 1),
        (b"Time [msec],x,y,z\n", _ROWS7, "CSV row has 7 columns, expected 4", 2),
        (b"", b"0,0,0\n", "CSV row has 3 columns, expected 4 or 7", 1),
        (b"time [s],x,y,z\n", b"0,0,0,0\n0,0,0,0\n", "0 s after 0 s", 3),
    ],
)
def test_csv_header_errors_name_the_column(head: bytes, rows: bytes, says: str, line: int) -> None:
    show, rep = admit_bytes(zip_bytes({"d1.csv": head + rows}), "c.zip")
    assert show is None
    (f,) = rep.errors
    assert says in f.message, f.message
    assert f"at c.zip: d1.csv:{line} " in f.message, f.message


@pytest.mark.parametrize(
    ("rows", "line", "cell"),
    [
        (b"0,0,0,0\nabc,1,0,2\n", 3, "column 'Time [msec]' = 'abc'"),
        (b"\n0,0,0,0\n1000,1,,2\n", 4, "column 'y' = ''"),  # blank lines are counted
        (b"0,0,0,0\r\n1000,1,0,2m\r\n", 3, "column 'z' = '2m'"),
    ],
)
def test_csv_cell_that_is_not_a_number_names_line_and_column(
    rows: bytes, line: int, cell: str
) -> None:
    """numpy's message said 'at row 1, column 1' (row from 0 after the header, column
    from 1) for the cell in line 3, column 'Time'."""
    show, rep = admit_bytes(zip_bytes({"d1.csv": b"Time_msec,x_m,y_m,z_m\n" + rows}), "c.zip")
    assert show is None
    (f,) = rep.errors
    assert "CSV value is not a number" in f.message, f.message
    assert f"at c.zip: d1.csv:{line} ({cell})" in f.message, f.message


def test_one_csv_file_is_a_one_drone_show(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A single Skybrush CSV was read as JSON ('not valid JSON at 1:1')."""
    src = tmp_path / "Drone 7.csv"
    src.write_bytes(
        b"Time_msec,x_m,y_m,z_m,Red,Green,Blue\n0,0,0,0,255,0,0\n5000,0,0,3,0,255,0\n"
        b"10000,0,0,0,0,0,255\n"
    )
    out = tmp_path / "one.json"
    assert main(["import", str(src), "--out", str(out)]) == 0
    assert f"{src} (csv) → {out}: 1 drone, 10.0 s" in capsys.readouterr().out
    show = parse_show(out.read_bytes())
    assert show.drones == 1
    assert main(["validate", str(src)]) == 0
    assert ": valid — " in capsys.readouterr().out
    bad = tmp_path / "bad.csv"
    bad.write_bytes(b"Time_msec,x_m,y_m,z_m\n0,0,0,0\n1000,0,0,x\n")
    assert main(["validate", str(bad)]) == 2
    assert f"{bad}: bad.csv:3 (column 'z' = 'x')" in capsys.readouterr().err
