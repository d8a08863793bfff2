"""``skyform rehearse``'s --wire options where the fast rehearsal runs, and ``--json -``
(the real CLI in-process; the stack itself replaced where a test would start it)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from skyform.cli import main
from tests.sim.fullstack.test_fault_effects import _collect
from tests.support.shows import SHORT_5, short_show

SHOW = SHORT_5

WIRE_ONLY = [
    ["--mqtt", "foo"],
    ["--api", "mavsdk"],
    ["--loss", "0.2"],
    ["--kill-agent", "2@5"],
    ["--restart-gcs", "5"],
    ["--clock-offset", "2=30"],
    ["--speedup", "7"],
    ["--workers", "3"],
    ["--log-dir", "logs"],
    ["--lead", "6"],
    ["--force-wire"],
]


def _no_stack(monkeypatch: pytest.MonkeyPatch) -> None:
    import sim.fullstack.orchestrator as orch
    import sim.rehearsal.cli as fast_cli

    def no_run(*_: Any, **__: Any) -> None:
        raise AssertionError("a rehearsal was started")

    monkeypatch.setattr(orch, "run_wire", no_run)
    monkeypatch.setattr(fast_cli, "rehearse", no_run)


@pytest.mark.parametrize("extra", WIRE_ONLY, ids=lambda a: a[0])
@pytest.mark.parametrize("mode", [[], ["--fast"], ["--wire", "--fast"]], ids=str)
def test_a_wire_option_where_the_fast_rehearsal_runs_is_refused(
    extra: list[str], mode: list[str], capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    """``rehearse s5.json --loss 5 --kill-agent 99@500 …`` ran a fast rehearsal, exit 0,
    every fault dropped without a word."""
    _no_stack(monkeypatch)
    assert main(["rehearse", str(SHOW), *mode, *extra]) == 2
    err = capsys.readouterr().err.strip()
    flag = extra[0]
    why = "--fast runs the fast rehearsal" if "--fast" in mode else "add --wire to fly it"
    assert err == f"skyform rehearse: error: {flag} is a --wire option at {flag} ({why})"


def test_a_show_too_large_for_wire_refuses_the_faults_it_would_drop(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """41 drones with --wire gives way to the fast rehearsal: with a fault asked for that
    ran, exit 0, and the fault never happened."""
    _no_stack(monkeypatch)
    big = tmp_path / "big.json"
    big.write_text(short_show(8.0, drones=41))
    assert main(["rehearse", str(big), "--wire", "--kill-agent", "2@5"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("skyform rehearse: error: --kill-agent is a --wire option at ")
    assert "41 drones is beyond the 40" in err
    assert "add --force-wire, or drop it" in err
    assert "running the fast rehearsal instead" not in err  # refused, not run


@pytest.mark.parametrize("extra", [["--spread", "0"], ["--no-downwash"]], ids=lambda a: a[0])
def test_fast_only_disturbances_are_refused_with_wire(
    extra: list[str], capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """They were ignored, and the report said downwash off, spread 0 regardless."""
    _no_stack(monkeypatch)
    assert main(["rehearse", str(SHOW), "--wire", *extra]) == 2
    err = capsys.readouterr().err
    assert f"skyform rehearse: error: {extra[0]} is a fast-rehearsal option at {extra[0]}" in err
    assert "add --fast" in err


@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        (
            ["--kill-agent", "2@5", "--kill-agent", "2@8"],
            "duplicate fault at --kill-agent 2@8 (agent 2 is already killed at 5 s; "
            "one --kill-agent per sysid)",
        ),
        (
            ["--clock-offset", "3=20", "--clock-offset", "3=-40"],
            "duplicate fault at --clock-offset 3=-40 (agent 3 already runs 20 ms off; "
            "one --clock-offset per sysid)",
        ),
    ],
    ids=["kill", "clock"],
)
def test_a_second_fault_for_one_sysid_is_refused(
    extra: list[str], expected: str, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    """Two kills of agent 2 counted two vehicles killed (the restart check waited for
    n − 2); of two offsets only the last flew."""
    _no_stack(monkeypatch)
    assert main(["rehearse", str(SHOW), "--wire", *extra]) == 2
    assert capsys.readouterr().err.strip() == f"skyform rehearse: error: {expected}"


def test_run_wire_refuses_a_second_fault_for_one_sysid_too() -> None:
    import asyncio

    from shared.errors import ConfigError
    from shared.show.files import load_show
    from sim.fullstack import WireConfig, run_wire
    from sim.fullstack.faults import Kill

    cfg = WireConfig(kills=(Kill(2, 5.0), Kill(2, 8.0)))
    with pytest.raises(ConfigError, match="duplicate fault"):
        asyncio.run(run_wire(load_show(SHOW), SHOW.read_bytes(), cfg))


def test_json_to_stdout_is_json_alone_fast(capsys: pytest.CaptureFixture[str]) -> None:
    """The text report went to stdout as well: ``--json -`` was not valid JSON."""
    assert main(["rehearse", str(SHOW), "--json", "-"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["drones"] == 5
    assert "Skyform rehearsal —" in err


def test_json_to_stdout_is_json_alone_wire(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import sim.fullstack.orchestrator as orch
    from sim.fullstack import FullStackReport

    async def flown(*_: Any, **__: Any) -> FullStackReport:
        # a recorded track of the show, scored (its JSON has no fast comparison)
        return FullStackReport(**{"fast_comparison": None, **_collect(tmp_path)})

    monkeypatch.setattr(orch, "run_wire", flown)
    assert main(["rehearse", str(SHOW), "--wire", "--json", "-"]) == 0
    out, err = capsys.readouterr()
    r = json.loads(out)
    assert r["mode"] == "wire"
    assert r["verdict"]["pass"] is True
    assert "Skyform rehearsal (--wire)" in err


def test_a_malformed_option_is_a_config_error_before_anything_starts() -> None:
    """Options are checked before a process is spawned; what the running stack refuses (the
    GCS, the agents) is a Refusal."""
    import asyncio

    from shared.errors import ConfigError, Refusal
    from shared.show.files import load_show
    from sim.fullstack import WireConfig, WireError, run_wire

    show = load_show(SHOW)
    for cfg in (WireConfig(api="x"), WireConfig(loss=1.0), WireConfig(speedup=2.0)):
        with pytest.raises(ConfigError):
            asyncio.run(run_wire(show, b"", cfg))
    assert issubclass(WireError, Refusal)


def test_full_stack_is_another_spelling_of_wire() -> None:
    from skyform.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(["rehearse", "s.json", "--full-stack"]).wire is True
    assert parser.parse_args(["rehearse", "s.json", "--wire"]).wire is True
    assert parser.parse_args(["rehearse", "s.json"]).wire is False
