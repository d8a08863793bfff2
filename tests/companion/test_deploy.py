"""The files a companion computer is set up from (``deploy/``) work with the agent's CLI:
the systemd unit's command line and the example config build an agent, and the unit
restarts it, logs to the journal and to ``--log-dir``."""

from __future__ import annotations

import configparser
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest

from companion.cli import build
from companion.ground_link import StandaloneLink
from gcs.provision import write_fleet
from skyform.cli import build_parser

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
UNIT = DEPLOY / "skyform-agent.service"
EXAMPLE = DEPLOY / "agent.toml.example"


def _unit() -> configparser.ConfigParser:
    cp = configparser.ConfigParser(interpolation=None, strict=False)
    cp.optionxform = str  # type: ignore[assignment,method-assign]
    cp.read_string(UNIT.read_text())
    return cp


def test_the_units_command_runs_the_example_config(tmp_path: Path) -> None:
    svc = _unit()["Service"]
    argv = shlex.split(svc["ExecStart"])
    assert Path(argv[0]).name == "skyform"
    assert argv[1] == "agent"
    cfg_at = argv.index("--config") + 1
    log_at = argv.index("--log-dir") + 1
    assert Path(argv[log_at]).name == svc["LogsDirectory"]  # systemd creates it, owned
    argv[cfg_at] = str(EXAMPLE)
    argv[log_at] = str(tmp_path / "logs")
    write_fleet(1, tmp_path / "fleet")  # the example's /etc/skyform/vehicle-1.json, here
    argv += ["--credentials", str(tmp_path / "fleet" / "vehicle-1.json")]
    cfg, link = build(build_parser().parse_args(argv[1:]))
    assert cfg.sysid == 1
    assert cfg.fc.scheme == "serial"
    assert cfg.log_dir == tmp_path / "logs"
    assert not isinstance(link, StandaloneLink)  # under the GCS: the example's broker


def test_the_unit_restarts_it_and_logs_to_the_journal() -> None:
    svc = _unit()["Service"]
    assert svc["Restart"] == "on-failure"
    assert svc["RestartPreventExitStatus"] == "2"  # bad options: a restart cannot help
    assert "143" in svc["SuccessExitStatus"].split()  # SIGTERM: landed, logs flushed
    assert svc["StandardError"] == "journal"
    assert "dialout" in svc["SupplementaryGroups"]


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze here")
def test_systemd_reads_the_unit() -> None:
    """systemd's own check finds nothing wrong but the absent executable (not installed here)."""
    out = subprocess.run(
        ["systemd-analyze", "verify", str(UNIT)],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    lines = [ln for ln in (out.stdout + out.stderr).splitlines() if ln.strip()]
    assert all("is not executable" in ln for ln in lines), lines
