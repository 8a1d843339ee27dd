"""The Serve deployment: one replica = one ``create_app`` FastAPI app, engine and micro-batcher.

HTTP through Serve's proxy reaches the replica's app unchanged (``@serve.ingress``), so the wire
contract, the error envelope and ``/metrics`` are those of ``reward-service serve``. Beside the
ingress, :class:`RewardDeployment` has handle-callable methods for Ray-native callers
(``reward_client.ray.RayRewardClient``): ``rewards`` takes a numpy frame array (it travels through
Ray's object store, no JSON, no base64) and goes through the route's own path — the same
decoding and limits, task validation, batcher and scoring as ``POST /v1/rewards``
(``api/routes/rewards.py`` ``rewards_by_handle``) — and its reply is the msgpack reply's fields
from the same conversion (``api/convert.py``), numpy arrays in place of the byte blocks.

Handle methods never raise a domain error: they return the HTTP error envelope with its status
(``{"status": 422, "error": {...}}``), so a Ray client maps it onto the same exception tree as an
HTTP client, and a Ray exception always means a replica failed (the client retries those).

Handle calls count in the replica's ``/metrics`` like HTTP requests: the same request counter,
latency histogram and in-flight gauge, under the route the call stands for (``/v1/rewards``) and
``method="handle"``, so a Ray user's dashboards see all the traffic.

A replica finishes initialising only once its weights are loaded and the default vocabulary is
warm, so Serve routes nothing to a replica that would answer 503 ``not_ready``; its health check
then reports what ``/readyz`` reports.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable
from typing import Any

import httpx
import numpy as np
import torch
from ray import serve

from ..api.errors import STATUS_BY_CODE, error_envelope
from ..api.metrics import HANDLE_METHOD, Metrics
from ..api.observe import CLIENT_CLOSED, HANDLE_SCOPE_KEY
from ..api.routes.embeddings import embeddings_by_handle
from ..api.routes.rewards import rewards_by_handle
from ..app import build_engine, create_app
from ..config import Settings
from ..engine import RewardEngine
from ..errors import NotReadyError, RewardServiceError
from ..serving.service import RewardService

log = logging.getLogger("reward_service.ray")

# Serve's own default (5 requests in flight per replica) would starve the micro-batcher, which
# needs many concurrent requests to fill a batch; the builder derives the real value from the
# batching settings.
DEFAULT_MAX_ONGOING_REQUESTS = 64


def load_warm_engine(settings: Settings) -> RewardEngine:
    """Weights loaded and the default vocabulary cached: what ``/readyz`` calls ready."""
    if settings.torch_threads:
        torch.set_num_threads(settings.torch_threads)
    engine = build_engine(settings)
    engine.warm_up()
    return engine


def error_answer(exc: RewardServiceError) -> dict[str, Any]:
    """A domain error as the HTTP answer would carry it: status and envelope."""
    status = STATUS_BY_CODE.get(exc.code, 500)
    return {"status": status, **error_envelope(exc.code, exc.message, dict(exc.details or {}))}


@serve.deployment(
    ray_actor_options={"num_cpus": 1},
    max_ongoing_requests=DEFAULT_MAX_ONGOING_REQUESTS,
    health_check_period_s=5.0,
    health_check_timeout_s=30.0,
)
@serve.ingress()
class RewardDeployment:
    """One replica of the reward service (HTTP ingress + handle methods).

    Args:
        settings: :class:`~reward_service.config.Settings` fields as a (nested) dict; the
            replica's ``REWARD_SERVICE_*`` environment fills the rest, as for ``serve``.

    Example:
        >>> from ..ray import build
        >>> app = build({"settings": {"checkpoint": "synthetic:0"}})  # doctest: +SKIP
        >>> handle = serve.run(app, name="reward-service")            # doctest: +SKIP
    """

    async def __init__(self, settings: dict[str, Any] | None = None) -> None:  # type: ignore[misc]
        self.settings = Settings(**(settings or {}))
        loop = asyncio.get_running_loop()
        engine = await loop.run_in_executor(None, load_warm_engine, self.settings)
        self.fastapi = create_app(self.settings, engine=engine, warm_up=False)
        self.metrics: Metrics = self.fastapi.state.metrics
        # In-process requests to this replica's own app for the rarely called handle methods
        # (targets, model, the video reward): the routes answer them, not a copy of the routes.
        # They are marked as handle calls for the metrics, and carry a key when auth is on.
        keys = self.settings.auth.keys()
        self._local = httpx.AsyncClient(
            transport=httpx.ASGITransport(app=handle_scoped(self.fastapi)),
            base_url="http://replica",
            headers={"Authorization": f"Bearer {keys[0]}"} if keys else None,
        )

    def __serve_build_asgi_app__(self) -> Any:
        return self.fastapi

    def _service(self) -> RewardService:
        service = getattr(self.fastapi.state, "service", None)
        if service is None:
            raise NotReadyError("the model is still loading")
        return service

    async def check_health(self) -> None:
        """Serve's health check: what ``/readyz`` says (loaded, warm, not draining)."""
        self._service().check_ready()

    async def rewards(
        self, frames: np.ndarray, task: dict[str, Any], options: dict[str, Any] | None = None
    ) -> dict[str, Any]:
        """Focal rewards of uint8 frames [N, H, W, 3], as ``POST /v1/rewards`` computes them.

        Args:
            frames: uint8 RGB [N, H, W, 3] (any size: resized like HTTP frames).
            task: exactly one of ``instruction``, ``instructions``, ``target``, ``targets``.
            options: the wire options (``kernel``, ``argmax_mask``, ``return_maps``, ...).

        Returns:
            The msgpack reply's fields, numpy arrays for its blocks (``rewards`` float32 [N],
            ``maps``, ``embeddings``, ``top_words``, ``targets``, ``model``, ``warning``,
            ``timings_ms``, ``warnings``: ``api.convert.rewards_payload``), or an error answer.
        """
        answer = self._answered(rewards_by_handle, frames, task, options)
        return await self._observed("/v1/rewards", answer)

    async def embeddings(self, frames: np.ndarray) -> dict[str, Any]:
        """CLS embeddings of uint8 frames [N, H, W, 3], as ``POST /v1/embeddings`` computes
        them: the msgpack reply's fields (``embeddings`` float32 [N, E], ``model``, ``warning``,
        ``timings_ms``, ``warnings``), or an error answer."""
        return await self._observed("/v1/embeddings", self._answered(embeddings_by_handle, frames))

    async def _answered(
        self, call: Callable[..., Awaitable[dict[str, Any]]], *args: Any
    ) -> dict[str, Any]:
        """``call(service, *args)``: a handle function of ``api/routes``, its domain errors as
        error answers."""
        try:
            return await call(self._service(), *args)
        except RewardServiceError as exc:
            return error_answer(exc)

    async def _observed(self, route: str, answer: Awaitable[dict[str, Any]]) -> dict[str, Any]:
        """``answer`` counted as the request observer counts an HTTP request to ``route``."""
        started = time.perf_counter()
        status = 500  # what the observer records when the app raised before answering
        self.metrics.in_flight.inc()
        try:
            result = await answer
            status = int(result.get("status", 200))
            return result
        except asyncio.CancelledError:  # the caller gave up (a Ray cancel): not the server's
            status = CLIENT_CLOSED
            raise
        finally:
            self.metrics.in_flight.dec()
            seconds = time.perf_counter() - started
            self.metrics.observe_request(route, HANDLE_METHOD, status, seconds)

    async def targets(self, instruction: str) -> dict[str, Any]:
        """``POST /v1/targets`` answered by this replica's app."""
        return await self._call("POST", "/v1/targets", json={"instruction": instruction})

    async def model(self) -> dict[str, Any]:
        """``GET /v1/model`` answered by this replica's app."""
        return await self._call("GET", "/v1/model")

    async def mineclip_rewards(
        self, embeddings: np.ndarray, prompt: str, negative_prompts: list[str] | None = None
    ) -> dict[str, Any]:
        """``POST /v1/mineclip-rewards`` for float32 windows [B, T, E]: ``{"rewards": [B]}``."""
        window = np.ascontiguousarray(embeddings, dtype=np.float32)
        body = {
            "embeddings": window.tolist(),
            "prompt": prompt,
            "negative_prompts": negative_prompts,
        }
        answer = await self._call("POST", "/v1/mineclip-rewards", json=body)
        if "error" not in answer:
            answer["rewards"] = np.asarray(answer["rewards"], dtype=np.float32)
        return answer

    async def _call(self, method: str, path: str, **kwargs: Any) -> dict[str, Any]:
        """A request to this replica's own app (counted there as a handle call)."""
        response = await self._local.request(method, path, **kwargs)
        body: dict[str, Any] = response.json()
        if response.status_code >= 400:
            return {"status": response.status_code, **body}
        return body


def handle_scoped(app: Any) -> Any:
    """``app`` with every request marked as a handle call (``method="handle"`` in metrics)."""

    async def marked(scope: dict[str, Any], receive: Any, send: Any) -> None:
        await app({**scope, HANDLE_SCOPE_KEY: True}, receive, send)

    return marked
