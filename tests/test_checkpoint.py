"""Checkpoint loading on the TINY preset: synthetic specs, md5 gating, formats, strictness, aliases.

The official 788-key layout of the full-size model is checked by the goldens; here the same code
paths run on TINY files written to ``tmp_path`` in a few milliseconds each.
"""

from __future__ import annotations

import hashlib
import io
import os
import random
import time
from collections import Counter
from pathlib import Path

import pytest
import torch

from reward_service.errors import CheckpointError
from reward_service.models.checkpoint import (
    LoadedModel,
    check_checkpoint,
    checkpoint_md5,
    load_model,
    official_state_dict,
    save_official_checkpoint,
)
from reward_service.models.config import TINY
from reward_service.models.keys import CHECKPOINT_PREFIX, official_names
from reward_service.models.mineclip import MineCLIP
from reward_service.models.synthetic import synthetic_model

PREFIX = CHECKPOINT_PREFIX


class Unpicklable:
    """A non-tensor object; unpickling it would flip ``UNPICKLED`` (it must never happen)."""

    def __setstate__(self, state: dict) -> None:
        UNPICKLED.append(True)
        self.__dict__.update(state)


UNPICKLED: list[bool] = []


@pytest.fixture(scope="module")
def model() -> MineCLIP:
    return synthetic_model(TINY, seed=3)


@pytest.fixture(scope="module")
def state(model: MineCLIP) -> dict[str, torch.Tensor]:
    """The official layout (``model.`` prefix, every alias), each tensor its own copy."""
    return {key: value.clone() for key, value in official_state_dict(model).items()}


def md5_of(path: Path) -> str:
    return hashlib.md5(path.read_bytes()).hexdigest()


def save(obj: object, path: Path) -> Path:
    torch.save(obj, path)
    return path


def load_unknown(path: Path) -> LoadedModel:
    return load_model(path, config=TINY, allow_unknown_weights=True)


def assert_same_parameters(actual: MineCLIP, expected: MineCLIP) -> None:
    expected_params = dict(expected.named_parameters())
    actual_params = dict(actual.named_parameters())
    assert actual_params.keys() == expected_params.keys()
    for name, param in actual_params.items():
        assert torch.equal(param, expected_params[name]), name


