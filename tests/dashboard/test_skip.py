"""Without Chromium the browser tests skip, both in a run of this folder and of one file
(a module-level ``pytest.skip`` in the conftest was a collection error in both)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.timing import slow

pytestmark = pytest.mark.timeout(120)

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]


@pytest.mark.parametrize("target", ["folder", "file"])
def test_browser_tests_skip_without_chromium(tmp_path: Path, target: str) -> None:
    args = (
        [str(HERE), f"--ignore={Path(__file__)}"]
        if target == "folder"
        else [str(HERE / "test_live_led.py")]
    )
    env = {**os.environ, "SKYFORM_CHROMIUM": str(tmp_path / "no-chromium")}
    cmd = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q", *args]
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=slow(100))
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-3000:]
    summary = out.strip().splitlines()[-1]
    # skipped, not errors (tests that need no browser, such as a REST route's, still pass)
    assert re.fullmatch(r"(\d+ passed, )?\d+ skipped in [\d.]+s", summary), out[-3000:]
    assert "no-chromium absent (apt-get install chromium chromium-driver)" in out
