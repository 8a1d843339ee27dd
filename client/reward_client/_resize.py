"""Downsize frames to the service's model input on the client, the way the service would.

The service resizes every frame that is not its model input size (``input_size`` in
``/v1/model``) with antialiased bilinear interpolation — ``torch.nn.functional.interpolate(...,
mode="bilinear", antialias=True, align_corners=False)`` on the 0–255 values, rounded back to
uint8. A 1080×1920 frame costs 50× the bytes of the 160×256 one the model sees, for nothing, so
the client applies the same filter first, in numpy (no torch on the client): a separable
triangle filter whose support widens with the scale (torch's and PIL's "antialias" scheme), its
weights computed in float32 as torch computes them. Each pass is a banded matrix product (a
block of output rows only touches the input rows under its filters), so a large frame costs a
few small matrix products. Summation order differs from torch's kernel, so an occasional uint8
value differs by 1; ``tests/client/test_resize.py`` bounds it and the e2e test bounds the effect
on maps and rewards.
"""

from __future__ import annotations

import numpy as np

F32 = np.float32

ASPECT_TOLERANCE = 0.02
"""The service's tolerance (``reward_service.frames.ASPECT_TOLERANCE``; a test keeps them equal):
a frame whose width/height is within 2 % of the model input's is a same-shape frame rounded to
whole pixels, not a stretch."""


def aspect_changed(size: tuple[int, int], input_size: tuple[int, int]) -> bool:
    """Whether resizing an (H, W) frame to ``input_size`` changes its aspect ratio by more than
    :data:`ASPECT_TOLERANCE` (the client warns once when its own downsizing does)."""
    ratio = (size[1] / size[0]) / (input_size[1] / input_size[0])
    return abs(ratio - 1.0) > ASPECT_TOLERANCE


# Output rows per matrix product. Small: a band of 4 rows multiplies few zeros, and a product
# this small runs on the calling thread — larger ones start BLAS's thread pool, which next to an
# RL trainer's busy cores made the same resize several times slower.
BLOCK_ROWS = 4


def filter_matrix(in_size: int, out_size: int) -> np.ndarray:
    """float32 [out_size, in_size]: row ``i`` holds output pixel ``i``'s filter weights.

    Output pixel ``i`` is centred at ``scale · (i + 0.5)`` in input coordinates
    (``scale = in_size / out_size``); the triangle filter spans ``±scale`` input pixels when
    shrinking (``±1`` when enlarging), and each row is normalised to sum to 1.
    """
    scale = F32(in_size) / F32(out_size)
    support = scale if scale >= 1.0 else F32(1.0)
    inv_scale = F32(1.0) / scale if scale >= 1.0 else F32(1.0)
    centers = scale * (np.arange(out_size, dtype=F32) + F32(0.5))
    # the reference kernel's first/last taps: C++ truncation toward zero, then clamped
    first = np.maximum(np.trunc(centers - support + F32(0.5)).astype(np.int64), 0)
    last = np.minimum(np.trunc(centers + support + F32(0.5)).astype(np.int64), in_size)
    columns = np.arange(in_size)
    inside = (columns >= first[:, None]) & (columns < last[:, None])
    distance = (columns.astype(F32) - centers[:, None] + F32(0.5)) * inv_scale
    weights = np.where(inside, np.maximum(F32(1.0) - np.abs(distance), F32(0.0)), F32(0.0))
    totals = weights.sum(axis=1, keepdims=True, dtype=F32)
    return (weights / np.where(totals == 0, F32(1.0), totals)).astype(F32)


def _apply(matrix: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``matrix @ values`` ([out, in] @ [in, M] → float32 [out, M]), one band at a time."""
    out = np.empty((matrix.shape[0], values.shape[1]), F32)
    nonzero = matrix != 0
    first = nonzero.argmax(axis=1)
    last = matrix.shape[1] - nonzero[:, ::-1].argmax(axis=1)
    for start in range(0, matrix.shape[0], BLOCK_ROWS):
        stop = start + BLOCK_ROWS
        low, high = int(first[start:stop].min()), int(last[start:stop].max())
        out[start:stop] = matrix[start:stop, low:high] @ values[low:high].astype(F32)
    return out


def resize_frame(frame_uint8: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """One uint8 RGB frame [H, W, C] → uint8 [size[0], size[1], C] (one of ``size`` as is)."""
    height, width = int(size[0]), int(size[1])
    in_height, in_width, channels = frame_uint8.shape
    if (in_height, in_width) == (height, width):
        return frame_uint8
    rows = _apply(filter_matrix(in_height, height), frame_uint8.reshape(in_height, -1))
    by_column = rows.reshape(height, in_width, channels).transpose(1, 0, 2)  # [W, h, C]
    columns = _apply(filter_matrix(in_width, width), by_column.reshape(in_width, -1))
    resized = columns.reshape(width, height, channels).transpose(1, 0, 2)  # [h, w, C]
    return np.clip(np.rint(resized), 0, 255).astype(np.uint8)


def downsize_frames(frames_uint8: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """uint8 [N, H, W, 3] → [N, *size, 3] when that has fewer pixels; otherwise unchanged.

    Frames no larger than the model input are sent as they are: enlarging them here would only
    make the request bigger, and the service enlarges them with the same filter.
    """
    height, width = int(size[0]), int(size[1])
    if frames_uint8.shape[1] * frames_uint8.shape[2] <= height * width:
        return frames_uint8
    return np.stack([resize_frame(frame, (height, width)) for frame in frames_uint8])
