"""RewardEngine on the TINY model (synthetic weights): shapes, targets, options, batching,
the disk text cache, the MineCLIP video reward and compute dtypes.

Numbers are compared with COPL in ``tests/golden``; here the engine is checked for wiring and
invariants on real frames, in milliseconds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from reward_service.backends.mineclip import MineCLIPBackend, from_checkpoint, place
from reward_service.engine import RewardEngine, RewardOptions
from reward_service.errors import InvalidInputError, NotObjectCentricError, UnknownOptionError
from reward_service.models.config import TINY
from reward_service.rewards.focal import focal_kernel, focal_rewards
from reward_service.text.vocabulary import default_vocabulary
from tests.conftest import assert_served_bf16, copy_warm_text, read_frame

GRID = (10, 16)
EMBED = TINY.embed_dim
MAX_T = TINY.temporal.max_frames
VOCAB = ("cow", "pig", "sheep", "tree", "grass", "water", "sky")


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory, tiny_warm_text) -> Path:
    """This module's own copy of the session's warm tiny text cache: its engines read the
    default vocabulary instead of computing it, and the words its tests add stay here."""
    return copy_warm_text(tiny_warm_text, tmp_path_factory.mktemp("engine-text-cache"))


@pytest.fixture(scope="module")
def engine(cache_dir) -> RewardEngine:
    """The TINY engine of this module, with a text cache directory the tests know."""
    return from_checkpoint("synthetic:0", config=TINY, dtype="float32", cache_dir=cache_dir)


@pytest.fixture(scope="module")
def frames() -> np.ndarray:
    """Three real frames: pig, cow, pig."""
    names = ["pig_hunt/000.png", "cow_hunt/040.png", "pig_hunt/030.png"]
    return np.stack([read_frame(name) for name in names])


@pytest.fixture(scope="module")
def window(engine, frames) -> np.ndarray:
    """A [1, 3, E] window of CLS embeddings."""
    result = engine.rewards(frames, targets="pig", return_embeddings=True)
    assert result.embeddings is not None
    return result.embeddings[None]


# ------------------------------------------------------------------------- outputs


def test_engine_rewards_shapes_and_dtypes(engine, frames):
    result = engine.rewards(frames, targets="cow")
    assert result.rewards.shape == (3,)
    assert result.rewards.dtype == np.float32
    assert result.maps.shape == (3, *GRID)
    assert result.maps.dtype == np.float32
    assert result.embeddings is None
    assert result.synthetic is True
    assert result.targets == ["cow"] * 3
    assert np.all((result.maps >= 0) & (result.maps <= 1))
    assert np.all(np.isfinite(result.rewards))


def test_engine_rewards_embeddings_only_when_asked(engine, frames):
    result = engine.rewards(frames, targets="cow", return_embeddings=True)
    assert result.embeddings is not None
    assert result.embeddings.shape == (3, EMBED)
    assert result.embeddings.dtype == np.float32
    features = engine.encode_frames(frames)
    np.testing.assert_allclose(result.embeddings, features.cls_embeddings.numpy(), atol=1e-6)


def test_engine_rewards_reward_is_focal_of_map(engine, frames):
    result = engine.rewards(frames, targets="pig")
    expected = focal_rewards(result.maps, focal_kernel("gaussian"))
    np.testing.assert_allclose(result.rewards, expected, rtol=0, atol=1e-8)
    plain = engine.rewards(frames, targets="pig", kernel="none")
    np.testing.assert_allclose(plain.rewards, result.maps.mean(axis=(1, 2)), rtol=1e-5)


def test_engine_rewards_accepts_list_of_frames(engine, frames):
    from_list = engine.rewards(list(frames), targets="pig")
    from_array = engine.rewards(frames, targets="pig")
    np.testing.assert_array_equal(from_list.maps, from_array.maps)


def test_engine_info_describes_tiny_model(engine):
    info = engine.info
    assert info.synthetic is True
    assert info.weights == "synthetic"
    assert info.name == TINY.name
    assert info.grid == GRID
    assert info.embed_dim == EMBED
    assert info.vocabulary_size == len(default_vocabulary()) == 66
    assert info.templates == 85
    assert (info.device, info.dtype) == ("cpu", "float32")


# ------------------------------------------------------------------------- targets


def test_engine_targets_str_equals_list(engine, frames):
    one = engine.rewards(frames, targets="Sheep ")
    each = engine.rewards(frames, targets=["sheep", "SHEEP", "sheep"])
    assert one.targets == each.targets == ["sheep"] * 3
    np.testing.assert_array_equal(one.maps, each.maps)
    np.testing.assert_array_equal(one.rewards, each.rewards)


def test_engine_instructions_resolved_to_targets(engine, frames):
    result = engine.rewards(frames, instructions=["hunt a cow", "shear a sheep", "hunt a cow"])
    assert result.targets == ["cow", "sheep", "cow"]
    explicit = engine.rewards(frames, targets=["cow", "sheep", "cow"])
    np.testing.assert_array_equal(result.maps, explicit.maps)


def test_engine_single_instruction_for_all_frames(engine, frames):
    assert engine.rewards(frames, instructions="hunt a cow").targets == ["cow"] * 3


def test_engine_non_object_centric_instruction_raises(engine, frames):
    with pytest.raises(NotObjectCentricError) as info:
        engine.rewards(frames, instructions=["hunt a cow", "craft a wooden sword", "x"])
    assert info.value.code == "not_object_centric"
    assert info.value.details == {"instruction": "craft a wooden sword", "index": 1}


@pytest.mark.parametrize(
    "given",
    [
        {},
        {"targets": "cow", "instructions": "hunt a cow"},
    ],
    ids=["neither", "both"],
)
def test_engine_targets_xor_instructions(engine, frames, given):
    with pytest.raises(InvalidInputError, match="exactly one"):
        engine.rewards(frames, **given)


@pytest.mark.parametrize(
    "given",
    [
        {"targets": ["cow"]},
        {"targets": ["cow", "pig", "sheep", "cow"]},
        {"instructions": ["hunt a cow", "hunt a pig"]},
        {"targets": []},
    ],
)
def test_engine_wrong_target_count_raises(engine, frames, given):
    with pytest.raises(InvalidInputError, match="for 3 frames"):
        engine.rewards(frames, **given)


@pytest.mark.parametrize("target", ["", "   ", "x" * 65, 7])
def test_engine_bad_target_raises(engine, frames, target):
    with pytest.raises(InvalidInputError):
        engine.rewards(frames, targets=[target, "cow", "cow"])


# ---------------------------------------------------------------------- vocabulary


def _manual_map(engine: RewardEngine, frames: np.ndarray, words: list[str], target: str):
    patches = engine.encode_frames(frames).patch_features
    logits = patches @ engine.text.vocabulary_features(words).T
    return torch.softmax(engine.backend.logit_scale * logits, dim=-1)[
        ..., words.index(target)
    ].numpy()


def test_engine_vocabulary_replacement_changes_map(engine, frames):
    default = engine.rewards(frames, targets="cow")
    replaced = engine.rewards(frames, targets="cow", vocabulary=("pig", "sky"))
    assert not np.allclose(default.maps, replaced.maps)
    expected = _manual_map(engine, frames, ["pig", "sky", "cow"], "cow")
    np.testing.assert_allclose(replaced.maps, expected, rtol=0, atol=1e-6)


def test_engine_vocabulary_target_appended_when_absent(engine, frames):
    absent = engine.rewards(frames, targets="mooshroom", vocabulary=("cow", "pig"))
    present = engine.rewards(frames, targets="mooshroom", vocabulary=("cow", "pig", "mooshroom"))
    np.testing.assert_array_equal(absent.maps, present.maps)
    # with the target first the softmax is the same up to float rounding
    reordered = engine.rewards(frames, targets="mooshroom", vocabulary=("mooshroom", "cow", "pig"))
    np.testing.assert_allclose(absent.maps, reordered.maps, rtol=0, atol=1e-6)


def test_engine_extra_words_change_map(engine, frames):
    default = engine.rewards(frames, targets="pig")
    extra = engine.rewards(frames, targets="pig", extra_words=("diamond block", "pig"))
    assert not np.allclose(default.maps, extra.maps)
    assert np.all(extra.maps <= default.maps + 1e-7)  # one more competitor can only take mass
    same = engine.rewards(
        frames, targets="pig", vocabulary=(*default_vocabulary(), "diamond block")
    )
    np.testing.assert_allclose(extra.maps, same.maps, rtol=0, atol=1e-7)


def test_engine_target_alone_in_vocabulary_raises(engine, frames):
    with pytest.raises(InvalidInputError, match="at least one word besides"):
        engine.rewards(frames, targets="cow", vocabulary=("cow",))


def test_engine_denoise_one_suppresses_everything(engine, frames):
    # no word reaches probability 1 anywhere, so all are suppressed → uniform 1/V
    result = engine.rewards(frames, targets="cow", denoise=1.0)
    np.testing.assert_allclose(result.maps, 1 / 66, rtol=1e-5)


def test_engine_argmax_mask_never_raises_reward(engine, frames):
    plain = engine.rewards(frames, targets=["pig", "cow", "pig"])
    masked = engine.rewards(frames, targets=["pig", "cow", "pig"], argmax_mask=True)
    np.testing.assert_array_equal(plain.maps, masked.maps)  # the mask acts on rewards only
    assert np.all(masked.rewards <= plain.rewards + 1e-9)
    binarized = engine.rewards(frames, targets="pig", binarize=0.999)
    assert np.all(binarized.rewards == 0.0)  # every synthetic probability is below 0.999


# ------------------------------------------------------------------------- options


@pytest.mark.parametrize(
    ("options", "error"),
    [
        ({"kernel": "box"}, UnknownOptionError),
        ({"binarize": 1.5}, InvalidInputError),
        ({"binarize": 1.0}, InvalidInputError),
        ({"binarize": -0.1}, InvalidInputError),
        ({"denoise": -0.1}, InvalidInputError),
        ({"denoise": 1.5}, InvalidInputError),
        ({"vocabulary": ("cow", "")}, InvalidInputError),
        ({"vocabulary": ("cow", 3)}, InvalidInputError),
        ({"extra_words": ("  ",)}, InvalidInputError),
        ({"extra_words": tuple(f"word {i}" for i in range(65))}, InvalidInputError),
    ],
)
def test_engine_reward_options_validation(options, error):
    with pytest.raises(error) as info:
        RewardOptions(**options)
    assert type(info.value) is error


def test_engine_reward_options_normalise_words():
    options = RewardOptions(vocabulary=(" Cow", "cow", "Zombie  Pigman"), extra_words=("SKY",))
    assert options.vocabulary == ("cow", "zombie pigman")
    assert options.extra_words == ("sky",)


def test_engine_rewards_rejects_bad_option_and_unknown_keyword(engine, frames):
    with pytest.raises(UnknownOptionError):
        engine.rewards(frames, targets="cow", kernel="box")
    with pytest.raises(TypeError):
        engine.rewards(frames, targets="cow", colour="red")


# ------------------------------------------------------------ batching and scoring


def test_engine_batch_invariance_with_mixed_targets(engine, frames):
    targets = ["pig", "cow", "sheep"]
    batch = engine.rewards(frames, targets=targets, extra_words=("mooshroom",))
    for index, target in enumerate(targets):
        alone = engine.rewards(
            frames[index : index + 1], targets=target, extra_words=("mooshroom",)
        )
        np.testing.assert_allclose(alone.maps[0], batch.maps[index], rtol=0, atol=1e-6)
        np.testing.assert_allclose(alone.rewards[0], batch.rewards[index], rtol=0, atol=1e-6)


def test_engine_score_on_selected_features_equals_full(engine, frames):
    features = engine.encode_frames(frames)
    assert len(features) == 3
    targets = ["pig", "cow", "sheep"]
    full = engine.score(features, targets, return_embeddings=True)
    picked = engine.score(features.select([2, 0]), ["sheep", "pig"], return_embeddings=True)
    np.testing.assert_allclose(picked.maps, full.maps[[2, 0]], rtol=0, atol=1e-7)
    np.testing.assert_allclose(picked.rewards, full.rewards[[2, 0]], rtol=0, atol=1e-7)
    assert picked.embeddings is not None and full.embeddings is not None
    np.testing.assert_array_equal(picked.embeddings, full.embeddings[[2, 0]])
    sliced = engine.score(features.select(slice(1, 3)), targets[1:])
    np.testing.assert_allclose(sliced.maps, full.maps[1:], rtol=0, atol=1e-7)


def test_engine_score_wrong_target_count_raises(engine, frames):
    features = engine.encode_frames(frames)
    with pytest.raises(InvalidInputError, match="2 targets for 3 frames"):
        engine.score(features, ["cow", "pig"])


def test_engine_encode_frames_chunks_like_one_forward(engine, frames):
    """The backend's own ``max_batch_frames`` is what the engine chunks by."""
    cpu = torch.device("cpu")
    backend = MineCLIPBackend(engine.backend.loaded, cpu, "float32", max_batch_frames=2)
    calls: list[int] = []
    encode = backend.encode_frames

    def counted(chunk: torch.Tensor):
        calls.append(len(chunk))
        return encode(chunk)

    backend.encode_frames = counted  # type: ignore[method-assign]
    one = engine.encode_frames(frames)
    two = RewardEngine(backend).encode_frames(frames)
    torch.testing.assert_close(two.patch_features, one.patch_features, rtol=0, atol=1e-6)
    torch.testing.assert_close(two.cls_embeddings, one.cls_embeddings, rtol=0, atol=1e-5)
    assert calls == [2, 1]  # 3 frames in calls of at most 2


