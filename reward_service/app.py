"""Composition root: builds the engine from Settings and wires the FastAPI app around it.

``create_app(settings, engine=...)`` lets tests inject a tiny engine; ``serve`` passes none and the
lifespan loads the configured weights (in a thread), starts the batcher and warms the default
vocabulary in the background (``/readyz`` turns 200 when that is done).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.utils import get_openapi

from . import __version__
from .api import schemas
from .api.auth import ApiKeyAuth
from .api.errors import install_error_handlers
from .api.guard import BodyBudget, RequestGuard
from .api.metrics import Metrics
from .api.observe import RequestObserver
from .api.routes import ROUTERS
from .backends.registry import backend_kind
from .config import Settings
from .engine import RewardEngine
from .options import HEAP_CHECK_S, HEAP_MAX_FREE_BYTES
from .server.allocator import AllocatorTrimmer
from .serving.service import RewardService, model_thread
from .targets import LLMResolver, TargetResolver
from .text.vocabulary import read_vocabulary_file

log = logging.getLogger("reward_service")

EXTRA_SCHEMAS = (
    schemas.RewardsRequest,
    schemas.MineclipRewardsRequest,
    schemas.TargetsRequest,
    schemas.VisualizeRequest,
    schemas.ErrorResponse,
)


def build_engine(settings: Settings) -> RewardEngine:
    """Load the configured backend into a RewardEngine (slow: run it off the event loop).

    The backend's row in :data:`~reward_service.backends.registry.BACKENDS` builds it and names
    the target resolver's domain (Minecraft knowledge for MineCLIP, general rules otherwise).
    """
    kind = backend_kind(settings.backend)
    llm = None
    if settings.llm.base_url:
        key = settings.llm.api_key.get_secret_value() if settings.llm.api_key else None
        llm = LLMResolver(
            settings.llm.base_url,
            settings.llm.model,
            key,
            settings.llm.timeout_s,
            max_concurrent_calls=settings.llm.max_concurrent_calls,
            circuit_failures=settings.llm.circuit_failures,
            circuit_open_s=settings.llm.circuit_open_s,
            domain=kind.domain,
        )
    engine = RewardEngine(
        kind.build(settings),
        batch_invariant=settings.batch_invariant,
        progress=False,  # the server logs; in-process users get the bar
        cache_dir=Path(settings.cache_dir) / "text",
        text_cache_disk_bytes=settings.limits.max_text_cache_bytes,
        resolver=TargetResolver(llm=llm, domain=kind.domain),
    )
    if settings.vocabulary_file is not None:
        engine.text.default_vocabulary = read_vocabulary_file(settings.vocabulary_file)
    return engine


def _log_loaded(engine: RewardEngine, seconds: float) -> None:
    info = engine.info
    log.info(
        "model %s loaded from %s in %.1f s: weights=%s fingerprint=%s device=%s dtype=%s",
        info.name,
        info.source,
        seconds,
        info.weights,
        info.fingerprint,
        info.device,
        info.dtype,
    )
    if info.synthetic:
        log.warning("=" * 72)
        log.warning("SYNTHETIC WEIGHTS (%s): the model is UNTRAINED.", info.source)
        log.warning("Maps and rewards are noise; every response says synthetic=true.")
        log.warning("=" * 72)
    elif info.weights == "unverified":
        log.warning(
            "unverified weights (%s, %s): their origin is the user's word, not a known digest",
            info.source,
            info.fingerprint,
        )


def _custom_openapi(app: FastAPI) -> Callable[[], dict[str, Any]]:
    """The generated schema plus the request models of routes that parse bodies themselves."""

    def openapi() -> dict[str, Any]:
        if app.openapi_schema:
            return app.openapi_schema
        spec = get_openapi(
            title=app.title, version=app.version, description=app.description, routes=app.routes
        )
        components = spec.setdefault("components", {}).setdefault("schemas", {})
        for model in EXTRA_SCHEMAS:
            schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
            for name, definition in schema.pop("$defs", {}).items():
                components.setdefault(name, definition)
            components[model.__name__] = schema
        app.openapi_schema = spec
        return spec

    return openapi


def drain_app(app: Any) -> bool:
    """Start draining the service an app built by :func:`create_app` runs (what SIGTERM does):
    readiness false, new work refused, queued work finishing. ``app`` may be wrapped (anything
    with the app's ``state``). Returns whether this call started the drain (``False``: no
    service yet, or already draining)."""
    service: RewardService | None = getattr(getattr(app, "state", None), "service", None)
    if service is None or service.draining:
        return False
    service.drain()
    return True


def create_app(
    settings: Settings | None = None, *, engine: RewardEngine | None = None, warm_up: bool = True
) -> FastAPI:
    """Build the ASGI app.

    Args:
        settings: configuration; default from the environment.
        engine: an already-built engine (tests use a tiny one); default: load from settings.
        warm_up: compute the default vocabulary in the background after start-up.
    """
    settings = settings or Settings()
    metrics = Metrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        started = time.perf_counter()
        executor = model_thread()  # every torch op of the process runs on this one thread
        loop = asyncio.get_running_loop()
        loaded = (
            engine
            if engine is not None
            else await loop.run_in_executor(executor, build_engine, settings)
        )
        _log_loaded(loaded, time.perf_counter() - started)
        service = RewardService(loaded, settings, executor=executor, on_batch=metrics.observe_batch)
        metrics.attach(service)
        await service.start(warm_up=warm_up and not loaded.ready)
        app.state.service = service
        trimmer = asyncio.create_task(AllocatorTrimmer(HEAP_MAX_FREE_BYTES, HEAP_CHECK_S).run())
        try:
            yield
        finally:
            trimmer.cancel()
            log.info("shutting down: draining in-flight requests")
            await service.stop(drain_timeout_s=settings.shutdown_grace_s)
            app.state.service = None

    app = FastAPI(
        title="reward-service",
        version=__version__,
        description=(
            "COPL focal rewards from a vision-language backend (GET /v1/model names it, its "
            "grid, embed_dim and input_size): per-frame confidence maps of a target object and "
            "a Gaussian-centred reward, plus the MineCLIP video reward baseline where the "
            "backend has one. Responses say whether the weights are official, unverified or "
            "synthetic (untrained)."
        ),
        lifespan=lifespan,
        # Starlette's trailing-slash redirect builds its Location from the request's Host
        # header (an open redirect behind a proxy that passes Host on): answer 404 instead.
        redirect_slashes=False,
        # served by api/routes/inspector.py from packaged assets (no CDN), as matched routes
        docs_url=None,
        redoc_url=None,
        openapi_url=None,
    )
    app.state.settings = settings
    app.state.metrics = metrics
    app.state.service = None
    install_error_handlers(app)
    app.add_middleware(
        RequestGuard,
        max_body_bytes=settings.limits.max_body_bytes,
        body_timeout_s=settings.connections.body_timeout_s,
        budget=BodyBudget(settings.connections.max_buffered_body_bytes),
    )
    keys = settings.auth.keys()
    if keys:
        app.add_middleware(ApiKeyAuth, keys=keys)  # outside the guard: no body read without a key
    if settings.auth.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.auth.cors_origins,
            allow_methods=["GET", "POST"],
            allow_headers=["Authorization", "X-API-Key", "Content-Type", "X-Request-ID"],
        )

    app.add_middleware(RequestObserver, metrics=metrics)  # outermost: ids every answer

    for router in ROUTERS:
        app.include_router(router)
    app.openapi = _custom_openapi(app)  # type: ignore[method-assign]
    return app
