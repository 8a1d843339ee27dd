"""Architecture presets for MineCLIP as typed dataclasses.

``MINECLIP_ATTN`` is the checkpoint COPL used (``conf.yaml`` + ``variant/attn.yaml`` of the official
MineCLIP). ``TINY`` keeps every module and the 160×256 input / 10×16 patch grid but shrinks the
widths, so unit tests exercise the same code paths in milliseconds instead of seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class VisionConfig:
    """ViT image tower. The input resolution fixes the patch grid (160×256 / 16 → 10×16)."""

    width: int = 768
    layers: int = 12
    heads: int = 12
    patch_size: int = 16
    image_height: int = 160
    image_width: int = 256

    @property
    def grid(self) -> tuple[int, int]:
        """Patch grid (rows, cols): the shape of every confidence map."""
        return self.image_height // self.patch_size, self.image_width // self.patch_size

    @property
    def num_tokens(self) -> int:
        """CLS token plus one token per patch (161 for MineCLIP)."""
        rows, cols = self.grid
        return 1 + rows * cols


@dataclass(frozen=True)
class TextConfig:
    """GPT-style causal text tower of CLIP (the tokenizer's vocabulary fixes ``vocab_size``)."""

    width: int = 512
    layers: int = 12
    heads: int = 8
    context_length: int = 77
    vocab_size: int = 49408


@dataclass(frozen=True)
class TemporalConfig:
    """x-transformers 0.27.1 encoder MineCLIP pools frames with (``attn.d2.nh8.glusw``)."""

    depth: int = 2
    heads: int = 8
    head_dim: int = 64
    ff_mult: int = 4
    max_frames: int = 32


@dataclass(frozen=True)
class MineCLIPConfig:
    """The whole model; ``embed_dim`` is the joint image/text/video space (512)."""

    name: str = "mineclip-attn"
    embed_dim: int = 512
    vision: VisionConfig = field(default_factory=VisionConfig)
    text: TextConfig = field(default_factory=TextConfig)
    temporal: TemporalConfig = field(default_factory=TemporalConfig)

    @property
    def vision_size(self) -> tuple[int, int]:
        """(height, width) of the frames the ViT takes: (160, 256)."""
        return self.vision.image_height, self.vision.image_width


MINECLIP_ATTN = MineCLIPConfig()

TINY = MineCLIPConfig(
    name="mineclip-tiny",
    embed_dim=32,
    vision=VisionConfig(width=32, layers=2, heads=2),
    text=TextConfig(width=32, layers=2, heads=2),
    temporal=TemporalConfig(depth=2, heads=2, head_dim=16),
)

PRESETS: dict[str, MineCLIPConfig] = {"attn": MINECLIP_ATTN, "tiny": TINY}