# ------------------------------------------------------------------ text cache, ready


def test_engine_second_engine_reads_words_from_disk(engine, cache_dir):
    engine.warm_up()
    assert engine.ready
    assert len(list(cache_dir.rglob("*.npy"))) >= len(default_vocabulary())

    second = from_checkpoint("synthetic:0", config=TINY, cache_dir=cache_dir)
    assert not second.ready
    second.warm_up()
    assert second.ready
    assert second.text.words.stats.computed == 0
    assert second.text.words.stats.disk_hits == len(default_vocabulary())
    assert second.text.prompts.stats.computed == 0
    words = list(default_vocabulary()[:5])
    torch.testing.assert_close(
        second.text.vocabulary_features(words),
        engine.text.vocabulary_features(words),
        rtol=0,
        atol=0,
    )


def test_engine_other_weights_do_not_share_text_cache(tmp_path):
    first = from_checkpoint("synthetic:0", config=TINY, cache_dir=tmp_path)
    first.text.words.feature("cow")
    other = from_checkpoint("synthetic:1", config=TINY, cache_dir=tmp_path)
    other.text.words.feature("cow")
    assert other.text.words.stats.computed == 1
    assert other.text.words.stats.disk_hits == 0
    assert not np.allclose(other.text.words.feature("cow"), first.text.words.feature("cow"))


