"""Unit tests of the MineCLIP modules on the TINY preset (same code paths, small widths).

The full-size model is checked against the official goldens in ``tests/golden/``; here every
boundary shape, the one-pass last block, text truncation, the temporal shortcut and the attention
layout are checked against references spelled out from the spec (mineclip_reference README §5).
"""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from reward_service.models.config import TINY
from reward_service.models.layers import SelfAttention
from reward_service.models.mineclip import MineCLIP
from reward_service.models.synthetic import synthetic_model
from reward_service.models.temporal import TemporalEncoder

E = TINY.embed_dim
ROWS, COLS = TINY.vision.grid
CONTEXT = TINY.text.context_length
BOS, EOT = 49406, 49407
TOL = 1e-5


@pytest.fixture(scope="module")
def model() -> MineCLIP:
    return synthetic_model(TINY, seed=0)


@pytest.fixture(scope="module")
def sharp_model() -> MineCLIP:
    """TINY with q/k projections scaled ×10, so attention is far from uniform.

    The synthetic 0.02·z weights give near-uniform softmaxes, under which a wrong head split or
    a wrong mask could go unnoticed; these weights make every attention weight count.
    """
    sharp = synthetic_model(TINY, seed=1)
    with torch.no_grad():
        for tower in (sharp.vision, sharp.text):
            for block in tower.blocks:
                width = block.attn.width
                block.attn.in_proj_weight[: 2 * width] *= 10.0
        for block in sharp.temporal.blocks:
            block.attn.to_q.weight *= 10.0
            block.attn.to_k.weight *= 10.0
    return sharp


def pixels(batch: int, seed: int = 0) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return torch.randn(batch, 3, *TINY.vision_size, generator=generator)


def token_batch(lengths: list[int], seed: int = 0, fill_after_eot: bool = False) -> torch.Tensor:
    """[len(lengths), 77] ids: BOS, random BPE ids, EOT at index ``length - 1``, then padding.

    Padding is 0 (the tokenizer's layout) or, with ``fill_after_eot``, random ids below EOT.
    """
    generator = torch.Generator().manual_seed(seed)
    filler = torch.Generator().manual_seed(seed + 1)  # its own stream: prompts stay the same
    ids = torch.zeros(len(lengths), CONTEXT, dtype=torch.int64)
    for row, length in enumerate(lengths):
        ids[row, 0] = BOS
        ids[row, 1 : length - 1] = torch.randint(1, BOS, (length - 2,), generator=generator)
        ids[row, length - 1] = EOT
        if fill_after_eot:
            rest = CONTEXT - length
            ids[row, length:] = torch.randint(1, EOT, (rest,), generator=filler)
    return ids


def assert_close(actual: torch.Tensor, expected: torch.Tensor, atol: float = TOL) -> None:
    assert actual.shape == expected.shape
    torch.testing.assert_close(actual, expected, atol=atol, rtol=0)


def attention_entropy_is_low(attn: SelfAttention, x: torch.Tensor) -> bool:
    """Whether the softmax over keys is clearly non-uniform (a sanity check of the fixture)."""
    q, k, _ = F.linear(x, attn.in_proj_weight, attn.in_proj_bias).split(attn.width, dim=-1)
    scores = q @ k.transpose(-1, -2) / (attn.width / attn.heads) ** 0.5
    weights = scores.softmax(dim=-1)
    return bool(weights.max(dim=-1).values.mean() > 5.0 / x.shape[1])


# --- shapes ---------------------------------------------------------------------------------


@torch.no_grad()
def test_encode_frames_shapes(model: MineCLIP) -> None:
    out = model.encode_frames(pixels(2))
    assert out.cls_embeddings.shape == (2, E)
    assert out.patch_embeddings is not None
    assert out.patch_embeddings.shape == (2, ROWS, COLS, E) == (2, 10, 16, E)
    assert out.cls_embeddings.dtype == out.patch_embeddings.dtype == torch.float32


