"""Stable-Baselines3 ``VecEnvWrapper`` that overlaps the reward request with env stepping.

``step_async`` sends the request for the frames the actions are taken *from* (the previous
observations) on a background thread, then lets the envs step; ``step_wait`` collects both. The
reward is therefore a function of the source state, ``r_t = focal(s_t)`` (``delta``:
``focal(s_t) − focal(s_{t−1})`` within an episode), and costs no wall time when env steps take
longer than the request. (:class:`~reward_client.gym.VectorFocalRewardWrapper` rewards the
*next* state instead and waits for the request.)
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from ._client import RewardClient
from ._focal import FocalScore, FocalScorer, extract_frame

__all__ = ["FocalRewardVecEnv"]


class FocalRewardVecEnv(VecEnvWrapper):
    """Add ``coef · focal`` to an SB3 VecEnv's rewards, one overlapped request per step."""

    def __init__(
        self,
        venv: VecEnv,
        client: RewardClient,
        *,
        instruction: Any = None,
        target: Any = None,
        coef: float = 5.0,
        extrinsic_coef: float = 1.0,
        delta: bool = False,
        frame_key: str | None = None,
        degrade: bool = False,
        **options: Any,
    ) -> None:
        super().__init__(venv)
        self.scorer = FocalScorer(
            client,
            venv.num_envs,
            instruction=instruction,
            target=target,
            options={**options, "return_maps": False},
            degrade=degrade,
        )
        self.coef, self.extrinsic_coef, self.delta, self.frame_key = (
            coef,
            extrinsic_coef,
            delta,
            frame_key,
        )
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="reward")
        self._frames: list[np.ndarray] | None = None
        self._pending: Future[FocalScore] | None = None
        self._previous = np.zeros(venv.num_envs, np.float32)
        self._episode_start = np.ones(venv.num_envs, bool)
        self._stale = False  # True after a degraded step: the delta baselines are unknown

    def _split(self, obs: Any) -> list[np.ndarray]:
        if isinstance(obs, dict):
            return [
                extract_frame({k: v[i] for k, v in obs.items()}, self.frame_key)
                for i in range(self.num_envs)
            ]
        return [extract_frame(obs[i], self.frame_key) for i in range(self.num_envs)]

    def reset(self) -> Any:
        obs = self.venv.reset()
        self._frames = self._split(obs)
        self._episode_start[:] = True
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        if self._frames is None:
            raise RuntimeError("call reset() before step()")
        frames = self._frames
        self._pending = self._executor.submit(self.scorer.score, frames, range(self.num_envs))
        self.venv.step_async(actions)

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        assert self._pending is not None
        score = self._pending.result()
        focal = score.rewards.astype(np.float32)
        intrinsic = focal - self._previous if self.delta else focal.copy()
        if self.delta:
            intrinsic[self._episode_start] = 0.0
        if score.missing or (self.delta and self._stale):
            intrinsic[:] = 0.0  # no answer, or no valid delta baseline since the outage
        self._stale = score.missing
        if not score.missing:
            self._previous = focal
        self._episode_start = np.asarray(dones, bool).copy()
        for i, info in enumerate(infos):
            info["focal_reward"] = float(focal[i])
            info["intrinsic_reward"] = float(intrinsic[i])
            info["extrinsic_reward"] = float(rewards[i])
            info["reward_missing"] = score.missing
        total = self.extrinsic_coef * np.asarray(rewards, np.float32) + self.coef * intrinsic
        self._frames = self._split(obs)  # after autoreset: the new episodes' first frames
        return obs, total.astype(np.float32), dones, infos

    def close(self) -> None:
        self._executor.shutdown(wait=True)
        super().close()
