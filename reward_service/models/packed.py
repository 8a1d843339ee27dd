"""oneDNN pre-packed linear layers for bfloat16 inference on CPU.

``F.linear`` hands oneDNN a plain row-major weight, so every call re-lays it out into the blocked
format the AMX/AVX-512-BF16 kernels read, and adds the bias in a separate pass. A frame is only
161 tokens, so at small batches that overhead is a large share of each matmul: packing the weight
once (the same ops ``torch.compile(freezing=True)`` emits, without its per-shape compile time)
makes the image towers faster at small batches (``bench/``), and fuses the bias and, in the MLP, the
SiLU into the matmul. The result is the same matmul on the same bf16 weights.

Used only for bfloat16 on CPU (float32 keeps the reference kernels and reproduces the goldens
bit for bit); :func:`packing_supported` says whether this torch build has the ops.
"""

from __future__ import annotations

import functools
import logging

import torch
from torch import nn

log = logging.getLogger(__name__)

_MKLDNN = torch.ops.mkldnn


def packing_supported(device: torch.device, dtype: torch.dtype) -> bool:
    """Whether :func:`pack_linears` can run: bfloat16 on a CPU where the packed ops work."""
    return device.type == "cpu" and dtype == torch.bfloat16 and _packed_ops_work()


@functools.cache
def _packed_ops_work() -> bool:
    """Probe once: the ops exist in this build *and* run on this CPU (oneDNN refuses bf16 on
    CPUs without AVX-512), giving what ``F.linear`` gives. Otherwise bf16 stays unpacked."""
    if not (torch.backends.mkldnn.is_available() and hasattr(_MKLDNN, "_linear_pointwise")):
        return False
    try:
        weight = torch.eye(8, dtype=torch.bfloat16)
        x = torch.arange(16, dtype=torch.bfloat16).reshape(2, 8)
        packed = _MKLDNN._reorder_linear_weight(weight, 2)
        out = _MKLDNN._linear_pointwise(x, packed, None, "none", [], "")
    except (RuntimeError, AttributeError) as exc:
        log.info("oneDNN weight packing unavailable on this CPU (%s); bf16 runs unpacked", exc)
        return False
    return bool(torch.equal(out, x))


class PackedLinear(nn.Module):
    """``activation(x @ W.T + b)`` with W pre-packed by oneDNN; inference only.

    Args:
        weight: [out, in] bfloat16 weight.
        bias: [out] bfloat16 bias or ``None``.
        activation: oneDNN post-op fused into the matmul: ``"none"`` or ``"swish"`` (SiLU).
        rows_hint: the input row count oneDNN picks the packed layout for (any count works).
            One frame's tokens (161) measured best over batches 1–16 on AMX; larger hints
            slowed the 768×768 projection at batch 1.
    """

    def __init__(
        self,
        weight: torch.Tensor,
        bias: torch.Tensor | None,
        activation: str = "none",
        *,
        rows_hint: int = 161,
    ) -> None:
        super().__init__()
        if activation not in ("none", "swish"):
            raise ValueError(f"unsupported activation {activation!r}")
        self.out_features, self.in_features = weight.shape
        # Plain attributes, not buffers: the packed tensor is a derived, unsaveable layout.
        self.weight = _MKLDNN._reorder_linear_weight(weight.detach(), rows_hint)
        self.bias = None if bias is None else bias.detach().contiguous()
        self.activation = activation

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _MKLDNN._linear_pointwise(x, self.weight, self.bias, self.activation, [], "")

    def extra_repr(self) -> str:
        return f"in={self.in_features}, out={self.out_features}, activation={self.activation}"


def pack_linears(module: nn.Module, *, rows_hint: int = 161) -> int:
    """Replace, in place, every ``nn.Linear`` under ``module`` with a :class:`PackedLinear`.

    A linear followed by an ``nn.SiLU`` sibling in an ``nn.Sequential`` (the folded CLIP MLP,
    see :func:`.layers.fold_quick_gelu`) absorbs it as a fused post-op. Modules with their own
    projections (:class:`.layers.SelfAttention`) are packed through their ``pack`` method.

    Args:
        module: the (bfloat16, CPU) module to rewrite.
        rows_hint: see :class:`PackedLinear`.

    Returns:
        How many matmuls now use packed weights.
    """
    packed = 0
    for parent in list(module.modules()):
        pack = getattr(parent, "pack", None)
        if callable(pack):
            packed += pack(rows_hint=rows_hint)
        names = list(parent._modules)
        for position, name in enumerate(names):
            child = parent._modules[name]
            if not isinstance(child, nn.Linear):
                continue
            following = (
                parent._modules.get(names[position + 1]) if position + 1 < len(names) else None
            )
            fuse_silu = isinstance(parent, nn.Sequential) and isinstance(following, nn.SiLU)
            activation = "swish" if fuse_silu else "none"
            setattr(
                parent,
                name,
                PackedLinear(child.weight, child.bias, activation, rows_hint=rows_hint),
            )
            if fuse_silu:
                setattr(parent, names[position + 1], nn.Identity())
            packed += 1
    log.info("%d matmuls now run on pre-packed oneDNN weights", packed)
    return packed
