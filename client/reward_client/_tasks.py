"""Each sub-env's task as a target word, checked when it is set (not at the first reward).

An instruction is resolved to its target with ``POST /v1/targets`` when it is given, so a task
that names no object ("craft a wooden sword") fails at construction or at ``set_task`` with
:class:`~reward_client.NotObjectCentricError`, and sub-envs may mix instructions and targets.
"""

from __future__ import annotations

from collections.abc import Sequence

from ._client import RewardClient
from ._errors import NotObjectCentricError


class TaskList:
    """The target word of every sub-env.

    Args:
        client: resolves instructions.
        num_envs: number of sub-envs.
        instruction / target: one for all sub-envs or one per sub-env (exactly one of them).
    """

    def __init__(
        self,
        client: RewardClient,
        num_envs: int,
        *,
        instruction: str | Sequence[str] | None = None,
        target: str | Sequence[str] | None = None,
    ) -> None:
        self.client = client
        self.num_envs = num_envs
        self.targets: list[str] = [""] * num_envs
        self.set_all(instruction=instruction, target=target)

    def set_all(
        self,
        *,
        instruction: str | Sequence[str] | None = None,
        target: str | Sequence[str] | None = None,
        env_indices: Sequence[int] | None = None,
    ) -> None:
        """Set the task of ``env_indices`` (all by default): one value for all, or one each."""
        kind, value = one_task(instruction, target)
        indices = list(range(self.num_envs)) if env_indices is None else list(env_indices)
        values = [value] * len(indices) if isinstance(value, str) else list(value)
        if len(values) != len(indices):
            raise ValueError(f"got {len(values)} {kind}s for {len(indices)} environments")
        for index in indices:
            self._check_index(index)
        resolved = [self._target(kind, v) for v in values]  # all checked before any is set
        for index, word in zip(indices, resolved, strict=True):
            self.targets[index] = word

    def set(self, env_index: int, *, instruction: str | None = None, target: str | None = None):
        """Give sub-env ``env_index`` a new task (takes effect at its next reward)."""
        self._check_index(env_index)
        kind, value = one_task(instruction, target)
        if not isinstance(value, str):
            raise TypeError(f"set_task takes one {kind} string")
        self.targets[env_index] = self._target(kind, value)

    def _check_index(self, index: int) -> None:
        if not 0 <= index < self.num_envs:
            raise IndexError(f"env_index {index} out of range for {self.num_envs} environments")

    def _target(self, kind: str, value: object) -> str:
        if not isinstance(value, str) or not value.strip():
            raise ValueError(f"each {kind} must be a non-empty string, got {value!r}")
        if kind == "target":
            return value
        resolution = self.client.targets(value)
        if not resolution.get("object_centric") or not resolution.get("target"):
            raise NotObjectCentricError(
                f"instruction {value!r} names no object to approach: pass target= explicitly",
                code="not_object_centric",
                details={"instruction": value},
            )
        return str(resolution["target"])


def one_task(
    instruction: str | Sequence[str] | None, target: str | Sequence[str] | None
) -> tuple[str, str | Sequence[str]]:
    """("instruction" | "target", its value); ``ValueError`` unless exactly one is given."""
    if (instruction is None) == (target is None):
        raise ValueError("give exactly one of instruction or target")
    if target is not None:
        return "target", target
    assert instruction is not None
    return "instruction", instruction
