"""Import ``open_clip`` (the ``openclip`` extra), also where torchvision's compiled ops cannot load.

open_clip imports torchvision for its image transforms and ``FrozenBatchNorm2d``; this backend
uses neither torchvision's compiled operators nor its transforms (frames are resized and
normalised by :mod:`reward_service.frames` and the backend itself). A torchvision wheel built for
another torch variant than the installed one (a CUDA torchvision beside a CPU torch, as PyPI serves
it for a CPU-only machine) cannot load its operator library, and its import then dies registering
fake kernels for two of those operators (``torchvision::nms``/``qnms``: "operator ... does not
exist"). Only in that case the two schemas are declared here so that torchvision's pure-Python
parts import; calling those operators would still fail loudly, and a matching torchvision is
never touched.
"""

from __future__ import annotations

import importlib
import sys
from types import ModuleType

import torch

from ..errors import CheckpointError

__all__ = ["import_open_clip"]

_MISSING_OPS = {
    "nms": "nms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor",
    "qnms": "qnms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor",
}
_declared: list[torch.library.Library] = []  # kept alive: a dropped Library unregisters its ops


def import_open_clip() -> ModuleType:
    """The ``open_clip`` module, or a :class:`CheckpointError` saying how to install it."""
    try:
        return importlib.import_module("open_clip")
    except ModuleNotFoundError as exc:
        if exc.name not in ("open_clip", "torchvision"):
            raise
        raise CheckpointError(
            "the openclip backend needs open_clip_torch: pip install 'reward-service[openclip]'"
        ) from exc
    except RuntimeError as exc:
        if "torchvision::" not in str(exc) or _declared:
            raise
    _declare_torchvision_schemas()
    for name in [m for m in sys.modules if m.split(".")[0] in ("torchvision", "open_clip")]:
        del sys.modules[name]  # the half-imported packages, so the retry starts clean
    return importlib.import_module("open_clip")


def _declare_torchvision_schemas() -> None:
    library = torch.library.Library("torchvision", "DEF")
    for schema in _MISSING_OPS.values():
        library.define(schema)
    _declared.append(library)
