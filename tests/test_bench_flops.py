"""The roofline's FLOP count (``bench/flops.py``) is every matrix product of the dense path.

torch's own counter misses the fused attention of ``nn.MultiheadAttention`` in inference mode
(projections included): without the formulas ``bench.flops`` adds, a ViT's count loses most of
its attention blocks and every roofline share reads high. Checked against a count by hand of
the OpenCLIP dense path (``reward_service.backends.openclip.dense_features``) on the tiny arch.
"""

from __future__ import annotations

import pytest

from bench.flops import dense_gflop_per_frame
from reward_service.backends.openclip import TINY_ARCH, OpenCLIPBackend, load_openclip


def by_hand(backend: OpenCLIPBackend) -> float:
    """2 FLOP per multiply-add: every block in full (its CLS row is the embedding), then the last
    block again on the value path for the patches (v and out projections, MLP), the patch
    convolution, and the projection of CLS and every patch."""
    visual = backend.model.visual
    rows, cols = backend.grid
    patches = rows * cols
    tokens = patches + 1
    width = visual.conv1.out_channels
    hidden = visual.transformer.resblocks[0].mlp.c_fc.out_features
    layers = len(visual.transformer.resblocks)
    embed = visual.proj.shape[1]
    patch = visual.conv1.kernel_size[0]
    block = 4 * tokens * width**2 + 2 * tokens**2 * width + 2 * tokens * width * hidden
    value_path = 2 * tokens * width**2 + 2 * tokens * width * hidden
    convolution = patches * 3 * patch * patch * width
    projection = tokens * width * embed
    return 2 * (layers * block + value_path + convolution + projection) / 1e9


@pytest.mark.parametrize("input_size", [(64, 64), (240, 320)])
def test_bench_flops_count_every_matrix_product_of_the_dense_path(input_size) -> None:
    backend = OpenCLIPBackend(load_openclip(TINY_ARCH, "synthetic:0"), input_size=input_size)
    expected = by_hand(backend)
    assert dense_gflop_per_frame(backend) == pytest.approx(expected, rel=1e-9)
