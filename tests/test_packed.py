"""The reduced-precision rewrites of the image towers: QuickGELU folding and oneDNN packing.

Both change how the bf16 matmuls run, never what they compute: folding is an exact identity in
real arithmetic (checked here in float64), packing runs the same matmul on the same weights
(checked against ``F.linear`` on identical bf16 inputs). The end-to-end bound against the float32
goldens is in ``tests/golden/test_golden_bf16.py``.
"""

from __future__ import annotations

import copy
from collections import OrderedDict

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from reward_service.models import mineclip, packed
from reward_service.models.config import TINY
from reward_service.models.layers import (
    QuickGELU,
    ResidualAttentionBlock,
    SelfAttention,
    fold_quick_gelu,
)
from reward_service.models.mineclip import ImageTowers, MineCLIP
from reward_service.models.packed import PackedLinear, pack_linears, packing_supported
from reward_service.models.synthetic import synthetic_model

CPU = torch.device("cpu")
# oneDNN's bf16 kernels need AVX-512 (avx512bw); avx512_bf16 / amx_bf16 make them native
BF16_FLAGS = ("avx512bw", "avx512_bf16", "amx_bf16")


def cpu_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            return next((set(line.split(":", 1)[1].split()) for line in cpuinfo
                         if line.startswith("flags")), set())  # fmt: skip
    except OSError:
        return set()


def packing_skip_reason() -> str:
    """Said in CI's summary (``-ra``) each time the packed path goes untested on a machine."""
    present = sorted(cpu_flags() & set(BF16_FLAGS)) or ["none"]
    return (
        f"HARDWARE: no oneDNN bf16 packing on this machine (of the CPU flags "
        f"{'/'.join(BF16_FLAGS)} it has {', '.join(present)}; torch mkldnn "
        f"{torch.backends.mkldnn.is_available()}): "
        "the packed bf16 path is untested here; the packing decision and the unpacked "
        "fallback are tested on every machine"
    )


needs_packing = pytest.mark.skipif(
    not packing_supported(CPU, torch.bfloat16), reason=packing_skip_reason()
)
# One bf16 rounding of values of order 1 (8 significant bits); accumulation is float32 in both.
BF16_ATOL = 2e-2


@pytest.fixture(scope="module")
def model() -> MineCLIP:
    return synthetic_model(TINY, seed=0)


def _block(seed: int, width: int = 64, heads: int = 4) -> ResidualAttentionBlock:
    torch.manual_seed(seed)
    block = ResidualAttentionBlock(width, heads)
    with torch.no_grad():
        block.attn.in_proj_weight.normal_(0, 0.1)
        block.attn.in_proj_bias.normal_(0, 0.1)
    return block.eval()


@torch.no_grad()
def test_fold_quick_gelu_is_an_exact_identity_in_float64() -> None:
    block = _block(0).double()
    folded = copy.deepcopy(block)
    fold_quick_gelu(folded)
    assert isinstance(folded.mlp.gelu, nn.SiLU)
    x = torch.randn(2, 7, 64, dtype=torch.float64) * 3
    torch.testing.assert_close(folded(x), block(x), rtol=0, atol=1e-12)


def test_fold_quick_gelu_refuses_a_second_fold() -> None:
    block = _block(1)
    fold_quick_gelu(block)
    with pytest.raises(TypeError, match="already folded"):
        fold_quick_gelu(block)


def test_float32_towers_share_the_reference_weights_unfolded(model: MineCLIP) -> None:
    towers = model.image_towers(torch.float32)
    assert towers.vision is model.vision
    assert all(isinstance(b.mlp.gelu, QuickGELU) for b in model.vision.blocks)


@needs_packing
@pytest.mark.parametrize("rows", [1, 7, 161, 650])
@pytest.mark.parametrize("bias", [True, False])
@torch.no_grad()
def test_packed_linear_equals_f_linear_on_the_same_bf16_weights(rows: int, bias: bool) -> None:
    torch.manual_seed(rows)
    linear = nn.Linear(96, 40, bias=bias).to(torch.bfloat16)
    x = torch.randn(rows, 96).to(torch.bfloat16)
    packed = PackedLinear(linear.weight, linear.bias)
    out = packed(x)
    assert out.dtype == torch.bfloat16 and out.shape == (rows, 40)
    torch.testing.assert_close(out.float(), linear(x).float(), rtol=0, atol=BF16_ATOL)


