"""reward_client: talk to a reward-service from any RL loop (httpx + numpy, no torch).

Example:
    >>> from reward_client import RewardClient
    >>> client = RewardClient("http://127.0.0.1:8000")            # doctest: +SKIP
    >>> result = client.rewards(frames, instruction="hunt a cow") # doctest: +SKIP
    >>> client.server_info().grid, client.server_info().input_size  # doctest: +SKIP
    ((10, 16), (160, 256))

Gymnasium wrappers live in :mod:`reward_client.gym` (extra ``gym``), the Stable-Baselines3
wrapper in :mod:`reward_client.sb3` (extra ``sb3``); :class:`FocalConfig` holds their settings.
"""

from ._base import RetryPolicy
from ._client import AsyncRewardClient, RewardClient
from ._config import FocalConfig
from ._errors import (
    BadRequestError,
    NotObjectCentricError,
    PayloadTooLargeError,
    RewardClientError,
    ServerError,
    UnauthorizedError,
    UnavailableError,
)
from ._server import RequestLimits, ServerInfo
from ._wire import EmbeddingsResult, ModelSummary, RewardResult, TopWords

__version__ = "0.1.0"
__all__ = [
    "AsyncRewardClient",
    "BadRequestError",
    "EmbeddingsResult",
    "FocalConfig",
    "ModelSummary",
    "NotObjectCentricError",
    "PayloadTooLargeError",
    "RequestLimits",
    "RetryPolicy",
    "RewardClient",
    "RewardClientError",
    "RewardResult",
    "ServerError",
    "ServerInfo",
    "TopWords",
    "UnauthorizedError",
    "UnavailableError",
    "__version__",
]