def unprefixed(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {key.removeprefix(PREFIX): value for key, value in state.items()}


def checkpoint_error(path: Path) -> CheckpointError:
    with pytest.raises(CheckpointError) as info:
        load_unknown(path)
    return info.value


# --- synthetic specs ------------------------------------------------------------------------


def test_load_model_synthetic_kind_and_fingerprint() -> None:
    loaded = load_model("synthetic:0", config=TINY)
    assert loaded.kind == "synthetic"
    assert loaded.synthetic
    assert loaded.source == "synthetic:0"
    assert loaded.fingerprint == f"synthetic:0/{TINY.name}"
    assert not loaded.model.training


def test_load_model_synthetic_is_deterministic() -> None:
    first = load_model("synthetic:0", config=TINY).model
    again = load_model("synthetic:0", config=TINY).model
    assert_same_parameters(again, first)


def test_load_model_synthetic_seed_changes_weights() -> None:
    zero = dict(load_model("synthetic:0", config=TINY).model.named_parameters())
    one = dict(load_model("synthetic:1", config=TINY).model.named_parameters())
    differing = [name for name in zero if not torch.equal(zero[name], one[name])]
    # only the constants (logit scale, video residual weight) are shared between seeds
    assert set(zero) - set(differing) == {"logit_scale", "reward_head.video_residual_weight"}


def test_load_model_synthetic_fingerprints_differ_by_seed() -> None:
    assert (
        load_model("synthetic:0", config=TINY).fingerprint
        != load_model("synthetic:1", config=TINY).fingerprint
    )


@pytest.mark.parametrize("spec", ["synthetic:abc", "synthetic:-1", "synthetic:", "synthetic:1.5"])
def test_load_model_synthetic_rejects_bad_seed(spec: str) -> None:
    with pytest.raises(CheckpointError, match="seed"):
        load_model(spec, config=TINY)


# --- round trip and md5 ---------------------------------------------------------------------


def test_load_model_round_trip_is_exact(model: MineCLIP, tmp_path: Path) -> None:
    path = tmp_path / "tiny.pth"
    save_official_checkpoint(model, path)
    loaded = load_unknown(path)
    assert_same_parameters(loaded.model, model)
    assert loaded.kind == "unverified"
    assert not loaded.synthetic
    assert loaded.fingerprint == f"md5:{md5_of(path)}"
    assert loaded.source == str(path)
    assert not loaded.model.training
    assert all(p.dtype == torch.float32 for p in loaded.model.parameters())


def test_load_model_unknown_md5_refused_without_flag(model: MineCLIP, tmp_path: Path) -> None:
    path = tmp_path / "tiny.pth"
    save_official_checkpoint(model, path)
    with pytest.raises(CheckpointError) as info:
        load_model(path, config=TINY)
    digest = md5_of(path)
    assert "md5" in info.value.message
    assert digest in info.value.message
    assert "allow_unknown_weights" in info.value.message
    assert info.value.details["md5"] == digest


def test_load_model_expected_md5_gives_official(model: MineCLIP, tmp_path: Path) -> None:
    path = tmp_path / "tiny.pth"
    save_official_checkpoint(model, path)
    loaded = load_model(path, config=TINY, expected_md5=md5_of(path))
    assert loaded.kind == "official"
    assert loaded.fingerprint == f"md5:{md5_of(path)}"
    assert_same_parameters(loaded.model, model)


def test_load_model_accepts_str_path(model: MineCLIP, tmp_path: Path) -> None:
    path = tmp_path / "tiny.pth"
    save_official_checkpoint(model, path)
    assert load_model(str(path), config=TINY, allow_unknown_weights=True).kind == "unverified"


def test_load_model_fingerprint_changes_with_weights(tmp_path: Path) -> None:
    paths = []
    for seed in (0, 1):
        paths.append(tmp_path / f"seed{seed}.pth")
        save_official_checkpoint(synthetic_model(TINY, seed), paths[-1])
    assert load_unknown(paths[0]).fingerprint != load_unknown(paths[1]).fingerprint


# --- formats --------------------------------------------------------------------------------


def test_load_model_accepts_wrapped_prefixed_state_dict(
    model: MineCLIP, state: dict[str, torch.Tensor], tmp_path: Path
) -> None:
    path = save({"state_dict": state}, tmp_path / "wrapped.pth")
    assert_same_parameters(load_unknown(path).model, model)


def test_load_model_accepts_bare_prefixed_state_dict(
    model: MineCLIP, state: dict[str, torch.Tensor], tmp_path: Path
) -> None:
    path = save(state, tmp_path / "bare.pth")
    assert_same_parameters(load_unknown(path).model, model)


def test_load_model_accepts_bare_unprefixed_state_dict(
    model: MineCLIP, state: dict[str, torch.Tensor], tmp_path: Path
) -> None:
    path = save(unprefixed(state), tmp_path / "bare-unprefixed.pth")
    assert_same_parameters(load_unknown(path).model, model)


def test_load_model_accepts_wrapped_unprefixed_state_dict(
    model: MineCLIP, state: dict[str, torch.Tensor], tmp_path: Path
) -> None:
    path = save({"state_dict": unprefixed(state)}, tmp_path / "wrapped-unprefixed.pth")
    assert_same_parameters(load_unknown(path).model, model)


def test_load_model_accepts_half_precision_weights(
    state: dict[str, torch.Tensor], tmp_path: Path
) -> None:
    half = {key: value.half() for key, value in state.items()}
    loaded = load_unknown(save(half, tmp_path / "half.pth")).model
    assert all(p.dtype == torch.float32 for p in loaded.parameters())
    key = PREFIX + "clip_model.vision_model.conv1.weight"
    assert torch.equal(loaded.vision.conv1.weight, half[key].float())


def test_load_model_rejects_mixed_prefixes(state: dict[str, torch.Tensor], tmp_path: Path) -> None:
    mixed = dict(state)
    key = PREFIX + "clip_model.logit_scale"
    mixed["clip_model.logit_scale"] = mixed.pop(key)
    error = checkpoint_error(save({"state_dict": mixed}, tmp_path / "mixed.pth"))
    assert "mixes prefixed and unprefixed" in error.message


def test_load_model_rejects_non_dict_state(tmp_path: Path) -> None:
    error = checkpoint_error(save([torch.zeros(1)], tmp_path / "list.pth"))
    assert "no state dict" in error.message
    error = checkpoint_error(save({"state_dict": [torch.zeros(1)]}, tmp_path / "inner.pth"))
    assert "no state dict" in error.message


# --- strictness -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "key",
    [
        "clip_model.vision_model.conv1.weight",
        "image_encoder.blocks.1.attn.in_proj_weight",
        "reward_head.clip_model.text_model.ln_final.bias",
        "reward_head.clip_model.logit_scale",
        "temporal_encoder.attn.model.attn_layers.layers.3.1.net.3.bias",
        "reward_head.video_residual_weight",
    ],
)
def test_load_model_missing_key_is_named(
    state: dict[str, torch.Tensor], tmp_path: Path, key: str
) -> None:
    broken = dict(state)
    del broken[PREFIX + key]
    error = checkpoint_error(save({"state_dict": broken}, tmp_path / "missing.pth"))
    assert error.details["key"] == key
    assert "missing" in error.message
    assert repr(key) in error.message


