"""``skyform agent --config FILE``: a TOML file equivalent to the flags, the flags win, and a
bad file is one line naming the key and the file (exit 2), never a traceback."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.agent import AgentConfig
from companion.cli import build
from skyform.cli import build_parser, main

# under a GCS: no show needed to build
BROKER = ["--mqtt", "mqtt://127.0.0.1:1883", "--insecure-fleet-link"]

FULL = """\
sysid = 7
fc = "tcp://127.0.0.1:5760"
api = "pymavlink"
autopilot = "ardupilot"
bind = "127.0.0.1:0"
rate = 25.0
gcs-lost = "land"
max_clock_offset = 0.3
ready-timeout = 90
set-limits = true
clock = "fc"
home-tolerance = 5
late-start = 1.5
controller = "dsc"
gains = "ideal"
"""


def _build(tmp_path: Path, text: str, *flags: str) -> AgentConfig:
    cfg_file = tmp_path / "agent.toml"
    cfg_file.write_text(text)
    cfg, _ = build(build_parser().parse_args(["agent", "--config", str(cfg_file), *flags]))
    return cfg


def test_the_file_sets_what_the_flags_set(tmp_path: Path) -> None:
    from_file = _build(tmp_path, FULL, *BROKER)
    flags = [
        "--sysid", "7", "--fc", "tcp://127.0.0.1:5760", "--api", "pymavlink",
        "--autopilot", "ardupilot", "--bind", "127.0.0.1:0", "--rate", "25", "--gcs-lost",
        "land", "--max-clock-offset", "0.3", "--ready-timeout", "90", "--set-limits",
        "--clock", "fc", "--home-tolerance", "5", "--late-start", "1.5",
        "--controller", "dsc", "--gains", "ideal", *BROKER,
    ]  # fmt: skip
    from_flags, _ = build(build_parser().parse_args(["agent", *flags]))
    assert from_file == from_flags
    defaults, _ = build(
        build_parser().parse_args(
            ["agent", "--sysid", "7", "--fc", "tcp://127.0.0.1:5760", *BROKER]
        )
    )
    assert defaults != from_file  # every key above changed something


def test_flags_override_the_file(tmp_path: Path) -> None:
    cfg = _build(tmp_path, FULL, "--sysid", "9", "--rate", "50", *BROKER)
    assert cfg.sysid == 9
    assert cfg.rate == 50.0
    assert cfg.autopilot_limits == "set"  # from the file


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ('sysid = 1\nfc = "udpout://127.0.0.1:9"\nspeed = 3\n', "unknown key 'speed'"),
        ('sysid = "one"\nfc = "udpout://127.0.0.1:9"\n', "bad value for 'sysid'"),
        ('sysid = 1\nfc = "udpout://127.0.0.1:9"\nset-limits = 1\n', "expected a boolean"),
        ('sysid = 1\nfc = "udpout://127.0.0.1:9"\napi = "dronekit"\n', "one of pymavlink, mavsdk"),
        ('sysid = 1\nfc = "udpout://127.0.0.1:9"\n[agent]\nrate = 5\n', "unknown key 'agent'"),
        ("sysid = = 1\n", "not valid TOML"),
        ('fc = "udpout://127.0.0.1:9"\n', "--sysid is required"),
    ],
)
def test_a_bad_file_is_one_clean_line(
    tmp_path: Path, text: str, expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg_file = tmp_path / "agent.toml"
    cfg_file.write_text(text)
    assert main(["agent", "--config", str(cfg_file), *BROKER]) == 2
    err = capsys.readouterr().err
    assert err.startswith("skyform agent: error:"), err
    assert err.count("\n") == 1, err
    assert expected in err, err
    assert str(cfg_file) in err, err
    assert "Traceback" not in err


def test_a_missing_file_and_a_missing_fc_are_clean(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["agent", "--config", str(tmp_path / "none.toml")]) == 2
    assert "cannot read the config file" in capsys.readouterr().err
    assert main(["agent", "--sysid", "1", *BROKER]) == 2
    err = capsys.readouterr().err
    assert "--fc is required" in err
    assert "Traceback" not in err
