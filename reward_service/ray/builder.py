"""The Serve application builder: ``serve run reward_service.ray:build`` and Serve config YAML.

The service's own settings come in ``settings`` (a dict, or JSON on the ``serve run`` command
line) or from the replicas' ``REWARD_SERVICE_*`` environment, exactly as for ``reward-service
serve``; the Serve-only options (replicas, autoscaling, resources per replica, requests in flight)
are the other arguments.
"""

from __future__ import annotations

import json
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from ray.serve import Application

from ..config import BatchingSettings
from .deployment import RewardDeployment


class AutoscalingArgs(BaseModel):
    """Serve autoscaling of the replicas (``autoscaling_config``)."""

    model_config = ConfigDict(extra="forbid")

    min_replicas: int = Field(1, ge=0)
    max_replicas: int = Field(4, ge=1)
    target_ongoing_requests: float = Field(
        16.0, gt=0.0, description="requests in flight per replica that autoscaling aims for"
    )

    @model_validator(mode="after")
    def _check_range(self) -> AutoscalingArgs:
        if self.max_replicas < self.min_replicas:
            raise ValueError("autoscaling.max_replicas must be >= autoscaling.min_replicas")
        return self


class ServeArgs(BaseModel):
    """The builder's arguments (``args:`` in a Serve config, ``key=value`` for ``serve run``)."""

    model_config = ConfigDict(extra="forbid")

    settings: dict[str, Any] = Field(
        default_factory=dict, description="Settings fields (nested dict); the env fills the rest"
    )
    num_replicas: int = Field(1, ge=1, description="fixed replica count (without autoscaling)")
    autoscaling: AutoscalingArgs | None = Field(None, description="replaces num_replicas")
    num_cpus: float = Field(1.0, gt=0.0, description="CPUs reserved per replica")
    num_gpus: float = Field(0.0, ge=0.0, description="GPUs per replica; fractions share one")
    max_ongoing_requests: int | None = Field(
        None,
        ge=1,
        description="requests in flight per replica; default: twice batching.max_batch_frames, "
        "so a full batch can queue while one runs",
    )

    @field_validator("settings", "autoscaling", mode="before")
    @classmethod
    def _parse_json(cls, value: object) -> object:
        """``serve run ... settings='{"checkpoint": "synthetic:0"}'`` passes a string."""
        return json.loads(value) if isinstance(value, str) else value

    def ongoing_requests(self) -> int:
        if self.max_ongoing_requests is not None:
            return self.max_ongoing_requests
        batching = BatchingSettings(**self.settings.get("batching", {}))
        return 2 * batching.max_batch_frames

    def deployment_options(self) -> dict[str, Any]:
        """``RewardDeployment.options(...)`` for these arguments."""
        options: dict[str, Any] = {
            "ray_actor_options": {"num_cpus": self.num_cpus, "num_gpus": self.num_gpus},
            "max_ongoing_requests": self.ongoing_requests(),
        }
        if self.autoscaling is not None:
            options["autoscaling_config"] = self.autoscaling.model_dump()
        else:
            options["num_replicas"] = self.num_replicas
        return options


def build(args: dict[str, Any] | ServeArgs | None = None) -> Application:
    """The Serve application of the reward service.

    Example:
        ``serve run reward_service.ray:build num_replicas=2 settings='{"model_preset": "tiny"}'``
    """
    parsed = args if isinstance(args, ServeArgs) else ServeArgs.model_validate(args or {})
    deployment = RewardDeployment.options(**parsed.deployment_options())  # type: ignore[attr-defined]
    return deployment.bind(parsed.settings)
