"""``examples/vizdoom_focal_reward.py``: a real first-person env (ViZDoom, headless) through the
Gymnasium wrapper against a real server on the OpenCLIP backend (a tiny open_clip arch, synthetic
weights) at the env's 240×320 screen, so the maps are 15×20 (issue 17's example)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from reward_service.backends.openclip import TINY_ARCH
from reward_service.testing import ServerProcess

from .conftest import REPO_ROOT

SCRIPT = REPO_ROOT / "examples" / "vizdoom_focal_reward.py"


def test_vizdoom_example_runs_with_the_openclip_backend(tmp_path: Path) -> None:
    args = ("--backend", f"openclip:{TINY_ARCH}", "--input-size", "240x320")
    with ServerProcess(tmp_path, args=args, preset="attn") as server:
        command = [sys.executable, str(SCRIPT), "--url", server.url, "--steps", "6"]
        done = subprocess.run(
            command, cwd=tmp_path, capture_output=True, text=True, timeout=300, check=False
        )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "SYNTHETIC" in done.stdout
    assert f"model: openclip:{TINY_ARCH}, screen 240x320" in done.stdout
    assert "target map: 15x20 per step, target from 'shoot the monster'" in done.stdout
    match = re.search(r"mean focal reward: (-?\d+\.\d+) over 6 steps", done.stdout)
    assert match, done.stdout
    assert 0.0 < float(match.group(1)) < 1.0
