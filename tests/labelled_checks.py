"""Shared checks of labelled episodes (the recorder's tests and the fixture's)."""

from __future__ import annotations

from typing import Any

import numpy as np

BOX_SLACK_PX = 1
"""How far (pixels) an object's drawn pixels may stop short of the box edge they reach."""

MIN_TIGHT_SHARE = 0.9
"""Of the objects drawing pixels, the share whose pixels reach their box (see below)."""


def box_disagreements(
    labels: np.ndarray, objects: list[dict[str, Any]]
) -> tuple[list[str], int, int]:
    """Where the labels buffer of one frame [H, W] disagrees with ViZDoom's per-object boxes.

    Every object's pixels must lie inside its box. Most must also reach (within
    :data:`BOX_SLACK_PX`) one side edge and one top/bottom edge of it: the box is the sprite's,
    so a wall may hide part of an object and some sprite frames have transparent margins, but
    a mask that merely lands inside a larger box by chance would rarely touch it. Returns the
    problems, the objects drawing pixels and how many of them reach their box."""
    problems, drawn, tight = [], 0, 0
    for o in objects:
        ys, xs = np.nonzero(labels == o["value"])
        if not len(ys):
            continue
        drawn += 1
        left, top, right, bottom = o["x"], o["y"], o["x"] + o["width"], o["y"] + o["height"]
        side = min(xs.min() - left, right - 1 - xs.max()) <= BOX_SLACK_PX
        end = min(ys.min() - top, bottom - 1 - ys.max()) <= BOX_SLACK_PX
        tight += bool(side and end)
        if not (xs.min() >= left and xs.max() < right and ys.min() >= top and ys.max() < bottom):
            problems.append(
                f"{o['name']}: pixels x {xs.min()}-{xs.max()} y {ys.min()}-{ys.max()} outside "
                f"its box x {left}-{right - 1} y {top}-{bottom - 1}"
            )
    return problems, drawn, tight


def episode_disagreements(labels: np.ndarray, objects: list[list[dict[str, Any]]]) -> list[str]:
    """:func:`box_disagreements` over an episode's labels [T, H, W] (one list per frame)."""
    if labels.ndim != 3 or len(labels) != len(objects):
        return [f"labels {list(labels.shape)} for {len(objects)} frames"]
    problems, drawn, tight = [], 0, 0
    for t in range(len(labels)):
        frame_problems, frame_drawn, frame_tight = box_disagreements(labels[t], objects[t])
        problems += [f"frame {t}: {p}" for p in frame_problems]
        drawn, tight = drawn + frame_drawn, tight + frame_tight
    if drawn and tight < MIN_TIGHT_SHARE * drawn:
        problems.append(f"only {tight} of {drawn} objects' pixels reach their box's edges")
    return problems


def checked_objects(objects: list[list[dict[str, Any]]]) -> int:
    """How many (frame, object) boxes an agreement check compares (it must not be vacuous)."""
    return sum(len(listed) for listed in objects)


def mutations(labels: np.ndarray, patch_px: int = 16) -> dict[str, np.ndarray]:
    """The mistakes an alignment check must catch: [T, H, W] labels transposed (cropped back to
    the frame), flipped either way, or offset by one patch."""
    height, width = labels.shape[1:]
    transposed = np.zeros_like(labels)
    side = min(height, width)
    transposed[:, :side, :side] = labels[:, :side, :side].transpose(0, 2, 1)
    return {
        "transposed": transposed,
        "flipped left-right": labels[:, :, ::-1],
        "flipped up-down": labels[:, ::-1, :],
        "offset right by a patch": np.roll(labels, patch_px, axis=2),
        "offset down by a patch": np.roll(labels, patch_px, axis=1),
    }
