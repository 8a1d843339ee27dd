"""The trainer's settings, importable without torch (``reward-service --help`` builds its
parser from them)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["TrainConfig"]


@dataclass(frozen=True)
class TrainConfig:
    """Everything a run depends on (written into the provenance)."""

    episodes: str
    seed: int = 0
    arch: str = "reward-service-tiny-vit"  # backends.openclip.TINY_ARCH
    input_size: tuple[int, int] = (144, 192)
    steps: int = 5000  # the defaults are the shipped demo:vizdoom's run
    minutes: float = 15.0
    batch: int = 8
    lr: float = 3e-3
    weight_decay: float = 0.01
    templates_per_step: int = 4
    contrastive_weight: float = 0.5
    color_jitter: float = 0.3  # ± share of brightness (half of it per channel); 0 = off
    max_frames_per_episode: int | None = None
    threads: int = 2
    split: str = "train"
