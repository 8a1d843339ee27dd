"""The servers ``evaluate`` talks to: a minimal HTTP client (``/v1/model`` and ``/v1/rewards``
with maps), and the synthetic-weights baseline's server it starts.

``evaluate`` measures whatever a service serves, so it talks to it as any user would, over HTTP
(httpx, JSON with base64 raw frames) and imports none of its internals (the baseline server is a
`reward-service serve` subprocess, started by :class:`~reward_service.testing.ServerProcess`).
Requests are split to the limits ``/v1/model`` advertises.
"""

from __future__ import annotations

import base64
import json
import tempfile
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from ..errors import InvalidInputError

__all__ = ["MapsClient", "check_synthetic", "synthetic_server"]

SYNTHETIC_READY_S = 600.0  # a cold start computes the vocabulary's prompt ensembles

REQUEST_FRAMES = 16
"""Frames per request at most (fewer if the service's limits say so)."""

TIMEOUT_S = 300.0  # a cold text-feature computation for new words can take minutes on 2 cores


class MapsClient:
    """Maps and focal rewards of uint8 frames for one target word per frame."""

    def __init__(self, url: str, *, kernel: str = "gaussian", timeout_s: float = TIMEOUT_S):
        self.url = url.rstrip("/")
        self.kernel = kernel
        self._http = httpx.Client(timeout=timeout_s)
        self.model = self._get("/v1/model")
        limits = self.model.get("limits") or {}
        self.grid: tuple[int, int] = (int(self.model["grid"][0]), int(self.model["grid"][1]))
        self.max_frames = min(REQUEST_FRAMES, int(limits.get("max_frames_per_request", 16)))
        self.max_body_bytes = int(limits.get("max_body_bytes", 64 * 1024 * 1024))

    def close(self) -> None:
        self._http.close()

    def _get(self, path: str) -> dict[str, Any]:
        try:
            response = self._http.get(self.url + path)
        except httpx.TransportError as exc:
            raise InvalidInputError(f"cannot reach the service at {self.url}: {exc}") from exc
        return self._json(response, path)

    def _json(self, response: httpx.Response, path: str) -> dict[str, Any]:
        if response.status_code != 200:
            try:
                message = response.json()["error"]["message"]
            except (ValueError, KeyError, TypeError):
                message = response.text[:300]
            raise InvalidInputError(f"{self.url}{path}: {response.status_code} {message}")
        result: dict[str, Any] = response.json()
        return result

    def maps(
        self,
        frames: np.ndarray,
        targets: Sequence[str],
        on_sent: Callable[[int], object] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """float32 maps [N, rows, cols] and focal rewards [N] for frames uint8 [N, H, W, 3];
        ``on_sent(n)`` after each request of n frames (a progress bar)."""
        per_frame = frames[0].nbytes * 4 // 3 + 256  # base64 and the JSON around it
        step = max(1, min(self.max_frames, (self.max_body_bytes - 4096) // per_frame))
        maps, rewards = [], []
        for start in range(0, len(frames), step):
            chunk = frames[start : start + step]
            body = {
                "frames": [
                    {"raw": base64.b64encode(f.tobytes()).decode(), "shape": list(f.shape)}
                    for f in chunk
                ],
                "targets": list(targets[start : start + step]),
                "options": {"return_maps": True, "kernel": self.kernel},
            }
            try:
                response = self._http.post(
                    self.url + "/v1/rewards",
                    content=json.dumps(body),
                    headers={"content-type": "application/json"},
                )
            except httpx.TransportError as exc:
                raise InvalidInputError(f"cannot reach the service at {self.url}: {exc}") from exc
            results = self._json(response, "/v1/rewards")["results"]
            maps += [np.asarray(r["map"], dtype=np.float32) for r in results]
            rewards += [float(r["reward"]) for r in results]
            if on_sent is not None:
                on_sent(len(chunk))
        return np.stack(maps), np.asarray(rewards, dtype=np.float32)


@contextmanager
def synthetic_server(model: dict[str, Any], cache_dir: Path) -> Iterator[str]:
    """``reward-service serve --checkpoint synthetic:0`` of the model's backend, architecture
    and input size on 127.0.0.1; yields its URL."""
    from ..testing import ServerProcess

    backend, arch = model.get("backend", "mineclip"), str(model.get("architecture", ""))
    if backend == "openclip":
        height, width = model["input_size"]
        args: tuple[str, ...] = (
            "--backend",
            f"openclip:{arch}",
            "--input-size",
            f"{height}x{width}",
        )
        preset = "attn"
    else:
        args, preset = (), arch.removeprefix("mineclip-") or "attn"
    cache_dir.mkdir(parents=True, exist_ok=True)
    log = Path(tempfile.mkdtemp(prefix="evaluate-")) / "synthetic-server.log"
    server = ServerProcess(cache_dir, args=args, preset=preset, log_path=log)
    try:
        server.start(timeout_s=SYNTHETIC_READY_S)
    except (RuntimeError, TimeoutError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InvalidInputError(
            f"the synthetic baseline's server did not start ({first}); its log: {log}"
        ) from exc
    try:
        yield server.url
    finally:
        server.stop()


def check_synthetic(model: dict[str, Any], synthetic: dict[str, Any], url: str) -> None:
    """The synthetic baseline must be untrained weights of the model's own architecture, grid
    and input size; :class:`InvalidInputError` naming the difference otherwise."""
    if not synthetic.get("synthetic"):
        raise InvalidInputError(f"--synthetic-url {url} serves real weights, not synthetic ones")
    for key in ("name", "grid", "input_size"):
        if synthetic.get(key) != model.get(key):
            raise InvalidInputError(
                f"--synthetic-url {url} serves {key} {synthetic.get(key)}, the model "
                f"{model.get(key)}: the baseline must be the same architecture and input size"
            )
