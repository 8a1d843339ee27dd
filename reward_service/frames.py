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

import numpy as np
import torch
import torch.nn.functional as F

from .errors import InvalidInputError

__all__ = ["count_frames", "frames_to_tensor", "resize_uint8"]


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