@torch.no_grad()
def test_encode_frames_dense_false_gives_no_patches(model: MineCLIP) -> None:
    x = pixels(2)
    sparse = model.encode_frames(x, dense=False)
    assert sparse.patch_embeddings is None
    assert sparse.cls_embeddings.shape == (2, E)
    assert_close(sparse.cls_embeddings, model.encode_frames(x).cls_embeddings)


@torch.no_grad()
def test_encode_frames_rejects_wrong_resolution(model: MineCLIP) -> None:
    with pytest.raises(ValueError, match="expected pixels"):
        model.encode_frames(torch.zeros(1, 3, 160, 255))
    with pytest.raises(ValueError, match="expected pixels"):
        model.encode_frames(torch.zeros(1, 4, 160, 256))


@torch.no_grad()
def test_encode_text_shape(model: MineCLIP) -> None:
    out = model.encode_text(token_batch([5, 9, 3]))
    assert out.shape == (3, E)


@torch.no_grad()
def test_encode_text_rejects_wrong_context_length(model: MineCLIP) -> None:
    with pytest.raises(ValueError, match="expected token ids"):
        model.encode_text(torch.zeros(2, CONTEXT - 1, dtype=torch.int64))
    with pytest.raises(ValueError, match="expected token ids"):
        model.encode_text(torch.zeros(CONTEXT, dtype=torch.int64))


@torch.no_grad()
def test_encode_video_shape(model: MineCLIP) -> None:
    frames = model.encode_frames(pixels(2 * 4), dense=False).cls_embeddings.view(2, 4, E)
    assert model.encode_video(frames).shape == (2, E)


@torch.no_grad()
def test_video_logits_shape_and_scale(model: MineCLIP) -> None:
    video = model.encode_video(torch.randn(3, 16, E, generator=torch.Generator().manual_seed(0)))
    text = model.encode_text(token_batch([4, 6, 8, 10, 12]))
    logits = model.video_logits(video, text)
    assert logits.shape == (3, 5)
    # cosines scaled by exp(logit_scale) = 100 for synthetic weights
    assert logits.abs().max() <= model.logit_scale.exp() + 1e-4


@torch.no_grad()
def test_patch_features_shape_and_unit_norm(model: MineCLIP) -> None:
    patches = model.encode_frames(pixels(2)).patch_embeddings
    features = model.patch_features(patches)
    assert features.shape == (2, ROWS, COLS, E)
    assert_close(features.norm(dim=-1), torch.ones(2, ROWS, COLS))


# --- the one-pass last block ----------------------------------------------------------------


def stream_entering_last_block(model: MineCLIP, x: torch.Tensor) -> torch.Tensor:
    stream = model.vision.embed_tokens(x)
    for block in model.vision.blocks[:-1]:
        stream = block(stream)
    return stream


def layer_norm(x: torch.Tensor, ln: nn.LayerNorm) -> torch.Tensor:
    mean = x.mean(dim=-1, keepdim=True)
    var = ((x - mean) ** 2).mean(dim=-1, keepdim=True)  # biased variance, as in the spec
    return (x - mean) / torch.sqrt(var + 1e-5) * ln.weight + ln.bias


@pytest.mark.parametrize("which", ["model", "sharp_model"])
@torch.no_grad()
def test_last_block_cls_equals_full_block(which: str, request: pytest.FixtureRequest) -> None:
    net: MineCLIP = request.getfixturevalue(which)
    x = pixels(2, seed=3)
    stream = stream_entering_last_block(net, x)
    vision = net.vision
    full = vision.blocks[-1](stream)  # the standard block on all 161 tokens
    expected = vision.ln_post(full[:, 0]) @ vision.projection
    out = net.encode_frames(x)
    assert_close(out.cls_embeddings, expected)
    assert_close(net.encode_frames(x, dense=False).cls_embeddings, expected)


