"""Drives a real Docker engine and Compose from tests: the docker CLI and `docker compose`
(the v2 plugin) or `docker-compose` (v1), whichever is installed, at ``$DOCKER_HOST``."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from tests.paths import REPO

IMAGE = "reward-service:cpu"
PROJECT = "reward-service-docker-test"  # fixed: a crashed run's leftovers are removed next time


def run(
    args: Sequence[str],
    *,
    env: Mapping[str, str] | None = None,
    timeout_s: float = 120.0,
    check: bool = True,
    log: Path | None = None,
) -> subprocess.CompletedProcess[str]:
    """Run a command in the repository; raise with its output's tail if it fails."""
    result = subprocess.run(
        list(args),
        cwd=REPO,
        env={**os.environ, **(env or {})},
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    output = result.stdout + result.stderr
    if log is not None:
        with log.open("a") as handle:
            handle.write(f"$ {' '.join(args)}\n{output}\n")
    if check and result.returncode != 0:
        raise AssertionError(f"{' '.join(args)} exited {result.returncode}:\n{output[-6000:]}")
    return result


def compose_command() -> list[str] | None:
    """``docker compose`` if the plugin is there, else ``docker-compose``, else None."""
    if shutil.which("docker") is not None:
        probe = subprocess.run(["docker", "compose", "version"], capture_output=True)
        if probe.returncode == 0:
            return ["docker", "compose"]
    if shutil.which("docker-compose") is not None:
        return ["docker-compose"]
    return None


def unavailable_reason() -> str | None:
    """Why the Docker tests cannot run here, or None when client, Compose and daemon work."""
    if shutil.which("docker") is None:
        return "no docker client on PATH"
    if compose_command() is None:
        return "neither `docker compose` nor `docker-compose` is installed"
    probe = subprocess.run(
        ["docker", "info", "--format", "{{.ServerVersion}}"], capture_output=True, text=True
    )
    if probe.returncode != 0:
        where = os.environ.get("DOCKER_HOST", "the default socket")
        return f"no Docker daemon answers at {where}: {probe.stderr.strip()[:300]}"
    return None


def inspect(container: str) -> dict:
    return json.loads(run(["docker", "inspect", container]).stdout)[0]


class ComposeStack:
    """The repository's compose.yaml as one project, with the given variables, its service
    published on ``port`` (of 127.0.0.1, compose.yaml's default address)."""

    def __init__(self, env: Mapping[str, str], log: Path, port: int) -> None:
        compose = compose_command()
        assert compose is not None
        self.base = [*compose, "-p", PROJECT, "-f", str(REPO / "compose.yaml")]
        self.env = {**env, "REWARD_PUBLISH_PORT": str(port)}
        self.log, self.port = log, port
        self.url = f"http://127.0.0.1:{port}"

    def __call__(self, *args: str, timeout_s: float = 300.0, check: bool = True):
        return run(
            [*self.base, *args], env=self.env, timeout_s=timeout_s, check=check, log=self.log
        )

    def container(self, service: str) -> str:
        """The id of ``service``'s container (running or exited)."""
        ids = self("ps", "-a", "-q", service).stdout.split()
        assert len(ids) == 1, f"{service}: containers {ids}"
        return ids[0]

    def logs(self, service: str) -> str:
        result = self("logs", "--no-color", service, check=False)
        return result.stdout + result.stderr

    def wait_healthy(self, service: str, timeout_s: float) -> None:
        """Poll the image's HEALTHCHECK status until healthy; fail with the logs otherwise."""
        deadline = time.monotonic() + timeout_s
        status = "no container"
        while time.monotonic() < deadline:
            state = inspect(self.container(service))["State"]
            status = state.get("Health", {}).get("Status", "no healthcheck")
            if status == "healthy":
                return
            if state["Status"] in ("exited", "dead"):
                break
            time.sleep(2)
        raise AssertionError(
            f"{service} is {status} after at most {timeout_s:.0f} s:\n{self.logs(service)[-6000:]}"
        )

    def down(self) -> None:
        self("down", "-v", "--remove-orphans", check=False)
