"""What the client needs to know about the service it talks to, read once from ``/v1/model``.

The patch grid (the maps' shape), the model's input size (frames are downsized to it before
sending) and the request limits (a call is split into requests that fit them) are the server's
facts, not the client's: an OpenCLIP backend at 240×320 has a 15×20 grid, and an operator may
lower the body limit. Older servers that advertise no input size or limits still work: frames
are then sent as they are and a refused request is split in halves.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class RequestLimits:
    """The service's per-request bounds (``limits`` in ``/v1/model``; ``None`` = not said)."""

    max_body_bytes: int | None = None
    max_frames_per_request: int | None = None
    max_image_pixels: int | None = None
    max_request_pixels: int | None = None

    @classmethod
    def from_json(cls, value: Any) -> RequestLimits:
        value = value if isinstance(value, dict) else {}

        def number(name: str) -> int | None:
            given = value.get(name)
            return int(given) if isinstance(given, int | float) and given > 0 else None

        return cls(
            max_body_bytes=number("max_body_bytes"),
            max_frames_per_request=number("max_frames_per_request"),
            max_image_pixels=number("max_image_pixels"),
            max_request_pixels=number("max_request_pixels"),
        )


@dataclass(frozen=True)
class ServerInfo:
    """The parts of ``/v1/model`` that shape requests and results.

    Attributes:
        grid: (rows, columns) of every confidence map.
        input_size: (height, width) the model sees; ``None`` when the server does not say.
        embed_dim: width of CLS embeddings.
        limits: request bounds.
        synthetic: untrained weights (the rewards are meaningless).
        backend: the server's ``--backend`` kind (``"mineclip"``, ``"openclip"``); ``None``
            when an older server does not say (those serve MineCLIP only).
        architecture: the model architecture (``"ViT-B-16"`` for ``openclip:ViT-B-16``).
    """

    grid: tuple[int, int]
    input_size: tuple[int, int] | None
    embed_dim: int | None
    limits: RequestLimits
    synthetic: bool
    backend: str | None = None
    architecture: str | None = None

    @classmethod
    def from_json(cls, model: dict[str, Any]) -> ServerInfo:
        rows, columns = model["grid"]
        size = model.get("input_size")
        embed_dim = model.get("embed_dim")
        return cls(
            grid=(int(rows), int(columns)),
            input_size=(int(size[0]), int(size[1])) if size else None,
            embed_dim=int(embed_dim) if embed_dim else None,
            limits=RequestLimits.from_json(model.get("limits")),
            synthetic=bool(model.get("synthetic", False)),
            backend=text(model.get("backend")),
            architecture=text(model.get("architecture")),
        )


def text(value: Any) -> str | None:
    return value if isinstance(value, str) and value else None