@pytest.mark.parametrize("which", ["model", "sharp_model"])
@torch.no_grad()
def test_last_block_patches_equal_maskclip_value_path(
    which: str, request: pytest.FixtureRequest
) -> None:
    net: MineCLIP = request.getfixturevalue(which)
    x = pixels(2, seed=4)
    x_in = stream_entering_last_block(net, x)  # [B, 161, D]
    vision = net.vision
    block = vision.blocks[-1]
    width = block.attn.width
    # README §5.5, spelled out with plain tensor ops.
    y = layer_norm(x_in, block.ln_1)
    w_v = block.attn.in_proj_weight[2 * width : 3 * width]
    b_v = block.attn.in_proj_bias[2 * width : 3 * width]
    v_raw = y @ w_v.T + b_v
    v = x_in + (v_raw @ block.attn.out_proj.weight.T + block.attn.out_proj.bias)
    h = layer_norm(v, block.ln_2) @ block.mlp.c_fc.weight.T + block.mlp.c_fc.bias
    h = h * torch.sigmoid(1.702 * h)
    v = v + (h @ block.mlp.c_proj.weight.T + block.mlp.c_proj.bias)
    features = layer_norm(v[:, 1:], vision.ln_post) @ vision.projection  # [B, 160, E]
    expected = features.reshape(2, ROWS, COLS, E)  # token 1 + 16·row + col
    assert_close(net.encode_frames(x).patch_embeddings, expected)


@torch.no_grad()
def test_sharp_model_fixture_has_peaked_attention(sharp_model: MineCLIP) -> None:
    stream = stream_entering_last_block(sharp_model, pixels(1))
    block = sharp_model.vision.blocks[-1]
    assert attention_entropy_is_low(block.attn, block.ln_1(stream))


@torch.no_grad()
def test_patch_rows_follow_row_major_grid(model: MineCLIP) -> None:
    """Changing the pixels of one 16×16 patch only changes that cell of the value path."""
    x = pixels(1, seed=5)
    base = model.encode_frames(x).patch_embeddings
    row, col = 3, 11
    changed = x.clone()
    changed[..., 16 * row : 16 * (row + 1), 16 * col : 16 * (col + 1)] += 1.0
    diff = (model.encode_frames(changed).patch_embeddings - base).abs().amax(dim=-1)[0]
    assert diff[row, col] > 1e-3
    # other cells still move (blocks 0–10 mix tokens), but far less than the edited one
    others = torch.cat([diff.flatten()[: row * COLS + col], diff.flatten()[row * COLS + col + 1 :]])
    assert others.max() < diff[row, col]


# --- text truncation ------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["model", "sharp_model"])
@torch.no_grad()
def test_encode_text_truncation_equals_full_context(
    which: str, request: pytest.FixtureRequest
) -> None:
    net: MineCLIP = request.getfixturevalue(which)
    ids = token_batch([3, 8, 16, 25, 12])
    truncated = net.encode_text(ids, truncate=True)
    full = net.encode_text(ids, truncate=False)
    assert_close(truncated, full)


@torch.no_grad()
def test_encode_text_truncation_handles_full_length_prompt(model: MineCLIP) -> None:
    ids = token_batch([CONTEXT, 4])
    assert_close(model.encode_text(ids, truncate=True), model.encode_text(ids, truncate=False))


@pytest.mark.parametrize("truncate", [True, False])
@torch.no_grad()
def test_encode_text_ignores_tokens_after_eot(sharp_model: MineCLIP, truncate: bool) -> None:
    lengths = [3, 8, 16, 25]
    clean = sharp_model.encode_text(token_batch(lengths), truncate=truncate)
    noisy = sharp_model.encode_text(token_batch(lengths, fill_after_eot=True), truncate=truncate)
    assert_close(noisy, clean)


@torch.no_grad()
def test_encode_text_depends_on_tokens_before_eot(model: MineCLIP) -> None:
    ids = token_batch([8])
    other = ids.clone()
    other[0, 3] = (other[0, 3] + 1) % BOS
    assert (model.encode_text(ids) - model.encode_text(other)).abs().max() > 1e-4


@torch.no_grad()
def test_encode_text_batch_invariant(model: MineCLIP) -> None:
    ids = token_batch([3, 8, 16])
    together = model.encode_text(ids)
    for row in range(3):
        assert_close(model.encode_text(ids[row : row + 1])[0], together[row])


# --- temporal encoder -----------------------------------------------------------------------


