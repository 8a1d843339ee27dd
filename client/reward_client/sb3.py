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

from ._focal import ClientLike, FocalScore
from ._frames import FrameFormat
from ._wrapper import FocalParts, FocalWrapperMixin, with_map, with_map_space

__all__ = ["FocalRewardVecEnv"]

TERMINAL = "terminal_observation"


class FocalRewardVecEnv(VecEnvWrapper, FocalWrapperMixin):
    """Add ``coef · focal`` to an SB3 VecEnv's rewards (and the map to its observations).

    Arguments as :class:`~reward_client.gym.VectorFocalRewardWrapper`.

    Example:
        >>> venv = FocalRewardVecEnv(DummyVecEnv(fns), client, target="cow")  # doctest: +SKIP
        >>> model = PPO("MultiInputPolicy", venv)                              # doctest: +SKIP
    """

    def __init__(
        self,
        venv: VecEnv,
        client: ClientLike,
        *,
        instruction: Any = None,
        target: Any = None,
        coef: float = 5.0,
        extrinsic_coef: float = 1.0,
        delta: bool = False,
        add_map_to_obs: bool = True,
        frame_key: str | None = None,
        float_frames: bool = False,
        grayscale: bool = False,
        stacked: bool = False,
        degrade: bool = False,
        breaker_cooldown_s: float = 5.0,
        grid: tuple[int, int] | None = None,
        timings_in_info: bool = False,
        close_client: bool = True,
        **options: Any,
    ) -> None:
        self.focal = FocalParts(
            client,
            venv.num_envs,
            venv.observation_space,
            instruction=instruction,
            target=target,
            delta=delta,
            frame_format=FrameFormat(frame_key, float_frames, grayscale, stacked),
            grid=grid,
            options={**options, "return_maps": add_map_to_obs},
            degrade=degrade,
            breaker_cooldown_s=breaker_cooldown_s,
            close_client=close_client,
        )
        space = with_map_space(venv.observation_space, self.focal.grid) if add_map_to_obs else None
        super().__init__(venv, observation_space=space)
        self.scorer = self.focal.scorer
        self.coef, self.extrinsic_coef = coef, extrinsic_coef
        self.add_map_to_obs, self.timings_in_info = add_map_to_obs, timings_in_info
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
        if not self.add_map_to_obs:
            return obs
        self._source = self._score_all(self._frames)
        return with_map(obs, self._source.maps)

    def step_async(self, actions: np.ndarray) -> None:
        if self._frames is None:
            raise RuntimeError("call reset() before step()")
        if not self.add_map_to_obs:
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
        if self.add_map_to_obs:
            obs = self._with_maps(obs, infos)
        timed = self.focal.timed(source, env_ms, self.timings_in_info)
        for i, info in enumerate(infos):
            info["focal_reward"] = float(source.rewards[i])
            info["intrinsic_reward"] = float(intrinsic[i])
            info["extrinsic_reward"] = float(rewards[i])
            info["reward_missing"] = source.missing
            info["reward_missing_s"] = source.missing_s
            info["synthetic"] = source.synthetic
            info.update(timed)
        total = self.extrinsic_coef * np.asarray(rewards, np.float32) + self.coef * intrinsic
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
