"""``examples/rllib_focal_reward.py`` as a user runs it: its own ``ray.init()``, the tiny
synthetic model deployed on Serve, a few PPO iterations (RLlib's new API stack, one EnvRunner)
whose env steps are scored by handle. Needs the ``rllib`` extra (skipped without it)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("ray.rllib.algorithms.ppo", reason="the rllib extra is not installed")

from tests.conftest import copy_warm_cache
from tests.paths import REPO
from tests.servers import free_port

pytestmark = [pytest.mark.ray, pytest.mark.slow]


def test_rllib_example_trains_ppo_on_focal_rewards_from_the_deployment(
    tiny_warm_text: Path, tmp_path: Path
) -> None:
    """The reward came from the service: the deployment counted at least one handle call per
    env step sampled, and the EnvRunners' infos carried the focal part (logged by the
    example's callback); the summary says the weights are synthetic."""
    cache = copy_warm_cache(tiny_warm_text, tmp_path / "cache")  # the vocabulary, warm
    command = [
        sys.executable,
        str(REPO / "examples" / "rllib_focal_reward.py"),
        *("--iterations", "2", "--batch-size", "32", "--port", str(free_port())),
        *("--address", "local", "--num-cpus", "2", "--cache-dir", str(cache)),
    ]
    done = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=420)
    assert done.returncode == 0, (done.stdout[-2000:], done.stderr[-4000:])
    lines = [line for line in done.stdout.splitlines() if line.startswith('{"iterations"')]
    assert lines, (done.stdout[-2000:], done.stderr[-4000:])
    summary = json.loads(lines[-1])
    print(f"\nrllib example: {summary}")
    assert summary["iterations"] == 2
    assert summary["env_steps"] >= 2 * 32
    assert summary["handle_calls"] >= summary["env_steps"]
    assert math.isfinite(summary["focal_reward_mean"]) and summary["focal_reward_mean"] > 0
    assert summary["synthetic"] is True
