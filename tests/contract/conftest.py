"""Contract-test fixtures: the app in process (httpx over ASGI) and a real ``reward-service serve``.

* ``engine`` — one tiny synthetic engine for the session, warmed once; its disk text cache is the
  one the real server reads, so the server's own warm-up is ~66 small file reads.
* ``asgi_api`` — the app with default limits, served in process on a background event loop for the
  whole session, behind a synchronous facade (``.get`` / ``.post`` return ``httpx.Response``).
* ``server_api`` / ``server_url`` — a real uvicorn process on 127.0.0.1 (SIGTERM at the end),
  pinned to float32 like the engine (the default ``dtype=auto`` may pick bfloat16), so numbers
  can be compared with the in-process engine at 1e-6.
* ``api`` — parametrised over both, for tests of what every deployment must do.
* ``run_app`` — build an app with other settings (limits, batching) and run one coroutine against
  it inside its lifespan: ``run_app(fn, limits={"max_frames_per_request": 4})``.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import threading
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from pathlib import Path
from typing import Any, Protocol, TypeVar

import httpx
import pytest
from fastapi import FastAPI

from reward_service.app import create_app
from reward_service.config import Settings
from reward_service.engine import RewardEngine
from tests.servers import ServerProcess

REPO_ROOT = Path(__file__).resolve().parents[2]
READY_TIMEOUT_S = 60.0
CALL_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 10.0

T = TypeVar("T")


class Api(Protocol):
    """What the tests need from a target: sync HTTP calls that return ``httpx.Response``."""

    kind: str

    def request(self, method: str, url: str, **kwargs: Any) -> httpx.Response: ...

    def get(self, url: str, **kwargs: Any) -> httpx.Response: ...

    def post(self, url: str, **kwargs: Any) -> httpx.Response: ...


def make_settings(cache_dir: Path, **overrides: Any) -> Settings:
    """Settings of the tiny synthetic twin (overrides: nested dicts, e.g. ``limits={...}``)."""
    return Settings(
        checkpoint="synthetic:0",
        model_preset="tiny",
        dtype="float32",
        cache_dir=cache_dir,
        **overrides,
    )


async def wait_ready(client: httpx.AsyncClient, timeout_s: float = READY_TIMEOUT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        response = await client.get("/readyz")
        if response.status_code == 200:
            return
        if time.monotonic() > deadline:
            raise AssertionError(f"/readyz not 200 after {timeout_s} s: {response.text}")
        await asyncio.sleep(0.01)


@contextlib.asynccontextmanager
async def serve_in_process(app: FastAPI) -> AsyncIterator[httpx.AsyncClient]:
    """Run the app's lifespan and yield a client talking to it over ASGI, once it is ready."""
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(
            transport=transport, base_url="http://testserver", timeout=CALL_TIMEOUT_S
        ) as client:
            await wait_ready(client)
            yield client


class AsgiApi:
    """One app served in process on an event loop in a background thread; sync facade."""

    kind = "asgi"

    def __init__(self, app: FastAPI) -> None:
        self.app = app
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self.loop.run_forever, name="asgi-app", daemon=True)
        self._stop: asyncio.Event | None = None
        self._main: concurrent.futures.Future[None] | None = None
        self._client: httpx.AsyncClient | None = None

    def start(self) -> None:
        self._thread.start()
        started: concurrent.futures.Future[None] = concurrent.futures.Future()
        self._main = asyncio.run_coroutine_threadsafe(self._serve(started), self.loop)
        started.result(timeout=READY_TIMEOUT_S)

    async def _serve(self, started: concurrent.futures.Future[None]) -> None:
        self._stop = asyncio.Event()
        try:
            async with serve_in_process(self.app) as client:
                self._client = client
                started.set_result(None)
                await self._stop.wait()
        except BaseException as exc:
            if not started.done():
                started.set_exception(exc)
            raise
        finally:
            self._client = None

    def call(self, coro: Awaitable[T]) -> T:
        """Run a coroutine on the app's loop and wait for its result."""

        async def run() -> T:
            return await coro

        return asyncio.run_coroutine_threadsafe(run(), self.loop).result(timeout=CALL_TIMEOUT_S)

    @property
    def client(self) -> httpx.AsyncClient:
        assert self._client is not None, "the in-process app is not running"
        return self._client

    def request(self, method: str, url: str, **kwargs: Any) -> httpx.Response:
        return self.call(self.client.request(method, url, **kwargs))

    def get(self, url: str, **kwargs: Any) -> httpx.Response:
        return self.request("GET", url, **kwargs)

    def post(self, url: str, **kwargs: Any) -> httpx.Response:
        return self.request("POST", url, **kwargs)

    def close(self) -> None:
        if self._stop is not None and self._main is not None:
            self.loop.call_soon_threadsafe(self._stop.set)
            self._main.result(timeout=CALL_TIMEOUT_S)
            asyncio.run_coroutine_threadsafe(
                self.loop.shutdown_default_executor(), self.loop
            ).result(timeout=CALL_TIMEOUT_S)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(timeout=STOP_TIMEOUT_S)
        self.loop.close()


