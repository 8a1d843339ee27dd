"""Ray Serve deployment of the reward service (extra ``ray``: ``pip install -e ".[ray]"``).

* :func:`build` — the Serve application builder (``serve run reward_service.ray:build``, or
  ``import_path`` in ``docker/ray/serve_config.yaml``).
* :class:`RewardDeployment` — one replica: the same FastAPI app as ``reward-service serve`` via
  ``@serve.ingress``, plus handle methods for ``reward_client.ray.RayRewardClient``.

This package's name does not shadow Ray's: ``import ray`` is always absolute in Python 3, and
the package's own modules are imported relatively (``from ..app import create_app``).
"""

from .builder import AutoscalingArgs, ServeArgs, build
from .deployment import RewardDeployment

__all__ = ["AutoscalingArgs", "RewardDeployment", "ServeArgs", "build"]
