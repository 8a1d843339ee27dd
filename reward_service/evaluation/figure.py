"""``evaluate``'s figure: per-word bars of each metric beside its baselines, and overlays of the
served maps with the ground-truth outline. Drawn with OpenCV and numpy (as
:mod:`reward_service.overlay`), so evaluating needs no plotting library."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from ..overlay import encode_png, render_overlay
from .metrics import METRICS

if TYPE_CHECKING:
    from .evaluate import Items

__all__ = ["write_figure"]

COLOURS = {  # RGB
    "model": (230, 120, 20),
    "synthetic": (150, 150, 230),
    "prior": (90, 180, 90),
    "chance": (170, 170, 170),
}
FONT = cv2.FONT_HERSHEY_SIMPLEX
PANEL_W, PANEL_H, BAR_W = 620, 220, 10
OUTLINE = (0, 255, 0)


def _text(image: np.ndarray, text: str, xy: tuple[int, int], scale: float = 0.45) -> None:
    cv2.putText(image, text, xy, FONT, scale, (20, 20, 20), 1, cv2.LINE_AA)


def _bars(report: dict[str, Any], metric: str) -> np.ndarray:
    """One metric: a group of bars per word (and overall), one bar per arm, on 0 to 1 (-1 to 1
    for the rank correlation)."""
    panel = np.full((PANEL_H, PANEL_W, 3), 255, np.uint8)
    groups = [*report["words"].items(), ("overall", report["overall"])]
    arms = [a for a in COLOURS if a in report["overall"]]
    top, bottom, left = 30, PANEL_H - 40, 40
    low = -1.0 if metric == "spearman" else 0.0

    def y_of(value: float) -> int:
        return int(bottom - (max(low, min(1.0, value)) - low) / (1.0 - low) * (bottom - top))

    _text(panel, metric, (left, 20), 0.55)
    for value in (low, (low + 1.0) / 2, 1.0):
        cv2.line(panel, (left, y_of(value)), (PANEL_W - 10, y_of(value)), (225, 225, 225), 1)
        _text(panel, f"{value:.1f}", (4, y_of(value) + 4), 0.35)
    zero = y_of(0.0)
    group_w = (PANEL_W - left - 10) // max(1, len(groups))
    for g, (name, result) in enumerate(groups):
        x0 = left + g * group_w + (group_w - BAR_W * len(arms)) // 2
        for a, arm in enumerate(arms):
            value = result[arm][metric]
            x = x0 + a * BAR_W
            if value is None:  # undefined (e.g. the prior's constant reward): a slash
                cv2.line(panel, (x + 2, zero - 6), (x + BAR_W - 3, zero - 1), (0, 0, 0), 1)
                continue
            cv2.rectangle(panel, (x, y_of(value)), (x + BAR_W - 2, zero), COLOURS[arm], -1)
        _text(panel, name[:12], (left + g * group_w + 4, bottom + 16), 0.35)
    for a, arm in enumerate(arms):
        cv2.rectangle(
            panel, (PANEL_W - 330 + a * 82, 8), (PANEL_W - 320 + a * 82, 18), COLOURS[arm], -1
        )
        _text(panel, arm, (PANEL_W - 316 + a * 82, 18), 0.38)
    return panel


def _overlay(example: dict[str, Any], items: Items, arm: str, synthetic: bool) -> np.ndarray:
    index = example["index"]
    image = render_overlay(
        example["frame"],
        np.asarray(items.maps[arm][index]),
        target=example["word"],
        reward=float(items.rewards[arm][index]),
        synthetic=synthetic,
        scale=1,
        map_scale="auto",  # untrained maps span a few hundredths: stretched to be seen
    )
    cv2.putText(image, f"{arm} ({example['scenario']})", (6, image.shape[0] - 30), FONT, 0.45,
                (255, 255, 255), 1, cv2.LINE_AA)  # fmt: skip
    contours, _ = cv2.findContours(
        example["mask"].astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
    )
    cv2.drawContours(image, contours, -1, OUTLINE, 1)
    return image


def write_figure(path: Path, report: dict[str, Any], items: Items) -> None:
    """``report.png``: two columns of metric panels, then rows of overlays (the served model and,
    if measured, the synthetic weights, on one frame per scenario and word)."""
    panels = [_bars(report, m) for m in METRICS]
    rows = [np.hstack(panels[i : i + 2]) for i in range(0, len(panels), 2)]
    width = rows[0].shape[1]
    arms = [a for a in ("model", "synthetic") if items.rewards.get(a)]
    tiles = []
    for example in items.examples[:8]:
        synthetic = {"model": bool(report["model"]["synthetic"]), "synthetic": True}
        pair = [_overlay(example, items, arm, synthetic[arm]) for arm in arms]
        tiles.append(np.hstack(pair))
    for i in range(0, len(tiles), 2):
        row = np.hstack(tiles[i : i + 2]) if len(tiles[i : i + 2]) == 2 else tiles[i]
        pad = np.full((row.shape[0], max(0, width - row.shape[1]), 3), 255, np.uint8)
        rows.append(np.hstack([row, pad])[:, :width])
    header = np.full((28, width, 3), 255, np.uint8)
    model = report["model"]
    _text(header, f"{model['name']} ({'synthetic' if model['synthetic'] else model['weights']}) "
          f"on {report['frames']} frames; prior: {report['prior']['source']}; "
          "green outline = ground truth", (8, 19), 0.45)  # fmt: skip
    path.write_bytes(encode_png(np.vstack([header, *rows])))
