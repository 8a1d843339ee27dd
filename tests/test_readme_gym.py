"""The README's Gymnasium and Stable-Baselines3 snippets run as pasted against a real server.

Both use a real first-person env from the ``vizdoom`` extra (``VizdoomBasic-v1``: Dict
observations with a 240×320 ``"screen"``; headless) and only their port is changed. The server is
the quickstart's tiny MineCLIP twin, whose grid (10×16) the snippet's comment names.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.paths import REPO
from tests.servers import ServerProcess

README = (REPO / "README.md").read_text()

pytest.importorskip("vizdoom", reason="the vizdoom extra (CI installs it)")


def python_block(marker: str) -> str:
    blocks = re.findall(r"```python\n(.*?)```", README, flags=re.S)
    (block,) = [block for block in blocks if marker in block]
    return block


@pytest.mark.slow  # a real server
def test_readme_gym_snippet_runs_and_its_comments_hold(tiny_engine, tiny_cache_dir: Path) -> None:
    snippet = python_block("VectorFocalRewardWrapper(")
    reset_part, step_part = snippet.split("obs, reward, terminated", 1)
    step_part = "obs, reward, terminated" + step_part
    with ServerProcess(tiny_cache_dir) as server:
        port = server.url.rsplit(":", 1)[1]
        namespace: dict[str, Any] = {}
        exec(reset_part.replace("127.0.0.1:8000", f"127.0.0.1:{port}"), namespace)
        assert namespace["obs"]["confidence_map"].shape == (2, 10, 16)  # the comment's shape
        assert namespace["obs"]["screen"].shape == (2, 240, 320, 3)  # a real ViZDoom frame
        exec(step_part, namespace)
    info, reward = namespace["info"], namespace["reward"]
    focal = np.asarray(info["focal_reward"])
    assert focal.shape == (2,) and np.asarray(info["extrinsic_reward"]).shape == (2,)
    assert (focal > 0).all()  # scored by the server, not degraded zeros
    assert np.allclose(reward, np.asarray(info["extrinsic_reward"]) + 5.0 * focal)


@pytest.mark.slow  # a real server, and PPO
def test_readme_sb3_ppo_snippet_trains_on_vizdoom(tiny_engine, tiny_cache_dir: Path) -> None:
    snippet = python_block("FocalRewardVecEnv(")
    assert "degrade=True" in snippet
    with ServerProcess(tiny_cache_dir) as server:
        port = server.url.rsplit(":", 1)[1]
        namespace: dict[str, Any] = {}
        exec(snippet.replace("127.0.0.1:8000", f"127.0.0.1:{port}"), namespace)
    model, venv = namespace["model"], namespace["venv"]
    assert model.num_timesteps == 64  # PPO ran its steps through the wrapper
    assert venv.observation_space["confidence_map"].shape == (10, 16)
    assert venv.scorer.missing_steps == 0  # every step was answered, none degraded
