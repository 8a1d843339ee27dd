"""A deterministic replay environment over real Minecraft frames, for the wrapper e2e tests."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

FRAME_SHAPE = (160, 256, 3)


class ReplayEnv(gym.Env[np.ndarray, np.int64]):
    """Replays ``frames`` in a loop: step ``k`` of episode ``e`` shows frame
    ``(offset + 3·e + k) mod len(frames)``; an episode lasts ``episode_length`` steps.

    Extrinsic reward: ``0.5 · action`` plus 1 on the last step. The episode ends with
    ``terminated`` (or ``truncated`` when ``terminate=False``). ``reset(seed=...)`` restarts the
    replay at episode 0, so seeded resets are reproducible; plain resets go on to the next
    episode.
    ``info["frame"]`` is the index of the frame shown.
    """

    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium's convention)

    def __init__(
        self,
        frames: Sequence[np.ndarray],
        episode_length: int,
        *,
        offset: int = 0,
        terminate: bool = True,
    ) -> None:
        assert frames and episode_length >= 1
        self.frames = list(frames)
        self.episode_length, self.offset, self.terminate = episode_length, offset, terminate
        self.observation_space = spaces.Box(0, 255, FRAME_SHAPE, np.uint8)
        self.action_space = spaces.Discrete(3)
        self._episode = -1
        self._t = 0

    def frame_index(self) -> int:
        return (self.offset + 3 * self._episode + self._t) % len(self.frames)

    def _obs(self) -> np.ndarray:
        return np.array(self.frames[self.frame_index()], dtype=np.uint8, copy=True)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._episode = 0 if seed is not None else self._episode + 1
        self._t = 0
        return self._obs(), {"frame": self.frame_index()}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        assert self._episode >= 0, "reset() first"
        self._t += 1
        done = self._t >= self.episode_length
        reward = 0.5 * int(action) + (1.0 if done else 0.0)
        terminated, truncated = done and self.terminate, done and not self.terminate
        return self._obs(), reward, terminated, truncated, {"frame": self.frame_index()}


def expected_extrinsic(action: int, done: bool) -> float:
    return 0.5 * int(action) + (1.0 if done else 0.0)