# ------------------------------------------------------------------ MineCLIP reward


# "a pig" beats chance against the 31 default negatives on this window of the tiny model (by
# different margins per window); "hunt a pig" scores exactly 0 there, which proves nothing.
SCORING_PROMPT = "a pig"


def test_engine_mineclip_rewards_shape(engine, window):
    rewards = engine.mineclip_rewards(window, SCORING_PROMPT)
    assert rewards.shape == (1,)
    assert rewards.dtype == np.float32
    assert 0.01 < rewards[0] <= 1 - 1 / 32
    batch = np.concatenate([window, window[:, ::-1], window])
    batched = engine.mineclip_rewards(batch, SCORING_PROMPT)
    assert batched.shape == (3,)
    np.testing.assert_allclose(batched[0], batched[2], rtol=0, atol=1e-7)
    np.testing.assert_allclose(batched[0], rewards[0], rtol=0, atol=1e-6)
    assert abs(batched[1] - batched[0]) > 1e-6  # frame order matters to the temporal encoder


def test_engine_mineclip_rewards_accepts_views_and_read_only_arrays(engine, window):
    reversed_view = window[:, ::-1]  # negative strides: torch refuses to wrap these
    expected = engine.mineclip_rewards(np.ascontiguousarray(reversed_view), SCORING_PROMPT)
    np.testing.assert_array_equal(engine.mineclip_rewards(reversed_view, SCORING_PROMPT), expected)
    read_only = window.copy()
    read_only.flags.writeable = False
    assert engine.mineclip_rewards(read_only, SCORING_PROMPT)[0] > 0.01


