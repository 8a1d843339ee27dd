"""Confidence map drawn over its frame, with the target, reward and a colour bar written on it.

People debug reward shaping by looking: a map that lights up the sky instead of the cow is
obvious in a picture and invisible in a number.

Two colour scales (``MAP_SCALES``):

* ``absolute`` (default): probability 0 → darkest, 1 → brightest. A pale map *is* low
  confidence, and two frames' pictures compare directly.
* ``auto``: each map stretched over its own min–max. A map whose maximum is 0.05 is unreadable
  in absolute colours; here its shape shows, and the colour bar names the range, so the
  stretch is never mistaken for confidence.
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np

MAX_OVERLAY_SIDE = 1024
MapScale = Literal["absolute", "auto"]
MAP_SCALES: tuple[MapScale, ...] = ("absolute", "auto")
LABEL_ROWS = 22  # the top band: target, reward, max and the colour bar
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_WHITE = (255, 255, 255)


def scale_map(
    prob_map: np.ndarray, scale: MapScale = "absolute"
) -> tuple[np.ndarray, float, float]:
    """``prob_map`` mapped to [0, 1] for colouring, and the probabilities at its two ends.

    Returns:
        (float32 [H, W] in [0, 1], value shown as darkest, value shown as brightest). A flat
        map under ``auto`` has no range to stretch: it is drawn dark, its ends both its value.
    """
    if scale == "absolute":
        return np.clip(prob_map, 0.0, 1.0).astype(np.float32), 0.0, 1.0
    if scale != "auto":
        raise ValueError(f"scale must be one of {', '.join(MAP_SCALES)}, got {scale!r}")
    low, high = float(prob_map.min()), float(prob_map.max())
    if high - low <= 1e-12:
        return np.zeros_like(prob_map, dtype=np.float32), low, high
    return ((prob_map - low) / (high - low)).astype(np.float32), low, high


def colorize(unit_map: np.ndarray) -> np.ndarray:
    """[H, W] values in [0, 1] → uint8 RGB [H, W, 3] in the inferno colormap."""
    levels = np.round(np.clip(unit_map, 0.0, 1.0) * 255).astype(np.uint8)
    return cv2.cvtColor(cv2.applyColorMap(levels, cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB)


def _tick(value: float) -> str:
    return f"{value:.0f}" if value in (0.0, 1.0) else f"{value:.2g}"


def draw_colorbar(image: np.ndarray, low: float, high: float, *, auto: bool) -> None:
    """A gradient with its end values at the right of the top band (drawn in place); an
    ``auto`` bar says so, so its stretched range is not read as probability 0–1."""
    width = image.shape[1]
    low_text, high_text = ("auto " if auto else "") + _tick(low), _tick(high)
    (low_w, _), _ = cv2.getTextSize(low_text, _FONT, 0.4, 1)
    (high_w, _), _ = cv2.getTextSize(high_text, _FONT, 0.4, 1)
    bar_w = max(16, min(64, width // 8))
    right = width - 6 - high_w
    left = right - 4 - bar_w
    gradient = colorize(np.linspace(0.0, 1.0, bar_w, dtype=np.float32)[None, :])
    image[6:16, left : right - 4] = np.repeat(gradient, 10, axis=0)[:, : right - 4 - left]
    cv2.putText(image, high_text, (right, 15), _FONT, 0.4, _WHITE, 1, cv2.LINE_AA)
    cv2.putText(image, low_text, (left - 4 - low_w, 15), _FONT, 0.4, _WHITE, 1, cv2.LINE_AA)


def render_overlay(
    frame_rgb: np.ndarray,
    prob_map: np.ndarray,
    *,
    target: str,
    reward: float,
    synthetic: bool,
    scale: int = 2,
    max_side: int = MAX_OVERLAY_SIDE,
    map_scale: MapScale = "absolute",
) -> np.ndarray:
    """Blend a [H, W] probability map (0–1) over a uint8 RGB frame; returns uint8 RGB.

    The output is ``scale`` times the frame, but its longer side at most ``max_side`` pixels:
    a caller-chosen frame size must not buy an arbitrarily large image.

    The map is upsampled with nearest-neighbour so each patch stays a visible square, coloured
    with a perceptual colormap over ``map_scale`` (see the module docstring); the colour bar
    in the top band names the probabilities at its ends. Synthetic weights get a red banner.

    Example:
        >>> frame = np.full((160, 256, 3), 128, np.uint8)
        >>> render_overlay(frame, np.zeros((10, 16)), target="cow", reward=0.0,
        ...                synthetic=True).shape
        (320, 512, 3)
    """
    height, width = frame_rgb.shape[:2]
    factor = min(float(scale), max_side / max(height, width))
    out_h, out_w = max(1, round(height * factor)), max(1, round(width * factor))
    base = cv2.resize(frame_rgb, (out_w, out_h), interpolation=cv2.INTER_NEAREST)
    unit_map, low, high = scale_map(prob_map, map_scale)
    colored = cv2.resize(colorize(unit_map), (out_w, out_h), interpolation=cv2.INTER_NEAREST)
    blended = cv2.addWeighted(base, 0.5, colored, 0.5, 0.0)
    label = f"{target}  reward {reward:.4f}  max p {float(prob_map.max()):.3f}"
    cv2.rectangle(blended, (0, 0), (out_w, LABEL_ROWS), (0, 0, 0), thickness=-1)
    cv2.putText(blended, label, (6, 16), _FONT, 0.45, _WHITE, 1, cv2.LINE_AA)
    draw_colorbar(blended, low, high, auto=map_scale == "auto")
    if synthetic:
        cv2.rectangle(blended, (0, out_h - 22), (out_w, out_h), (200, 0, 0), thickness=-1)
        cv2.putText(
            blended,
            "SYNTHETIC WEIGHTS - NOT A REAL REWARD",
            (6, out_h - 6),
            _FONT,
            0.5,
            _WHITE,
            1,
            cv2.LINE_AA,
        )
    return blended


def encode_png(image_rgb: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return data.tobytes()
