"""The README's commands, run as a user would."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from skyform.cli import main
from tests.support.shows import hover_show


def test_rehearse_json(tmp_path: Path, capsys) -> None:
    show = tmp_path / "hover.json"
    show.write_text(json.dumps(hover_show()))
    out = tmp_path / "r.json"
    assert main(["rehearse", str(show), "--wind", "steady=4@270", "--json", str(out)]) == 0
    rep = json.loads(out.read_text())
    for key in (
        "show", "drones", "duration_s", "controller", "plant", "wind", "seed",
        "tracking_error_m", "formation_error_m", "min_separation_m",
        "planned_min_separation_m", "window_s", "wall_s", "realtime_factor",
    ):  # fmt: skip
        assert key in rep
    assert "tracking error" in capsys.readouterr().out


def test_bad_input_is_a_message_not_a_traceback(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "skyform-show/1", "name": "x"}')
    assert main(["rehearse", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "drones: Field required" in err
    assert "Traceback" not in err
    good = tmp_path / "ok.json"
    good.write_text(json.dumps(hover_show()))
    assert main(["rehearse", str(good), "--wind", "steady=fast"]) == 2
    assert "wind item steady='fast' is malformed" in capsys.readouterr().err
    assert main(["validate", str(bad)]) == 1
    assert main(["validate", str(tmp_path / "missing.json")]) == 2
    # one shape for every such line: skyform CMD: error: what at where (why)
    assert f"skyform validate: error: show file not found at {tmp_path / 'missing.json'}" in (
        capsys.readouterr().err
    )


def test_schema_is_json_schema(capsys) -> None:
    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert "leader" in schema["properties"]


def test_schema_to_a_full_disk_is_a_clean_error() -> None:
    """``skyform schema > /dev/full`` gave an OSError traceback."""
    if not Path("/dev/full").exists():
        pytest.skip("no /dev/full here")
    with open("/dev/full", "w") as full:
        r = subprocess.run(
            [sys.executable, "-m", "skyform.cli", "schema"], stdout=full, capture_output=False,
            stderr=subprocess.PIPE, text=True, timeout=60,
        )  # fmt: skip
    assert r.returncode == 2
    assert r.stderr.startswith("skyform schema: error: cannot write the output at stdout")
    assert "Traceback" not in r.stderr


def test_console_script_runs_make_rehearse_equivalent(tmp_path: Path) -> None:
    """`make rehearse` runs `skyform rehearse shows/default.json`; run the same entry point."""
    env = dict(os.environ)
    show = tmp_path / "s.json"
    show.write_text(json.dumps(hover_show(duration=16.0)))
    p = subprocess.run(
        [sys.executable, "-m", "skyform.cli", "rehearse", str(show)],
        capture_output=True, text=True, env=env, timeout=120, check=False,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "Skyform rehearsal" in p.stdout
    mk = Path("Makefile").read_text()
    assert "skyform rehearse $(SHOW)" in mk
    assert "SHOW   ?= shows/default.json" in mk


def test_rehearse_takes_a_skyc_as_validate_does(tmp_path: Path, capsys) -> None:
    from tests.support.shows import skyc_bytes

    show = tmp_path / "four.skyc"
    show.write_bytes(skyc_bytes())
    out = tmp_path / "r.json"
    assert main(["rehearse", str(show), "--fast", "--json", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert rep["drones"] == 4
    assert rep["tracking_error_m"]["rms"] < 0.1
    assert "rehearsing its skyform conversion (skyc)" in capsys.readouterr().err
    broken = tmp_path / "broken.skyc"
    broken.write_bytes(b"not a zip")
    assert main(["rehearse", str(broken), "--fast"]) == 2
    err = capsys.readouterr().err
    assert "a .skyc must be a ZIP archive" in err
    assert "Traceback" not in err


BAD_OPTIONS = [
    (["rehearse", "shows/default.json", "--seed", "-1"], "seed out of range"),
    (["rehearse", "shows/default.json", "--animate", "x.avi"], "unknown animation format"),
    (["rehearse", "shows/default.json", "--plot", "p.txt"], "unknown plot format '.txt'"),
    (["rehearse", "shows/default.json", "--plot", "{tmp}"], "unknown plot format '(none)'"),
    (["rehearse", "shows/default.json", "--json", "/proc/no/such.json"], "cannot write the output"),
    (["sim", "--seed", "-1", "--duration", "0.1"], "seed out of range"),
    (["validate", "shows/default.json", "--battery", "-5"], "bad battery endurance"),
    (["validate", "shows/default.json", "--battery", "nan"], "bad battery endurance"),
    (["export", "shows/default.json", "--out", "{tmp}/csv", "--dt", "0"], "bad sample period"),
    (["export", "shows/default.json", "--out", "/proc/no/such"], "cannot write the output"),
    (["import", "shows/default.json", "--out", "/proc/no/such.json"], "cannot write the output"),
]


@pytest.mark.parametrize(("argv", "expected"), BAD_OPTIONS)
def test_bad_options_are_refused_before_any_work(
    argv: list[str], expected: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([a.replace("{tmp}", str(tmp_path)) for a in argv]) == 2
    err = capsys.readouterr().err
    assert expected in err
    assert "Traceback" not in err
    assert not (tmp_path / "csv").exists()


def test_seed_is_a_deprecated_name_of_the_paper_controller_and_plant(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "r.json"
    show = tmp_path / "s.json"
    show.write_text(json.dumps(hover_show(n=2)))
    argv = ["rehearse", str(show), "--controller", "seed", "--plant", "seed", "--quiet"]
    main([*argv, "--json", str(out)])
    err = capsys.readouterr().err
    assert out.exists(), err
    assert "note: --controller seed is deprecated, use --controller paper" in err
    assert "note: --plant seed is deprecated, use --plant paper" in err
    r = json.loads(out.read_text())
    assert (r["controller"], r["plant"]) == ("paper", "paper")
    main(["rehearse", str(show), "--controller", "paper", "--quiet", "--json", str(out)])
    assert "deprecated" not in capsys.readouterr().err
