"""Request and response encoding (msgpack by default, JSON on request); shared by both clients."""

from __future__ import annotations

import base64
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

MSGPACK = "application/msgpack"
JSON = "application/json"


@dataclass(frozen=True)
class ModelSummary:
    """Which weights answered; ``synthetic`` = untrained, the rewards are meaningless."""

    name: str
    fingerprint: str
    weights: str
    synthetic: bool


@dataclass(frozen=True)
class TopWords:
    """One frame's most likely vocabulary words at each patch (``top_words=k``): what the
    target competes with, from the softmax that makes its map.

    Attributes:
        words: the words that rank in some patch's top k, in the vocabulary's order.
        indices: int [rows, columns, k] positions in ``words``, most likely first.
        probs: float32 [rows, columns, k] their probabilities, descending at every patch.
    """

    words: tuple[str, ...]
    indices: np.ndarray
    probs: np.ndarray

    def at(self, row: int, column: int) -> list[tuple[str, float]]:
        """The (word, probability) pairs of one patch, most likely first."""
        pairs = zip(self.indices[row, column], self.probs[row, column], strict=True)
        return [(self.words[int(i)], float(p)) for i, p in pairs]


@dataclass(frozen=True)
class RewardResult:
    """Per-frame results, in frame order.

    Attributes:
        rewards: float32 [N] focal rewards.
        maps: float32 [N, rows, columns] target probabilities (the server's patch grid, 10×16
            for MineCLIP), or ``None`` if not requested.
        targets: the resolved target of each frame.
        embeddings: float32 [N, E] CLS embeddings when ``return_embeddings=True``.
        model: the weights that produced them.
        timings_ms: server-side timings.
        top_words: one :class:`TopWords` per frame when ``top_words=k`` was asked for.
        warnings: the service's words about the frames (e.g. ones it stretched to another
            aspect ratio); frame indices count within each request of the call.
    """

    rewards: np.ndarray
    maps: np.ndarray | None
    targets: list[str]
    embeddings: np.ndarray | None
    model: ModelSummary
    timings_ms: dict[str, float] = field(default_factory=dict)
    top_words: list[TopWords] | None = None
    warnings: tuple[str, ...] = ()

    @property
    def synthetic(self) -> bool:
        return self.model.synthetic


@dataclass(frozen=True)
class EmbeddingsResult:
    """CLS image embeddings of frames, in frame order.

    Attributes:
        embeddings: float32 [N, E] (E = ``embed_dim`` of ``/v1/model``; 512 for MineCLIP).
        model: the weights that produced them.
        timings_ms: server-side timings.
        warnings: the service's words about the frames (see :class:`RewardResult`).
    """

    embeddings: np.ndarray
    model: ModelSummary
    timings_ms: dict[str, float] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()

    @property
    def synthetic(self) -> bool:
        return self.model.synthetic


def as_frames(frames: Any) -> np.ndarray:
    """uint8 RGB frames as one contiguous [N, H, W, 3] array (a single frame is [1, H, W, 3])."""
    if isinstance(frames, list | tuple):
        frames = np.stack([np.asarray(f) for f in frames]) if frames else np.zeros((0, 0, 0, 3))
    array = np.asarray(frames)
    if array.ndim == 3:
        array = array[None]
    if array.dtype != np.uint8:
        raise TypeError(f"frames must be uint8 RGB, got {array.dtype}")
    if array.ndim != 4 or array.shape[-1] != 3:
        raise ValueError(f"frames must be [N, H, W, 3] RGB, got shape {list(array.shape)}")
    return np.ascontiguousarray(array)


def task_fields(
    instruction: str | None,
    instructions: list[str] | None,
    target: str | None,
    targets: list[str] | None,
) -> dict[str, Any]:
    given = {
        "instruction": instruction,
        "instructions": instructions,
        "target": target,
        "targets": targets,
    }
    chosen = {k: v for k, v in given.items() if v is not None}
    if len(chosen) != 1:
        raise ValueError("give exactly one of instruction, instructions, target, targets")
    return {k: list(v) if isinstance(v, list | tuple) else v for k, v in chosen.items()}