def temporal_reference(temporal: TemporalEncoder, x: torch.Tensor) -> torch.Tensor:
    """README §5.3 with the generic attention path (softmax over keys), plain tensor ops."""
    length = x.shape[1]
    heads = temporal.config.heads
    head_dim = temporal.config.head_dim
    x = x + temporal.pos_emb.weight[:length] * x.shape[-1] ** -0.5
    for block in temporal.blocks:
        h = layer_norm(x, block.attn_norm)
        q, k, v = (
            (h @ proj.weight.T).view(x.shape[0], length, heads, head_dim).transpose(1, 2)
            for proj in (block.attn.to_q, block.attn.to_k, block.attn.to_v)
        )
        weights = torch.softmax(q @ k.transpose(-1, -2) * head_dim**-0.5, dim=-1)
        mixed = (weights @ v).transpose(1, 2).reshape(x.shape[0], length, heads * head_dim)
        x = x + mixed @ block.attn.to_out.weight.T
        u = layer_norm(x, block.ff_norm) @ block.ff.proj_in.weight.T + block.ff.proj_in.bias
        a, gate = u.chunk(2, dim=-1)
        x = x + (a * F.silu(gate)) @ block.ff.proj_out.weight.T + block.ff.proj_out.bias
    return layer_norm(x, temporal.final_norm).mean(dim=1)


@pytest.mark.parametrize("which", ["model", "sharp_model"])
@torch.no_grad()
def test_temporal_length_one_shortcut_equals_generic_path(
    which: str, request: pytest.FixtureRequest
) -> None:
    net: MineCLIP = request.getfixturevalue(which)
    x = torch.randn(7, 1, E, generator=torch.Generator().manual_seed(0))
    assert_close(net.temporal(x), temporal_reference(net.temporal, x))


@pytest.mark.parametrize("length", [2, 5, 16, 32])
@torch.no_grad()
def test_temporal_generic_path_matches_spec(sharp_model: MineCLIP, length: int) -> None:
    x = torch.randn(3, length, E, generator=torch.Generator().manual_seed(length))
    assert_close(sharp_model.temporal(x), temporal_reference(sharp_model.temporal, x))


@torch.no_grad()
def test_patch_features_equal_normalised_generic_temporal(model: MineCLIP) -> None:
    patches = model.encode_frames(pixels(1)).patch_embeddings
    expected = temporal_reference(model.temporal, patches.reshape(-1, 1, E))
    expected = F.normalize(expected, dim=-1).reshape(1, ROWS, COLS, E)
    assert_close(model.patch_features(patches), expected)


@torch.no_grad()
def test_temporal_sixteen_frames_independent_of_batch(sharp_model: MineCLIP) -> None:
    x = torch.randn(4, 16, E, generator=torch.Generator().manual_seed(1))
    together = sharp_model.encode_video(x)
    for row in range(4):
        assert_close(sharp_model.encode_video(x[row : row + 1])[0], together[row])
    assert_close(sharp_model.encode_video(x[[2, 0]]), together[[2, 0]])


@pytest.mark.parametrize("length", [0, 33, 64])
@torch.no_grad()
def test_temporal_rejects_bad_length(model: MineCLIP, length: int) -> None:
    with pytest.raises(ValueError, match=r"1\.\.32"):
        model.encode_video(torch.zeros(2, length, E))


@torch.no_grad()
def test_temporal_order_matters(sharp_model: MineCLIP) -> None:
    """The position embedding makes the video feature depend on frame order."""
    x = torch.randn(1, 8, E, generator=torch.Generator().manual_seed(2))
    reversed_x = x.flip(dims=[1])
    diff = sharp_model.encode_video(x) - sharp_model.encode_video(reversed_x)
    assert diff.abs().max() > 1e-4


# --- attention layout -----------------------------------------------------------------------


