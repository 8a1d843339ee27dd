"""Contract-test fixtures: the app in process (``TestClient``) and a real ``reward-service serve``.

* ``engine`` — one tiny synthetic engine for the session, warmed once; its disk text cache is the
  one the real server reads, so the server's own warm-up is ~66 small file reads.
* ``asgi_api`` — the app with default limits, inside its lifespan for the whole session, through
  a ``TestClient`` (sync calls that return ``httpx.Response``).
* ``server_api`` / ``server_url`` — a real uvicorn process on 127.0.0.1 (SIGTERM at the end),
  pinned to float32 like the engine (the default ``dtype=auto`` may pick bfloat16), so numbers
  can be compared with the in-process engine at 1e-6.
* ``api`` — parametrised over both, for tests of what every deployment must do (the ``server``
  half is marked slow).
* ``run_app`` — build an app with other settings (limits, batching) and run one function against
  it inside its lifespan: ``run_app(fn, limits={"max_frames_per_request": 4})``.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Protocol, TypeVar

import httpx
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from reward_service.app import create_app
from reward_service.config import Settings
from reward_service.engine import RewardEngine
from tests.servers import ServerProcess

READY_TIMEOUT_S = 60.0
CALL_TIMEOUT_S = 60.0

T = TypeVar("T")


class Api(Protocol):
    """What the tests need from a target: sync HTTP calls that return ``httpx.Response``."""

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


def wait_ready(client: TestClient, timeout_s: float = READY_TIMEOUT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        response = client.get("/readyz")
        if response.status_code == 200:
            return
        if time.monotonic() > deadline:
            raise AssertionError(f"/readyz not 200 after {timeout_s} s: {response.text}")
        time.sleep(0.01)


@contextlib.contextmanager
def serve_in_process(app: FastAPI, **options: Any) -> Iterator[TestClient]:
    """Run the app's lifespan and yield a ``TestClient`` talking to it, once it is ready.

    Redirects are not followed (as with a plain ``httpx`` client); ``options`` go to
    ``TestClient`` (``raise_server_exceptions=False`` to see the 500 a bug answers)."""
    with TestClient(app, follow_redirects=False, **options) as client:
        wait_ready(client)
        yield client


class ServerApi:
    """A real server process, through a sync httpx client."""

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
def asgi_api(engine: RewardEngine, contract_cache_dir: Path) -> Iterator[TestClient]:
    with serve_in_process(create_app(make_settings(contract_cache_dir), engine=engine)) as client:
        yield client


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


@pytest.fixture(params=["asgi", pytest.param("server", marks=pytest.mark.slow)])
def api(request: pytest.FixtureRequest) -> Api:
    """The in-process app and the real server, in turn."""
    return request.getfixturevalue(f"{request.param}_api")


AppFunction = Callable[[TestClient, FastAPI], T]


@pytest.fixture
def run_app(engine: RewardEngine, contract_cache_dir: Path) -> Callable[..., Any]:
    """``run_app(fn, **settings)``: a fresh app with these settings, ``fn(client, app)`` inside
    its lifespan (a ``TestClient`` of its own), and the result."""

    def run(fn: AppFunction[T], **overrides: Any) -> T:
        app = create_app(make_settings(contract_cache_dir, **overrides), engine=engine)
        with serve_in_process(app) as client:
            return fn(client, app)

    return run
