"""``examples/`` scripts run, as a user would run them, against the session's real server."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from tests.conftest import FRAMES_DIR
from tests.paths import REPO

pytestmark = pytest.mark.slow

SCRIPT = REPO / "examples" / "train_loop.py"


@pytest.mark.parametrize("frames", [True, False], ids=["replay", "random"])
def test_train_loop_example_runs_and_reports_mean_focal_reward(server_url, frames):
    command = [sys.executable, str(SCRIPT), "--url", server_url, "--steps", "12", "--envs", "3"]
    if frames:
        command += ["--frames-dir", str(FRAMES_DIR), "--delta"]
    else:
        command += ["--instruction", "hunt a cow"]
    done = subprocess.run(
        command, cwd=REPO, capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "SYNTHETIC" in done.stdout
    assert "requests: 13 " in done.stdout  # reset + one per vector step
    match = re.search(r"mean focal reward: (-?\d+\.\d+) over 36 sub-env steps", done.stdout)
    assert match, done.stdout
    assert float(match.group(1)) > 0.0


def test_train_loop_example_fails_cleanly_without_server():
    from .conftest import free_port

    url = f"http://127.0.0.1:{free_port()}"
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--url", url, "--steps", "2", "--envs", "1"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 1, done.stdout + done.stderr
    assert "error: UnavailableError (unreachable)" in done.stderr
    assert "Traceback" not in done.stderr