@pytest.mark.parametrize(("width", "heads"), [(32, 2), (48, 4), (64, 8)])
@torch.no_grad()
def test_self_attention_matches_multihead_attention(width: int, heads: int) -> None:
    generator = torch.Generator().manual_seed(width)
    ours = SelfAttention(width, heads)
    reference = nn.MultiheadAttention(width, heads, batch_first=True)
    ours.in_proj_weight.copy_(torch.randn(3 * width, width, generator=generator) * 0.3)
    ours.in_proj_bias.copy_(torch.randn(3 * width, generator=generator) * 0.3)
    ours.out_proj.weight.copy_(torch.randn(width, width, generator=generator) * 0.3)
    ours.out_proj.bias.copy_(torch.randn(width, generator=generator) * 0.3)
    # the checkpoint's MHA names load into our module one to one
    missing, unexpected = reference.load_state_dict(ours.state_dict(), strict=True)
    assert not missing
    assert not unexpected
    reference.eval()
    x = torch.randn(3, 11, width, generator=generator)
    assert attention_entropy_is_low(ours, x)
    expected, _ = reference(x, x, x, need_weights=False)
    assert_close(ours(x), expected)


@torch.no_grad()
def test_self_attention_causal_matches_masked_multihead_attention() -> None:
    width, heads, tokens = 32, 4, 9
    generator = torch.Generator().manual_seed(7)
    ours = SelfAttention(width, heads)
    for param in ours.parameters():
        param.copy_(torch.randn(param.shape, generator=generator) * 0.3)
    reference = nn.MultiheadAttention(width, heads, batch_first=True)
    reference.load_state_dict(ours.state_dict())
    reference.eval()
    x = torch.randn(2, tokens, width, generator=generator)
    mask = torch.full((tokens, tokens), float("-inf")).triu(1)  # CLIP's text mask
    expected, _ = reference(x, x, x, attn_mask=mask, need_weights=False)
    assert_close(ours(x, causal=True), expected)


def test_self_attention_rejects_indivisible_width() -> None:
    with pytest.raises(ValueError, match="not divisible"):
        SelfAttention(30, 4)


# --- batch invariance and precision ---------------------------------------------------------


@pytest.mark.parametrize("which", ["model", "sharp_model"])
@torch.no_grad()
def test_encode_frames_batch_invariant(which: str, request: pytest.FixtureRequest) -> None:
    net: MineCLIP = request.getfixturevalue(which)
    batch = pixels(3, seed=8)
    together = net.encode_frames(batch)
    for row in range(3):
        alone = net.encode_frames(batch[row : row + 1])
        assert_close(alone.cls_embeddings[0], together.cls_embeddings[row])
        assert_close(alone.patch_embeddings[0], together.patch_embeddings[row])


@torch.no_grad()
def test_served_bf16_image_towers_close_to_fp32(model: MineCLIP) -> None:
    """The precision the service runs: weights converted once (never autocast), float32 out."""
    x = pixels(2, seed=9)
    ref_cls, ref_features = model.image_towers(torch.float32)(x)
    towers = model.image_towers(torch.bfloat16)
    assert towers.dtype == torch.bfloat16
    low_cls, low_features = towers(x)
    assert low_cls.dtype == low_features.dtype == torch.float32
    assert low_features.shape == ref_features.shape == (2, ROWS, COLS, E)
    assert F.cosine_similarity(low_cls, ref_cls, dim=-1).min() > 0.99
    assert (low_features * ref_features).sum(dim=-1).min() > 0.99  # unit vectors
    assert (low_features - ref_features).abs().max() > 0  # it really ran in bf16


@torch.no_grad()
def test_served_bf16_leaves_the_text_tower_in_float32(model: MineCLIP) -> None:
    """Text features (cached on disk) must not depend on the image precision: building the bf16
    image towers converts a copy and leaves the text tower, and its output, untouched."""
    ids = token_batch([3, 8, 16])
    before = model.encode_text(ids)
    model.image_towers(torch.bfloat16)
    assert all(p.dtype == torch.float32 for p in model.text.parameters())
    assert all(p.dtype == torch.float32 for p in model.vision.parameters())
    assert torch.equal(model.encode_text(ids), before)


@pytest.mark.slow
def test_models_do_not_import_the_downloader() -> None:
    """The loader needs only the official digest (models/digest.py), not httpx or tqdm."""
    import subprocess
    import sys

    code = (
        "import sys, reward_service.models.checkpoint; "
        "print(sorted(m for m in ('reward_service.weights.fetch', 'httpx') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
