"""Settings: defaults, REWARD_SERVICE_* environment variables, validators, secrets."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch
from pydantic import SecretStr, ValidationError

from reward_service.config import LimitSettings, Settings
from reward_service.options import DEFAULT_CACHE_DIR, OFFICIAL_ATTN_FILENAME

SECRET = "sk-do-not-log-me-4242"


@pytest.fixture(autouse=True)
def clean_env(monkeypatch):
    """Settings read the environment: start every test without REWARD_SERVICE_* variables."""
    for name in list(os.environ):
        if name.startswith("REWARD_SERVICE_"):
            monkeypatch.delenv(name)


def test_settings_defaults():
    settings = Settings()
    assert settings.checkpoint is None
    assert settings.model_preset == "attn"
    assert settings.allow_unknown_weights is False
    assert (settings.device, settings.dtype) == ("cpu", "auto")
    assert settings.cache_dir == DEFAULT_CACHE_DIR.expanduser()
    assert not str(settings.cache_dir).startswith("~")
    assert (settings.host, settings.port, settings.uds) == ("127.0.0.1", 8000, None)
    assert settings.log_level == "info"
    assert settings.shutdown_grace_s == 30.0
    assert settings.torch_threads is None
    assert settings.batching.max_batch_frames == 32
    assert settings.batching.max_wait_ms == 20.0
    assert settings.batching.max_queue_frames == 512
    assert settings.batching.request_timeout_s == 60.0
    assert settings.limits.max_frames_per_request == 256
    assert settings.limits.max_body_bytes == 64 * 1024 * 1024
    assert settings.limits.max_image_pixels is None  # scaled to the backend: for_input
    assert settings.limits.max_request_pixels is None
    assert settings.limits.max_new_words_per_request == 16
    assert settings.limits.max_new_prompts_per_request == 64
    assert settings.limits.max_text_cache_bytes == 64 * 1024 * 1024
    assert settings.llm.base_url is None
    assert settings.llm.api_key is None
    assert settings.weights_path() == settings.cache_dir / "weights" / OFFICIAL_ATTN_FILENAME


def test_settings_env_top_level(monkeypatch, tmp_path):
    monkeypatch.setenv("REWARD_SERVICE_DTYPE", "bfloat16")
    monkeypatch.setenv("REWARD_SERVICE_PORT", "9123")
    monkeypatch.setenv("REWARD_SERVICE_ALLOW_UNKNOWN_WEIGHTS", "true")
    monkeypatch.setenv("REWARD_SERVICE_CACHE_DIR", str(tmp_path / "cache"))
    settings = Settings()
    assert settings.dtype == "bfloat16"
    assert settings.port == 9123
    assert settings.allow_unknown_weights is True
    assert settings.cache_dir == tmp_path / "cache"


def test_settings_env_nested_section(monkeypatch):
    monkeypatch.setenv("REWARD_SERVICE_BATCHING__MAX_WAIT_MS", "7.5")
    monkeypatch.setenv("REWARD_SERVICE_LIMITS__MAX_FRAMES_PER_REQUEST", "64")
    settings = Settings()
    assert settings.batching.max_wait_ms == 7.5
    assert settings.batching.max_batch_frames == 32  # the rest of the section keeps defaults
    assert settings.limits.max_frames_per_request == 64
    assert settings.limits.max_body_bytes == 64 * 1024 * 1024


def test_settings_env_cache_dir_tilde_expanded(monkeypatch):
    monkeypatch.setenv("REWARD_SERVICE_CACHE_DIR", "~/some-cache")
    assert Settings().cache_dir == Path("~/some-cache").expanduser()


def test_settings_kwargs_win_over_env(monkeypatch):
    monkeypatch.setenv("REWARD_SERVICE_DTYPE", "bfloat16")
    assert Settings(dtype="float32").dtype == "float32"


def test_settings_env_invalid_value_raises(monkeypatch):
    monkeypatch.setenv("REWARD_SERVICE_DTYPE", "float64")
    with pytest.raises(ValidationError, match="dtype"):
        Settings()


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_settings_cuda_without_cuda_raises():
    with pytest.raises(ValidationError, match="CUDA is not available"):
        Settings(device="cuda")


def test_settings_float16_on_cpu_raises():
    with pytest.raises(ValidationError, match="float16 needs device=cuda"):
        Settings(dtype="float16")


@pytest.mark.parametrize("dtype", ["auto", "float32", "bfloat16"])
def test_settings_cpu_dtypes_allowed(dtype):
    assert Settings(dtype=dtype).dtype == dtype


def test_settings_queue_smaller_than_batch_raises():
    with pytest.raises(ValidationError, match="max_queue_frames must be >= "):
        Settings(batching={"max_batch_frames": 64, "max_queue_frames": 32})


def test_settings_frames_per_request_over_queue_raises():
    with pytest.raises(ValidationError, match="max_frames_per_request must be <="):
        Settings(batching={"max_queue_frames": 100}, limits={"max_frames_per_request": 101})
    fits = Settings(batching={"max_queue_frames": 100}, limits={"max_frames_per_request": 100})
    assert fits.limits.max_frames_per_request == 100


@pytest.mark.parametrize("checkpoint", [None, "/models/attn.pth", "synthetic"])
def test_settings_tiny_preset_needs_synthetic_checkpoint(checkpoint):
    with pytest.raises(ValidationError, match="model_preset=tiny"):
        Settings(model_preset="tiny", checkpoint=checkpoint)


def test_settings_tiny_preset_with_synthetic_checkpoint():
    settings = Settings(model_preset="tiny", checkpoint="synthetic:3")
    assert (settings.model_preset, settings.checkpoint) == ("tiny", "synthetic:3")


@pytest.mark.parametrize(
    "extra",
    [
        {"bogus": 1},
        {"batching": {"max_wait": 5}},  # a typo in a section is refused too
        {"limits": {"max_frames": 4}},
        {"llm": {"key": "x"}},
    ],
    ids=["top", "batching", "limits", "llm"],
)
def test_settings_unknown_field_raises(extra):
    with pytest.raises(ValidationError, match="Extra inputs are not permitted"):
        Settings(**extra)


@pytest.mark.parametrize(
    "field",
    [
        {"port": 70000},
        {"batching": {"max_batch_frames": 0}},
        {"batching": {"max_wait_ms": -1}},
        {"batching": {"request_timeout_s": 0}},
        {"torch_threads": 0},
        {"log_level": "verbose"},
    ],
)
def test_settings_field_bounds(field):
    with pytest.raises(ValidationError):
        Settings(**field)


def test_settings_api_key_is_secret(monkeypatch):
    monkeypatch.setenv("REWARD_SERVICE_LLM__API_KEY", SECRET)
    settings = Settings()
    assert isinstance(settings.llm.api_key, SecretStr)
    assert settings.llm.api_key.get_secret_value() == SECRET
    for text in (repr(settings), str(settings), repr(settings.llm), settings.model_dump_json()):
        assert SECRET not in text
    assert SECRET not in str(settings.model_dump())


def test_settings_api_key_from_kwargs_is_secret():
    settings = Settings(llm={"base_url": "http://127.0.0.1:1/v1", "api_key": SECRET})
    assert SECRET not in repr(settings)
    assert settings.llm.api_key is not None
    assert settings.llm.api_key.get_secret_value() == SECRET


@pytest.mark.parametrize(
    ("input_size", "image", "all_frames"),
    [((160, 256), 64 * 160 * 256, 256 * 160 * 256), ((224, 224), 64 * 224 * 224, 256 * 224 * 224)],
    ids=["mineclip", "vit-b-16"],
)
def test_config_pixel_limits_scale_with_the_backend_input(input_size, image, all_frames):
    """Unset, the pixel bounds are 8× each side (64×) and 256× the backend's input pixels, not
    MineCLIP's 160×256 for every backend; a configured bound is kept as it is."""
    limits = LimitSettings().for_input(input_size)
    assert (limits.max_image_pixels, limits.max_request_pixels) == (image, all_frames)
    configured = LimitSettings(max_image_pixels=100, max_request_pixels=1000).for_input(input_size)
    assert (configured.max_image_pixels, configured.max_request_pixels) == (100, 1000)
    large = LimitSettings(max_image_pixels=10**9).for_input(input_size)
    assert large.max_request_pixels == 10**9  # never below the largest frame