@needs_packing
@torch.no_grad()
def test_packed_linear_fuses_silu_and_keeps_leading_dims() -> None:
    torch.manual_seed(3)
    linear = nn.Linear(32, 48).to(torch.bfloat16)
    x = torch.randn(2, 5, 32).to(torch.bfloat16)
    out = PackedLinear(linear.weight, linear.bias, "swish")(x)
    assert out.shape == (2, 5, 48)
    torch.testing.assert_close(out.float(), F.silu(linear(x)).float(), rtol=0, atol=BF16_ATOL)


def test_packed_linear_rejects_unknown_activation() -> None:
    weight = torch.zeros(4, 4, dtype=torch.bfloat16)
    with pytest.raises(ValueError, match="unsupported activation 'gelu'"):
        PackedLinear(weight, None, "gelu")


@needs_packing
@torch.no_grad()
def test_pack_linears_fuses_a_following_silu_and_counts_every_matmul() -> None:
    torch.manual_seed(4)
    mlp = nn.Sequential(
        OrderedDict(fc=nn.Linear(16, 32), act=nn.SiLU(), proj=nn.Linear(32, 16))
    ).to(torch.bfloat16)
    reference = copy.deepcopy(mlp)
    assert pack_linears(mlp) == 2
    assert isinstance(mlp.fc, PackedLinear) and mlp.fc.activation == "swish"
    assert isinstance(mlp.act, nn.Identity)
    assert isinstance(mlp.proj, PackedLinear) and mlp.proj.activation == "none"
    x = torch.randn(3, 16).to(torch.bfloat16)
    torch.testing.assert_close(mlp(x).float(), reference(x).float(), rtol=0, atol=BF16_ATOL)


@needs_packing
@torch.no_grad()
def test_packed_self_attention_parts_equal_the_stacked_projection() -> None:
    attention = SelfAttention(64, 4).to(torch.bfloat16)
    with torch.no_grad():
        attention.in_proj_weight.normal_(0, 0.1)
        attention.in_proj_bias.normal_(0, 0.1)
    x = torch.randn(2, 9, 64).to(torch.bfloat16)
    reference = {part: attention.project(x, part) for part in SelfAttention.PARTS}
    full = attention(x)
    assert pack_linears(attention) == 4  # q, kv, qkv and out_proj
    for part, expected in reference.items():
        torch.testing.assert_close(
            attention.project(x, part).float(), expected.float(), rtol=0, atol=BF16_ATOL
        )
    torch.testing.assert_close(attention(x).float(), full.float(), rtol=0, atol=BF16_ATOL)


@needs_packing
def test_bf16_image_towers_are_folded_and_packed(model: MineCLIP) -> None:
    towers = model.image_towers(torch.bfloat16)
    assert towers.vision is not model.vision  # a converted copy; the float32 model is untouched
    assert not any(isinstance(m, nn.Linear) for m in towers.modules())
    assert all(isinstance(b.mlp.c_fc, PackedLinear) for b in towers.vision.blocks)
    assert all(b.mlp.c_fc.activation == "swish" for b in towers.vision.blocks)
    assert all(isinstance(b.mlp.gelu, QuickGELU) for b in model.vision.blocks)


@torch.no_grad()
def test_bf16_image_towers_match_a_plain_bf16_cast_of_the_float32_towers(model: MineCLIP) -> None:
    """Folding + packing change the kernels, not the result, relative to a naive bf16 copy."""
    plain = ImageTowers(copy.deepcopy(model.vision), copy.deepcopy(model.temporal))
    plain = plain.to(torch.bfloat16).eval()
    fast = model.image_towers(torch.bfloat16)
    reference = model.image_towers(torch.float32)
    torch.manual_seed(5)
    pixels = torch.randn(3, 3, 160, 256)
    ref_cls, ref_patches = reference(pixels)
    for towers in (plain, fast):
        cls, patches = towers(pixels)
        assert cls.dtype == patches.dtype == torch.float32
        assert F.cosine_similarity(cls, ref_cls, dim=-1).min() > 0.999
        assert (patches * ref_patches).sum(-1).min() > 0.999  # unit vectors
    fast_error = (fast(pixels)[1] - ref_patches).abs().max()
    plain_error = (plain(pixels)[1] - ref_patches).abs().max()
    assert fast_error <= 2 * plain_error  # no worse than the cast it replaces