def test_engine_mineclip_rewards_full_window_and_pad(engine, window):
    pad = engine.pad_embedding()
    assert pad.shape == (EMBED,)
    black = np.zeros((1, 160, 256, 3), dtype=np.uint8)
    black_cls = engine.rewards(black, targets="pig", return_embeddings=True).embeddings
    assert black_cls is not None
    np.testing.assert_allclose(pad, black_cls[0], rtol=0, atol=1e-6)  # COPL pads with black
    padded = np.concatenate([np.broadcast_to(pad, (1, MAX_T - 3, EMBED)), window], axis=1)
    full = engine.mineclip_rewards(padded, SCORING_PROMPT)
    assert full.shape == (1,) and full[0] > 0.01
    # the 29 pad frames take part in the video embedding: the reward moves
    assert abs(full[0] - engine.mineclip_rewards(window, SCORING_PROMPT)[0]) > 1e-3


@pytest.mark.parametrize(
    "shape_or_value",
    ["T=0", "T=33", "wrong E", "NaN", "inf", "2-D", "B=0"],
)
def test_engine_mineclip_rewards_input_validation(engine, window, shape_or_value):
    bad = {
        "T=0": np.zeros((1, 0, EMBED), np.float32),
        "T=33": np.zeros((1, MAX_T + 1, EMBED), np.float32),
        "wrong E": np.zeros((1, 4, EMBED + 1), np.float32),
        "NaN": np.where(np.arange(EMBED) == 3, np.nan, window).astype(np.float32),
        "inf": np.where(np.arange(EMBED) == 3, np.inf, window).astype(np.float32),
        "2-D": window[0],
        "B=0": np.zeros((0, 4, EMBED), np.float32),
    }[shape_or_value]
    with pytest.raises(InvalidInputError):
        engine.mineclip_rewards(bad, "hunt a pig")


