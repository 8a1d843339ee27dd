"""Confidence map drawn over its frame, with the target and reward written on it.

People debug reward shaping by looking: a map that lights up the sky instead of the cow is
obvious in a picture and invisible in a number.
"""

from __future__ import annotations

import cv2
import numpy as np

MAX_OVERLAY_SIDE = 1024


def render_overlay(
    frame_rgb: np.ndarray,
    prob_map: np.ndarray,
    *,
    target: str,
    reward: float,
    synthetic: bool,
    scale: int = 2,
    max_side: int = MAX_OVERLAY_SIDE,
) -> np.ndarray:
    """Blend a [H, W] probability map (0–1) over a uint8 RGB frame; returns uint8 RGB.

    The output is ``scale`` times the frame, but its longer side at most ``max_side`` pixels:
    a caller-chosen frame size must not buy an arbitrarily large image.

    The map is upsampled with nearest-neighbour so each patch stays a visible square, coloured
    with a perceptual colormap scaled to [0, 1] (not to the map's max: a pale map *is* low
    confidence). Synthetic weights get a red banner.
    """
    height, width = frame_rgb.shape[:2]
    factor = min(float(scale), max_side / max(height, width))
    out_h, out_w = max(1, round(height * factor)), max(1, round(width * factor))
    base = cv2.resize(frame_rgb, (out_w, out_h), interpolation=cv2.INTER_NEAREST)
    heat = np.clip(prob_map, 0.0, 1.0)
    heat = cv2.resize(
        (heat * 255).astype(np.uint8), (out_w, out_h), interpolation=cv2.INTER_NEAREST
    )
    colored = cv2.cvtColor(cv2.applyColorMap(heat, cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB)
    blended = cv2.addWeighted(base, 0.5, colored, 0.5, 0.0)
    label = f"{target}  reward {reward:.4f}  max p {float(prob_map.max()):.3f}"
    cv2.rectangle(blended, (0, 0), (out_w, 22), (0, 0, 0), thickness=-1)
    cv2.putText(
        blended, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA
    )
    if synthetic:
        cv2.rectangle(blended, (0, out_h - 22), (out_w, out_h), (200, 0, 0), thickness=-1)
        cv2.putText(
            blended,
            "SYNTHETIC WEIGHTS - NOT A REAL REWARD",
            (6, out_h - 6),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.5,
            (255, 255, 255),
            1,
            cv2.LINE_AA,
        )
    return blended


def encode_png(image_rgb: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return data.tobytes()
