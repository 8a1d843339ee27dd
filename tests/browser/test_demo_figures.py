"""``python -m bench.demo_figures``, the script behind the docs' demo-model pictures, runs end to
end (real servers, headless Chromium) and draws what the docs say: the demo model's map beside
the synthetic weights' with the ground truth outlined, and the inspector page scored by the demo
model (no synthetic banner) on the shipped ViZDoom episode."""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest

from bench import demo_figures

from .test_inspector import _browser_missing

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def test_demo_figures_render_the_quickstart_picture_and_the_screenshot(tmp_path):
    if reason := _browser_missing():
        if os.environ.get("CI"):
            pytest.fail(f"CI must run the browser tests, but {reason}")
        pytest.skip(reason)
    assert demo_figures.main(["--out", str(tmp_path), "--cache-dir", str(tmp_path / "c")]) == 0
    pair = cv2.imread(str(tmp_path / demo_figures.QUICKSTART_FIGURE))
    frame = cv2.imread(str(demo_figures.QUICKSTART_FRAME))
    assert pair is not None and frame is not None
    assert pair.shape[1] > 2 * frame.shape[1]  # two pictures side by side
    green = (pair == demo_figures.OUTLINE_BGR).all(axis=-1)
    half = pair.shape[1] // 2
    assert green[:, :half].sum() > 20 and green[:, half:].sum() > 20  # outlined in both
    assert not np.array_equal(pair[:, : half - 8], pair[:, half + 8 : 2 * half])  # two maps
    shot = cv2.imread(str(tmp_path / demo_figures.SCREENSHOT))
    assert shot is not None and shot.shape[0] > 400 and shot.std() > 20
