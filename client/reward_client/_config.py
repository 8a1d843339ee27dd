"""What a focal wrapper is asked to do, as one frozen value checked once: :class:`FocalConfig`.

The Gymnasium wrappers, the vector one and Stable-Baselines3's take the same settings. Each used
to repeat a constructor of seventeen keywords and pass them on by hand, and the copies drifted
(one asked the service for maps only when the policy saw them, the others always did). Now each
wrapper takes a :class:`FocalConfig` (or keywords, which build one here, through the same
checks), and the decisions that follow from the settings — which request options go out, how a
frame is read from an observation — are methods of it, so they are made in one place.
"""

from __future__ import annotations

import dataclasses
import math
import operator
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

from ._base import OPTION_NAMES
from ._frames import FrameFormat
from ._tasks import one_task

WRAPPER_OUTPUTS = {
    "return_maps": "a wrapper asks for maps exactly when add_map_to_obs=True (their only use)",
    "return_embeddings": "a wrapper hands no embeddings on; call client.embeddings(frames)",
    "top_words": "a wrapper hands no top words on; call client.rewards(frames, top_words=k)",
}
"""Reward options a wrapper decides itself (what its answers must hold), and why."""
TASK_FIELDS = ("instruction", "target")
FLAGS = (
    "delta",
    "add_map_to_obs",
    "float_frames",
    "grayscale",
    "stacked",
    "degrade",
    "timings_in_info",
    "close_client",
)
Task = str | tuple[str, ...] | None


