"""A minimal HTTP client for ``evaluate``: ``/v1/model`` and ``/v1/rewards`` with maps.

``evaluate`` measures whatever a service serves, so it talks to it as any user would, over HTTP
(httpx, JSON with base64 raw frames), and imports nothing of the server. Requests are split to
the limits ``/v1/model`` advertises.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Sequence
from typing import Any

import httpx
import numpy as np

from ..errors import InvalidInputError

__all__ = ["MapsClient"]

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

    def maps(self, frames: np.ndarray, targets: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        """float32 maps [N, rows, cols] and focal rewards [N] for frames uint8 [N, H, W, 3]."""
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
        return np.stack(maps), np.asarray(rewards, dtype=np.float32)
