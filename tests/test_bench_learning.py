"""The learning bench's ground-truth arm (``bench/learning.py``): the upper bound is only an upper
bound if its map sits where the object is and its reward is the service's focal reward.

The end-to-end smoke test (``--quick``) starts a real server, so it is marked slow.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv

from bench.learning import TASKS, LabelledDoom, TruthFocalVecEnv
from reward_service.labelled.episodes import patch_fractions
from tests.paths import REPO

GRID = (15, 20)  # 240×320 frames in 16-pixel patches


def square(top: int, left: int, size: int = 32) -> np.ndarray:
    mask = np.zeros((240, 320), bool)
    mask[top : top + size, left : left + size] = True
    return mask


class Scripted(gym.Env):
    """Returns the given ground-truth maps in turn (reward 1 per step, never done)."""

    def __init__(self, maps: list[np.ndarray]) -> None:
        self.maps, self.t = maps, 0
        self.observation_space = spaces.Dict(
            {
                "screen": spaces.Box(0, 255, (240, 320, 3), np.uint8),
                "truth": spaces.Box(0.0, 1.0, GRID, np.float32),
            }
        )
        self.action_space = spaces.Discrete(2)

    def _obs(self) -> dict[str, np.ndarray]:
        truth = self.maps[min(self.t, len(self.maps) - 1)]
        return {"screen": np.zeros((240, 320, 3), np.uint8), "truth": truth}

    def reset(self, *, seed=None, options=None):  # type: ignore[override]
        self.t = 0
        return self._obs(), {}

    def step(self, action):  # type: ignore[override]
        self.t += 1
        return self._obs(), 1.0, False, False, {}


def truth_env(maps: list[np.ndarray], coef: float = 5.0) -> TruthFocalVecEnv:
    venv = DummyVecEnv([lambda: Scripted(maps)])
    return TruthFocalVecEnv(
        venv, coef=coef, extrinsic_coef=1.0, kernel="gaussian", binarize=None, delta=False
    )


def test_truth_focal_rewards_a_centred_object_above_the_same_object_at_the_edge():
    centred = patch_fractions(square(104, 144), GRID)  # the middle 2×2 patches
    edge = patch_fractions(square(104, 0), GRID)  # the same square at the left edge
    env = truth_env([centred, edge])
    env.reset()
    _, first, *_ = env.step(np.array([0]))  # rewarded: the source state, the centred frame
    _, second, *_ = env.step(np.array([0]))
    assert first[0] > second[0] > 1.0  # extrinsic 1 + coef · focal, the centre well above


def test_truth_focal_is_the_services_gaussian_kernel_on_a_hand_made_map():
    """One patch fully on the object at (row 2, col 17): the reward is coef × K[2, 17] / 300 with
    K written out here: σ = (W/3, H/3) around the grid's centre (10, 7.5), patch centres at +0.5,
    over its largest value on the grid (the patches at row 7.5, columns 9.5 and 10.5)."""
    rows, cols = GRID
    hand = np.zeros(GRID, np.float32)
    hand[2, 17] = 1.0

    def gaussian(x: float, y: float) -> float:
        sx, sy = cols / 3, rows / 3
        return math.exp(-((x - 10) ** 2 / (2 * sx**2) + (y - 7.5) ** 2 / (2 * sy**2)))

    kernel = gaussian(17.5, 2.5) / gaussian(10.5, 7.5)
    env = truth_env([hand, hand], coef=5.0)
    env.reset()
    _, reward, *_ = env.step(np.array([0]))
    assert (reward[0] - 1.0) / 5.0 == pytest.approx(kernel / (rows * cols), rel=1e-4)


def test_labelled_doom_puts_the_cacodemon_where_vizdoom_says_it_is():
    """The ground-truth map of a real Basic frame covers the Cacodemon's bounding box (from
    ViZDoom's own ``state.labels``) and nothing else: a flipped or shifted mask fails."""
    env = LabelledDoom(TASKS["basic"], GRID)
    try:
        obs, _ = env.reset(seed=3)
        (label,) = [x for x in env.unwrapped.state.labels if x.object_name == "Cacodemon"]
    finally:
        env.close()
    box = np.zeros((240, 320), bool)
    box[label.y : label.y + label.height, label.x : label.x + label.width] = True
    within = patch_fractions(box, GRID)  # the most of each patch the monster can cover
    assert obs["truth"].sum() > 0.5  # a 26×32 monster covers a few patches' worth
    assert np.all(obs["truth"] <= within + 1e-6)


@pytest.mark.slow
def test_bench_learning_quick_runs_every_arm_end_to_end(tmp_path: Path):
    """``python -m bench.learning --quick``: a real server, the three arms, one PPO update each;
    every step of the model arm was rewarded by the service, no other arm's."""
    out = tmp_path / "learning.json"
    done = subprocess.run(
        [sys.executable, "-m", "bench.learning", "--quick", "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    report = json.loads(out.read_text())
    assert out.with_suffix(".png").stat().st_size > 0
    runs = {run["arm"]: run for run in report["runs"]}
    assert sorted(runs) == ["extrinsic", "model", "truth"]
    assert all(run["steps"] >= 16 and run["steps_per_s"] > 0 for run in runs.values())
    assert runs["model"]["served_steps"] == runs["model"]["steps"]
    assert runs["extrinsic"]["served_steps"] == runs["truth"]["served_steps"] == 0
    assert runs["extrinsic"]["intrinsic_nonzero"] == 0.0
    assert report["model"]["synthetic"] is True