def _frames_field(frames: np.ndarray, fmt: str) -> Any:
    """Frames as the request's ``frames`` field: one raw block (msgpack) or base64 raw frames."""
    if fmt == "msgpack":
        return {"data": frames.tobytes(), "shape": list(frames.shape)}
    shape = list(frames.shape[1:])
    return [{"raw": base64.b64encode(f.tobytes()).decode(), "shape": shape} for f in frames]


def _body(payload: dict[str, Any], fmt: str) -> tuple[bytes, dict[str, str]]:
    if fmt == "msgpack":
        body = msgpack.packb(payload, use_bin_type=True)
        return body, {"Content-Type": MSGPACK, "Accept": MSGPACK}
    return json.dumps(payload).encode(), {"Content-Type": JSON, "Accept": JSON}


def encode_rewards_request(
    frames: np.ndarray, task: dict[str, Any], options: dict[str, Any], fmt: str
) -> tuple[bytes, dict[str, str]]:
    """Body and headers of a /v1/rewards request."""
    return _body({"frames": _frames_field(frames, fmt), **task, "options": options}, fmt)


def encode_embeddings_request(frames: np.ndarray, fmt: str) -> tuple[bytes, dict[str, str]]:
    """Body and headers of a /v1/embeddings request."""
    return _body({"frames": _frames_field(frames, fmt)}, fmt)


def _block(value: Any) -> np.ndarray | None:
    if value is None:
        return None
    return np.frombuffer(value["data"], dtype="<f4").reshape(value["shape"]).astype(np.float32)


def _uint16_block(value: Any) -> np.ndarray:
    return np.frombuffer(value["data"], dtype="<u2").reshape(value["shape"])


def _floats(value: Any) -> np.ndarray | None:
    return None if value is None else np.asarray(value, dtype=np.float32)


def _indices(value: Any) -> np.ndarray:
    return np.asarray(value, dtype=np.uint16)


@dataclass(frozen=True)
class ArrayForm:
    """How an answer carries its arrays, and how to read them back (``None`` stays ``None``):
    msgpack's byte blocks (:data:`BLOCKS`), or JSON's nested lists and a Ray handle's numpy
    arrays (:data:`VALUES`). The server builds every transport's answer with one conversion
    (``reward_service/api/convert.py``); these decoders read every one."""

    floats: Callable[[Any], np.ndarray | None]
    indices: Callable[[Any], np.ndarray]


BLOCKS = ArrayForm(_block, _uint16_block)
VALUES = ArrayForm(_floats, _indices)


def _top_words(value: dict[str, Any], form: ArrayForm) -> TopWords:
    return TopWords(
        words=tuple(value["words"]),
        indices=form.indices(value["indices"]),
        probs=form.floats(value["probs"]),  # type: ignore[arg-type]
    )


def _summary(value: dict[str, Any]) -> ModelSummary:
    return ModelSummary(
        name=value["name"],
        fingerprint=value["fingerprint"],
        weights=value.get("weights", "synthetic" if value.get("synthetic") else "official"),
        synthetic=bool(value["synthetic"]),
    )


def rewards_from_columns(data: dict[str, Any], form: ArrayForm) -> RewardResult:
    """A rewards answer of columns (msgpack's, or a Ray handle's) → :class:`RewardResult`."""
    top = data.get("top_words")
    return RewardResult(
        rewards=form.floats(data["rewards"]),  # type: ignore[arg-type]
        maps=form.floats(data.get("maps")),
        targets=list(data["targets"]),
        embeddings=form.floats(data.get("embeddings")),
        model=_summary(data["model"]),
        timings_ms=dict(data.get("timings_ms", {})),
        top_words=[_top_words(t, form) for t in top] if top is not None else None,
        warnings=tuple(data.get("warnings") or ()),
    )


def embeddings_from_answer(data: dict[str, Any], form: ArrayForm) -> EmbeddingsResult:
    """An embeddings answer (any transport's) → :class:`EmbeddingsResult`."""
    embeddings = form.floats(data["embeddings"])
    assert embeddings is not None
    return EmbeddingsResult(
        embeddings,
        _summary(data["model"]),
        dict(data.get("timings_ms", {})),
        warnings=tuple(data.get("warnings") or ()),
    )


