"""The README's Gymnasium snippet runs as written against a real server, and its comments hold.

The snippet makes its vector env with ``gym.make_vec("MyMinecraftEnv-v0", ...)``: this test
registers that id as a small env of real frames with ``Dict`` observations holding ``"rgb"``, then
executes the README's lines unchanged (only the port differs).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from tests.conftest import read_frame
from tests.markdown import code_blocks
from tests.servers import ServerProcess

FRAMES = [f"cow_hunt/{n}.png" for n in range(100, 108)]


class FrameEnv(gym.Env):
    """Real MineDojo frames as ``{"rgb": frame}`` observations, extrinsic reward 1 per step."""

    def __init__(self) -> None:
        self.frames = [read_frame(name) for name in FRAMES]
        self.observation_space = spaces.Dict(
            {"rgb": spaces.Box(0, 255, self.frames[0].shape, np.uint8)}
        )
        self.action_space = spaces.Discrete(3)
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):  # type: ignore[override]
        super().reset(seed=seed)
        self.t = int(self.np_random.integers(len(self.frames)))
        return {"rgb": self.frames[self.t]}, {}

    def step(self, action: Any):  # type: ignore[override]
        self.t = (self.t + 1) % len(self.frames)
        return {"rgb": self.frames[self.t]}, 1.0, False, False, {}


def gym_snippet() -> str:
    return next(block for block in code_blocks("python") if "VectorFocalRewardWrapper(" in block)


@pytest.mark.slow  # a real server
def test_readme_gym_snippet_runs_and_its_comments_hold(tiny_engine, tiny_cache_dir: Path) -> None:
    snippet = gym_snippet()
    assert "gym.make_vec(" in snippet  # the snippet says where envs comes from
    reset_part, step_part = snippet.split("obs, reward, terminated", 1)
    step_part = "obs, reward, terminated" + step_part
    gym.register("MyMinecraftEnv-v0", entry_point=FrameEnv)
    try:
        with ServerProcess(tiny_cache_dir) as server:
            port = server.url.rsplit(":", 1)[1]
            namespace: dict[str, Any] = {}
            exec(reset_part.replace("127.0.0.1:8000", f"127.0.0.1:{port}"), namespace)
            assert namespace["obs"]["confidence_map"].shape == (4, 10, 16)
            assert namespace["info"] == {}  # "info is {} after a reset"
            exec(step_part, namespace)
            info, reward = namespace["info"], namespace["reward"]
            focal = np.asarray(info["focal_reward"])
            assert focal.shape == (4,) and np.asarray(info["extrinsic_reward"]).shape == (4,)
            assert np.allclose(reward, np.asarray(info["extrinsic_reward"]) + 5.0 * focal)
            namespace["envs"].close()
    finally:
        gym.registry.pop("MyMinecraftEnv-v0", None)
