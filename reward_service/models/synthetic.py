"""Synthetic MineCLIP weights: the reference procedure, bit for bit.

The real checkpoint cannot be downloaded everywhere, so tests and API trials run on weights
generated deterministically from a seed, exactly as the goldens were made (mineclip_reference
README §2): per tensor, ``seed = (SEED·1000003 + crc32(seed_key)) mod 2⁶³``, ``z = randn(shape)``,
then ``0.02·z`` (``normal``), ``1 + 0.02·z`` for LayerNorm weights, and constants for the logit
scale (ln 100) and the video residual weight (4.0). The seed key is the canonical official name
with the ``model.`` prefix, so every alias of a tensor gets the same value.

Such a model is *untrained*: its maps and rewards are noise. Everything built on it says so.
"""

from __future__ import annotations

import math
import zlib

import torch
from torch import nn

from .config import MineCLIPConfig
from .keys import CHECKPOINT_PREFIX, official_names
from .mineclip import MineCLIP

LOGIT_SCALE_INIT = math.log(100.0)
VIDEO_RESIDUAL_INIT = 4.0
SYNTHETIC_PREFIX = "synthetic:"


def parse_synthetic(spec: str) -> int | None:
    """``"synthetic:<seed>"`` → seed; any other string → ``None``."""
    if not spec.startswith(SYNTHETIC_PREFIX):
        return None
    value = spec[len(SYNTHETIC_PREFIX) :]
    if not (value.isascii() and value.isdigit()):
        raise ValueError(f"synthetic weights need a non-negative integer seed, got {spec!r}")
    return int(value)


def tensor_seed(seed: int, seed_key: str) -> int:
    """The reference's per-tensor generator seed."""
    return (seed * 1000003 + zlib.crc32(seed_key.encode("utf-8"))) % 2**63


def init_rule(model: MineCLIP, name: str) -> str:
    """Which reference init rule a parameter follows: normal, ones+normal or a constant."""
    if name == "logit_scale":
        return f"const:{LOGIT_SCALE_INIT}"
    if name == "reward_head.video_residual_weight":
        return f"const:{VIDEO_RESIDUAL_INIT}"
    module_name, _, param_name = name.rpartition(".")
    module = model.get_submodule(module_name)
    if isinstance(module, nn.LayerNorm) and param_name == "weight":
        return "ones+normal"
    return "normal"


def synthetic_tensor(seed: int, seed_key: str, shape: tuple[int, ...], rule: str) -> torch.Tensor:
    """Generate one tensor by the reference procedure (float32, CPU)."""
    if rule.startswith("const:"):
        return torch.full(shape, float(rule.removeprefix("const:")), dtype=torch.float32)
    generator = torch.Generator().manual_seed(tensor_seed(seed, seed_key))
    z = torch.randn(shape, generator=generator, dtype=torch.float32)
    if rule == "ones+normal":
        return 1.0 + 0.02 * z
    return 0.02 * z


@torch.no_grad()
def fill_synthetic(model: MineCLIP, seed: int) -> MineCLIP:
    """Overwrite every parameter of ``model`` with the seed's synthetic value, in place."""
    for name, param in model.named_parameters():
        seed_key = CHECKPOINT_PREFIX + official_names(name).canonical
        value = synthetic_tensor(seed, seed_key, tuple(param.shape), init_rule(model, name))
        param.copy_(value)
    return model


def synthetic_model(config: MineCLIPConfig, seed: int = 0) -> MineCLIP:
    """A MineCLIP of ``config`` with synthetic weights, in eval mode."""
    return fill_synthetic(MineCLIP(config), seed).eval()