def decode_rewards_response(content: bytes, content_type: str) -> RewardResult:
    if content_type.startswith(MSGPACK):
        return rewards_from_columns(msgpack.unpackb(content, raw=False), BLOCKS)
    data = json.loads(content)
    results = data["results"]
    maps = [r["map"] for r in results]
    embeddings = [r.get("embedding") for r in results]
    top = [r.get("top_words") for r in results]
    return RewardResult(
        rewards=np.asarray([r["reward"] for r in results], dtype=np.float32),
        maps=np.asarray(maps, dtype=np.float32) if all(m is not None for m in maps) else None,
        targets=[r["target"] for r in results],
        embeddings=(
            np.asarray(embeddings, dtype=np.float32)
            if results and all(e is not None for e in embeddings)
            else None
        ),
        model=_summary(data["model"]),
        timings_ms=data.get("timings_ms", {}),
        top_words=(
            [_top_words(t, VALUES) for t in top]
            if results and all(t is not None for t in top)
            else None
        ),
        warnings=tuple(data.get("warnings") or ()),
    )


def decode_embeddings_response(content: bytes, content_type: str) -> EmbeddingsResult:
    if content_type.startswith(MSGPACK):
        return embeddings_from_answer(msgpack.unpackb(content, raw=False), BLOCKS)
    return embeddings_from_answer(json.loads(content), VALUES)


def _summed_timings(parts: Sequence[RewardResult | EmbeddingsResult]) -> dict[str, float]:
    timings: dict[str, float] = {}
    for part in parts:
        for key, value in part.timings_ms.items():
            timings[key] = timings.get(key, 0.0) + float(value)
    return timings


def joined_rewards(parts: Sequence[RewardResult]) -> RewardResult:
    """The results of consecutive chunks of one call as one result (server timings summed)."""
    if len(parts) == 1:
        return parts[0]
    maps = [p.maps for p in parts if p.maps is not None]
    embeddings = [p.embeddings for p in parts if p.embeddings is not None]
    top = [p.top_words for p in parts if p.top_words is not None]
    return RewardResult(
        rewards=np.concatenate([p.rewards for p in parts]),
        maps=np.concatenate(maps) if len(maps) == len(parts) else None,
        targets=[t for p in parts for t in p.targets],
        embeddings=np.concatenate(embeddings) if len(embeddings) == len(parts) else None,
        model=parts[0].model,
        timings_ms=_summed_timings(parts),
        top_words=[t for words in top for t in words] if len(top) == len(parts) else None,
        warnings=tuple(w for p in parts for w in p.warnings),
    )


def joined_embeddings(parts: Sequence[EmbeddingsResult]) -> EmbeddingsResult:
    """The embeddings of consecutive chunks of one call as one result."""
    if len(parts) == 1:
        return parts[0]
    return EmbeddingsResult(
        np.concatenate([p.embeddings for p in parts]),
        parts[0].model,
        _summed_timings(parts),
        warnings=tuple(w for p in parts for w in p.warnings),
    )


def encode_mineclip_request(
    embeddings: np.ndarray, prompt: str, negative_prompts: list[str] | None
) -> tuple[bytes, dict[str, str]]:
    window = np.ascontiguousarray(embeddings, dtype="<f4")
    if window.ndim != 3:
        raise ValueError(f"embeddings must be [B, T, E], got shape {list(window.shape)}")
    payload = {
        "embeddings": {"data": window.tobytes(), "shape": list(window.shape)},
        "prompt": prompt,
        "negative_prompts": negative_prompts,
    }
    return msgpack.packb(payload, use_bin_type=True), {"Content-Type": MSGPACK, "Accept": MSGPACK}


def decode_mineclip_response(content: bytes, content_type: str) -> np.ndarray:
    if content_type.startswith(MSGPACK):
        data = msgpack.unpackb(content, raw=False)
        block = _block(data["rewards"])
        assert block is not None
        return block
    return np.asarray(json.loads(content)["rewards"], dtype=np.float32)
