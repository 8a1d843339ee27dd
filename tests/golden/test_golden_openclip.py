"""The OpenCLIP backend equals the independent reference on synthetic ViT-B-16 weights (issue 17).

Goldens: ``tests/data/openclip_reference/`` (copied from the team's shared reference; its README
is the spec). Both sizes: 224×224 (native, a 14×14 grid) and 160×256 (position embeddings
interpolated, a 10×16 grid). Tolerances are the README's, never widened: embeddings and features
1e-5, probabilities and maps 2e-6, rewards 1e-7, token ids and masks exact.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from reward_service.backends import VisionLanguageBackend
from reward_service.backends.openclip import OpenCLIPBackend, load_openclip, parse_input_size
from reward_service.engine import RewardEngine
from reward_service.rewards.confidence import score_vocabulary
from reward_service.rewards.focal import focal_kernel
from reward_service.rewards.scoring import score_frames
from reward_service.targets import TargetResolver
from tests.paths import DATA

pytestmark = pytest.mark.slow

REFERENCE = DATA / "openclip_reference"
FEATURES_TOL = 1e-5
PROBS_TOL = 2e-6
REWARD_TOL = 1e-7
SIZES = ("224x224", "160x256")


@pytest.fixture(scope="module")
def reference() -> dict[str, np.ndarray]:
    with np.load(REFERENCE / "golden.npz") as archive:
        return {name: archive[name] for name in archive.files}


@pytest.fixture(scope="module")
def meta() -> dict:
    return json.loads((REFERENCE / "golden.json").read_text())


@pytest.fixture(scope="module")
def loaded(meta: dict):
    return load_openclip(meta["arch"], f"synthetic:{meta['seed']}")


@pytest.fixture(scope="module")
def backends(loaded) -> dict[str, OpenCLIPBackend]:
    return {size: OpenCLIPBackend(loaded, input_size=parse_input_size(size)) for size in SIZES}


@pytest.fixture(scope="module")
def engine(backends: dict[str, OpenCLIPBackend]) -> RewardEngine:
    """The in-process engine on the interpolated size, resolving with the general rules."""
    return RewardEngine(backends["160x256"], resolver=TargetResolver(domain="general"))


@pytest.fixture(scope="module")
def word_features(engine: RewardEngine, meta: dict) -> dict[str, np.ndarray]:
    """Each word's 80-template ensemble, computed once through the engine's text features."""
    words = meta["vocabulary_with_targets"]
    return dict(zip(words, engine.text.vocabulary_features(words).numpy(), strict=True))


@pytest.fixture(scope="module")
def features(backends: dict[str, OpenCLIPBackend], reference: dict[str, np.ndarray]):
    return {
        size: backends[size].encode_frames(torch.from_numpy(reference[f"frames_{size}"]))
        for size in SIZES
    }


def _close(actual, expected, tol: float) -> None:
    np.testing.assert_allclose(np.asarray(actual), expected, rtol=0, atol=tol)


def test_golden_openclip_backend_meets_the_protocol(backends: dict[str, OpenCLIPBackend]) -> None:
    native, wide = backends["224x224"], backends["160x256"]
    assert isinstance(native, VisionLanguageBackend)
    assert (native.grid, wide.grid) == ((14, 14), (10, 16))
    assert (native.input_size, wide.input_size) == ((224, 224), (160, 256))
    assert native.embed_dim == 512 and native.info.synthetic
    assert len(native.prompt_templates) == 80
    assert native.prompt_templates[0].format("cow") == "a bad photo of a cow."


def test_golden_openclip_text_side(
    backends: dict[str, OpenCLIPBackend], reference: dict[str, np.ndarray], meta: dict
) -> None:
    backend = backends["224x224"]
    ids = backend.tokenizer(["a photo of a cow."]).numpy()
    np.testing.assert_array_equal(ids, reference["token_ids_cow"])
    embedding = backend.encode_texts(["a photo of a cow."]).numpy()
    _close(embedding, reference["text_embedding_cow"], FEATURES_TOL)
    assert backend.logit_scale == pytest.approx(meta["logit_scale"], rel=1e-7)


def test_golden_openclip_word_features(word_features, reference, meta) -> None:
    stacked = np.stack([word_features[w] for w in meta["vocabulary_with_targets"]])  # [14, 512]
    _close(stacked, reference["word_features"], FEATURES_TOL)


@pytest.mark.parametrize("size", SIZES)
def test_golden_openclip_image_side(features, reference, size: str) -> None:
    _close(features[size].cls_embeddings, reference[f"cls_{size}"], FEATURES_TOL)
    _close(features[size].patch_features, reference[f"patch_features_{size}"], FEATURES_TOL)


def test_golden_openclip_cls_equals_encode_image(backends, features, reference) -> None:
    """At the native size the CLS path is open_clip's own ``encode_image``."""
    frames = torch.from_numpy(reference["frames_224x224"])
    own = backends["224x224"].encode_image(frames).numpy()
    _close(own, reference["encode_image_224x224"], FEATURES_TOL)
    _close(features["224x224"].cls_embeddings, own, FEATURES_TOL)


