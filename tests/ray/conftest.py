"""A real local Ray cluster for the ``ray`` tests: one per session (2 CPUs, as on CI), and one
Serve application of the tiny synthetic model per module that asks for it."""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from tests.servers import free_port

try:
    with warnings.catch_warnings():  # ray.serve's own pydantic models warn when they are defined
        warnings.simplefilter("ignore", DeprecationWarning)
        import ray
        from ray import serve
except ImportError:  # the ray extra is not installed: every test module here skips itself
    ray = serve = None


APP_NAME = "reward-service"


def tiny_settings(cache_dir: Path, **overrides: Any) -> dict[str, Any]:
    """The settings of ``tests.servers.ServerProcess``: tiny synthetic model, float32."""
    return {
        "checkpoint": "synthetic:0",
        "model_preset": "tiny",
        "dtype": "float32",
        "cache_dir": str(cache_dir),
        "log_level": "warning",
        **overrides,
    }


@pytest.fixture(scope="session")
def ray_cluster() -> Iterator[None]:
    """``ray.init(num_cpus=2)``; Serve and Ray are shut down after the session."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield
    finally:
        serve.shutdown()
        ray.shutdown()


@pytest.fixture(scope="session")
def serve_url(ray_cluster: None) -> str:
    """Serve's HTTP proxy on a free loopback port."""
    port = free_port()
    serve.start(http_options={"host": "127.0.0.1", "port": port})
    return f"http://127.0.0.1:{port}"


@contextmanager
def deployed(args: dict[str, Any], name: str = APP_NAME) -> Iterator[None]:
    """The service's Serve application (``build(args)``) as ``name`` at ``/``; deleted after."""
    from reward_service.ray import build

    serve.run(build(args), name=name, route_prefix="/")
    try:
        yield
    finally:
        serve.delete(name)
