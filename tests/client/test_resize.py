"""The client's numpy resize against the filter the service applies (torch, antialiased).

The reference here is the formula the service documents — ``interpolate(..., "bilinear",
antialias=True, align_corners=False)`` on 0–255 floats, rounded — computed with torch in the
test process only (the client never imports torch). The e2e test compares results through a
real server.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from reward_client._resize import downsize_frames, filter_matrix, resize_frame


def torch_resize(frame: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    x = torch.from_numpy(frame).permute(2, 0, 1)[None].float()
    x = F.interpolate(x, size=size, mode="bilinear", antialias=True, align_corners=False)
    return x[0].permute(1, 2, 0).round().clamp(0, 255).to(torch.uint8).numpy()


def scene(height: int, width: int, seed: int) -> np.ndarray:
    """Noise over smooth structure: both the sharp and the flat cases of a filter."""
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[:height, :width]
    smooth = 100 + 60 * np.sin(cols / 17.0)[..., None] + 40 * np.cos(rows / 11.0)[..., None]
    noisy = smooth + rng.normal(0, 30, (height, width, 3))
    return np.clip(noisy, 0, 255).astype(np.uint8)


@pytest.mark.parametrize(
    ("shape", "size"),
    [
        ((1080, 1920), (160, 256)),  # the screens
        ((240, 320), (160, 256)),  # a 4:3 env
        ((161, 257), (160, 256)),  # barely larger
        ((100, 1000), (160, 256)),  # taller on one axis, shorter on the other
        ((480, 640), (240, 320)),  # an OpenCLIP input
        ((80, 128), (160, 256)),  # enlarging
    ],
)
def test_resize_frame_matches_the_service_filter_within_one_level(shape, size):
    frame = scene(*shape, seed=shape[0])
    ours, reference = resize_frame(frame, size), torch_resize(frame, size)
    assert ours.shape == (*size, 3) and ours.dtype == np.uint8
    difference = np.abs(ours.astype(np.int16) - reference.astype(np.int16))
    assert difference.max() <= 1  # float summation order only
    assert (difference > 0).mean() < 0.01


def test_filter_matrix_rows_sum_to_one_and_shrinking_widens_the_support():
    shrink, grow = filter_matrix(1920, 256), filter_matrix(128, 256)
    np.testing.assert_allclose(shrink.sum(axis=1), 1.0, rtol=1e-6)
    np.testing.assert_allclose(grow.sum(axis=1), 1.0, rtol=1e-6)
    assert (shrink[100] > 0).sum() >= 14 and (grow[100] > 0).sum() <= 2


def test_downsize_frames_keeps_frames_with_no_more_pixels_than_the_input():
    small = np.zeros((2, 80, 128, 3), np.uint8)
    assert downsize_frames(small, (160, 256)) is small
    same = np.zeros((2, 160, 256, 3), np.uint8)
    assert downsize_frames(same, (160, 256)) is same
    large = scene(320, 512, 0)[None].repeat(2, axis=0)
    assert downsize_frames(large, (160, 256)).shape == (2, 160, 256, 3)
