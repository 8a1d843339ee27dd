"""reward_service: COPL focal rewards from MineCLIP, as a library and an HTTP service."""

__version__ = "0.1.0"

from .engine import FrameFeatures, ModelInfo, RewardEngine, RewardOptions, RewardResult
from .errors import RewardServiceError

__all__ = [
    "FrameFeatures",
    "ModelInfo",
    "RewardEngine",
    "RewardOptions",
    "RewardResult",
    "RewardServiceError",
    "__version__",
]
