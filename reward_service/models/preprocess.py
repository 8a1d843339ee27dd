"""uint8 RGB frames → the normalised float tensor MineCLIP was trained on.

``x = u8 / 255; x = (x − mean[c]) / std[c]`` with MineCLIP's own statistics (not ImageNet's), on
160×256 frames. Validation and resizing are generic (:mod:`reward_service.frames`); the names
here keep MineCLIP's size as their default. Rewards on resized frames are only as meaningful as
the model's view of such frames: MineDojo renders 160×256 natively.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from .. import frames as _frames
from ..frames import count_frames
from .config import MINECLIP_ATTN

__all__ = [
    "MINECLIP_MEAN",
    "MINECLIP_SIZE",
    "MINECLIP_STD",
    "count_frames",
    "frames_to_tensor",
    "preprocess",
    "resize_uint8",
]

MINECLIP_MEAN = (0.3331, 0.3245, 0.3051)
MINECLIP_STD = (0.2439, 0.2493, 0.2873)
MINECLIP_SIZE = MINECLIP_ATTN.vision_size  # (160, 256)


def frames_to_tensor(
    frames: np.ndarray | torch.Tensor | list[np.ndarray], size: tuple[int, int] = MINECLIP_SIZE
) -> torch.Tensor:
    """:func:`reward_service.frames.frames_to_tensor` at MineCLIP's input size by default."""
    return _frames.frames_to_tensor(frames, size)


def resize_uint8(frame: np.ndarray, size: tuple[int, int] = MINECLIP_SIZE) -> np.ndarray:
    """:func:`reward_service.frames.resize_uint8` to MineCLIP's input size by default."""
    return _frames.resize_uint8(frame, size)


def preprocess(
    frames_uint8: torch.Tensor,
    size: tuple[int, int] = MINECLIP_SIZE,
    device: torch.device | str = "cpu",
) -> torch.Tensor:
    """uint8 [N, H, W, 3] → float32 [N, 3, 160, 256], normalised with MineCLIP's mean/std."""
    x = frames_uint8.to(device, non_blocking=True).permute(0, 3, 1, 2).float()  # [N, 3, H, W]
    if tuple(x.shape[-2:]) != size:
        x = F.interpolate(x, size=size, mode="bilinear", antialias=True, align_corners=False)
    mean = torch.tensor(MINECLIP_MEAN, dtype=torch.float32, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(MINECLIP_STD, dtype=torch.float32, device=x.device).view(1, 3, 1, 1)
    return (x / 255.0 - mean) / std
