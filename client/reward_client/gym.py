"""Gymnasium wrappers: add COPL's focal reward (and its confidence map) to any FPV environment.

``reward = extrinsic_coef · env_reward + coef · focal`` where ``focal`` is the service's reward of
the frame *after* the step (or its change since the previous step with ``delta=True``). With
``add_map_to_obs`` the 10×16 map joins the observation under ``"confidence_map"``, as COPL's
policy consumes it. The raw parts go to ``info``: ``focal_reward``, ``intrinsic_reward``,
``extrinsic_reward``, ``reward_missing``.

Autoreset (vector envs): in ``NEXT_STEP`` mode (Gymnasium's default) the step after a terminal one
only resets — it gets no intrinsic reward and starts a new delta baseline; in ``SAME_STEP`` mode the
terminal step's reward comes from ``info["final_obs"]`` (the true last frame), never from the reset
frame, while the returned observation's map is the reset frame's. Either way: one HTTP request per
vector step for all sub-envs.

Example (five lines in an existing loop)::

    from reward_client import RewardClient
    from reward_client.gym import VectorFocalRewardWrapper
    client = RewardClient("http://127.0.0.1:8000")
    envs = VectorFocalRewardWrapper(envs, client, instruction="hunt a cow", frame_key="rgb")
    obs, info = envs.reset()   # obs["confidence_map"]: [num_envs, 10, 16]
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper
from gymnasium.vector.utils import batch_space

from ._client import RewardClient
from ._focal import GRID, MAP_KEY, FocalScorer, extract_frame

__all__ = ["FocalRewardWrapper", "MineCLIPRewardWrapper", "VectorFocalRewardWrapper"]


def with_map_space(space: spaces.Space) -> spaces.Dict:
    """The observation space plus a ``confidence_map`` Box(0, 1, (10, 16))."""
    map_space = spaces.Box(0.0, 1.0, GRID, np.float32)
    if isinstance(space, spaces.Dict):
        return spaces.Dict({**space.spaces, MAP_KEY: map_space})
    return spaces.Dict({"observation": space, MAP_KEY: map_space})


def with_map(obs: Any, maps: np.ndarray) -> dict[str, Any]:
    if isinstance(obs, dict):
        return {**obs, MAP_KEY: maps}
    return {"observation": obs, MAP_KEY: maps}


class FocalRewardWrapper(gym.Wrapper):
    """Single-env wrapper (one request per step).

    Args:
        env: the environment; frames are ``obs`` or ``obs[frame_key]``, uint8 RGB.
        client: a :class:`~reward_client.RewardClient`.
        instruction / target: what to look for (exactly one).
        coef: weight of the focal reward (COPL: 5 with extrinsic ×100).
        extrinsic_coef: weight of the environment's reward.
        delta: reward the change ``r_t − r_{t−1}`` instead of ``r_t``.
        add_map_to_obs: put the map into a Dict observation.
        frame_key: key of the frame in Dict observations.
        degrade: return 0 (``info["reward_missing"]``) when the service stays unavailable.
        **options: reward options (kernel, argmax_mask, binarize, denoise, ...).
    """

    def __init__(
        self,
        env: gym.Env,
        client: RewardClient,
        *,
        instruction: str | None = None,
        target: str | None = None,
        coef: float = 5.0,
        extrinsic_coef: float = 1.0,
        delta: bool = False,
        add_map_to_obs: bool = True,
        frame_key: str | None = None,
        degrade: bool = False,
        **options: Any,
    ) -> None:
        super().__init__(env)
        self.scorer = FocalScorer(
            client, 1, instruction=instruction, target=target, options=options, degrade=degrade
        )
        self.coef, self.extrinsic_coef, self.delta = coef, extrinsic_coef, delta
        self.add_map_to_obs, self.frame_key = add_map_to_obs, frame_key
        self._previous = 0.0
        self._stale = False  # True after a degraded step: the delta baseline is unknown
        if add_map_to_obs:
            self.observation_space = with_map_space(env.observation_space)

    def _score(self, obs: Any) -> tuple[float, np.ndarray, bool]:
        score = self.scorer.score([extract_frame(obs, self.frame_key)], [0])
        return float(score.rewards[0]), score.maps[0], score.missing

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        focal, focal_map, _ = self._score(obs)
        self._previous = focal
        return (with_map(obs, focal_map) if self.add_map_to_obs else obs), info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        focal, focal_map, missing = self._score(obs)
        intrinsic = focal - self._previous if self.delta else focal
        if missing or (self.delta and self._stale):
            intrinsic = 0.0  # no answer, or no valid baseline since the outage: no change to reward
        self._stale = missing
        if not missing:
            self._previous = focal
        info = {
            **info,
            "focal_reward": focal,
            "intrinsic_reward": intrinsic,
            "extrinsic_reward": float(reward),
            "reward_missing": missing,
        }
        total = self.extrinsic_coef * float(reward) + self.coef * intrinsic
        obs = with_map(obs, focal_map) if self.add_map_to_obs else obs
        return obs, total, terminated, truncated, info


class VectorFocalRewardWrapper(VectorWrapper):
    """Vector-env wrapper: ONE request per step for all sub-envs, each with its own task.

    Same arguments as :class:`FocalRewardWrapper`; ``instruction``/``target`` may be one string
    for all sub-envs or a sequence with one per sub-env (multi-task training).
    """

    def __init__(
        self,
        env: VectorEnv,
        client: RewardClient,
        *,
        instruction: str | Sequence[str] | None = None,
        target: str | Sequence[str] | None = None,
        coef: float = 5.0,
        extrinsic_coef: float = 1.0,
        delta: bool = False,
        add_map_to_obs: bool = True,
        frame_key: str | None = None,
        degrade: bool = False,
        **options: Any,
    ) -> None:
        super().__init__(env)
        self.scorer = FocalScorer(
            client,
            env.num_envs,
            instruction=instruction,
            target=target,
            options=options,
            degrade=degrade,
        )
        self.coef, self.extrinsic_coef, self.delta = coef, extrinsic_coef, delta
        self.add_map_to_obs, self.frame_key = add_map_to_obs, frame_key
        self.autoreset_mode = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        if self.autoreset_mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(f"unsupported autoreset mode {self.autoreset_mode}")
        self._previous = np.zeros(env.num_envs, np.float32)
        self._resetting = np.zeros(env.num_envs, bool)
        self._stale = False  # True after a degraded step: the delta baselines are unknown
        if add_map_to_obs:
            self.single_observation_space = with_map_space(env.single_observation_space)
            self.observation_space = batch_space(self.single_observation_space, env.num_envs)

    def _frames(self, obs: Any) -> list[np.ndarray]:
        return [extract_frame(_index(obs, i), self.frame_key) for i in range(self.num_envs)]

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        score = self.scorer.score(self._frames(obs), range(self.num_envs))
        self._previous = score.rewards.astype(np.float32).copy()
        self._resetting[:] = False
        return (with_map(obs, score.maps) if self.add_map_to_obs else obs), info

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict]:
        obs, reward, terminated, truncated, info = self.env.step(actions)
        frames = self._frames(obs)
        indices = list(range(self.num_envs))
        final = np.zeros(self.num_envs, bool)
        if self.autoreset_mode == AutoresetMode.SAME_STEP and "_final_obs" in info:
            final = np.asarray(info["_final_obs"], bool)
            for i in np.flatnonzero(final):  # the true last frames, scored in the same request
                frames.append(extract_frame(info["final_obs"][i], self.frame_key))
                indices.append(int(i))
        score = self.scorer.score(frames, indices)
        current = score.rewards[: self.num_envs].astype(np.float32)  # the returned obs' frames
        focal = current.copy()
        focal[final] = score.rewards[self.num_envs :]  # terminal steps: the true last frame
        intrinsic = focal - self._previous if self.delta else focal.copy()
        intrinsic[self._resetting] = 0.0  # NEXT_STEP reset step: no transition happened
        if score.missing or (self.delta and self._stale):
            intrinsic[:] = 0.0  # no answer, or no valid delta baseline since the outage
        self._stale = score.missing
        # A new episode's baseline is its first frame (reset obs); otherwise this frame.
        if not score.missing:
            self._previous = current
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._resetting = np.logical_or(terminated, truncated)
        info = {
            **info,
            "focal_reward": focal,
            "intrinsic_reward": intrinsic,
            "extrinsic_reward": np.asarray(reward, np.float32),
            "reward_missing": np.full(self.num_envs, score.missing),
        }
        total = self.extrinsic_coef * np.asarray(reward, np.float64) + self.coef * intrinsic
        maps = score.maps[: self.num_envs]
        obs = with_map(obs, maps) if self.add_map_to_obs else obs
        return obs, total, terminated, truncated, info


class MineCLIPRewardWrapper(gym.Wrapper):
    """The MineCLIP video reward baseline: the last 16 CLS embeddings are kept here (the
    server stays stateless), windows are left-padded with the black-frame embedding as COPL does.

    Each step costs two requests: the frame's embedding, then the window's reward.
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
    ) -> None:
        super().__init__(env)
        self.client, self.prompt, self.negative_prompts = client, prompt, negative_prompts
        self.coef, self.extrinsic_coef, self.frame_key = coef, extrinsic_coef, frame_key
        self.window: deque[np.ndarray] = deque(maxlen=window)
        self._pad: np.ndarray | None = None

    def _embedding(self, obs: Any) -> np.ndarray:
        return self._frame_embedding(extract_frame(obs, self.frame_key))

    def _frame_embedding(self, frame: np.ndarray) -> np.ndarray:
        # The map is discarded: CLS embeddings do not depend on the target word.
        result = self.client.rewards(
            frame, target="scene", return_maps=False, return_embeddings=True
        )
        assert result.embeddings is not None
        return result.embeddings[0]

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        if self._pad is None:
            pad = self.client.model()["pad_embedding"]
            # A server still warming up has none yet: it is the all-black frame's embedding.
            self._pad = (
                np.asarray(pad, np.float32)
                if pad is not None
                else self._frame_embedding(np.zeros((160, 256, 3), np.uint8))
            )
        maxlen = self.window.maxlen
        assert maxlen is not None  # built with maxlen=window
        self.window.clear()
        self.window.extend([self._pad] * (maxlen - 1))
        self.window.append(self._embedding(obs))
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


def _index(obs: Any, i: int) -> Any:
    if isinstance(obs, dict):
        return {key: value[i] for key, value in obs.items()}
    return obs[i]