@pytest.mark.parametrize("prompt", ["", "   ", None, "x" * 1001])
def test_engine_mineclip_rewards_bad_prompt(engine, window, prompt):
    with pytest.raises(InvalidInputError, match="prompts"):
        engine.mineclip_rewards(window, prompt)


def test_engine_mineclip_rewards_custom_negative_prompts(engine, window):
    # P = 2: one of the two prompts beats chance by |p − ½|, the other gets 0
    a = float(engine.mineclip_rewards(window, "hunt a pig", ["the sky at night"])[0])
    b = float(engine.mineclip_rewards(window, "the sky at night", ["hunt a pig"])[0])
    assert min(a, b) == 0.0
    assert 0.0 < max(a, b) <= 0.5
    # competing with itself, the prompt is exactly at chance
    tie = engine.mineclip_rewards(window, "hunt a pig", ["hunt  a pig"])
    assert tie[0] == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(InvalidInputError):
        engine.mineclip_rewards(window, "hunt a pig", ["ok", ""])


# ------------------------------------------------------------------------- dtypes


def test_engine_bfloat16_on_cpu_close_to_float32(engine, frames, cache_dir):
    """The served bf16 towers run (and differ from float32) within about three times the
    deviation measured on the tiny model (maps 2.1e-3, rewards 4.6e-5 on these frames)."""
    bf16 = RewardEngine(place(engine.backend.loaded, dtype="bfloat16"), cache_dir=cache_dir)
    assert_served_bf16(bf16)
    targets = ["pig", "cow", "pig"]
    options = {"vocabulary": VOCAB, "return_embeddings": True}
    low = bf16.rewards(frames, targets=targets, **options)
    full = engine.rewards(frames, targets=targets, **options)
    assert low.maps.dtype == low.rewards.dtype == np.float32
    assert low.embeddings is not None and low.embeddings.dtype == np.float32
    map_error = np.abs(low.maps - full.maps).max()
    reward_error = np.abs(low.rewards - full.rewards).max()
    assert 0 < map_error <= 6e-3  # > 0: it really ran in bf16
    assert 0 < reward_error <= 1.5e-4


