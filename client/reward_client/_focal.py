"""The per-step logic every focal wrapper shares, once: frames → one request → intrinsic rewards.

The single-env, vector and Stable-Baselines3 wrappers are thin adapters over three pieces here:

* :class:`FocalScorer` — one request for N frames with their sub-envs' tasks; in degraded mode a
  circuit breaker turns an outage into fast zero-reward steps; the synthetic flag; timings.
* :class:`IntrinsicReward` — the state machine per sub-env: focal or delta reward, the delta
  baseline (the first frame of an episode, then the previous frame), and when no reward may be
  given (no answer; no valid baseline since an outage; a step that only reset the env).
* :func:`own_client` — a client from a :class:`RewardClient`, a URL or a recorded config.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._base import RetryPolicy
from ._breaker import CircuitBreaker, Gate
from ._client import RewardClient
from ._errors import UnavailableError
from ._tasks import TaskList
from ._timings import RollingTimings
from ._wire import RewardResult

log = logging.getLogger("reward_client")

MAP_KEY = "confidence_map"
PROBE = RetryPolicy(max_attempts=1)
ClientLike = RewardClient | str | Mapping[str, Any]


def own_client(client: ClientLike) -> tuple[RewardClient, dict[str, Any]]:
    """(the client to use, its configuration to record in a wrapper's spec).

    A client object is used as it is: a :class:`RewardClient` or one with its methods
    (``reward_client.ray.RayRewardClient``). A recorded configuration re-creates the client it
    came from: one naming a Serve application (``app_name``, what ``RayRewardClient.config()``
    holds) a Ray handle client, any other an HTTP client.
    """
    if isinstance(client, str):
        built: Any = RewardClient(client)
    elif isinstance(client, Mapping) and "app_name" in client:
        from .ray import RayRewardClient  # Ray itself is imported on the first call

        built = RayRewardClient(**dict(client))
    elif isinstance(client, Mapping):
        built = RewardClient(**dict(client))
    else:
        return client, client.config()
    return built, built.config()


def model_grid(client: RewardClient) -> tuple[int, int]:
    """The server's patch grid (rows, columns) of its confidence maps, from ``/v1/model``."""
    return client.server_info().grid


@dataclass
class FocalScore:
    """One request's outcome for N frames."""

    rewards: np.ndarray  # float32 [N]
    maps: np.ndarray  # float32 [N, rows, columns]
    missing: bool  # True when degraded mode answered instead of the service
    missing_s: float = 0.0  # how long rewards have been missing (0 when answered)
    synthetic: bool = False  # the answering weights are untrained (last known when missing)
    timings_ms: dict[str, float] = field(default_factory=dict)  # this request's


class FocalScorer:
    """Send frames with their sub-envs' tasks, return rewards and maps (zeros when degraded).

    Args:
        client: a :class:`RewardClient`.
        tasks: each sub-env's target.
        grid: (rows, columns) of the maps (degraded steps return zero maps of this shape); an
            answer of another shape raises ``ValueError`` instead of reaching the policy.
        options: reward options passed through (kernel, argmax_mask, binarize, ...).
        degrade: on :class:`UnavailableError` (retries exhausted) return zeros and mark the
            step missing instead of raising. Off by default: a silent zero reward is worse than
            a crash unless you chose it. Degraded, a circuit breaker fails the following steps
            fast for ``breaker_cooldown_s``, then probes with one single-attempt request.
        clock: the breaker's clock (a fake one in tests).
    """

    def __init__(
        self,
        client: RewardClient,
        tasks: TaskList,
        grid: tuple[int, int],
        *,
        options: dict[str, Any] | None = None,
        degrade: bool = False,
        breaker_cooldown_s: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.client, self.tasks, self.grid = client, tasks, grid
        self.options = dict(options or {})
        self.degrade = degrade
        self.breaker = CircuitBreaker(breaker_cooldown_s, clock)
        self.timings = RollingTimings()
        self.synthetic = False
        self.missing_steps = 0

    def score(
        self, frames: Sequence[np.ndarray], env_indices: Sequence[int], *, step: bool = True
    ) -> FocalScore:
        """Score ``frames[k]`` with the task of sub-env ``env_indices[k]``, in ONE request.

        ``step=False`` when no step's reward comes from this answer (the frames of an env
        reset in the Gymnasium wrappers): a missing answer then does not count as a step
        without reward (``missing_steps`` and the outage's end-of-outage line).
        """
        count = len(frames)
        gate = self.breaker.gate() if self.degrade else Gate.CALL
        if gate is Gate.REJECT:
            return self._missing(count, step)
        targets = [self.tasks.targets[i] for i in env_indices]
        retry = PROBE if gate is Gate.PROBE else None
        started = time.perf_counter()
        try:
            result = self._rewards(np.stack(frames), targets, retry)
        except UnavailableError as exc:
            if not self.degrade:
                raise
            if not self.breaker.is_open:  # this failure starts an outage: warn once
                log.warning(
                    "reward service unavailable (%s): intrinsic rewards are 0 and marked "
                    "missing; failing fast, one probe every %.1f s",
                    exc.message,
                    self.breaker.cooldown_s,
                )
            return self._missing(count, step)
        timings = {"request": (time.perf_counter() - started) * 1000.0}
        timings.update({f"server_{k}": float(v) for k, v in result.timings_ms.items()})
        self.timings.add(timings)
        outage = self.breaker.answered()
        if outage is not None:
            log.warning(
                "reward service back after %.1f s: %d steps had no intrinsic reward (%d probes)",
                outage.seconds,
                outage.missing_steps,
                outage.probes,
            )
        self.synthetic = result.synthetic
        maps = result.maps if result.maps is not None else np.zeros((count, *self.grid), np.float32)
        if maps.shape[1:] != self.grid:
            raise ValueError(
                f"the service's maps are {maps.shape[1]}x{maps.shape[2]} but this wrapper was "
                f"given grid={self.grid}: leave grid unset to read it from /v1/model (a "
                "wrong observation space would otherwise reach the policy)"
            )
        return FocalScore(result.rewards, maps, False, 0.0, self.synthetic, timings)

    def _rewards(
        self, frames: np.ndarray, targets: list[str], retry: RetryPolicy | None
    ) -> RewardResult:
        """One call: the client downsizes the frames and splits it within the service's limits."""
        return self.client.rewards(frames, targets=targets, retry=retry, **self.options)

    def _missing(self, count: int, step: bool) -> FocalScore:
        self.missing_steps += int(step)
        self.breaker.missing(step)
        zeros = np.zeros((count, *self.grid), np.float32)
        missing_s = self.breaker.missing_s()
        return FocalScore(np.zeros(count, np.float32), zeros, True, missing_s, self.synthetic)


class IntrinsicReward:
    """Per sub-env intrinsic reward: ``focal`` or, with ``delta``, its change within an episode.

    The delta baseline of an episode is its first frame's focal reward, then the previous
    step's. A step earns 0 when the service did not answer, when (delta) the baseline is not
    known — after a missing step or a missing episode start — and when it only reset the env.
    """

    def __init__(self, num_envs: int, delta: bool) -> None:
        self.delta = delta
        self.baseline = np.zeros(num_envs, np.float32)
        self.stale = np.ones(num_envs, bool)  # no baseline before the first episode start

    def start(self, focal: np.ndarray, missing: bool, mask: np.ndarray | None = None) -> None:
        """Episodes start on these frames (all sub-envs, or where ``mask``)."""
        where = slice(None) if mask is None else np.asarray(mask, bool)
        self.baseline[where] = focal[where]
        self.stale[where] = missing

    def step(
        self,
        focal: np.ndarray,
        missing: bool,
        *,
        next_baseline: np.ndarray | None = None,
        no_transition: np.ndarray | None = None,
    ) -> np.ndarray:
        """float32 [N] intrinsic rewards of a step whose frames scored ``focal``.

        ``next_baseline`` (default ``focal``) is the next step's baseline: the returned
        observation's score where it differs from the rewarded frame (SAME_STEP autoreset).
        ``no_transition`` marks sub-envs whose step only reset them (NEXT_STEP autoreset).
        """
        focal = np.asarray(focal, np.float32)
        intrinsic = focal - self.baseline if self.delta else focal.copy()
        if no_transition is not None:
            intrinsic[np.asarray(no_transition, bool)] = 0.0
        if missing:
            intrinsic[:] = 0.0
            self.stale[:] = True
        else:
            if self.delta:
                intrinsic[self.stale] = 0.0  # no valid baseline since the outage
            self.baseline = np.array(focal if next_baseline is None else next_baseline, np.float32)
            self.stale[:] = False
        return intrinsic
