"""Our MineCLIP equals the official one (goldens from the official code, synthetic seed 0).

Tolerances are the ones recommended in mineclip_reference/README.md §7; never loosen them.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import torch

from reward_service.models.checkpoint import official_state_dict
from reward_service.models.preprocess import preprocess
from reward_service.models.tokenizer import get_tokenizer
from tests.conftest import GOLDEN_DIR, read_frame

pytestmark = pytest.mark.slow


def max_abs(actual: torch.Tensor | np.ndarray, expected: np.ndarray) -> float:
    actual = actual.detach().numpy() if isinstance(actual, torch.Tensor) else actual
    assert actual.shape == expected.shape, (actual.shape, expected.shape)
    return float(np.abs(actual.astype(np.float64) - expected.astype(np.float64)).max())


@pytest.fixture(scope="module")
def vision_out(full_model, golden):
    frames = torch.from_numpy(golden["frames_uint8"]).permute(0, 2, 3, 1)  # [5, 160, 256, 3]
    with torch.inference_mode():
        return full_model.encode_frames(preprocess(frames))


def test_golden_synthetic_weights_match_every_manifest_digest(full_model):
    manifest = json.loads((GOLDEN_DIR / "weights_manifest.json").read_text())
    state = official_state_dict(full_model)
    assert set(state) == {entry["key"] for entry in manifest["keys"]}
    for entry in manifest["keys"]:
        tensor = state[entry["key"]]
        assert list(tensor.shape) == entry["shape"], entry["key"]
        digest = hashlib.sha256(tensor.contiguous().numpy().astype("<f4").tobytes()).hexdigest()
        assert digest == entry["digest_seed0"]["sha256"], entry["key"]


def test_golden_frames_read_from_png_equal_golden_inputs(golden, golden_meta):
    for index, name in enumerate(golden_meta["frame_files"]):
        frame = read_frame(name)
        np.testing.assert_array_equal(frame.transpose(2, 0, 1), golden["frames_uint8"][index])


def test_golden_preprocessing(golden):
    frames = torch.from_numpy(golden["frames_uint8"][:1]).permute(0, 2, 3, 1)
    assert max_abs(preprocess(frames)[0], golden["frames_preprocessed_0"]) <= 1e-6


def test_golden_cls_image_embeddings(vision_out, golden):
    assert max_abs(vision_out.cls_embeddings, golden["image_embeddings"]) <= 1e-5
    assert max_abs(vision_out.cls_embeddings, golden["copl_cls_embeddings"]) <= 1e-5


def test_golden_dense_patch_features(full_model, vision_out, golden):
    pre = vision_out.patch_embeddings
    assert max_abs(pre, golden["patch_features_pre_temporal"]) <= 2e-5
    with torch.inference_mode():
        batch, rows, cols, width = pre.shape
        post = full_model.temporal(pre.reshape(-1, 1, width)).reshape(batch, rows, cols, width)
        normalized = full_model.patch_features(pre)
    assert max_abs(post, golden["patch_features_post_temporal_unnormalized"]) <= 2e-5
    assert max_abs(normalized, golden["patch_features"]) <= 2e-6


def test_golden_text_embeddings_truncated_and_full_length(full_model, golden, golden_meta):
    ids = get_tokenizer().tokenize(golden_meta["text_prompts"])
    np.testing.assert_array_equal(ids.numpy(), golden["text_prompt_token_ids"])
    with torch.inference_mode():
        truncated = full_model.encode_text(ids)
        full = full_model.encode_text(ids, truncate=False)
    assert max_abs(truncated, golden["text_embeddings"]) <= 1e-5
    assert max_abs(full, golden["text_embeddings"]) <= 1e-5
    assert max_abs(truncated, golden["text_embeddings_adapted"]) <= 1e-5


def test_golden_target_template_embeddings(full_model, golden, golden_meta):
    for row, target in enumerate(golden_meta["targets"]):
        word = golden_meta["vocab"].index(target)
        ids = torch.from_numpy(golden["vocab_template_token_ids"][word])
        with torch.inference_mode():
            embeddings = full_model.encode_text(ids)
        assert max_abs(embeddings, golden["target_template_text_embeddings"][row]) <= 1e-5


@pytest.mark.parametrize("clip", [0, 1])
def test_golden_mineclip_video_path(full_model, golden, clip):
    frame_features = torch.from_numpy(golden[f"clip{clip}_frame_features"])
    token_ids = torch.from_numpy(golden[f"clip{clip}_token_ids"])
    with torch.inference_mode():
        video = full_model.encode_video(frame_features)
        adapted = full_model.reward_head.adapt_video(video)
        logits = full_model.video_logits(video, full_model.encode_text(token_ids))
    assert max_abs(video, golden[f"clip{clip}_video_feature"]) <= 1e-5
    assert max_abs(adapted, golden[f"clip{clip}_video_feature_adapted"]) <= 1e-5
    assert max_abs(logits, golden[f"clip{clip}_logits"]) <= 1e-4
    assert max_abs(torch.softmax(logits, -1), golden[f"clip{clip}_probs"]) <= 1e-5


@pytest.mark.parametrize("clip", [0, 1])
def test_golden_clip_frame_features_from_pngs(full_model, golden, golden_meta, clip):
    spec = golden_meta["clips"][clip]["frames"]  # e.g. "pig_hunt/000.png..015.png"
    first, last = spec.split("..")
    folder, first_name = first.split("/")
    names = [f"{folder}/{i:03d}.png" for i in range(int(first_name[:3]), int(last[:3]) + 1)]
    frames = torch.from_numpy(np.stack([read_frame(name) for name in names]))
    np.testing.assert_array_equal(
        frames[0].permute(2, 0, 1).numpy(), golden[f"clip{clip}_frames_uint8_first"]
    )
    with torch.inference_mode():
        cls = full_model.encode_frames(preprocess(frames), dense=False).cls_embeddings
    assert max_abs(cls[None], golden[f"clip{clip}_frame_features"]) <= 1e-5


def test_golden_pad_embedding(full_model, golden):
    black = torch.zeros(1, 160, 256, 3, dtype=torch.uint8)
    with torch.inference_mode():
        cls = full_model.encode_frames(preprocess(black), dense=False).cls_embeddings[0]
    assert max_abs(cls, golden["pad_embedding"]) <= 1e-5