def test_engine_auto_dtype_resolves_to_a_cpu_dtype(engine):
    auto = RewardEngine(place(engine.backend.loaded, dtype="auto"))
    assert auto.info.dtype in ("float32", "bfloat16")
    assert auto.backend.image_towers.dtype in (torch.float32, torch.bfloat16)


def test_engine_float16_on_cpu_raises(engine):
    with pytest.raises(InvalidInputError, match="float16"):
        place(engine.backend.loaded, dtype="float16")


def test_engine_unknown_dtype_raises(engine):
    with pytest.raises(UnknownOptionError, match="float64"):
        place(engine.backend.loaded, dtype="float64")


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_engine_cuda_without_cuda_raises(engine):
    with pytest.raises(InvalidInputError, match="CUDA"):
        place(engine.backend.loaded, device="cuda")


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_engine_batch_invariant_results_equal_each_frame_alone(engine, frames, cache_dir, dtype):
    """``batch_invariant=True``: bit-identical maps, rewards and embeddings alone or in a
    batch, in float32 and in bf16 (whose default chunked path may differ by a rounding)."""
    invariant = RewardEngine(
        place(engine.backend.loaded, dtype=dtype), batch_invariant=True, cache_dir=cache_dir
    )  # the text side is float32 in every image dtype: the module's warm words serve both
    batch = invariant.rewards(frames, targets="pig", return_embeddings=True)
    for index in range(len(frames)):
        alone = invariant.rewards(frames[index : index + 1], targets="pig", return_embeddings=True)
        np.testing.assert_array_equal(alone.maps[0], batch.maps[index])
        np.testing.assert_array_equal(alone.rewards[0], batch.rewards[index])
        np.testing.assert_array_equal(alone.embeddings[0], batch.embeddings[index])


# ------------------------------------------------------------- in-process defaults


def test_engine_from_checkpoint_has_the_servers_defaults(
    tmp_path, monkeypatch, capsys, tiny_warm_text
):
    """Issue 16: in process, the same disk text cache location and ``auto`` dtype as
    ``reward-service serve``, and a progress bar while the vocabulary is computed.

    The server's location is seeded with the warm vocabulary less two words: the engine reads
    the rest from there (so it is the server's directory it uses) and computes those two with
    the bar showing, instead of the whole vocabulary cold."""
    from reward_service.backends.hardware import auto_dtype
    from reward_service.config import Settings

    monkeypatch.setenv("HOME", str(tmp_path))
    server_dir = Settings(checkpoint="synthetic:0").cache_dir / "text"
    assert str(server_dir).startswith(str(tmp_path))
    copy_warm_text(tiny_warm_text, server_dir)
    (words_dir,) = server_dir.glob("*/words")
    for path in sorted(words_dir.glob("*.npy"))[:2]:
        path.unlink()

    fresh = from_checkpoint("synthetic:0", config=TINY)
    assert fresh.info.dtype == auto_dtype("cpu")
    fresh.rewards(np.zeros((1, 160, 256, 3), dtype=np.uint8), targets="cow")
    assert "text ensemble" in capsys.readouterr().err
    stats = fresh.text.words.stats
    assert (stats.disk_hits, stats.computed) == (len(default_vocabulary()) - 2, 2)
    assert len(list(words_dir.glob("*.npy"))) == len(default_vocabulary())
