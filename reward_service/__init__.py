"""reward_service: COPL focal rewards from MineCLIP, as a library and an HTTP service.

The top-level names are loaded on first use (PEP 562 module ``__getattr__``): importing a light
submodule such as ``reward_service.config`` or running ``reward-service --help`` must not pay for
torch, which the engine needs and this package ``__init__`` would otherwise pull in for every
``import reward_service.<anything>``.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

if TYPE_CHECKING:
    from .engine import FrameFeatures, ModelInfo, RewardEngine, RewardOptions, RewardResult
    from .errors import RewardServiceError

# public name -> submodule that defines it
_LAZY = {
    "FrameFeatures": ".engine",
    "ModelInfo": ".engine",
    "RewardEngine": ".engine",
    "RewardOptions": ".engine",
    "RewardResult": ".engine",
    "RewardServiceError": ".errors",
}

__all__ = [
    "FrameFeatures",
    "ModelInfo",
    "RewardEngine",
    "RewardOptions",
    "RewardResult",
    "RewardServiceError",
    "__version__",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(module, __name__), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
