"""Downsize frames to the service's model input on the client, the way the service would.

The service resizes every frame that is not its model input size (``input_size`` in
``/v1/model``) with antialiased bilinear interpolation — ``torch.nn.functional.interpolate(...,
mode="bilinear", antialias=True, align_corners=False)`` on the 0–255 values, rounded back to
uint8. A 1080×1920 frame costs 50× the bytes of the 160×256 one the model sees, for nothing, so
the client applies the same filter first, in numpy (no torch on the client): a separable
triangle filter whose support widens with the scale (torch's and PIL's "antialias" scheme), its
weights computed in float32 as torch computes them. Each pass sums each output pixel's taps in
order (:func:`_filter_along`). Summation order can still differ from torch's kernel, so an
occasional uint8 value differs by 1; ``tests/client/test_resize.py`` bounds it and the e2e test
bounds the effect on maps and rewards.
"""

from __future__ import annotations

import functools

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


@functools.lru_cache(maxsize=64)
def filter_taps(in_size: int, out_size: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`filter_matrix` as each output pixel's taps: (int [out_size], the first input
    pixel of its window; float32 [out_size, K], the weights of the K pixels from there).

    K is the widest filter's support; narrower ones hold zeros past their last tap (a window
    that would run past the input's end starts earlier, over zero weights). Kept per size pair:
    an RL loop resizes every frame to the same input.
    """
    matrix = filter_matrix(in_size, out_size)
    nonzero = matrix != 0
    first = nonzero.argmax(axis=1)
    last = in_size - nonzero[:, ::-1].argmax(axis=1)
    taps = max(1, int((last - first).max()))
    first = np.minimum(first, in_size - taps)
    weights = np.take_along_axis(matrix, first[:, None] + np.arange(taps), axis=1)
    first.setflags(write=False)
    weights.setflags(write=False)
    return first, np.ascontiguousarray(weights, dtype=F32)


def _filter_along(taps: tuple[np.ndarray, np.ndarray], values: np.ndarray, axis: int) -> np.ndarray:
    """The filter along one axis of float32 ``values`` (that axis: in → out pixels): each
    output pixel the sum of its taps' input pixels times their weights, tap by tap in order.

    Why not a matrix product: the filter matrix is mostly zeros, and the banded products this
    replaced cost several ms per 240×320 frame in numpy's per-call overhead; a few whole-array
    gathers and multiply-adds cost a fraction of that, on the calling thread (no BLAS thread
    pool to wake beside an RL trainer's busy cores), and need no transposes.
    """
    first, weights = taps
    shape = [1] * values.ndim
    shape[axis] = -1
    out = np.take(values, first, axis=axis)
    out *= weights[:, 0].reshape(shape)
    for k in range(1, weights.shape[1]):
        tap = np.take(values, first + k, axis=axis)
        tap *= weights[:, k].reshape(shape)
        out += tap
    return out


def resize_frame(frame_uint8: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """One uint8 RGB frame [H, W, C] → uint8 [size[0], size[1], C] (one of ``size`` as is)."""
    height, width = int(size[0]), int(size[1])
    in_height, in_width = frame_uint8.shape[:2]
    if (in_height, in_width) == (height, width):
        return frame_uint8
    values = frame_uint8.astype(F32)
    rows = _filter_along(filter_taps(in_height, height), values, axis=0)  # [h, W, C]
    resized = _filter_along(filter_taps(in_width, width), rows, axis=1)  # [h, w, C]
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