@dataclass(frozen=True)
class FocalConfig:
    """The settings of a focal wrapper (:mod:`reward_client.gym`, :mod:`reward_client.sb3`).

    Build it once and hand it to any of the wrappers, or pass the same names as keywords to a
    wrapper (they build a ``FocalConfig``); a wrong name or value raises here, before any
    request: ``TypeError`` for an unknown name or a wrong type, ``ValueError`` for a value out
    of range (as a function's own arguments would).

    Attributes:
        instruction / target: what to look for (exactly one): one string for every sub-env or
            one per sub-env (vector wrappers); an instruction is resolved by the service when
            the wrapper is built.
        coef: weight of the focal reward (COPL: 5 with extrinsic ×100).
        extrinsic_coef: weight of the environment's reward.
        delta: reward the change ``r_t − r_{t−1}`` within an episode instead of ``r_t``.
        add_map_to_obs: put the confidence map into a Dict observation. Maps are only asked
            of the service when this is set (:meth:`request_options`).
        frame_key: key of the frame in Dict observations.
        float_frames / grayscale / stacked: accept [0, 1] float frames (×255), one-channel
            frames (channel repeated) or frame stacks (the newest frame scored); see
            :class:`~reward_client._frames.FrameFormat`.
        degrade: answer 0 (``info["reward_missing"]``) when the service stays unavailable,
            failing fast for ``breaker_cooldown_s`` between single-attempt probes.
        breaker_cooldown_s: seconds a degraded wrapper fails fast before probing again.
        grid: the map's (rows, columns); read from ``/v1/model`` when not given (give it only
            to build a wrapper while the service is down; an answer of another grid raises).
        timings_in_info: add each step's ``timings_ms`` to ``info``.
        close_client: close the client when the wrapper closes (always, for one it built).
        reward_options: the service's reward options (``kernel``, ``argmax_mask``,
            ``binarize``, ``denoise``, ``vocabulary``, ``extra_words``); what the answers hold
            (``return_maps``, ...) the wrapper decides.

    Example:
        >>> config = FocalConfig(target="cow", delta=True, reward_options={"kernel": "linear"})
        >>> config.request_options()
        {'kernel': 'linear', 'return_maps': True}
        >>> FocalConfig.build(config, target="pig", kernel="none").reward_options
        {'kernel': 'none'}
    """

    instruction: Task = None
    target: Task = None
    coef: float = 5.0
    extrinsic_coef: float = 1.0
    delta: bool = False
    add_map_to_obs: bool = True
    frame_key: str | None = None
    float_frames: bool = False
    grayscale: bool = False
    stacked: bool = False
    degrade: bool = False
    breaker_cooldown_s: float = 5.0
    grid: tuple[int, int] | None = None
    timings_in_info: bool = False
    close_client: bool = True
    reward_options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        one_task(self.instruction, self.target)  # exactly one of them
        for name in TASK_FIELDS:
            self._set(name, _task(name, getattr(self, name)))
        for name in ("coef", "extrinsic_coef", "breaker_cooldown_s"):
            self._set(name, _number(name, getattr(self, name)))
        if self.breaker_cooldown_s < 0:
            raise ValueError(f"breaker_cooldown_s must be >= 0, got {self.breaker_cooldown_s}")
        for name in FLAGS:
            value = getattr(self, name)
            if not isinstance(value, bool):
                raise TypeError(f"{name} must be True or False, got {value!r}")
        if self.frame_key is not None and not isinstance(self.frame_key, str):
            raise TypeError(f"frame_key must be a string or None, got {self.frame_key!r}")
        self._set("grid", _grid(self.grid))
        self._set("reward_options", _reward_options(self.reward_options))

    def _set(self, name: str, value: Any) -> None:
        object.__setattr__(self, name, value)  # normalising a frozen instance, once

    @classmethod
    def build(cls, config: FocalConfig | None = None, /, **keywords: Any) -> FocalConfig:
        """``config`` (default: all defaults) with ``keywords`` in place of its fields: the one
        way every wrapper turns its arguments into a config.

        A keyword is a field or a reward option (``kernel="linear"`` joins
        ``reward_options``); a task given as a keyword replaces the config's task, whichever
        kind it was.
        """
        if config is not None and not isinstance(config, FocalConfig):
            raise TypeError(f"config must be a FocalConfig, got {type(config).__name__}")
        names = {f.name for f in fields(cls)}
        changes = {k: v for k, v in keywords.items() if k in names}
        options = {k: v for k, v in keywords.items() if k not in names}
        if set(options) - OPTION_NAMES:
            raise TypeError(
                f"unknown focal wrapper arguments {sorted(set(options) - OPTION_NAMES)}: "
                f"FocalConfig takes {sorted(names)} and the reward options "
                f"{sorted(OPTION_NAMES - WRAPPER_OUTPUTS.keys())}"
            )
        if options:
            given = changes.get("reward_options", config.reward_options if config else {})
            changes["reward_options"] = {**given, **options}
        if config is None:
            return cls(**changes)
        if any(name in changes for name in TASK_FIELDS):
            changes = {**dict.fromkeys(TASK_FIELDS), **changes}
        return dataclasses.replace(config, **changes)

    def request_options(self) -> dict[str, Any]:
        """The options of every rewards request: the reward options, and maps exactly when the
        observation carries them (nothing else reads a wrapper's maps)."""
        return {**self.reward_options, "return_maps": self.add_map_to_obs}

    def frame_format(self) -> FrameFormat:
        """How to read the frame of one observation."""
        return FrameFormat(self.frame_key, self.float_frames, self.grayscale, self.stacked)


def _task(name: str, value: object) -> Task:
    """A task as one string, a tuple with one string per sub-env, or ``None``."""
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, Sequence) and all(isinstance(v, str) for v in value):
        return tuple(value)
    raise TypeError(f"{name} takes a string or one string per sub-env, got {value!r}")


def _number(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return float(value)


def _grid(grid: object) -> tuple[int, int] | None:
    if grid is None:
        return None
    try:
        rows, columns = (operator.index(n) for n in grid)  # type: ignore[attr-defined]
    except (TypeError, ValueError):
        raise TypeError(f"grid must be (rows, columns), got {grid!r}") from None
    if rows < 1 or columns < 1:
        raise ValueError(f"grid must be positive, got {grid!r}")
    return rows, columns


def _reward_options(options: object) -> dict[str, Any]:
    if not isinstance(options, Mapping):
        raise TypeError(f"reward_options must be a mapping, got {options!r}")
    unknown = sorted(set(options) - OPTION_NAMES)
    if unknown:
        raise TypeError(f"unknown reward options {unknown}; known: {sorted(OPTION_NAMES)}")
    decided = sorted(set(options) & WRAPPER_OUTPUTS.keys())
    if decided:
        raise ValueError(f"{decided[0]} is not a wrapper option: {WRAPPER_OUTPUTS[decided[0]]}")
    return dict(options)
