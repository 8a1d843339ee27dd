"""MineCLIP's image towers in int8 on CPU (``--dtype int8``, opt-in): ONNX Runtime's dynamic
quantization of the exported towers.

Why this library: ``python -m bench.int8_candidates`` measured torch's own dynamic quantization
(deprecated), torchao, ONNX Runtime and OpenVINO/NNCF side by side, whole maps and rewards
against the goldens; docs/performance.md ("Int8 on CPUs without AMX") has the figures and the
choice. ONNX Runtime quantizes the weights once and the activations per call (no calibration
frames needed), and is one wheel from PyPI (the ``int8`` extra) beside the CPU torch.

The towers are exported once per process (a few seconds), with a dynamic batch axis, to a
temporary file; the session runs on torch's intra-op thread count, so the server's one model
thread stays one team of threads.
"""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..errors import InvalidInputError

__all__ = ["Int8Towers", "export_towers", "int8_towers"]

INSTALL_HINT = "pip install 'reward-service[int8]' (ONNX Runtime) or use --dtype float32"


def _runtime() -> Any:
    try:
        import onnxruntime
        from onnxruntime.quantization import QuantType, quantize_dynamic
    except ImportError as exc:
        raise InvalidInputError(f"--dtype int8 needs ONNX Runtime: {INSTALL_HINT}") from exc
    return onnxruntime, QuantType, quantize_dynamic


class Int8Towers:
    """The image towers as an ONNX Runtime session: float32 pixels [B, 3, H, W] → (CLS [B, E],
    patches [B, rows, columns, E]) float32, as :class:`~.mineclip.ImageTowers` answers."""

    def __init__(self, session: Any, model_bytes: bytes) -> None:
        self.session = session
        self.model_bytes = model_bytes  # the quantized ONNX model the session runs

    def __call__(self, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        feed = {"pixels": np.ascontiguousarray(pixels.detach().float().cpu().numpy())}
        cls, patches = self.session.run(None, feed)
        return torch.from_numpy(cls), torch.from_numpy(patches)


def export_towers(towers: torch.nn.Module, path: Path, input_size: tuple[int, int]) -> None:
    """The float32 towers as an ONNX file with a dynamic batch axis (input ``pixels``, outputs
    ``cls`` and ``patches``); ``bench.int8_candidates`` exports its candidates with it too."""
    example = torch.zeros(1, 3, *input_size)  # [1, 3, H, W]
    with warnings.catch_warnings(), torch.inference_mode(False):
        warnings.simplefilter("ignore")  # the legacy exporter's notices and trace warnings
        torch.onnx.export(
            towers.eval(),
            (example,),
            str(path),
            input_names=["pixels"],
            output_names=["cls", "patches"],
            dynamic_axes={"pixels": {0: "batch"}},
            dynamo=False,
            opset_version=17,
        )


def int8_towers(towers: torch.nn.Module, input_size: tuple[int, int]) -> Int8Towers:
    """Export ``towers`` (float32) and quantize its matrix products' weights to int8.

    Raises:
        InvalidInputError: ONNX Runtime is not installed (the ``int8`` extra).
    """
    onnxruntime, quant_type, quantize_dynamic = _runtime()
    with tempfile.TemporaryDirectory(prefix="reward-service-int8-") as folder:
        exported, quantized = Path(folder) / "towers.onnx", Path(folder) / "towers-int8.onnx"
        export_towers(towers, exported, input_size)
        quantize_dynamic(str(exported), str(quantized), weight_type=quant_type.QInt8)
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = torch.get_num_threads()
        options.inter_op_num_threads = 1
        model_bytes = quantized.read_bytes()
    session = onnxruntime.InferenceSession(model_bytes, options, providers=["CPUExecutionProvider"])
    return Int8Towers(session, model_bytes)