def test_load_model_unexpected_key_is_named(state: dict[str, torch.Tensor], tmp_path: Path) -> None:
    extra = dict(state)
    extra[PREFIX + "clip_model.vision_model.extra_head.weight"] = torch.zeros(2)
    error = checkpoint_error(save({"state_dict": extra}, tmp_path / "extra.pth"))
    assert error.details["key"] == "clip_model.vision_model.extra_head.weight"
    assert error.details["count"] == 1
    assert "unexpected" in error.message


def test_load_model_wrong_shape_is_named_with_both_shapes(
    state: dict[str, torch.Tensor], tmp_path: Path
) -> None:
    key = "reward_head.clip_model.vision_model.projection"
    expected = list(state[PREFIX + key].shape)
    wrong = dict(state)
    wrong[PREFIX + key] = torch.zeros(expected[0], expected[1] + 1)
    error = checkpoint_error(save({"state_dict": wrong}, tmp_path / "shape.pth"))
    assert error.details == {"key": key, "shape": [32, 33], "expected": [32, 32]}
    assert "[32, 33]" in error.message
    assert "[32, 32]" in error.message


def test_load_model_scalar_shape_mismatch_is_named(
    state: dict[str, torch.Tensor], tmp_path: Path
) -> None:
    wrong = dict(state)
    wrong[PREFIX + "clip_model.logit_scale"] = torch.zeros(1)
    error = checkpoint_error(save(wrong, tmp_path / "scalar.pth"))
    assert error.details["key"] == "clip_model.logit_scale"
    assert error.details["shape"] == [1]
    assert error.details["expected"] == []


@pytest.mark.parametrize("value", [1.5, "a string", None, [1.0, 2.0]])
def test_load_model_non_tensor_value_is_rejected(
    state: dict[str, torch.Tensor], tmp_path: Path, value: object
) -> None:
    key = "clip_model.text_model.pos_embed"
    broken = dict(state)
    broken[PREFIX + key] = value
    error = checkpoint_error(save({"state_dict": broken}, tmp_path / "value.pth"))
    assert error.details["key"] == key
    assert "not a tensor" in error.message


def test_load_model_failed_load_leaves_no_partial_model(
    state: dict[str, torch.Tensor], tmp_path: Path
) -> None:
    """Validation runs before any copy: a broken file raises, it never yields a half-loaded net."""
    from reward_service.models.checkpoint import load_state_dict_strict

    broken = dict(state)
    del broken[PREFIX + "reward_head.video_adapter.3.bias"]  # the last key in state_dict order
    with pytest.raises(CheckpointError):
        load_unknown(save(broken, tmp_path / "late.pth"))
    target = synthetic_model(TINY, seed=4)  # every weight differs from ``state`` (seed 3)
    before = {name: param.clone() for name, param in target.named_parameters()}
    with pytest.raises(CheckpointError, match="video_adapter"):
        load_state_dict_strict(target, broken)
    for name, param in target.named_parameters():
        assert torch.equal(param, before[name]), f"{name} was copied before validation failed"


# --- aliases --------------------------------------------------------------------------------


def test_official_names_alias_counts(model: MineCLIP) -> None:
    for name, _ in model.named_parameters():
        names = official_names(name)
        group = name.partition(".")[0]
        expected = {"vision": 3, "text": 2, "logit_scale": 2}.get(group, 1)
        assert len(names.aliases) == expected, name
        assert len(set(names.aliases)) == expected, name
        assert names.canonical in names.aliases
        assert names.aliases[-1] == names.canonical  # copied last by nn.Module.load_state_dict