@pytest.mark.parametrize("size", SIZES)
@pytest.mark.parametrize("target", ["cow", "pig", "tree"])
def test_golden_openclip_scoring(
    backends, features, word_features, reference, meta, size: str, target: str
) -> None:
    """Vocabulary softmax, target map, argmax mask and the three reward variants."""
    backend = backends[size]
    vocabulary = tuple(meta["vocabulary"])
    if target not in vocabulary:
        vocabulary += (target,)
    patches = features[size].patch_features
    count = patches.shape[0]
    lookup = lambda words: torch.from_numpy(np.stack([word_features[w] for w in words]))  # noqa: E731
    key = f"{size}_{target}"

    kernel = focal_kernel("gaussian", backend.grid)
    _close(kernel, reference[f"kernel_gaussian_{size}"], FEATURES_TOL)
    probs = score_vocabulary(patches, lookup(vocabulary), backend.logit_scale).probs
    _close(probs, reference[f"probs_{key}"], PROBS_TOL)

    def score(kernel_name: str, **options) -> object:
        return score_frames(
            patches,
            [target] * count,
            [vocabulary] * count,
            lookup,
            backend.logit_scale,
            focal_kernel(kernel_name, backend.grid),
            **options,
        )

    plain = score("gaussian")
    _close(plain.maps, reference[f"map_{key}"], PROBS_TOL)
    np.testing.assert_array_equal(plain.masks, reference[f"argmax_mask_{key}"])
    _close(plain.rewards, reference[f"reward_gaussian_{key}"], REWARD_TOL)
    _close(score("gaussian_thin").rewards, reference[f"reward_gaussian_thin_{key}"], REWARD_TOL)
    binarised = score("gaussian", argmax_mask=True, binarize=meta[f"binarize_{key}"])
    _close(binarised.rewards, reference[f"reward_gaussian_argmax_bin_{key}"], REWARD_TOL)


@pytest.mark.parametrize("target", ["cow", "pig", "tree"])
def test_golden_openclip_engine_end_to_end(engine, word_features, reference, meta, target) -> None:
    """uint8 frames → maps and rewards through RewardEngine (default vocabulary = the
    reference's, frames at the backend's input size, the instruction resolved generally)."""
    frames = reference["frames_160x256"]
    key = f"160x256_{target}"
    result = engine.rewards(frames, instructions=f"go to the {target}")
    assert result.targets == [target, target] and result.synthetic
    _close(result.maps, reference[f"map_{key}"], PROBS_TOL)
    _close(result.rewards, reference[f"reward_gaussian_{key}"], REWARD_TOL)
    binarised = engine.rewards(
        frames, targets=target, argmax_mask=True, binarize=meta[f"binarize_{key}"]
    )
    _close(binarised.rewards, reference[f"reward_gaussian_argmax_bin_{key}"], REWARD_TOL)
