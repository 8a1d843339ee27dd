"""``examples/vizdoom_focal_reward.py``: a real first-person env (ViZDoom, headless) through the
Gymnasium wrapper against a real server on the OpenCLIP backend (a tiny open_clip arch, synthetic
weights) at the env's 240×320 screen, so the maps are 15×20 (issue 17's example)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from reward_service.backends.openclip import TINY_ARCH
from reward_service.testing import ServerProcess
from tests.paths import REPO

pytestmark = pytest.mark.slow

SCRIPT = REPO / "examples" / "vizdoom_focal_reward.py"
READY_TIMEOUT_S = 300.0  # on a loaded 2-core CI machine the cold warm-up alone can pass 90 s


def test_vizdoom_example_runs_with_the_openclip_backend(tmp_path: Path) -> None:
    args = ("--backend", f"openclip:{TINY_ARCH}", "--input-size", "240x320")
    server = ServerProcess(tmp_path, args=args, preset="attn")
    server.start(timeout_s=READY_TIMEOUT_S)  # a cold start: the vocabulary's 80-prompt ensembles
    try:
        command = [sys.executable, str(SCRIPT), "--url", server.url, "--steps", "6"]
        done = subprocess.run(
            command, cwd=tmp_path, capture_output=True, text=True, timeout=300, check=False
        )
    finally:
        server.stop()
    assert done.returncode == 0, done.stdout + done.stderr
    assert "SYNTHETIC" in done.stdout
    assert f"model: openclip:{TINY_ARCH}, screen 240x320" in done.stdout
    # the grid comes from /v1/model, for the maps and the observation space alike
    assert "target map: 15x20 per step (observation space 15x20), from 'shoot the monster'" in (
        done.stdout
    )
    match = re.search(r"mean focal reward: (-?\d+\.\d+) over 6 steps", done.stdout)
    assert match, done.stdout
    assert 0.0 < float(match.group(1)) < 1.0
