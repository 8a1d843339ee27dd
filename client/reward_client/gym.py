"""Gymnasium wrappers: add COPL's focal reward (and its confidence map) to any FPV environment.

``reward = extrinsic_coef · env_reward + coef · focal`` where ``focal`` is the service's reward of
the frame *after* the step (or its change since the previous step with ``delta=True``). With
``add_map_to_obs`` the confidence map (the server's patch grid, 10×16 for MineCLIP, read from
``/v1/model``) joins the observation under ``"confidence_map"``, as COPL's policy consumes it. The
raw parts go to ``info``: ``focal_reward``, ``intrinsic_reward``, ``extrinsic_reward``,
``reward_missing`` and ``reward_missing_s`` (degraded mode), ``synthetic`` (untrained weights
answered), and ``timings_ms`` with ``timings_in_info=True``.

Autoreset (vector envs): in ``NEXT_STEP`` mode (Gymnasium's default) the step after a terminal one
only resets — it gets no intrinsic reward and starts a new delta baseline; in ``SAME_STEP`` mode the
terminal step's reward comes from ``info["final_obs"]`` (the true last frame), never from the reset
frame, while the returned observation's map is the reset frame's. Either way: one HTTP request per
vector step for all sub-envs. ``DISABLED`` mode: ``reset(options={"reset_mask": ...})``.

Every focal wrapper takes its settings as one :class:`~reward_client.FocalConfig` or as the
same names in keywords (which build one); the maps are asked of the service only with
``add_map_to_obs``.

Example (five lines in an existing loop)::

    from reward_client import RewardClient
    from reward_client.gym import VectorFocalRewardWrapper
    client = RewardClient("http://127.0.0.1:8000")
    envs = VectorFocalRewardWrapper(envs, client, instruction="hunt a cow", frame_key="rgb")
    obs, info = envs.reset()   # obs["confidence_map"]: [num_envs, rows, columns] of the grid
"""

from __future__ import annotations

import dataclasses
import time
from collections import deque
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper
from gymnasium.vector.utils import batch_space

from ._client import RewardClient
from ._config import FocalConfig
from ._focal import ClientLike
from ._frames import FrameFormat
from ._wrapper import FocalParts, FocalWrapperMixin, with_map, with_map_space

__all__ = [
    "FocalConfig",
    "FocalRewardWrapper",
    "MineCLIPRewardWrapper",
    "VectorFocalRewardWrapper",
]

SUPPORTED_AUTORESET = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED)


class FocalRewardWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs, FocalWrapperMixin):
    """Single-env wrapper (one request per step).

    Args:
        env: the environment; frames are ``obs`` or ``obs[frame_key]``, uint8 RGB.
        client: a :class:`~reward_client.RewardClient`, a base URL, or a client configuration
            (``RewardClient.config()``, which is what the wrapper's spec records so Gymnasium
            can re-create it).
        config: what to reward and how, a :class:`~reward_client.FocalConfig` (its fields are
            documented there). One frozen value, because the three focal wrappers take the same
            settings: each used to repeat them as its own keywords, and the copies drifted.
        **keywords: any :class:`~reward_client.FocalConfig` field or reward option
            (``target="cow"``, ``kernel="linear"``), overriding ``config``'s. Shortcuts, kept so
            that existing calls work unchanged: they build the config through
            :meth:`FocalConfig.build <reward_client.FocalConfig.build>`, the same checks.

    Example (both lines build the same wrapper)::

        env = FocalRewardWrapper(env, client, FocalConfig(target="cow", delta=True))
        env = FocalRewardWrapper(env, client, target="cow", delta=True)
    """

    def __init__(
        self,
        env: gym.Env,
        client: ClientLike,
        config: FocalConfig | None = None,
        **keywords: Any,
    ) -> None:
        self.config = FocalConfig.build(config, **keywords)
        self.focal = FocalParts(client, 1, env.observation_space, self.config)
        # The client's configuration, not the client (sockets cannot be deep-copied); the grid
        # read now, so the copy is built without asking /v1/model.
        gym.utils.RecordConstructorArgs.__init__(
            self,
            client=self.focal.client_config,
            config=dataclasses.replace(self.config, grid=self.focal.grid),
        )
        gym.Wrapper.__init__(self, env)
        self.scorer = self.focal.scorer
        if self.config.add_map_to_obs:
            self.observation_space = with_map_space(env.observation_space, self.focal.grid)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        options = self.focal.take_task_options(options)
        obs, info = self.env.reset(seed=seed, options=options)
        score = self.scorer.score([self.focal.frames.frame(obs)], [0], step=False)
        self.focal.state.start(score.rewards, score.missing)
        return (with_map(obs, score.maps[0]) if self.config.add_map_to_obs else obs), info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        started = time.perf_counter()
        obs, reward, terminated, truncated, info = self.env.step(action)
        env_ms = (time.perf_counter() - started) * 1000.0
        score = self.scorer.score([self.focal.frames.frame(obs)], [0])
        intrinsic = float(self.focal.state.step(score.rewards, score.missing)[0])
        info = {
            **info,
            "focal_reward": float(score.rewards[0]),
            "intrinsic_reward": intrinsic,
            "extrinsic_reward": float(reward),
            "reward_missing": score.missing,
            "reward_missing_s": score.missing_s,
            "synthetic": score.synthetic,
            **self.focal.timed(score, env_ms),
        }
        total = self.config.extrinsic_coef * float(reward) + self.config.coef * intrinsic
        obs = with_map(obs, score.maps[0]) if self.config.add_map_to_obs else obs
        return obs, total, terminated, truncated, info

    def close(self) -> None:
        try:
            super().close()
        finally:
            self.focal.close()


