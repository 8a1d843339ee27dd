"""The structure of a reply, the same for every transport: HTTP JSON, HTTP msgpack, a Ray handle.

The three carry the same fields (``reward_service/api/convert.py`` builds each response for all
three) in three forms: JSON one ``results`` entry per frame and arrays as nested lists, msgpack
columns and arrays as byte blocks, a handle's reply columns and numpy arrays. :func:`columns`
turns a JSON reply into columns by the schema's own names and :func:`structure` reduces any
reply to its keys, the shapes of its arrays and the types of its other values, so two
transports' replies compare equal exactly when they carry the same fields.
"""

from __future__ import annotations

import base64
from typing import Any

import httpx
import msgpack
import numpy as np

MSGPACK = "application/msgpack"

# RewardsResponse's per-frame fields (RewardResultModel) and the columns msgpack names them by.
JSON_FRAME_FIELDS = {
    "reward": "rewards",
    "target": "targets",
    "map": "maps",
    "embedding": "embeddings",
    "top_words": "top_words",
}


def columns(answer: dict[str, Any]) -> dict[str, Any]:
    """A JSON reply with ``results`` as columns (a per-frame field that is ``None`` in every
    frame becomes one ``None``; a field this table does not know keeps its own name)."""
    if "results" not in answer:
        return answer
    rows = answer["results"]
    out = {key: value for key, value in answer.items() if key != "results"}
    names = {name for row in rows for name in row}
    for name in names:
        values = [row.get(name) for row in rows]
        column = JSON_FRAME_FIELDS.get(name, name)
        out[column] = None if all(v is None for v in values) else values
    return out


def _is_block(value: Any) -> bool:
    return isinstance(value, dict) and isinstance(value.get("data"), bytes) and "shape" in value


def _numeric(value: list[Any]) -> bool:
    try:
        return np.asarray(value).dtype.kind in "fiub"
    except ValueError:  # ragged
        return False


def structure(value: Any) -> Any:
    """Keys, array shapes and value types of a reply (arrays: ``("array", shape)`` whether
    they are nested lists, msgpack blocks or numpy arrays)."""
    if value is None:
        return None
    if isinstance(value, np.ndarray):
        return ("array", tuple(value.shape))
    if _is_block(value):
        return ("array", tuple(value["shape"]))
    if isinstance(value, dict):
        return {key: structure(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        if value and _numeric(list(value)):
            return ("array", np.asarray(value).shape)
        return [structure(item) for item in value]
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int | float):
        return "number"
    return type(value).__name__


def assert_same_fields(**answers: dict[str, Any]) -> None:
    """Every transport's reply (by name) has the structure of the first one."""
    shapes = {name: structure(columns(answer)) for name, answer in answers.items()}
    (first, expected), *others = shapes.items()
    for name, shape in others:
        if shape == expected:
            continue
        only = set(shape) ^ set(expected)
        differ = sorted(k for k in set(shape) & set(expected) if shape[k] != expected[k])
        raise AssertionError(
            f"{name} differs from {first}: fields in one only {sorted(only)}, other "
            f"structure {differ}:\n{shape}\n!=\n{expected}"
        )


def over_http(client: httpx.Client, path: str, body: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The same request as JSON (base64 raw frames) and as msgpack (one raw block)."""
    frames = body["frames"]
    as_json = {
        **body,
        "frames": [
            {"raw": base64.b64encode(f.tobytes()).decode(), "shape": list(f.shape)} for f in frames
        ],
    }
    as_msgpack = {**body, "frames": {"data": frames.tobytes(), "shape": list(frames.shape)}}
    json_reply = client.post(path, json=as_json)
    packed = client.post(
        path,
        content=msgpack.packb(as_msgpack, use_bin_type=True),
        headers={"Content-Type": MSGPACK, "Accept": MSGPACK},
    )
    assert json_reply.status_code == packed.status_code == 200, (json_reply.text, packed.text)
    return {"json": json_reply.json(), "msgpack": msgpack.unpackb(packed.content, raw=False)}