def test_official_state_dict_holds_every_vision_and_text_alias(model: MineCLIP) -> None:
    state = official_state_dict(model)
    for local, _ in model.vision.named_parameters():
        for head in ("image_encoder", "reward_head.clip_model.vision_model"):
            assert f"{PREFIX}{head}.{local}" in state
        assert f"{PREFIX}clip_model.vision_model.{local}" in state
    for local, _ in model.text.named_parameters():
        for head in ("reward_head.clip_model.text_model", "clip_model.text_model"):
            assert f"{PREFIX}{head}.{local}" in state
    assert {PREFIX + "clip_model.logit_scale", PREFIX + "reward_head.clip_model.logit_scale"} <= (
        state.keys()
    )
    assert all(key.startswith(PREFIX) for key in state)


def test_official_state_dict_key_count_structure(model: MineCLIP) -> None:
    counts = Counter(name.partition(".")[0] for name, _ in model.named_parameters())
    assert set(counts) == {"vision", "text", "temporal", "reward_head", "logit_scale"}
    assert counts["logit_scale"] == 1
    keys = official_state_dict(model).keys()
    expected = (
        3 * counts["vision"]
        + 2 * counts["text"]
        + 2  # logit scale
        + counts["temporal"]
        + counts["reward_head"]
    )
    assert len(keys) == expected
    # TINY: 2 vision and 2 text blocks (12 params each) + 8 vision / 5 text top-level params,
    # 2 temporal blocks × 12 + 3, reward head 5.
    assert (counts["vision"], counts["text"], counts["temporal"], counts["reward_head"]) == (
        2 * 12 + 8,
        2 * 12 + 5,
        2 * 12 + 3,
        5,
    )


def test_official_state_dict_aliases_share_one_tensor(model: MineCLIP) -> None:
    state = official_state_dict(model)
    for name, param in model.named_parameters():
        for alias in official_names(name).aliases:
            assert state[PREFIX + alias].data_ptr() == param.data_ptr(), alias


@pytest.mark.parametrize(
    ("stale", "param"),
    [
        ("image_encoder.conv1.weight", "vision.conv1.weight"),
        (
            "reward_head.clip_model.vision_model.blocks.0.mlp.c_fc.bias",
            "vision.blocks.0.mlp.c_fc.bias",
        ),
        ("reward_head.clip_model.text_model.projection", "text.projection"),
        ("reward_head.clip_model.logit_scale", "logit_scale"),
    ],
)
def test_load_model_canonical_alias_wins(
    model: MineCLIP, state: dict[str, torch.Tensor], tmp_path: Path, stale: str, param: str
) -> None:
    diverged = dict(state)
    diverged[PREFIX + stale] = diverged[PREFIX + stale] + 1.0
    loaded = load_unknown(save({"state_dict": diverged}, tmp_path / "diverged.pth")).model
    canonical = official_names(param).canonical
    value = dict(loaded.named_parameters())[param]
    assert torch.equal(value, state[PREFIX + canonical])
    assert not torch.equal(value, diverged[PREFIX + stale])
    assert_same_parameters(loaded, model)


def test_load_model_canonical_alias_differs_from_others(
    state: dict[str, torch.Tensor], tmp_path: Path
) -> None:
    """Only the clip_model.* copy is read: changing it changes the loaded weight."""
    key = "clip_model.vision_model.ln_post.bias"
    changed = dict(state)
    changed[PREFIX + key] = torch.full_like(state[PREFIX + key], 0.5)
    loaded = load_unknown(save(changed, tmp_path / "canonical.pth")).model
    assert torch.equal(loaded.vision.ln_post.bias, torch.full_like(loaded.vision.ln_post.bias, 0.5))


# --- unreadable and untrusted files ---------------------------------------------------------


def test_load_model_refuses_to_unpickle_objects(
    state: dict[str, torch.Tensor], tmp_path: Path
) -> None:
    UNPICKLED.clear()
    path = save({"state_dict": state, "obj": Unpicklable()}, tmp_path / "pickled.pth")
    error = checkpoint_error(path)
    assert "refusing to unpickle" in error.message
    assert error.details["path"] == str(path)
    assert not UNPICKLED


def test_load_model_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.pth"
    error = checkpoint_error(path)
    assert "not found" in error.message
    assert error.details["path"] == str(path)


def test_load_model_directory_is_not_a_file(tmp_path: Path) -> None:
    message = checkpoint_error(tmp_path).message
    assert "is a directory" in message and str(tmp_path / "attn.pth") in message


