"""``render_overlay``: the picture must show the map, cell by cell, not just have the right shape.

A uniform grey frame isolates the map: every pixel difference between two renders comes from the
heat layer (or the label, which names the map's max, so compared maps share their max).
"""

from __future__ import annotations

import numpy as np
import pytest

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


# ----------------------------------------------------------------- scales and the colour bar

FAINT = np.linspace(0.01, 0.05, GRID[0] * GRID[1], dtype=np.float32).reshape(GRID)


def render_scaled(prob_map: np.ndarray, map_scale: str) -> np.ndarray:
    return render_overlay(
        FRAME, prob_map, target="cow", reward=0.5, synthetic=False, scale=SCALE,
        map_scale=map_scale,
    )  # fmt: skip


def test_overlay_auto_scale_stretches_a_faint_map_over_the_whole_colormap() -> None:
    """A map of 0.01–0.05 is near-black in absolute colours; auto draws its min as 0 and its
    max as 1, exactly like an absolute map of 0 and 1 in those cells."""
    absolute, auto = render_scaled(FAINT, "absolute"), render_scaled(FAINT, "auto")
    darkest, brightest = (0, 0), (GRID[0] - 1, GRID[1] - 1)
    spread_absolute = cell(absolute, *brightest).mean() - cell(absolute, *darkest).mean()
    spread_auto = cell(auto, *brightest).mean() - cell(auto, *darkest).mean()
    assert spread_absolute < 40 < 80 < spread_auto, (spread_absolute, spread_auto)
    reference = np.zeros(GRID, dtype=np.float32)
    reference[brightest] = 1.0
    extremes = render_scaled(reference, "absolute")
    assert np.array_equal(cell(auto, *brightest), cell(extremes, *brightest))
    assert np.array_equal(cell(auto, *darkest), cell(extremes, *darkest))


def test_overlay_auto_scale_of_a_flat_map_is_dark_not_an_error() -> None:
    flat = np.full(GRID, 0.3, dtype=np.float32)
    image = render_scaled(flat, "auto")
    assert np.array_equal(cell(image, 4, 4), cell(render_scaled(np.zeros(GRID), "absolute"), 4, 4))


def test_overlay_unknown_scale_is_refused() -> None:
    with pytest.raises(ValueError, match="absolute, auto"):
        render_scaled(FAINT, "log")


def colorbar_row(image: np.ndarray) -> np.ndarray:
    """The middle row of the top band's right half, float [W/2, 3]."""
    return image[11, image.shape[1] // 2 :].astype(np.float64)


def test_overlay_has_a_colour_bar_from_dark_to_bright() -> None:
    row = colorbar_row(render(np.zeros(GRID, dtype=np.float32)))
    coloured = np.flatnonzero(row.max(axis=-1) - row.min(axis=-1) > 30)  # not black/white text
    assert len(coloured) >= 16  # a gradient, not a stray glyph
    span = row[coloured[0] : coloured[-1] + 1].mean(axis=-1)
    assert span[-1] > span[0] + 100 and np.corrcoef(np.arange(len(span)), span)[0, 1] > 0.9


def test_overlay_colour_bar_names_the_auto_range() -> None:
    """The bar's end labels differ between scales: auto names the map's own min and max."""
    band = slice(0, 22)
    absolute, auto = render_scaled(FAINT, "absolute"), render_scaled(FAINT, "auto")
    assert not np.array_equal(absolute[band], auto[band])
    assert np.array_equal(absolute[22:], render(FAINT)[22:])  # absolute stays the default


def test_visualize_scale_auto_draws_the_stretched_map(tiny_engine, tmp_path) -> None:
    """``/v1/visualize`` with ``scale=auto`` draws the engine's map under auto scaling (and the
    default stays absolute): the request field reaches the drawing."""
    import cv2

    from reward_service.app import create_app
    from tests.conftest import read_frame
    from tests.contract.conftest import make_settings, serve_in_process
    from tests.contract.helpers import png_frame

    frame = read_frame("cow_hunt/040.png")
    result = tiny_engine.rewards([frame], targets="cow")

    def expected(map_scale: str) -> np.ndarray:
        return render_overlay(
            frame, result.maps[0], target="cow", reward=float(result.rewards[0]),
            synthetic=True, map_scale=map_scale,
        )  # fmt: skip

    def fetch(client, **extra) -> np.ndarray:
        body = {"frame": png_frame(frame), "target": "cow", **extra}
        response = client.post("/v1/visualize", json=body)
        assert response.status_code == 200, response.text
        bgr = cv2.imdecode(np.frombuffer(response.content, np.uint8), cv2.IMREAD_COLOR)
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    app = create_app(make_settings(tmp_path), engine=tiny_engine)
    with serve_in_process(app) as client:
        bad = client.post(
            "/v1/visualize", json={"frame": png_frame(frame), "target": "cow", "scale": "log"}
        )
        auto, default, bad_status = fetch(client, scale="auto"), fetch(client), bad.status_code
    below = slice(22, None)
    assert (auto[below] != expected("auto")[below]).any(axis=-1).mean() < 0.001
    assert (default[below] != expected("absolute")[below]).any(axis=-1).mean() < 0.001
    assert (auto[below] != default[below]).any(axis=-1).mean() > 0.3
    assert bad_status == 422
