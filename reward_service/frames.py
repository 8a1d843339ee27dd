"""uint8 RGB frames: validation, counting and resizing to a backend's input size.

Every backend takes uint8 RGB [N, H, W, 3] at its own ``input_size``; frames of another size are
resized with bilinear interpolation and antialiasing (``torch.nn.functional.interpolate(...,
antialias=True)`` on the 0–255 values, rounded back to uint8), because a ViT's position
embedding only exists for its own patch grid. Resizing happens in :func:`frames_to_tensor` for
every input form, so a frame gets the same result alone, in a batch or in a mixed-size list; the
service applies the same :func:`resize_uint8` to each decoded image at once (so large frames are
never stacked), which changes no result. :func:`count_frames` validates by the same rules
without torch work, for the event loop.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from .errors import InvalidInputError

__all__ = [
    "ASPECT_TOLERANCE",
    "aspect_changed",
    "count_frames",
    "frames_to_tensor",
    "resize_uint8",
    "stretch_warnings",
]

ASPECT_TOLERANCE = 0.02
"""Largest relative difference of width/height from the model input's that is not a stretch.

A frame rescaled from the model's shape to whole pixels is off by at most a pixel a side (under
1 % at any size frames come in, e.g. 100×160 or 90×144 for 160×256), and 2 % moves the edge of a
16-pixel patch by a third of a pixel: no visible distortion. Past it (64×64, 360×640) objects are
squeezed or widened by the resize, which the maps then reflect."""

MAX_LISTED_INDICES = 8
"""Frame indices quoted per warning (a 4096-frame request names a few, then counts the rest)."""

MAX_WARNED_SIZES = 8
"""Distinct frame sizes given a warning each per request; further sizes are counted in one."""


def aspect_changed(size: tuple[int, int], input_size: tuple[int, int]) -> bool:
    """Whether resizing an (H, W) frame to ``input_size`` changes its aspect ratio by more than
    :data:`ASPECT_TOLERANCE`."""
    (height, width), (in_height, in_width) = size, input_size
    ratio = (width / height) / (in_width / in_height)
    return abs(ratio - 1.0) > ASPECT_TOLERANCE


def stretch_warnings(
    sizes: Sequence[tuple[int, int]], input_size: tuple[int, int]
) -> tuple[list[str], list[tuple[int, int]]]:
    """Warnings for the frames (sizes in frame order) that a resize to ``input_size`` stretches,
    one per distinct size (at most :data:`MAX_WARNED_SIZES`, then one counting the rest), and
    the distinct stretched sizes.

    Example::

        stretch_warnings([(64, 64), (160, 256), (64, 64)], (160, 256))[0]
        # ['frames 0, 2: 64×64 (aspect 1.00) stretched to 160×256 (aspect 1.60) ...']
    """
    by_size: dict[tuple[int, int], list[int]] = {}
    for index, size in enumerate(sizes):
        size = (int(size[0]), int(size[1]))
        if size != tuple(input_size) and aspect_changed(size, input_size):
            by_size.setdefault(size, []).append(index)
    in_height, in_width = input_size
    messages = []
    for (height, width), indices in list(by_size.items())[:MAX_WARNED_SIZES]:
        listed = ", ".join(str(i) for i in indices[:MAX_LISTED_INDICES])
        if len(indices) > MAX_LISTED_INDICES:
            listed += f" and {len(indices) - MAX_LISTED_INDICES} more"
        messages.append(
            f"frame{'s' if len(indices) > 1 else ''} {listed}: {height}×{width} (aspect "
            f"{width / height:.2f}) stretched to the model's {in_height}×{in_width} (aspect "
            f"{in_width / in_height:.2f}); objects are distorted: crop or pad frames to the "
            "model's aspect ratio first"
        )
    if len(by_size) > MAX_WARNED_SIZES:
        rest = len(by_size) - MAX_WARNED_SIZES
        messages.append(f"{rest} more frame sizes are stretched to {in_height}×{in_width}")
    return messages, list(by_size)


def frames_to_tensor(
    frames: np.ndarray | torch.Tensor | list[np.ndarray], size: tuple[int, int]
) -> torch.Tensor:
    """Validate frames and return uint8 [N, *size, 3] as a tensor.

    Accepts one frame [H, W, 3], a batch [N, H, W, 3], or a list of frames (any sizes). Writable
    numpy input already of ``size`` is used without a copy.
    """
    if isinstance(frames, list):
        if not frames:
            raise InvalidInputError("no frames given: the batch is empty")
        shapes = {np.shape(f) for f in frames}
        if len(shapes) > 1:
            frames = [resize_uint8(np.asarray(f), size) for f in frames]
        frames = np.stack([np.asarray(f) for f in frames])
    tensor = _as_tensor(frames) if isinstance(frames, np.ndarray) else frames
    _check_batch(tensor.dtype == torch.uint8, tensor.dtype, tuple(tensor.shape))
    if tensor.ndim == 3:
        tensor = tensor.unsqueeze(0)
    if tuple(tensor.shape[1:3]) != tuple(size):
        tensor = _resize_batch(tensor, size)
    return tensor


def count_frames(frames: np.ndarray | list[np.ndarray]) -> int:
    """Validate numpy frames without torch (cheap, for the event loop) and count them, by the
    same rules :func:`frames_to_tensor` applies when it converts them later."""
    if isinstance(frames, list):
        if not frames:
            raise InvalidInputError("no frames given: the batch is empty")
        for index, frame in enumerate(frames):
            _check_frame(np.asarray(frame), f"frames[{index}]")
        return len(frames)
    array = np.asarray(frames)
    return _check_batch(array.dtype == np.uint8, array.dtype, array.shape)[0]


def _check_batch(is_uint8: bool, dtype: object, shape: tuple[int, ...]) -> tuple[int, ...]:
    """Shape [N, H, W, 3] (or one [H, W, 3] frame) of uint8 RGB; returns the 4-d shape."""
    if not is_uint8:
        raise InvalidInputError(f"frames must be uint8 RGB, got dtype {dtype}")
    if len(shape) == 3:
        shape = (1, *shape)
    if len(shape) != 4 or shape[-1] != 3:
        raise InvalidInputError(
            f"frames must be [N, H, W, 3] RGB (channels last), got shape {list(shape)}"
        )
    if shape[0] == 0:
        raise InvalidInputError("no frames given: the batch is empty")
    if min(shape[1:3]) < 1:
        raise InvalidInputError(f"frames have an empty side: shape {list(shape)}")
    return shape


def _check_frame(frame: np.ndarray, field: str) -> None:
    """One list item: uint8 [H, W, 3] with non-empty sides."""
    if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[-1] != 3:
        raise InvalidInputError(
            f"{field} must be uint8 [H, W, 3] RGB, got {frame.dtype} {list(frame.shape)}"
        )
    if min(frame.shape[:2]) < 1:
        raise InvalidInputError(f"{field} has an empty side: shape {list(frame.shape)}")


RESIZE_CHUNK_VALUES = 16 * 1024 * 1024  # float32 values converted at once (64 MiB)


def _resize_batch(frames_uint8: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """uint8 [N, H, W, 3] → uint8 [N, *size, 3] (bilinear + antialias, rounded).

    Converted to float a few frames at a time, so a batch of large frames never exists in
    float32 at once (the interpolation treats every frame on its own: the result is the same).
    """
    per_frame = max(1, math.prod(frames_uint8.shape[1:]))
    step = max(1, RESIZE_CHUNK_VALUES // per_frame)
    chunks = []
    for start in range(0, frames_uint8.shape[0], step):
        x = frames_uint8[start : start + step].permute(0, 3, 1, 2).float()
        x = F.interpolate(x, size=size, mode="bilinear", antialias=True, align_corners=False)
        chunks.append(x.permute(0, 2, 3, 1).round().clamp(0, 255).to(torch.uint8))
    return torch.cat(chunks).contiguous()


def _as_tensor(frames: np.ndarray) -> torch.Tensor:
    """A tensor sharing the array's memory; read-only arrays (views of request bytes) are copied
    once, because torch tensors must be writable (one memcpy, small next to the encoder)."""
    frames = np.ascontiguousarray(frames)
    if not frames.flags.writeable:
        frames = frames.copy()
    return torch.from_numpy(frames)


def resize_uint8(frame: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize one uint8 [H, W, 3] frame to ``size`` (used to stack mixed-size lists, and on each
    frame right after decoding). A frame already of ``size`` is returned as it is."""
    _check_frame(frame, "each frame")
    if tuple(frame.shape[:2]) == tuple(size):
        return frame
    return _resize_batch(_as_tensor(frame)[None], size)[0].numpy()