class VectorFocalRewardWrapper(VectorWrapper, FocalWrapperMixin):
    """Vector-env wrapper: ONE request per step for all sub-envs, each with its own task.

    Same arguments as :class:`FocalRewardWrapper` (a :class:`~reward_client.FocalConfig`
    and/or its keywords); ``instruction``/``target`` may be one string for all sub-envs or a
    sequence with one per sub-env (multi-task training), and ``reset(options={"target": ...})``
    sets the task of the sub-envs it resets (one string, or one per sub-env). All three
    autoreset modes are supported; with ``DISABLED``, ``reset(options={"reset_mask": mask})``
    starts new delta baselines where ``mask`` is set.
    """

    def __init__(
        self,
        env: VectorEnv,
        client: ClientLike,
        config: FocalConfig | None = None,
        **keywords: Any,
    ) -> None:
        autoreset_mode = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        if autoreset_mode not in SUPPORTED_AUTORESET:
            raise ValueError(f"unsupported autoreset mode {autoreset_mode}")
        self.config = FocalConfig.build(config, **keywords)
        self.focal = FocalParts(client, env.num_envs, env.single_observation_space, self.config)
        super().__init__(env)
        self.scorer = self.focal.scorer
        self.autoreset_mode = autoreset_mode
        self._resetting = np.zeros(env.num_envs, bool)
        if self.config.add_map_to_obs:
            self.single_observation_space = with_map_space(
                env.single_observation_space, self.focal.grid
            )
            self.observation_space = batch_space(self.single_observation_space, env.num_envs)

    # ``seed`` and ``step``'s result are typed loosely on purpose: gymnasium 1.2 (the version
    # RLlib pins) and 1.4 declare VectorWrapper's signatures differently, and only ``Any`` is a
    # valid override of both.
    def reset(
        self, *, seed: Any = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        mask = None if options is None else options.get("reset_mask")
        indices = None if mask is None else np.flatnonzero(mask).tolist()
        options = self.focal.take_task_options(options, indices)
        obs, info = self.env.reset(seed=seed, options=options)
        frames = self.focal.frames.frames(obs, self.num_envs)
        score = self.scorer.score(frames, range(self.num_envs), step=False)  # no reward: a start
        self.focal.state.start(score.rewards, score.missing, mask)
        if mask is None:
            self._resetting[:] = False
        else:
            self._resetting[np.asarray(mask, bool)] = False
        return (with_map(obs, score.maps) if self.config.add_map_to_obs else obs), info

    def step(self, actions: Any) -> Any:
        started = time.perf_counter()
        obs, reward, terminated, truncated, info = self.env.step(actions)
        env_ms = (time.perf_counter() - started) * 1000.0
        count = self.num_envs
        frames = self.focal.frames.frames(obs, count)
        indices = list(range(count))
        final = np.zeros(count, bool)
        if self.autoreset_mode == AutoresetMode.SAME_STEP and "_final_obs" in info:
            final = np.asarray(info["_final_obs"], bool)
            for i in np.flatnonzero(final):  # the true last frames, scored in the same request
                frames.append(self.focal.frames.frame(info["final_obs"][i]))
                indices.append(int(i))
        score = self.scorer.score(frames, indices)
        current = score.rewards[:count].astype(np.float32)  # the returned obs' frames
        focal = current.copy()
        focal[final] = score.rewards[count:]  # terminal steps: the true last frame
        intrinsic = self.focal.state.step(
            focal, score.missing, next_baseline=current, no_transition=self._resetting
        )
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._resetting = np.logical_or(terminated, truncated)
        info = {
            **info,
            "focal_reward": focal,
            "intrinsic_reward": intrinsic,
            "extrinsic_reward": np.asarray(reward, np.float32),
            "reward_missing": np.full(count, score.missing),
            "reward_missing_s": np.full(count, score.missing_s),
            "synthetic": np.full(count, score.synthetic),
            **self.focal.timed(score, env_ms),
        }
        config = self.config
        total = config.extrinsic_coef * np.asarray(reward, np.float64) + config.coef * intrinsic
        maps = score.maps[:count]
        obs = with_map(obs, maps) if self.config.add_map_to_obs else obs
        return obs, total, terminated, truncated, info

    def close(self, **kwargs: Any) -> None:
        try:
            super().close(**kwargs)
        finally:
            self.focal.close()


class MineCLIPRewardWrapper(gym.Wrapper):
    """The MineCLIP video reward baseline: the last 16 CLS embeddings are kept here (the
    server stays stateless), windows are left-padded with the black-frame embedding as COPL does.

    Each step costs two requests: the frame's CLS embedding (``/v1/embeddings``), then the
    window's reward (``/v1/mineclip-rewards``). Closing the wrapper closes the client unless
    ``close_client=False``.
    """

    def __init__(
        self,
        env: gym.Env,
        client: RewardClient,
        prompt: str,
        *,
        coef: float = 1.0,
        extrinsic_coef: float = 1.0,
        window: int = 16,
        frame_key: str | None = None,
        negative_prompts: Sequence[str] | None = None,
        close_client: bool = True,
    ) -> None:
        super().__init__(env)
        self.client, self.prompt, self.negative_prompts = client, prompt, negative_prompts
        self.close_client = close_client
        self.coef, self.extrinsic_coef = coef, extrinsic_coef
        self.frames = FrameFormat(frame_key)
        self.frames.check_space(env.observation_space)
        self.window: deque[np.ndarray] = deque(maxlen=window)
        self._pad: np.ndarray | None = None

    def _embedding(self, obs: Any) -> np.ndarray:
        return self._frame_embedding(self.frames.frame(obs))

    def _frame_embedding(self, frame: np.ndarray) -> np.ndarray:
        return self.client.embeddings(frame).embeddings[0]

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        frame = self.frames.frame(obs)
        if self._pad is None:
            pad = self.client.model()["pad_embedding"]
            # A server still warming up has none yet: it is the all-black frame's embedding
            # (black at any size: the service resizes it to its input).
            self._pad = (
                np.asarray(pad, np.float32)
                if pad is not None
                else self._frame_embedding(np.zeros_like(frame))
            )
        maxlen = self.window.maxlen
        assert maxlen is not None  # built with maxlen=window
        self.window.clear()
        self.window.extend([self._pad] * (maxlen - 1))
        self.window.append(self._frame_embedding(frame))
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.window.append(self._embedding(obs))
        windows = np.stack(self.window)[None]  # [1, T, E]
        clip = float(self.client.mineclip_rewards(windows, self.prompt, self.negative_prompts)[0])
        info = {**info, "mineclip_reward": clip, "extrinsic_reward": float(reward)}
        return (
            obs,
            self.extrinsic_coef * float(reward) + self.coef * clip,
            terminated,
            truncated,
            info,
        )

    def close(self) -> None:
        try:
            super().close()
        finally:
            if self.close_client:
                self.client.close()
