"""``RayRewardClient``: the reward service's Serve deployment called by handle, from Ray actors.

Same methods and results as :class:`~reward_client.RewardClient` (``rewards``, ``embeddings``,
``targets``, ``mineclip_rewards``, ``model``, ``server_info``, ``health``, ``close``), so the
Gymnasium and Stable-Baselines3 wrappers take either, and built on the same core
(:class:`~reward_client._base.ClientCore`): frames larger than the model input are downsized
to it first (``downsize_frames=False`` sends them as they are), and a call is split into
requests within the limits the deployment advertises (frames and pixels per request; a handle
call has no body to bound). Frames go to the replica as numpy arrays through Ray's object
store: no HTTP, no JSON, no base64.

Errors are the client's own tree (:mod:`reward_client._errors`): the deployment answers a refused
request with the HTTP error envelope and status, mapped here exactly as an HTTP answer is. A
replica that dies or is not reachable (``ray.kill``, a node lost, Serve back-pressure) and 503
answers are retried with the client's :class:`~reward_client.RetryPolicy` (the HTTP clients'
:class:`~reward_client._base.Attempts`); the handle routes the retry to a live replica. Ray
(extra ``ray``) is imported on the first call, not with this module: ``reward_client`` stays
light for trainers without Ray.

Example:
    >>> from reward_client.ray import RayRewardClient
    >>> client = RayRewardClient("reward-service")                 # doctest: +SKIP
    >>> result = client.rewards(frames, instruction="hunt a cow")  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ._base import INFO_PROBE, Attempts, ClientCore, RetryPolicy, rewards_task, split_task
from ._batches import Chunk
from ._errors import RewardClientError, UnavailableError, error_from_response
from ._server import RequestLimits, ServerInfo
from ._wire import (
    VALUES,
    EmbeddingsResult,
    RewardResult,
    embeddings_from_answer,
    joined_embeddings,
    joined_rewards,
    rewards_from_columns,
)

log = logging.getLogger("reward_client")

DEFAULT_APP_NAME = "reward-service"


def replica_failures() -> tuple[type[BaseException], ...]:
    """What a lost or busy replica raises through a handle: worth a retry on another one."""
    from ray.exceptions import GetTimeoutError, RayActorError
    from ray.serve.exceptions import BackPressureError, DeploymentUnavailableError

    # RayActorError: died (ray.kill, OOM, node lost) or unreachable
    return (RayActorError, GetTimeoutError, BackPressureError, DeploymentUnavailableError)


class RayRewardClient(ClientCore):
    """Score frames through a ``reward_service.ray`` Serve application's handle.

    Args:
        app_name: the Serve application (``serve run ... --name``, ``name:`` in the config).
        handle: a ``DeploymentHandle`` to use instead of looking the application up.
        retry: attempts and backoff for lost replicas and 503 answers.
        timeout_s: deadline of one attempt.
        downsize_frames: downsize frames larger than the model input before sending (as
            :class:`~reward_client.RewardClient` does: fewer bytes through the object store,
            the same results).

    The client holds only the handle, so it pickles into rollout actors.
    """

    def __init__(
        self,
        app_name: str = DEFAULT_APP_NAME,
        *,
        handle: Any = None,
        retry: RetryPolicy | None = None,
        timeout_s: float = 60.0,
        downsize_frames: bool = True,
    ) -> None:
        super().__init__(retry=retry, downsize_frames=downsize_frames)
        self.app_name = app_name
        self.timeout_s = timeout_s
        self._handle = handle

    @property
    def handle(self) -> Any:
        if self._handle is None:
            from ray import serve

            self._handle = serve.get_app_handle(self.app_name)
        return self._handle

    def config(self) -> dict[str, Any]:
        """The constructor's arguments (``RayRewardClient(**c.config())`` is an equal client);
        a wrapper's spec records them, and ``app_name`` tells it to re-create this client."""
        return {
            "app_name": self.app_name,
            "retry": self.retry,
            "timeout_s": self.timeout_s,
            "downsize_frames": self.downsize_frames,
        }

    def close(self) -> None:
        """Nothing to release: the handle belongs to Serve."""

    def __enter__(self) -> RayRewardClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the RewardClient methods ---------------------------------------------------------

    def rewards(
        self,
        frames: Any,
        *,
        instruction: str | None = None,
        instructions: Sequence[str] | None = None,
        target: str | None = None,
        targets: Sequence[str] | None = None,
        retry: RetryPolicy | None = None,
        **options: Any,
    ) -> RewardResult:
        """Focal rewards and maps for uint8 RGB frames [N, H, W, 3] (or one [H, W, 3] frame)."""
        task, clean = rewards_task(instruction, instructions, target, targets, options)
        per_frame, shared = split_task(task)
        prepared = self._frames_call(frames, per_frame, None)

        def send(chunk: Chunk, retry: RetryPolicy | None) -> Any:
            fields = {**shared, **chunk.fields}
            return self._call(
                lambda h: h.rewards.remote(chunk.frames, fields, clean), "rewards", retry
            )

        return joined_rewards(self._send_chunks(prepared, send, self._result, retry))

    def embeddings(self, frames: Any, *, retry: RetryPolicy | None = None) -> EmbeddingsResult:
        """CLS image embeddings of uint8 RGB frames [N, H, W, 3] → float32 [N, E]."""

        def send(chunk: Chunk, retry: RetryPolicy | None) -> Any:
            return self._call(lambda h: h.embeddings.remote(chunk.frames), "embeddings", retry)

        prepared = self._frames_call(frames, {}, None)
        return joined_embeddings(self._send_chunks(prepared, send, self._embeddings, retry))

    def targets(self, instruction: str) -> dict[str, Any]:
        """``{"target", "object_centric", "source"}`` for an instruction."""
        return self._call(lambda h: h.targets.remote(instruction), "targets")

    def mineclip_rewards(
        self, embeddings: Any, prompt: str, negative_prompts: Sequence[str] | None = None
    ) -> np.ndarray:
        """MineCLIP video reward of windows of CLS embeddings [B, T, 512] → float32 [B]."""
        window = np.ascontiguousarray(embeddings, dtype=np.float32)
        if window.ndim != 3:
            raise ValueError(f"embeddings must be [B, T, E], got shape {list(window.shape)}")
        negatives = list(negative_prompts) if negative_prompts is not None else None
        answer = self._call(
            lambda h: h.mineclip_rewards.remote(window, prompt, negatives), "mineclip_rewards"
        )
        return np.asarray(answer["rewards"], dtype=np.float32)

    def model(self, *, retry: RetryPolicy | None = None) -> dict[str, Any]:
        """What the deployment has loaded (``synthetic`` true = untrained weights)."""
        return self._remember_model(self._call(lambda h: h.model.remote(), "model", retry))

    def server_info(self) -> ServerInfo:
        """Grid, input size and limits of the deployment (read once and kept)."""
        if self._server_info is None:
            self.model()
        return self._known_info()

    def health(self) -> bool:
        """True when a replica answers that it is ready, without retrying."""
        try:
            return bool(self._call(lambda h: h.model.remote(), "model", INFO_PROBE)["ready"])
        except RewardClientError:
            return False

    # --- what the core asks of a transport ------------------------------------------------

    def _where(self) -> str:
        return f"deployment {self.app_name}"

    def _probe_model(self) -> None:
        self.model(retry=INFO_PROBE)

    def _limits(self) -> RequestLimits:
        """The advertised limits a handle call is held to: the frames travel as an array
        through the object store, so the HTTP body limit does not apply."""
        return dataclasses.replace(super()._limits(), max_body_bytes=None)

    # --- calls, retries, results ----------------------------------------------------------

    def _call(
        self, send: Callable[[Any], Any], method: str, retry: RetryPolicy | None = None
    ) -> Any:
        """One handle call with retries; an error answer raises the client's exception."""
        attempts = Attempts(retry or self.retry, method)
        failures = replica_failures()
        for attempt in attempts:
            retry_after = None
            error: RewardClientError
            try:
                self.requests_sent += 1
                answer = send(self.handle).result(timeout_s=self.timeout_s)
            except failures as exc:
                log.info("reward deployment %s: %s failed: %s", self.app_name, method, exc)
                error = UnavailableError(f"{method}: {exc}", code="replica_unavailable")
            else:
                if not (isinstance(answer, dict) and "error" in answer):
                    return answer
                error = error_from_response(int(answer.get("status", 500)), answer)
                if not isinstance(error, UnavailableError):
                    raise error
                retry_after = BUSY_RETRY_AFTER_S
            if (pause := attempts.failed(attempt, error, retry_after)) is not None:
                time.sleep(pause)
        raise attempts.give_up()

    def _result(self, answer: dict[str, Any]) -> RewardResult:
        """The replica's answer: the msgpack reply's fields, numpy arrays for its blocks."""
        return self._noted(rewards_from_columns(answer, VALUES))

    def _embeddings(self, answer: dict[str, Any]) -> EmbeddingsResult:
        return self._noted(embeddings_from_answer(answer, VALUES))


# A 503 answer through a handle carries no Retry-After header: wait about what the service's
# own 503s ask for before trying again.
BUSY_RETRY_AFTER_S = 1.0
