"""``render_overlay``: the picture must show the map, cell by cell, not just have the right shape.

A uniform grey frame isolates the map: every pixel difference between two renders comes from the
heat layer (or the label, which names the map's max, so compared maps share their max).
"""

from __future__ import annotations

import numpy as np

from reward_service.overlay import render_overlay

GRID = (10, 16)
FRAME = np.full((160, 256, 3), 128, dtype=np.uint8)
SCALE = 2
CELL_PX = 16 * SCALE  # one 16×16 patch, upsampled ×2


def render(prob_map: np.ndarray) -> np.ndarray:
    return render_overlay(FRAME, prob_map, target="cow", reward=0.5, synthetic=False, scale=SCALE)


def hot(row: int, col: int, value: float = 1.0) -> np.ndarray:
    prob_map = np.zeros(GRID, dtype=np.float32)
    prob_map[row, col] = value
    return prob_map


def cell(image: np.ndarray, row: int, col: int) -> np.ndarray:
    """The pixels of patch (row, col) in an overlay, as float [CELL_PX, CELL_PX, 3]."""
    top, left = row * CELL_PX, col * CELL_PX
    return image[top : top + CELL_PX, left : left + CELL_PX].astype(np.float64)


def test_overlay_hot_cell_is_a_brighter_patch_in_its_place() -> None:
    image = render(hot(5, 8))
    assert image.shape == (320, 512, 3) and image.dtype == np.uint8
    assert cell(image, 5, 8).mean() > cell(image, 5, 9).mean() + 50  # inferno: 1.0 is bright
    patch = cell(image, 5, 8)
    assert (patch == patch[0, 0]).all()  # nearest-neighbour: the patch is one flat square
    cold = render(np.zeros(GRID, dtype=np.float32))
    changed = np.argwhere((image != cold).any(axis=-1))
    top, left = 5 * CELL_PX, 8 * CELL_PX
    below_label = changed[changed[:, 0] >= 22]  # the label row names the max (1.000 vs 0.000)
    assert below_label[:, 0].min() == top and below_label[:, 0].max() == top + CELL_PX - 1
    assert below_label[:, 1].min() == left and below_label[:, 1].max() == left + CELL_PX - 1


def test_overlay_brightness_follows_probability() -> None:
    levels = [cell(render(hot(4, 3, p)), 4, 3).mean() for p in (0.2, 0.5, 1.0)]
    assert levels[0] < levels[1] < levels[2]


def test_overlay_different_maps_give_different_pixels() -> None:
    first, second = render(hot(2, 3)), render(hot(7, 12))  # same max: same label text
    differ = (first != second).any(axis=-1)
    assert differ.sum() == 2 * CELL_PX * CELL_PX  # exactly the two patches that swapped
    assert np.array_equal(render(hot(2, 3)), first)  # and rendering is deterministic
