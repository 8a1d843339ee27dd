"""``--dtype int8``: opt-in, CPU and MineCLIP only, and the quantized towers really serve.

The speed and the full model's fidelity against the goldens are measured by
``python -m bench.int8_candidates`` (docs/performance.md); here the tiny twin checks that the
engine runs an int8-quantized ONNX Runtime session (not float32 under the int8 name) whose maps
stay close to float32's, and that what cannot run is refused with the option named.
"""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from reward_service.backends.hardware import auto_dtype
from reward_service.config import Settings
from reward_service.errors import InvalidInputError
from reward_service.options import check_precision


def test_int8_is_refused_off_the_cpu_and_off_mineclip():
    check_precision("cpu", "int8")
    with pytest.raises(InvalidInputError, match="int8 is only supported on CPU"):
        check_precision("cuda", "int8")
    with pytest.raises(ValidationError, match="dtype=int8 needs device=cpu and the mineclip"):
        Settings(dtype="int8", backend="openclip:ViT-B-16")
    assert Settings(dtype="int8").dtype == "int8"


def test_int8_is_never_what_auto_picks_on_cpu():
    """Its measured deviation is outside the documented bound (docs/performance.md)."""
    assert auto_dtype("cpu") != "int8"


def test_int8_engine_serves_quantized_towers_close_to_float32(golden):
    pytest.importorskip("onnxruntime", reason="the int8 extra")
    from reward_service.backends.mineclip import from_checkpoint
    from reward_service.models.config import TINY
    from reward_service.models.int8 import Int8Towers

    int8 = from_checkpoint("synthetic:0", config=TINY, dtype="int8", cache_dir=None, progress=False)
    fp32 = from_checkpoint(
        "synthetic:0", config=TINY, dtype="float32", cache_dir=None, progress=False
    )
    towers = int8.backend.image_towers
    assert isinstance(towers, Int8Towers) and int8.info.dtype == "int8"
    operators = {node.op_type for node in _graph(towers).node}
    assert operators & {"MatMulInteger", "DynamicQuantizeLinear"}, sorted(operators)
    batch = golden["frames_uint8"].transpose(0, 2, 3, 1)[:4]  # real frames, [4, 160, 256, 3]
    quantized, exact = int8.rewards(batch, targets="cow"), fp32.rewards(batch, targets="cow")
    deviation = float(np.abs(quantized.maps - exact.maps).max())
    assert 0.0 < deviation < 0.02  # it differs (int8 runs), and not by much


def _graph(towers):
    import onnx

    return onnx.load_from_string(towers.model_bytes).graph
