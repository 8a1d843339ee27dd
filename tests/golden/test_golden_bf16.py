"""Reduced precision stays within its documented bound of the float32 reference.

bfloat16 (the ``auto`` dtype on AMX CPUs) cannot meet the float32 golden tolerances. Its bounds,
documented in the README, sit 1.6 to 3 times above the deviation measured on the 2-core AMX
machine (``-s`` prints the measured figures), so a change that makes bf16 worse fails here; each
test also checks that the engine really runs the served bf16 towers and differs from float32,
which a float32 run under the bf16 name would not.
"""

from __future__ import annotations

import numpy as np
import pytest

from reward_service.backends.mineclip import place
from reward_service.engine import RewardEngine, RewardOptions
from reward_service.models.checkpoint import LoadedModel
from reward_service.rewards.confidence import score_vocabulary
from tests.conftest import assert_served_bf16

pytestmark = pytest.mark.slow

# Against the goldens (5 reference frames): all 67 vocabulary probabilities, target maps, rewards.
VOCABULARY_PROBABILITY_BOUND = 0.02
GOLDEN_MAP_BOUND = 1e-2
GOLDEN_REWARD_BOUND = 5e-4
MIN_CLS_COSINE = 0.9998
# Against float32 on the 36 shipped MineDojo frames × cow/pig/sheep (the README's figures).
MAP_BOUND = 3e-3
REWARD_BOUND = 1.2e-4
EXTRA = ("mooshroom",)


@pytest.fixture(scope="module")
def bf16_engine(full_model, full_engine):
    loaded = LoadedModel(full_model, "synthetic", "synthetic:0", "synthetic:0")
    engine = RewardEngine(place(loaded, dtype="bfloat16"))
    engine.text.words = full_engine.text.words  # text features are float32 either way
    assert_served_bf16(engine)
    return engine


def test_golden_bf16_probabilities_and_rewards_within_bound(bf16_engine, golden, golden_meta):
    features = bf16_engine.encode_frames(golden["frames_uint8"].transpose(0, 2, 3, 1))
    vocab = list(golden_meta["vocab"])
    probs = score_vocabulary(
        features.patch_features,
        bf16_engine.text.vocabulary_features(vocab),
        bf16_engine.backend.logit_scale,
    ).probs.numpy()
    worst_vocabulary = float(np.abs(probs - golden["patch_probs"]).max())
    cls = features.cls_embeddings.numpy()
    expected = golden["image_embeddings"]
    cosine = (
        (cls * expected).sum(-1) / np.linalg.norm(cls, axis=-1) / np.linalg.norm(expected, axis=-1)
    )
    worst_map = worst_reward = 0.0
    for row, target in enumerate(golden_meta["targets"]):
        result = bf16_engine.score(features, [target] * 5, RewardOptions(extra_words=EXTRA))
        worst_map = max(
            worst_map, float(np.abs(result.maps - golden["target_prob_maps"][row]).max())
        )
        delta = np.abs(result.rewards - golden["focal_reward_gaussian_plain"][row])
        worst_reward = max(worst_reward, float(delta.max()))
    print(
        f"\nbf16 vs goldens: max |dp| {worst_vocabulary:.2e} (all words), {worst_map:.2e} (target "
        f"maps); max |dr| {worst_reward:.2e}; min CLS cosine {cosine.min():.6f}"
    )
    assert 0 < worst_vocabulary <= VOCABULARY_PROBABILITY_BOUND  # > 0: bf16 really ran
    assert worst_map <= GOLDEN_MAP_BOUND
    assert 0 < worst_reward <= GOLDEN_REWARD_BOUND
    assert cosine.min() >= MIN_CLS_COSINE


def test_golden_bf16_close_to_fp32_on_all_shared_minecraft_frames(bf16_engine, full_engine):
    """The bound on every frame we ship (real MineDojo frames), for the three animal targets."""
    from tests.conftest import FRAMES_DIR, MINECRAFT_SCENES, read_frame

    names = sorted(
        p.relative_to(FRAMES_DIR).as_posix()
        for scene in MINECRAFT_SCENES
        for p in (FRAMES_DIR / scene).glob("*.png")
    )
    frames = np.stack([read_frame(name) for name in names])
    # each engine encodes the frames once (as ``rewards`` does) and scores every target on them
    exact_features = full_engine.encode_frames(frames)
    reduced_features = bf16_engine.encode_frames(frames)
    worst_probability = worst_reward = 0.0
    for target in ("cow", "pig", "sheep"):
        exact = full_engine.score(exact_features, [target] * len(names))
        reduced = bf16_engine.score(reduced_features, [target] * len(names))
        worst_probability = max(worst_probability, float(np.abs(exact.maps - reduced.maps).max()))
        worst_reward = max(worst_reward, float(np.abs(exact.rewards - reduced.rewards).max()))
    print(
        f"\nbf16 vs fp32 on {len(names)} frames x 3 targets: max |dp| {worst_probability:.2e}, "
        f"max |dr| {worst_reward:.2e}"
    )
    assert 0 < worst_probability <= MAP_BOUND  # > 0: bf16 really ran
    assert 0 < worst_reward <= REWARD_BOUND
