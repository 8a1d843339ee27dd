"""Observation → the uint8 RGB [H, W, 3] frame the service scores, explicitly and never silently.

Environments hand out frames in many layouts: channel-last or channel-first, grayscale, stacked,
float in [0, 1]. A silent cast (``float → uint8`` turns [0, 1] into {0, 1}: a black frame) trains
on garbage without a sign, so every conversion here is an option the caller names, and anything
else is refused with a message saying which option would accept it. The same checks run on the
observation *space* when a wrapper is built, so a mismatch fails at construction, not mid-run.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

RGB = 3


@dataclass(frozen=True)
class FrameFormat:
    """How to find and convert the frame in one (un-batched) observation.

    Attributes:
        key: key of the frame in Dict observations (required for them).
        float_frames: accept floating frames in [0, 1] and scale them ×255 (rounded). Off:
            non-uint8 frames are refused.
        grayscale: accept one-channel frames ([H, W], [H, W, 1], [1, H, W]) and repeat the
            channel into RGB.
        stacked: accept frame stacks ([k, H, W, C] or channels concatenated, [H, W, C·k] /
            [C·k, H, W]) and score the last (newest) frame.
    """

    key: str | None = None
    float_frames: bool = False
    grayscale: bool = False
    stacked: bool = False

    def frame(self, obs: Any) -> np.ndarray:
        """The uint8 RGB [H, W, 3] frame of one observation."""
        return self._convert(self._select(obs))

    def frames(self, batch: Any, count: int) -> list[np.ndarray]:
        """The frames of a batched observation (``count`` sub-envs; Dict of arrays or array)."""
        selected = self._select(batch)
        return [self._convert(selected[i]) for i in range(count)]

    def check_space(self, space: Any) -> None:
        """Raise the error :meth:`frame` would raise for observations of ``space`` (a single
        env's space; anything with ``.spaces`` is a Dict, anything with ``shape``/``dtype`` a Box).
        """
        if hasattr(space, "spaces") and isinstance(space.spaces, Mapping):
            self._select(dict(space.spaces))  # key checks only
            space = space.spaces[self.key]
        shape, dtype = getattr(space, "shape", None), getattr(space, "dtype", None)
        if shape is None or dtype is None:
            raise ValueError(f"cannot take frames from observation space {space}")
        self._convert(np.zeros(shape, dtype))

    def _select(self, obs: Any) -> Any:
        if isinstance(obs, Mapping):
            keys = sorted(map(str, obs))
            if self.key is None:
                raise ValueError(
                    f"observations are a Dict with keys {keys}: pass frame_key= naming the frame"
                )
            if self.key not in obs:
                raise ValueError(f"frame_key {self.key!r} is not in the observation keys {keys}")
            return obs[self.key]
        if self.key is not None:
            raise ValueError(f"frame_key {self.key!r} given but observations are not a Dict")
        return obs

    def _convert(self, frame: Any) -> np.ndarray:
        array = self._as_uint8(np.asarray(frame))
        shape = list(array.shape)
        if array.ndim == 4 and self.stacked:
            array = array[-1]  # [k, H, W, C] or [k, C, H, W]: the newest frame
        elif array.ndim == 2 and self.grayscale:
            array = array[:, :, None]
        if array.ndim != 3:
            raise ValueError(self._shape_error(shape))
        first, last = self._channels_ok(array.shape[0]), self._channels_ok(array.shape[-1])
        if not (first or last):
            raise ValueError(self._shape_error(shape))
        if first and (not last or array.shape[0] < array.shape[-1]):  # channels: the short axis
            array = array.transpose(1, 2, 0)  # channel-first, as MineDojo's ``rgb``
        channels = array.shape[-1]
        if channels > RGB or channels % RGB:  # a stack: keep the newest frame's channels
            array = array[:, :, -(RGB if channels % RGB == 0 else 1) :]
        if array.shape[-1] == 1:
            array = np.repeat(array, RGB, axis=-1)
        return array

    def _channels_ok(self, channels: int) -> bool:
        """Whether an axis of this length can be the channel axis under the chosen options."""
        if channels == RGB:
            return True
        if self.grayscale and (channels == 1 or (self.stacked and channels >= 1)):
            return True
        return self.stacked and channels % RGB == 0 and channels > 0

    def _shape_error(self, shape: list[int]) -> str:
        if len(shape) == 4:
            return f"frame of shape {shape} is a frame stack: pass stacked=True to score its last"
        if len(shape) == 2 or (len(shape) == 3 and 1 in (shape[0], shape[-1])):
            return f"frame of shape {shape} is grayscale: pass grayscale=True to repeat its channel"
        if len(shape) == 3 and (shape[-1] % RGB == 0 or shape[0] % RGB == 0):
            return (
                f"frame of shape {shape} looks like stacked RGB frames: pass stacked=True to "
                "score the last one"
            )
        return f"frame must be RGB [H, W, 3] or [3, H, W], got {shape}"

    def _as_uint8(self, array: np.ndarray) -> np.ndarray:
        if array.dtype == np.uint8:
            return array
        if np.issubdtype(array.dtype, np.floating):
            if not self.float_frames:
                raise TypeError(
                    f"frames must be uint8 RGB in [0, 255], got {array.dtype}: pass "
                    "float_frames=True to scale [0, 1] floats ×255, or convert them yourself"
                )
            finite = np.isfinite(array).all()
            if array.size and not (finite and 0 <= array.min() <= array.max() <= 1):
                low, high = float(np.nanmin(array)), float(np.nanmax(array))
                raise ValueError(f"float_frames=True needs frames in [0, 1], got [{low}, {high}]")
            return np.rint(array * 255.0).astype(np.uint8)
        raise TypeError(f"frames must be uint8 RGB in [0, 255], got {array.dtype}")
