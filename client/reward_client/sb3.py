"""Stable-Baselines3 ``VecEnvWrapper``: the focal reward of the *source* state, and the map.

The reward of a step is ``r_t = focal(s_t)`` (``delta``: ``focal(s_t) − focal(s_{t−1})`` within an
episode, 0 on its first step), where ``s_t`` is the observation the action was taken from.
(:class:`~reward_client.gym.VectorFocalRewardWrapper` rewards the *next* state instead.)

With ``add_map_to_obs`` (default, as in the Gymnasium wrappers) the observation becomes a Dict
with the confidence map of its frame under ``"confidence_map"`` (Box(0, 1, grid), float32) —
for ``MultiInputPolicy``; ``VecTransposeImage`` leaves the map alone (it is not an image) and
``VecFrameStack`` stacks it like any Box. The map of the returned observation is scored in
``step_wait`` (one request per step, plus one at ``reset``); that same answer is the next step's
source-state reward, and the terminal observation SB3 keeps in ``info`` gets its map too (PPO
bootstraps from it on truncation). Without the map, the request for the source frames overlaps
env stepping on a background thread and costs no wall time when env steps take longer.
"""

from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from ._config import FocalConfig
from ._focal import ClientLike, FocalScore
from ._wrapper import FocalParts, FocalWrapperMixin, with_map, with_map_space

__all__ = ["FocalConfig", "FocalRewardVecEnv"]

TERMINAL = "terminal_observation"


class FocalRewardVecEnv(VecEnvWrapper, FocalWrapperMixin):
    """Add ``coef · focal`` to an SB3 VecEnv's rewards (and the map to its observations).

    Arguments as :class:`~reward_client.gym.VectorFocalRewardWrapper`: a
    :class:`~reward_client.FocalConfig` and/or its fields as keywords, so the Gymnasium and SB3
    wrappers cannot drift apart in what they take or in what they ask of the service.

    Example::

        venv = FocalRewardVecEnv(DummyVecEnv(fns), client, FocalConfig(target="cow"))
        model = PPO("MultiInputPolicy", venv)
    """

    def __init__(
        self,
        venv: VecEnv,
        client: ClientLike,
        config: FocalConfig | None = None,
        **keywords: Any,
    ) -> None:
        self.config = FocalConfig.build(config, **keywords)
        self.focal = FocalParts(client, venv.num_envs, venv.observation_space, self.config)
        maps = self.config.add_map_to_obs
        space = with_map_space(venv.observation_space, self.focal.grid) if maps else None
        super().__init__(venv, observation_space=space)
        self.scorer = self.focal.scorer
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="reward")
        self._frames: list[np.ndarray] | None = None  # the source frames of the next step
        self._source: FocalScore | None = None  # their score, when already known (map mode)
        self._pending: Future[FocalScore] | None = None
        self._episode_start = np.ones(venv.num_envs, bool)
        self._step_started = 0.0

    def _score_all(self, frames: list[np.ndarray]) -> FocalScore:
        return self.scorer.score(frames, range(self.num_envs))

    def reset(self) -> Any:
        obs = self.venv.reset()
        self._frames = self.focal.frames.frames(obs, self.num_envs)
        self._episode_start[:] = True
        if not self.config.add_map_to_obs:
            return obs
        self._source = self._score_all(self._frames)
        return with_map(obs, self._source.maps)

    def step_async(self, actions: np.ndarray) -> None:
        if self._frames is None:
            raise RuntimeError("call reset() before step()")
        if not self.config.add_map_to_obs:
            self._pending = self._executor.submit(self._score_all, self._frames)
        self._step_started = time.perf_counter()
        self.venv.step_async(actions)

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        env_ms = (time.perf_counter() - self._step_started) * 1000.0
        if self._pending is not None:
            source, self._pending = self._pending.result(), None
        else:
            assert self._source is not None
            source = self._source
        state = self.focal.state
        state.start(source.rewards, source.missing, self._episode_start)  # no baseline: delta 0
        intrinsic = state.step(source.rewards, source.missing)
        self._episode_start = np.asarray(dones, bool).copy()
        self._frames = self.focal.frames.frames(obs, self.num_envs)  # after autoreset: 1st frames
        if self.config.add_map_to_obs:
            obs = self._with_maps(obs, infos)
        timed = self.focal.timed(source, env_ms)
        for i, info in enumerate(infos):
            info["focal_reward"] = float(source.rewards[i])
            info["intrinsic_reward"] = float(intrinsic[i])
            info["extrinsic_reward"] = float(rewards[i])
            info["reward_missing"] = source.missing
            info["reward_missing_s"] = source.missing_s
            info["synthetic"] = source.synthetic
            info.update(timed)
        extrinsic = self.config.extrinsic_coef * np.asarray(rewards, np.float32)
        total = extrinsic + self.config.coef * intrinsic
        return obs, total.astype(np.float32), dones, infos

    def _with_maps(self, obs: Any, infos: list[dict[str, Any]]) -> dict[str, Any]:
        """Score the returned observations (and kept terminal ones) in one request."""
        assert self._frames is not None
        frames, indices = list(self._frames), list(range(self.num_envs))
        terminal = [i for i, info in enumerate(infos) if TERMINAL in info]
        frames += [self.focal.frames.frame(infos[i][TERMINAL]) for i in terminal]
        indices += terminal
        score = self.scorer.score(frames, indices)
        count = self.num_envs
        self._source = FocalScore(
            score.rewards[:count],
            score.maps[:count],
            score.missing,
            score.missing_s,
            score.synthetic,
            score.timings_ms,
        )
        for k, i in enumerate(terminal):
            infos[i][TERMINAL] = with_map(infos[i][TERMINAL], score.maps[count + k])
        return with_map(obs, self._source.maps)

    def close(self) -> None:
        try:
            self._executor.shutdown(wait=True)
            super().close()
        finally:
            self.focal.close()
