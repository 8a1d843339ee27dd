"""What the Gymnasium and Stable-Baselines3 focal wrappers share besides the reward logic:
building their parts from one :class:`~._config.FocalConfig`, tasks, the map space, timings,
closing.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from ._client import RewardClient
from ._config import FocalConfig
from ._focal import (
    MAP_KEY,
    ClientLike,
    FocalScore,
    FocalScorer,
    IntrinsicReward,
    model_grid,
    own_client,
)
from ._tasks import TaskList

TASK_KEYS = ("instruction", "target")


def with_map_space(space: spaces.Space, grid: tuple[int, int]) -> spaces.Dict:
    """The observation space plus a ``confidence_map`` Box(0, 1, grid)."""
    map_space = spaces.Box(0.0, 1.0, grid, np.float32)
    if isinstance(space, spaces.Dict):
        return spaces.Dict({**space.spaces, MAP_KEY: map_space})
    return spaces.Dict({"observation": space, MAP_KEY: map_space})


def with_map(obs: Any, maps: np.ndarray) -> dict[str, Any]:
    if isinstance(obs, Mapping):
        return {**obs, MAP_KEY: maps}
    return {"observation": obs, MAP_KEY: maps}


class FocalParts:
    """The pieces of one focal wrapper, built (and checked) from its :class:`FocalConfig`.

    Everything that can be wrong — the frame layout against the observation space, the tasks,
    the grid — fails here, at construction.
    """

    def __init__(
        self,
        client: ClientLike,
        num_envs: int,
        observation_space: spaces.Space,
        config: FocalConfig,
    ) -> None:
        self.config = config
        self.frames = config.frame_format()
        self.frames.check_space(observation_space)
        self.client, self.client_config = own_client(client)
        self.close_client = config.close_client or not isinstance(client, RewardClient)  # ours
        try:
            self.grid: tuple[int, int] = config.grid or model_grid(self.client)
            tasks = TaskList(
                self.client, num_envs, instruction=config.instruction, target=config.target
            )
        except BaseException:
            self.close()
            raise
        self.scorer = FocalScorer(
            self.client,
            tasks,
            self.grid,
            options=config.request_options(),
            degrade=config.degrade,
            breaker_cooldown_s=config.breaker_cooldown_s,
        )
        self.state = IntrinsicReward(num_envs, config.delta)

    def take_task_options(
        self, options: dict[str, Any] | None, env_indices: Sequence[int] | None = None
    ) -> dict[str, Any] | None:
        """Apply ``reset(options={"target": ...} | {"instruction": ...})`` and return the rest."""
        if not options or not any(key in options for key in TASK_KEYS):
            return options
        rest = {k: v for k, v in options.items() if k not in TASK_KEYS}
        task = {k: options.get(k) for k in TASK_KEYS}
        self.scorer.tasks.set_all(**task, env_indices=env_indices)
        return rest or None

    def timed(self, score: FocalScore, env_step_ms: float) -> dict[str, Any]:
        """Record the env's step time; this step's timings for ``info`` when asked."""
        self.scorer.timings.add({"env_step": env_step_ms})
        if not self.config.timings_in_info:
            return {}
        return {"timings_ms": {"env_step": env_step_ms, **score.timings_ms}}

    def close(self) -> None:
        if self.close_client:
            self.client.close()


class FocalWrapperMixin:
    """``set_task`` and ``timings`` for every focal wrapper (they hold their parts in ``focal``)."""

    focal: FocalParts

    def set_task(
        self, env_index: int = 0, *, instruction: str | None = None, target: str | None = None
    ) -> None:
        """Change sub-env ``env_index``'s task from its next reward on (checked now: an
        instruction naming no object raises :class:`~reward_client.NotObjectCentricError`).
        Delta baselines are kept: call it between episodes, or expect one step's change to
        mix two targets.
        """
        self.focal.scorer.tasks.set(env_index, instruction=instruction, target=target)

    def timings(self) -> dict[str, dict[str, float]]:
        """Rolling per-step timings (ms): ``env_step``, ``request`` (client round trip) and the
        server's own ``server_*`` stages; each ``{"count", "mean", "p50", "p95", "max"}``."""
        return self.focal.scorer.timings.summary()
