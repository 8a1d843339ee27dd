"""The OpenCLIP backend on open_clip's own machinery, with a tiny arch (fidelity is the goldens').

:data:`~reward_service.backends.openclip.TINY_ARCH` is a two-layer ViT/16 registered through
open_clip's model-config mechanism, so every test here builds a real open_clip model in well under
a second. The full-size ViT-B-16 against the reference is ``tests/golden/test_golden_openclip.py``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from reward_service.backends import VisionLanguageBackend
from reward_service.backends.openclip import (
    TINY_ARCH,
    OpenCLIPBackend,
    dense_features,
    load_openclip,
    parse_input_size,
    resize_position_embedding,
)
from reward_service.errors import CheckpointError, InvalidInputError


@pytest.fixture(scope="module")
def tiny():
    return load_openclip(TINY_ARCH, "synthetic:3")


def _frames(count: int, size: tuple[int, int], seed: int = 0) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    return torch.from_numpy(rng.integers(0, 256, (count, *size, 3), dtype=np.uint8))


def test_openclip_synthetic_weights_follow_the_seed_and_spare_the_callers_rng(tiny) -> None:
    torch.manual_seed(123)
    expected_next = torch.rand(3)
    torch.manual_seed(123)
    again = load_openclip(TINY_ARCH, "synthetic:3")
    assert torch.equal(torch.rand(3), expected_next)  # the caller's stream did not move
    other = load_openclip(TINY_ARCH, "synthetic:4")
    first = next(iter(tiny.model.state_dict().values()))
    assert torch.equal(next(iter(again.model.state_dict().values())), first)
    assert not torch.equal(next(iter(other.model.state_dict().values())), first)
    assert (tiny.kind, tiny.fingerprint) == ("synthetic", "synthetic:3")


def test_openclip_local_checkpoint_round_trip(tiny, tmp_path: Path) -> None:
    path = tmp_path / "tiny.pt"
    torch.save(tiny.model.state_dict(), path)
    loaded = load_openclip(TINY_ARCH, path)
    assert loaded.kind == "unverified" and loaded.fingerprint.startswith("md5:")
    frames = _frames(2, (64, 64))
    ours = OpenCLIPBackend(loaded).encode_frames(frames)
    reference = OpenCLIPBackend(tiny).encode_frames(frames)
    assert torch.equal(ours.patch_features, reference.patch_features)


def test_openclip_bad_checkpoints_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match=r"checkpoint file not found: .*missing\.pt; --check"):
        load_openclip(TINY_ARCH, tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="is not an open_clip"):
        load_openclip(TINY_ARCH, junk)
    with pytest.raises(CheckpointError, match="unknown open_clip architecture"):
        load_openclip("ViT-Nope-1", "synthetic:0")
    with pytest.raises(CheckpointError, match="no pretrained 'nonsense' for ViT-B-16"):
        load_openclip("ViT-B-16", "pretrained:nonsense")


def test_openclip_pretrained_offline_is_a_clear_error(monkeypatch, tmp_path: Path) -> None:
    """The real download call runs; offline (as here, forced) it fails with a CheckpointError.

    huggingface_hub reads ``HF_HUB_OFFLINE`` and its cache directory once, when imported (and
    open_clip, imported by the module's fixtures, imports it): the environment variables alone
    come too late, so the hub made its real HEAD requests with five back-off retries per file
    (most of a minute offline) before failing. Its own settings are set as well."""
    import huggingface_hub.constants

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_CACHE", str(tmp_path / "hf" / "hub"))
    fails = r"could not fetch open_clip weights ViT-B-16/openai.*HF_HUB_OFFLINE=1 makes this fail"
    with pytest.raises(CheckpointError, match=fails):
        load_openclip("ViT-B-16", "pretrained:openai")


def test_openclip_text_features_cut_after_the_last_eot_equal_the_full_context(tiny) -> None:
    """The text tower runs only up to the batch's longest prompt: each row equals open_clip's own
    ``encode_text`` on the full 77-token context, in a batch of mixed lengths and alone (within
    the reference's feature tolerance: shorter matrix products round differently)."""
    from reward_service.backends.openclip import encode_text

    backend = OpenCLIPBackend(tiny)
    texts = ["a door.", "a photo of the big red health pack on the floor of a dark room.", "sky"]
    ids = backend.tokenizer(texts)
    assert int(ids.argmax(dim=-1).max()) + 1 < ids.shape[1]  # there is padding to cut
    with torch.inference_mode():
        full = backend.model.encode_text(ids)
        cut = encode_text(backend.model, ids)
        alone = encode_text(backend.model, ids[:1])
    torch.testing.assert_close(cut, full, rtol=0, atol=1e-5)
    torch.testing.assert_close(alone[0], full[0], rtol=0, atol=1e-5)
    torch.testing.assert_close(backend.encode_texts(texts), full, rtol=0, atol=1e-5)


def test_openclip_backend_shapes_and_protocol(tiny) -> None:
    backend = OpenCLIPBackend(tiny)
    assert isinstance(backend, VisionLanguageBackend)
    assert (backend.input_size, backend.grid, backend.embed_dim) == ((64, 64), (4, 4), 64)
    assert backend.info.name == f"openclip:{TINY_ARCH}" and backend.info.synthetic
    out = backend.encode_frames(_frames(3, (64, 64)))
    assert out.patch_features.shape == (3, 4, 4, 64) and out.cls_embeddings.shape == (3, 64)
    norms = out.patch_features.norm(dim=-1)
    torch.testing.assert_close(norms, torch.ones_like(norms))
    assert backend.encode_texts(["a red box", "a door"]).shape == (2, 64)
    assert not {"creeper", "zombie", "cow"} & set(backend.default_vocabulary)


def test_openclip_input_size_sets_the_grid(tiny) -> None:
    backend = OpenCLIPBackend(tiny, input_size=(48, 96))
    assert backend.grid == (3, 6)
    assert backend.encode_frames(_frames(1, (48, 96))).patch_features.shape == (1, 3, 6, 64)
    with pytest.raises(InvalidInputError, match="multiples of the patch size"):
        OpenCLIPBackend(tiny, input_size=(50, 96))
    with pytest.raises(InvalidInputError, match="the backend takes"):
        backend.encode_frames(_frames(1, (64, 64)))
    assert parse_input_size("160x256") == (160, 256)
    with pytest.raises(InvalidInputError, match="HxW"):
        parse_input_size("160")


def test_openclip_position_embedding_resize() -> None:
    """Native grid: unchanged. Another grid: the CLS row kept, a constant grid stays constant,
    and each patch row follows its own position (a left-right ramp stays a ramp)."""
    width = 4
    ramp = torch.arange(3, dtype=torch.float32).repeat(2)[:, None].expand(6, width)  # [6, D]
    positional = torch.cat([torch.full((1, width), 7.0), ramp])  # CLS + 2×3 grid
    assert resize_position_embedding(positional, (2, 3), (2, 3)) is positional
    resized = resize_position_embedding(positional, (2, 3), (4, 6))
    assert resized.shape == (1 + 24, width)
    assert torch.equal(resized[0], positional[0])
    grid = resized[1:, 0].reshape(4, 6)
    assert torch.allclose(grid[0], grid[3])  # rows of the ramp are equal
    assert bool((grid[0, 1:] >= grid[0, :-1]).all()) and grid[0, -1] > grid[0, 0]


def test_openclip_position_embedding_resize_is_bicubic_on_a_curved_pattern() -> None:
    """A ramp and a constant survive any interpolation; a curved pattern (a different bowl per
    channel) does not: the patch grid must equal open_clip's bicubic resize of the [1, D, h0,
    w0] layout, and differ from a bilinear one (so the pattern can tell them apart)."""
    rows, cols, width = torch.meshgrid(
        torch.arange(3.0), torch.arange(4.0), torch.arange(1.0, 4.0), indexing="ij"
    )  # [3, 4, D=3] each
    bowl = (rows - 1.0) ** 2 * width + (cols - 1.5) ** 3 / width  # [h0, w0, D]
    positional = torch.cat([torch.full((1, 3), -1.0), bowl.reshape(12, 3)])  # CLS + 3×4 grid
    resized = resize_position_embedding(positional, (3, 4), (5, 7))
    image = bowl.permute(2, 0, 1)[None]  # [1, D, 3, 4]

    def expected(mode: str) -> torch.Tensor:
        out = torch.nn.functional.interpolate(image, size=(5, 7), mode=mode, align_corners=False)
        return out[0].permute(1, 2, 0).reshape(35, 3)  # [h·w, D]

    assert torch.equal(resized[0], positional[0])
    torch.testing.assert_close(resized[1:], expected("bicubic"), rtol=0, atol=1e-6)
    assert (expected("bicubic") - expected("bilinear")).abs().max() > 0.05


def test_openclip_dense_features_equal_a_self_only_attention_mask(tiny) -> None:
    """The reference's cross-check: the value path is the last block with each token attending
    only to itself."""
    backend = OpenCLIPBackend(tiny)
    visual = backend.model.visual
    pixels = backend.pixels(_frames(2, (64, 64)))
    with torch.inference_mode():
        _, patches = dense_features(visual, pixels, backend.positional)
        x = visual.conv1(pixels).flatten(2).permute(0, 2, 1)
        x = torch.cat([visual.class_embedding.expand(2, 1, -1), x], dim=1) + backend.positional
        x = visual.ln_pre(x)
        *blocks, last = visual.transformer.resblocks
        for block in blocks:
            x = block(x)
        tokens = x.shape[1]
        mask = torch.full((tokens, tokens), float("-inf"))
        mask.fill_diagonal_(0.0)
        masked = visual.ln_post(last(x, attn_mask=mask)[:, 1:]) @ visual.proj
    expected = torch.nn.functional.normalize(masked, dim=-1).reshape(2, 4, 4, -1)
    torch.testing.assert_close(patches, expected, rtol=0, atol=1e-6)


def test_openclip_frame_features_do_not_depend_on_the_batch(tiny) -> None:
    backend = OpenCLIPBackend(tiny)
    frames = _frames(4, (64, 64), seed=5)
    together = backend.encode_frames(frames).patch_features
    alone = backend.encode_frames(frames[2:3]).patch_features
    torch.testing.assert_close(together[2:3], alone, rtol=0, atol=1e-6)


def test_openclip_bfloat16_stays_within_the_bf16_bound_of_float32(tiny) -> None:
    """The image tower in bfloat16 (a converted copy; texts stay float32) against float32, with
    the bounds the README states for MineCLIP's bf16 (maps ≤ 1e-2, rewards ≤ 5e-4, CLS cosine
    ≥ 0.9998); the tiny arch measured 7e-4 / 1e-4 / > 0.9999 here. Tiny frames: this CPU
    emulates bf16."""
    from reward_service.engine import RewardEngine
    from reward_service.targets import TargetResolver

    frames = _frames(3, (64, 64), seed=7).numpy()
    results, features = {}, {}
    for dtype in ("float32", "bfloat16"):
        backend = OpenCLIPBackend(tiny, dtype=dtype)
        assert backend.info.dtype == dtype
        features[dtype] = backend.encode_frames(torch.from_numpy(frames))
        engine = RewardEngine(backend, resolver=TargetResolver(domain="general"))
        results[dtype] = engine.rewards(frames, targets="monster", return_embeddings=True)
    full, half = results["float32"], results["bfloat16"]
    assert features["bfloat16"].patch_features.dtype == torch.float32  # crosses as float32
    assert not np.array_equal(full.maps, half.maps)  # bf16 really ran
    np.testing.assert_allclose(half.maps, full.maps, rtol=0, atol=1e-2)
    np.testing.assert_allclose(half.rewards, full.rewards, rtol=0, atol=5e-4)
    cosine = torch.nn.functional.cosine_similarity(
        torch.from_numpy(half.embeddings), torch.from_numpy(full.embeddings), dim=-1
    )
    assert float(cosine.min()) >= 0.9998
    # the shared loaded model stays float32: a float32 backend built after it is unchanged
    again = OpenCLIPBackend(tiny).encode_frames(torch.from_numpy(frames))
    assert torch.equal(again.patch_features, features["float32"].patch_features)


def test_openclip_doctests() -> None:
    import doctest

    from reward_service.backends import openclip

    result = doctest.testmod(openclip)
    assert result.failed == 0 and result.attempted > 0


def test_openclip_engine_in_process(tiny) -> None:
    """RewardEngine on this backend: frames resized to its input size, maps on its grid, the
    general rules resolving, the synthetic flag carried through."""
    from reward_service.engine import RewardEngine
    from reward_service.targets import TargetResolver

    backend = OpenCLIPBackend(tiny, input_size=(48, 96))
    engine = RewardEngine(backend, resolver=TargetResolver(domain="general"))
    frames = _frames(2, (96, 192), seed=2).numpy()
    result = engine.rewards(frames, instructions="pick up the blue ball")
    assert result.targets == ["blue ball", "blue ball"] and result.synthetic
    assert result.maps.shape == (2, 3, 6) and result.rewards.shape == (2,)
    assert float(result.maps.min()) > 0.0 and float(result.maps.max()) < 1.0
    info = engine.info
    assert (info.grid, info.input_size, info.templates) == ((3, 6), (48, 96), 80)
    assert info.name == f"openclip:{TINY_ARCH}"


def test_vocabulary_file_read_like_request_words(tmp_path: Path) -> None:
    from reward_service.text.vocabulary import MAX_VOCABULARY_WORDS, read_vocabulary_file

    path = tmp_path / "words.txt"
    path.write_text("# doom\nImp\n  health_pack \n\nimp\n")
    assert read_vocabulary_file(path) == ("imp", "health pack")
    path.write_text("# nothing\n\n")
    with pytest.raises(InvalidInputError, match="has no words"):
        read_vocabulary_file(path)
    path.write_text("\n".join(f"word{i}" for i in range(MAX_VOCABULARY_WORDS)))
    with pytest.raises(InvalidInputError, match="leave room for the target"):
        read_vocabulary_file(path)


def test_openclip_backend_spec_is_checked() -> None:
    from reward_service.backends.hardware import auto_dtype
    from reward_service.backends.openclip import openclip_backend

    with pytest.raises(InvalidInputError, match="openclip:<arch>"):
        openclip_backend("clip:ViT-B-16", "synthetic:0")
    with pytest.raises(InvalidInputError, match="float16 is only supported on CUDA"):
        openclip_backend(f"openclip:{TINY_ARCH}", "synthetic:0", dtype="float16")
    auto = openclip_backend(f"openclip:{TINY_ARCH}", "synthetic:0", dtype="auto")
    assert auto.info.dtype == auto_dtype("cpu")  # MineCLIP's rule: bf16 only where it is fast
