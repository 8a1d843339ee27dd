"""The RL-loop bench's in-process baseline (``bench/rl_loop.py``): its client must take every
option the product's focal wrapper sends, and give the wrapper the engine's own rewards, or the
bench's "over in-process" figure compares against something else (or, as once, crashes on the
wrapper's ``return_maps``)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from bench.rl_loop import FRAME_KEY, TARGET, InProcessClient, TimedClient, focal_env
from reward_client import FocalConfig

SHAPE = (160, 256, 3)


class ScreenEnv(gym.Env):
    """A Dict observation with the frame under ``FRAME_KEY``, as ViZDoom's gymnasium env has;
    each step shows a new seeded random frame."""

    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium's convention)

    def __init__(self) -> None:
        self.observation_space = spaces.Dict({FRAME_KEY: spaces.Box(0, 255, SHAPE, np.uint8)})
        self.action_space = spaces.Discrete(2)
        self.rng = np.random.default_rng(0)
        self.shown: list[np.ndarray] = []

    def _obs(self) -> dict[str, np.ndarray]:
        self.shown.append(self.rng.integers(0, 256, SHAPE, dtype=np.uint8))
        return {FRAME_KEY: self.shown[-1]}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        return self._obs(), {}

    def step(self, action: int):
        return self._obs(), 0.0, False, False, {}


def test_rl_loop_in_process_client_gives_the_wrapper_the_engines_focal_rewards(tiny_engine):
    env = ScreenEnv()
    timed = TimedClient(InProcessClient(tiny_engine))
    wrapped = focal_env(env, timed, num_envs=1, grid=tiny_engine.info.grid)
    wrapped.reset(seed=0)
    rewards = [wrapped.step(0)[1] for _ in range(3)]
    expected = tiny_engine.rewards(np.stack(env.shown[1:]), targets=[TARGET] * 3).rewards
    coef = FocalConfig(target=TARGET).coef  # the focal reward's weight (extrinsic is 0)
    np.testing.assert_allclose(rewards, coef * expected, rtol=1e-5, atol=1e-6)
    assert timed.waited_s > 0  # the wait for the reward was timed