class ServerApi:
    """A real server process, through a sync httpx client."""

    kind = "server"

    def __init__(self, base_url: str) -> None:
        self.base_url = base_url
        self.client = httpx.Client(base_url=base_url, timeout=CALL_TIMEOUT_S)

    def request(self, method: str, url: str, **kwargs: Any) -> httpx.Response:
        return self.client.request(method, url, **kwargs)

    def get(self, url: str, **kwargs: Any) -> httpx.Response:
        return self.request("GET", url, **kwargs)

    def post(self, url: str, **kwargs: Any) -> httpx.Response:
        return self.request("POST", url, **kwargs)

    def close(self) -> None:
        self.client.close()


@pytest.fixture(scope="session")
def contract_cache_dir(tiny_cache_dir: Path) -> Path:
    """The service's cache_dir (text features live in ``<cache_dir>/text``, as in ``serve``): the
    session's tiny one, which ``engine`` has filled before any server warms up from it."""
    return tiny_cache_dir


@pytest.fixture(scope="session")
def engine(tiny_engine: RewardEngine) -> RewardEngine:
    """The session's tiny synthetic engine, warm; shared by every in-process app and the oracle."""
    return tiny_engine


@pytest.fixture(scope="session")
def asgi_api(engine: RewardEngine, contract_cache_dir: Path) -> Iterator[AsgiApi]:
    api = AsgiApi(create_app(make_settings(contract_cache_dir), engine=engine))
    api.start()
    try:
        yield api
    finally:
        api.close()


@pytest.fixture(scope="session")
def server_url(
    engine: RewardEngine, contract_cache_dir: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[str]:
    """Base URL of ``reward-service serve --checkpoint synthetic:0 --model-preset tiny``.

    Depends on ``engine`` so the shared disk text cache is filled before the server warms up.
    """
    log_path = tmp_path_factory.mktemp("server") / "server.log"
    server = ServerProcess(contract_cache_dir, log_path=log_path)
    try:
        server.start(timeout_s=READY_TIMEOUT_S)
        yield server.url
    finally:
        server.stop()


@pytest.fixture(scope="session")
def server_api(server_url: str) -> Iterator[ServerApi]:
    api = ServerApi(server_url)
    try:
        yield api
    finally:
        api.close()


@pytest.fixture(params=["asgi", "server"])
def api(request: pytest.FixtureRequest) -> Api:
    """The in-process app and the real server, in turn."""
    return request.getfixturevalue(f"{request.param}_api")


AppCoroutine = Callable[[httpx.AsyncClient, FastAPI], Awaitable[T]]


@pytest.fixture
def run_app(engine: RewardEngine, contract_cache_dir: Path) -> Callable[..., Any]:
    """``run_app(fn, **settings)``: a fresh app with these settings, ``await fn(client, app)``
    inside its lifespan (on a new event loop), and the result."""

    def run(fn: AppCoroutine[T], **overrides: Any) -> T:
        app = create_app(make_settings(contract_cache_dir, **overrides), engine=engine)

        async def main() -> T:
            async with serve_in_process(app) as client:
                return await fn(client, app)

        return asyncio.run(main())

    return run
