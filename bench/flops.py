"""FLOPs of one frame's dense path, counted by torch's ``FlopCounterMode`` on a real call.

The roofline's denominator for any backend. torch's counter knows matrix products and
convolutions but not the two attention kernels CPU inference runs: the fused
``_native_multi_head_attention`` that ``nn.MultiheadAttention`` (open_clip's towers) takes in
inference mode, and the CPU flash kernel behind ``scaled_dot_product_attention`` (MineCLIP's).
Both are added here with the textbook count (2 FLOP per multiply-add), so the figure is every
matrix product the frame costs; LayerNorm, softmax and elementwise work are not counted.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import torch
from torch.utils import flop_counter

aten = torch.ops.aten


def _native_mha_flop(
    query_shape: Any, key_shape: Any, value_shape: Any, embed_dim: int, *args: Any, **kwargs: Any
) -> int:
    """in-projection of q, k, v + q·kᵀ + attention·v + out-projection."""
    batch, queries, width = query_shape
    keys = key_shape[1]
    projections = (queries + 2 * keys) * width * width + queries * width * width
    attention = 2 * queries * keys * width
    return 2 * batch * (projections + attention)


def _cpu_flash_flop(
    query_shape: Any, key_shape: Any, value_shape: Any, *args: Any, **kwargs: Any
) -> int:
    return flop_counter.sdpa_flop_count(query_shape, key_shape, value_shape)


def _register_attention_formulas() -> None:
    formulas = {
        aten._native_multi_head_attention: _native_mha_flop,
        aten._scaled_dot_product_flash_attention_for_cpu: _cpu_flash_flop,
    }
    for op, formula in formulas.items():
        if op not in flop_counter.flop_registry and op.default not in flop_counter.flop_registry:
            flop_counter.register_flop_formula(op)(formula)


def dense_gflop_per_frame(backend: Any) -> float:
    """GFLOP of ``backend.encode_frames`` on one frame at the backend's input size."""
    _register_attention_formulas()
    height, width = backend.input_size
    frame = torch.from_numpy(np.zeros((1, height, width, 3), np.uint8))
    logging.getLogger("torch.utils.flop_counter").setLevel(logging.ERROR)
    with flop_counter.FlopCounterMode(display=False) as counter:
        backend.encode_frames(frame)
    return counter.get_total_flops() / 1e9