# --------------------------------------------------------------------------- on every machine


@pytest.mark.parametrize("probe", [True, False])
def test_packing_decision_is_bf16_on_cpu_where_the_probe_passes(monkeypatch, probe: bool) -> None:
    """Packing is for bfloat16 on CPU only, and only where the ops ran (whatever this CPU is:
    the probe's answer is set here, so both decisions are checked on every machine)."""
    monkeypatch.setattr(packed, "_packed_ops_work", lambda: probe)
    assert packing_supported(CPU, torch.bfloat16) is probe
    assert packing_supported(CPU, torch.float32) is False
    assert packing_supported(CPU, torch.float16) is False
    assert packing_supported(torch.device("meta"), torch.bfloat16) is False


@torch.no_grad()
def test_packing_probe_says_whether_the_packed_op_runs_on_this_cpu() -> None:
    """The real probe against the real op, here: where it says yes a packed layer gives what
    ``F.linear`` gives; where it says no the op refuses this CPU (or is missing)."""
    weight = torch.eye(8, dtype=torch.bfloat16)
    x = torch.arange(16, dtype=torch.bfloat16).reshape(2, 8)
    try:
        runs = torch.equal(PackedLinear(weight, None)(x), x)
    except (RuntimeError, AttributeError):
        runs = False
    assert packed._packed_ops_work.__wrapped__() is runs


class RefusingOps:
    """``torch.ops.mkldnn`` as oneDNN behaves on a CPU without AVX-512 bf16."""

    def _reorder_linear_weight(self, weight: torch.Tensor, rows: int) -> torch.Tensor:
        raise RuntimeError("onednn: bf16 path needs a cpu with avx512bw, avx512vl, avx512dq")

    def _linear_pointwise(self, *args: object) -> torch.Tensor:
        raise AssertionError("not reached")


class WrongOps(RefusingOps):
    """Ops that run but give another result: not to be trusted either."""

    def _reorder_linear_weight(self, weight: torch.Tensor, rows: int) -> torch.Tensor:
        return weight

    def _linear_pointwise(self, x: torch.Tensor, *args: object) -> torch.Tensor:
        return x * 2


@pytest.mark.parametrize("ops", [RefusingOps(), WrongOps()], ids=["refusing", "wrong"])
def test_packing_probe_falls_back_when_the_ops_refuse_or_disagree(monkeypatch, ops) -> None:
    monkeypatch.setattr(packed, "_MKLDNN", ops)
    monkeypatch.setattr(torch.backends.mkldnn, "is_available", lambda: True)
    assert packed._packed_ops_work.__wrapped__() is False


@torch.no_grad()
def test_bf16_image_towers_fall_back_to_folded_unpacked_bf16(model: MineCLIP, monkeypatch) -> None:
    """Where packing is unsupported the bf16 towers keep plain ``nn.Linear`` layers in bf16,
    with QuickGELU folded, and still score like the float32 ones (the path of every CPU
    without AVX-512 bf16, forced here on any machine)."""
    monkeypatch.setattr(mineclip, "packing_supported", lambda device, dtype: False)
    towers = model.image_towers(torch.bfloat16)
    assert not any(isinstance(m, PackedLinear) for m in towers.modules())
    linears = [m for m in towers.modules() if isinstance(m, nn.Linear)]
    assert linears and all(m.weight.dtype == torch.bfloat16 for m in linears)
    assert all(isinstance(b.mlp.gelu, nn.SiLU) for b in towers.vision.blocks)
    torch.manual_seed(6)
    pixels = torch.randn(2, 3, 160, 256)
    cls, _ = towers(pixels)
    ref_cls, _ = model.image_towers(torch.float32)(pixels)
    assert F.cosine_similarity(cls, ref_cls, dim=-1).min() > 0.999
