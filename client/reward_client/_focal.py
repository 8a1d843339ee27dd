"""The per-step logic every wrapper shares: frames → one request → intrinsic rewards and maps.

Kept apart from Gymnasium so the single-env, vector and Stable-Baselines3 wrappers are three thin
adapters over one tested piece: delta state per sub-env, the degraded mode, and the counters.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._client import RewardClient
from ._errors import UnavailableError

log = logging.getLogger("reward_client")

MAP_KEY = "confidence_map"
GRID = (10, 16)


def extract_frame(obs: Any, frame_key: str | None = None) -> np.ndarray:
    """The uint8 RGB [H, W, 3] frame of one observation (Dict key, or the array itself).

    Channel-first frames ([3, H, W], as MineDojo's ``rgb``) are transposed.
    """
    frame = obs[frame_key] if frame_key is not None else obs
    frame = np.asarray(frame)
    if frame.ndim == 3 and frame.shape[0] == 3 and frame.shape[-1] != 3:
        frame = frame.transpose(1, 2, 0)
    if frame.ndim != 3 or frame.shape[-1] != 3:
        raise ValueError(
            f"observation frame must be [H, W, 3] or [3, H, W], got {list(frame.shape)}; "
            "pass frame_key= for Dict observations"
        )
    return frame.astype(np.uint8, copy=False)


@dataclass
class FocalScore:
    """One request's outcome for N frames."""

    rewards: np.ndarray  # float32 [N]
    maps: np.ndarray  # float32 [N, 10, 16]
    missing: bool  # True when degraded mode answered instead of the service


class FocalScorer:
    """Send frames with their sub-envs' tasks, return rewards and maps (zeros when degraded).

    Args:
        client: a :class:`RewardClient`.
        num_envs: number of sub-envs.
        instruction / target: one for all sub-envs, or one per sub-env (exactly one of them).
        options: reward options passed through (kernel, argmax_mask, binarize, ...).
        degrade: on :class:`UnavailableError` (retries exhausted) return zeros and mark the
            step ``reward_missing`` instead of raising. Off by default: a silent zero reward is
            worse than a crash unless you chose it.
    """

    def __init__(
        self,
        client: RewardClient,
        num_envs: int,
        *,
        instruction: str | Sequence[str] | None = None,
        target: str | Sequence[str] | None = None,
        options: dict[str, Any] | None = None,
        degrade: bool = False,
    ) -> None:
        if (instruction is None) == (target is None):
            raise ValueError("give exactly one of instruction or target")
        self.kind = "targets" if target is not None else "instructions"
        value = target if target is not None else instruction
        self.values = [value] * num_envs if isinstance(value, str) else list(value or [])
        if len(self.values) != num_envs:
            raise ValueError(f"got {len(self.values)} {self.kind} for {num_envs} environments")
        self.client = client
        self.options = dict(options or {})
        self.degrade = degrade
        self.missing_steps = 0
        self.requests = 0

    def score(self, frames: Sequence[np.ndarray], env_indices: Sequence[int]) -> FocalScore:
        """Score ``frames[k]`` with the task of sub-env ``env_indices[k]``, in ONE request."""
        task: dict[str, Any] = {self.kind: [self.values[i] for i in env_indices]}
        self.requests += 1
        count = len(frames)
        try:
            result = self.client.rewards(np.stack(frames), **task, **self.options)
        except UnavailableError:
            if not self.degrade:
                raise
            self.missing_steps += 1
            if self.missing_steps == 1 or self.missing_steps % 100 == 0:
                log.warning(
                    "reward service unavailable: intrinsic reward 0 (%d steps so far)",
                    self.missing_steps,
                )
            zeros = np.zeros((count, *GRID), np.float32)
            return FocalScore(np.zeros(count, np.float32), zeros, True)
        maps = result.maps if result.maps is not None else np.zeros((count, *GRID), np.float32)
        return FocalScore(result.rewards, maps, False)