def test_checkpoint_md5_is_remembered_per_version_of_the_file(tmp_path: Path) -> None:
    path = tmp_path / "weights.pth"
    path.write_bytes(b"first version " * 1000)
    time.sleep(0.3)  # settled (older than the file-time granularity): its md5 is remembered
    first = checkpoint_md5(path)
    assert first == md5_of(path)
    assert checkpoint_md5(path) == first
    # rewritten in place, same size: a new version, hashed again
    path.write_bytes(b"other version " * 1000)
    assert checkpoint_md5(path) == md5_of(path) != first
    # replaced by another file under the same name (what fetch and import do)
    other = tmp_path / "new.pth"
    other.write_bytes(b"first version " * 1000)
    os.replace(other, path)
    assert checkpoint_md5(path) == first


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("synthetic:x", "non-negative integer seed"),
        ("{tmp}/missing/attn.pth", "checkpoint file not found"),
        ("{tmp}", "is a directory"),
        ("{tmp}/unknown.pth", "--allow-unknown-weights"),
    ],
    ids=["seed", "missing", "directory", "unknown-md5"],
)
def test_check_checkpoint_refuses_in_one_line(tmp_path: Path, spec: str, expected: str) -> None:
    (tmp_path / "unknown.pth").write_bytes(b"not the official file")
    with pytest.raises(CheckpointError) as info:
        check_checkpoint(spec.format(tmp=tmp_path))
    assert expected in info.value.message
    assert "\n" not in info.value.message
    assert check_checkpoint("synthetic:3") is None
    unknown = tmp_path / "unknown.pth"
    assert check_checkpoint(unknown, allow_unknown_weights=True) == md5_of(unknown)


@pytest.mark.parametrize(
    "content",
    [b"", b"garbage bytes, not a checkpoint \x00\x01\x02" * 10, b"PK\x03\x04truncated zip"],
    ids=["empty", "garbage", "truncated-zip"],
)
def test_load_model_unreadable_file(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "bad.pth"
    path.write_bytes(content)
    checkpoint_error(path)


def test_load_model_truncated_checkpoint(model: MineCLIP, tmp_path: Path) -> None:
    path = tmp_path / "tiny.pth"
    save_official_checkpoint(model, path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    checkpoint_error(path)


def test_load_model_non_string_keys_rejected(tmp_path: Path) -> None:
    path = save({0: torch.zeros(1), 1: torch.ones(1)}, tmp_path / "int-keys.pth")
    error = checkpoint_error(path)
    assert "not a string" in error.message
    assert error.details["key"] == "0"


def test_load_model_trusted_garbage_file_raises_checkpoint_error(tmp_path: Path) -> None:
    """A file whose md5 is the expected one but which cannot be read is still a CheckpointError."""
    path = tmp_path / "garbage.pth"
    path.write_bytes(b"garbage bytes, not a checkpoint \x00\x01\x02" * 10)
    with pytest.raises(CheckpointError):
        load_model(path, config=TINY, expected_md5=md5_of(path))


@pytest.mark.slow  # a fuzz test: 600 loads of byte-flipped checkpoints
@pytest.mark.parametrize("legacy", [False, True], ids=["zip", "legacy"])
def test_load_model_corrupted_files_always_raise_checkpoint_error(
    tmp_path: Path, legacy: bool
) -> None:
    """Byte flips and truncations of a small checkpoint: any failure is a CheckpointError.

    torch.load on corrupt input raises UnpicklingError, RuntimeError, EOFError, but also
    UnicodeDecodeError, IndexError, KeyError, AssertionError, struct.error or ValueError.
    """
    buffer = io.BytesIO()
    torch.save(
        {"state_dict": {"model.a": torch.arange(6.0).view(2, 3), "model.b": torch.ones(4)}},
        buffer,
        _use_new_zipfile_serialization=not legacy,
    )
    original = buffer.getvalue()
    rng = random.Random(0)
    path = tmp_path / "corrupt.pth"
    escaped: list[str] = []
    for _ in range(150):
        data = bytearray(original)
        for _ in range(rng.randint(1, 4)):
            data[rng.randrange(len(data))] = rng.randrange(256)
        if rng.random() < 0.3:
            data = data[: rng.randrange(len(data))]
        path.write_bytes(bytes(data))
        for trusted in (False, True):
            md5 = md5_of(path) if trusted else "0" * 32
            try:
                load_model(path, config=TINY, allow_unknown_weights=True, expected_md5=md5)
            except CheckpointError:
                pass
            except Exception as exc:
                escaped.append(f"{type(exc).__name__}: {exc}"[:120])
    assert not escaped, escaped[:5]
