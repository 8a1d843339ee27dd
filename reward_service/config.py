"""Settings: every knob of the service, from ``REWARD_SERVICE_*`` environment variables or flags.

One :class:`Settings` object is built in the composition root (``app.py`` / ``cli.py``) and passed
down; nothing else reads the environment. Nested sections use ``__`` in variable names
(``REWARD_SERVICE_BATCHING__MAX_WAIT_MS=5``) and ``-`` in flags (``--batching-max-wait-ms 5``).
Validators refuse contradictions at start-up instead of failing on the first request.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from . import options as _options
from .backends.registry import BACKENDS, backend_kind, backend_pattern, backend_spellings
from .options import (
    DEFAULT_CACHE_DIR,
    DEFAULT_MAX_BATCH_FRAMES,
    DEFAULT_MAX_QUEUE_FRAMES,
    DEFAULT_MAX_WAIT_MS,
    IMAGE_PIXELS_PER_INPUT,
    MAX_EXTRA_WORDS,
    MAX_FRAMES_CEILING,
    MAX_NEGATIVE_PROMPTS,
    MAX_VOCABULARY_WORDS,
    OFFICIAL_ATTN_URL,
    REQUEST_PIXELS_PER_INPUT,
    default_weights_path,
)


class BatchingSettings(BaseModel):
    """Cross-request micro-batching: how many frames one model call takes and how long to wait."""

    model_config = ConfigDict(extra="forbid")

    max_batch_frames: int = Field(
        DEFAULT_MAX_BATCH_FRAMES,
        ge=1,
        le=1024,
        description="frames per model batch, at most the backend's own maximum (a larger "
        "value is reported at startup)",
    )
    max_wait_ms: float = Field(  # why 20 ms: options.DEFAULT_MAX_WAIT_MS
        DEFAULT_MAX_WAIT_MS,
        ge=0.0,
        le=1000.0,
        description="how long a batch waits for the rest of the expected concurrent requests",
    )
    max_queue_frames: int = Field(
        DEFAULT_MAX_QUEUE_FRAMES,
        ge=1,
        description="frames waiting for the model before new requests get 503",
    )
    request_timeout_s: float = Field(
        60.0, gt=0.0, description="deadline of a request in the queue; past it the answer is 503"
    )


class LimitSettings(BaseModel):
    """Per-request bounds, so no request can exhaust memory or time."""

    model_config = ConfigDict(extra="forbid")

    max_body_bytes: int = Field(64 * 1024 * 1024, ge=1024, description="largest request body")
    max_frames_per_request: int = Field(
        256, ge=1, le=MAX_FRAMES_CEILING, description="frames in one request"
    )
    max_image_pixels: int | None = Field(
        None,
        ge=1,
        description="largest frame (H×W), checked from its header before decoding; unset = "
        f"{IMAGE_PIXELS_PER_INPUT}× the backend's input size (input_size of /v1/model)",
    )
    max_request_pixels: int | None = Field(
        None,
        ge=1,
        description="decoded pixels of all of one request's frames together, checked from "
        f"their headers before decoding; unset = {REQUEST_PIXELS_PER_INPUT}× the backend's "
        "input size (and at least max_image_pixels)",
    )
    max_jpeg_scans: int = Field(
        _options.MAX_JPEG_SCANS,
        ge=1,
        description="scans one JPEG frame may hold, counted from its markers before decoding "
        "(each costs a pass over the image; progressive JPEGs have about ten)",
    )
    max_new_words_per_request: int = Field(
        16,
        ge=0,
        le=MAX_VOCABULARY_WORDS + MAX_EXTRA_WORDS + MAX_FRAMES_CEILING,
        description="vocabulary words, extra words and targets one request may add to the text "
        "cache (each costs a prompt ensemble on the model thread)",
    )
    max_new_prompts_per_request: int = Field(
        64,
        ge=0,
        le=MAX_NEGATIVE_PROMPTS + 1,
        description="video-reward prompts one request may add to the text cache",
    )
    max_new_texts_per_minute: int = Field(
        120,
        ge=1,
        description="new words and prompts one client (its API key; everyone together without "
        "auth) may add to the text cache per minute, across requests; past it: 429 + "
        "Retry-After",
    )
    max_text_cache_bytes: int = Field(
        64 * 1024 * 1024,
        ge=4096,
        description="disk size of each text-feature cache (words, prompts); the least recently "
        "used files go first",
    )

    @model_validator(mode="after")
    def _check_pixels(self) -> LimitSettings:
        image, request = self.max_image_pixels, self.max_request_pixels
        if image is not None and request is not None and request < image:
            raise ValueError("limits.max_request_pixels must be >= limits.max_image_pixels")
        return self

    def for_input(self, input_size: tuple[int, int]) -> RequestLimits:
        """The bounds a service on a backend of ``input_size`` (H, W) enforces: the pixel
        bounds unset here scale with the backend's input (a frame is resized to it right after
        decoding, so the bound is about decoding cost relative to what the model sees)."""
        pixels = input_size[0] * input_size[1]
        image = self.max_image_pixels or IMAGE_PIXELS_PER_INPUT * pixels
        request = self.max_request_pixels or max(REQUEST_PIXELS_PER_INPUT * pixels, image)
        return RequestLimits(
            max_body_bytes=self.max_body_bytes,
            max_frames_per_request=self.max_frames_per_request,
            max_image_pixels=image,
            max_request_pixels=request,
            max_new_words_per_request=self.max_new_words_per_request,
            max_new_prompts_per_request=self.max_new_prompts_per_request,
            max_jpeg_scans=self.max_jpeg_scans,
        )


@dataclass(frozen=True)
class RequestLimits:
    """The per-request bounds a running service enforces and ``/v1/model`` advertises
    (:meth:`LimitSettings.for_input`: the settings with the pixel bounds resolved)."""

    max_body_bytes: int
    max_frames_per_request: int
    max_image_pixels: int
    max_request_pixels: int
    max_new_words_per_request: int
    max_new_prompts_per_request: int
    max_jpeg_scans: int  # enforced, not advertised: a client cannot split a JPEG's scans


class ConnectionSettings(BaseModel):
    """Bounds on what slow or idle clients can hold: sockets, time and buffered body bytes.

    uvicorn alone closes only idle keep-alive connections: a connection that never finishes its
    headers, or trickles its body, is held for ever, and enough of them exhaust the file
    descriptors. These bounds make every such client cost a bounded slot for a bounded time.
    """

    model_config = ConfigDict(extra="forbid")

    max_connections: int = Field(
        1024,
        ge=1,
        description="open connections; more are answered 503 and closed at once (the cap is "
        "also kept below the process's file-descriptor limit)",
    )
    header_timeout_s: float = Field(
        10.0,
        gt=0.0,
        description="time a connection has to send complete request headers (from connecting "
        "or from the previous response); past it: 408 and close",
    )
    body_timeout_s: float = Field(
        60.0,
        gt=0.0,
        description="time a request has to send its whole body once the headers are in; past "
        "it: 408 and close",
    )
    send_timeout_s: float = Field(
        30.0,
        gt=0.0,
        description="time a client may read nothing of its answer while the server waits to "
        "send more; past it the connection and the buffered answer are dropped",
    )
    keep_alive_timeout_s: float = Field(
        5.0, gt=0.0, description="idle keep-alive connections are closed after this long"
    )
    max_buffered_body_bytes: int = Field(
        256 * 1024 * 1024,
        ge=1024,
        description="request-body bytes held at once across all in-flight requests; a body "
        "that would pass it is answered 503 overloaded",
    )


class LLMSettings(BaseModel):
    """Optional OpenAI-compatible endpoint for target resolution (rules are the fallback)."""

    model_config = ConfigDict(extra="forbid")

    base_url: str | None = Field(None, description="e.g. http://127.0.0.1:8001/v1; unset = off")
    model: str = Field("gpt-4o-mini", description="chat model name")
    api_key: SecretStr | None = Field(None, description="sent as a bearer token, never logged")
    timeout_s: float = Field(
        10.0, gt=0.0, description="deadline of one call, and of a request's wait for the LLM"
    )
    max_concurrent_calls: int = Field(
        4, ge=1, le=64, description="LLM calls in flight at once (their own threads)"
    )
    circuit_failures: int = Field(
        3, ge=1, description="consecutive LLM failures that open the circuit (rules answer)"
    )
    circuit_open_s: float = Field(
        30.0, ge=0.0, description="how long an open circuit sends every instruction to the rules"
    )


class AuthSettings(BaseModel):
    """Optional API keys; with none configured the service is open (bind it to localhost)."""

    model_config = ConfigDict(extra="forbid")

    api_keys: Annotated[list[SecretStr], NoDecode] = Field(
        default_factory=list, description="accepted keys (comma-separated in the environment)"
    )
    api_keys_file: Path | None = Field(None, description="file with one key per line")
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="origins allowed by CORS; empty = CORS off"
    )

    @field_validator("api_keys", "cors_origins", mode="before")
    @classmethod
    def _split_commas(cls, value: object) -> object:
        if isinstance(value, str):
            return [part.strip() for part in value.split(",") if part.strip()]
        return value

    def keys(self) -> list[str]:
        """Every configured key (settings + file), as plain strings, for the auth layer only."""
        keys = [key.get_secret_value() for key in self.api_keys]
        if self.api_keys_file is not None:
            lines = self.api_keys_file.expanduser().read_text("utf-8").splitlines()
            keys += [line.strip() for line in lines if line.strip() and not line.startswith("#")]
        return keys


class Settings(BaseSettings):
    """The whole service configuration (``reward-service serve --help`` lists the flags)."""

    model_config = SettingsConfigDict(
        env_prefix="REWARD_SERVICE_", env_nested_delimiter="__", extra="forbid"
    )

    checkpoint: str | None = Field(
        None,
        description="the weights, per backend: "
        + "; ".join(f"{kind.name} takes {kind.checkpoints}" for kind in BACKENDS),
    )
    model_preset: Literal["attn", "tiny"] = Field(
        "attn",
        description="architecture: attn = MineCLIP (the real one); tiny = a small test twin "
        "(synthetic weights only)",
    )
    allow_unknown_weights: bool = Field(False, description="load a checkpoint of unknown md5")
    backend: str = Field(
        BACKENDS[0].name,
        pattern=backend_pattern(),
        description=f"vision-language model: {backend_spellings()} (e.g. openclip:ViT-B-16; "
        "the openclip extra)",
    )
    input_size: str | None = Field(
        None,
        pattern=r"^[0-9]+x[0-9]+$",
        description="HxW the model sees frames at, for "
        + ", ".join(kind.name for kind in BACKENDS if kind.takes_input_size)
        + " backends (multiples of its patch size; the map grid follows, 240x320 -> 15x20); "
        "unset = the model's native size",
    )
    vocabulary_file: Path | None = Field(
        None,
        description="default vocabulary, one word per line, for any backend (requests can still "
        "replace or extend it); unset = the backend's own ("
        + "; ".join(f"{kind.name}: {kind.vocabulary}" for kind in BACKENDS)
        + ")",
    )
    weights_urls: Annotated[list[str], NoDecode] = Field(
        default_factory=lambda: [OFFICIAL_ATTN_URL],
        min_length=1,
        description="where `reward-service weights fetch` gets attn.pth, tried in order until "
        "one gives the official md5 (comma-separated in the environment)",
    )
    device: _options.DeviceName = Field("cpu", description="where the model runs")
    dtype: _options.DtypeName = Field(
        "auto",
        description="image-encoder precision: auto = bfloat16 where the hardware is fast at it "
        "(AMX/AVX512-BF16 CPUs, CUDA), else float32; float32 reproduces the reference exactly; "
        "int8 (CPU, MineCLIP, the int8 extra) is opt-in (docs/performance.md: Int8)",
    )
    batch_invariant: bool = Field(
        False,
        description="encode each frame in its own model call, so its result is bit-identical "
        "whatever shares its batch (bf16 included), at a throughput cost (README: Precision)",
    )
    cache_dir: Path = Field(DEFAULT_CACHE_DIR, description="weights and text-feature cache")
    host: str = Field("127.0.0.1", description="address to listen on")
    port: int = Field(8000, ge=0, le=65535, description="TCP port")
    uds: Path | None = Field(None, description="listen on this Unix socket instead of TCP")
    log_level: Literal["debug", "info", "warning", "error"] = Field("info")
    shutdown_grace_s: float = Field(
        30.0, ge=0.0, description="on SIGTERM, how long in-flight requests may take to finish"
    )
    torch_threads: int | None = Field(None, ge=1, description="intra-op threads; unset = torch")
    omp_wait_policy: Literal["short-spin", "passive", "libgomp"] = Field(
        "short-spin",
        description="how long torch's OpenMP workers spin between ops: short-spin "
        "(GOMP_SPINCOUNT=10000), passive (sleep at once) or libgomp's own (spinning workers "
        "take the cores an RL loop shares); OMP_WAIT_POLICY or GOMP_SPINCOUNT in the "
        "environment win (docs/performance.md)",
    )
    decode_threads: int = Field(
        2, ge=1, le=64, description="threads decoding PNG/JPEG frames (their own pool)"
    )
    batching: BatchingSettings = Field(default_factory=BatchingSettings)
    limits: LimitSettings = Field(default_factory=LimitSettings)
    llm: LLMSettings = Field(default_factory=LLMSettings)
    auth: AuthSettings = Field(default_factory=AuthSettings)
    connections: ConnectionSettings = Field(default_factory=ConnectionSettings)

    @field_validator("cache_dir")
    @classmethod
    def _expand_cache_dir(cls, value: Path) -> Path:
        return value.expanduser()

    @field_validator("weights_urls", mode="before")
    @classmethod
    def _split_url_commas(cls, value: object) -> object:
        if isinstance(value, str):
            return [part.strip() for part in value.split(",") if part.strip()]
        return value

    @model_validator(mode="after")
    def _check_consistency(self) -> Settings:
        if self.device == "cuda" and not _cuda_available():
            raise ValueError("device=cuda but CUDA is not available on this machine")
        if self.dtype == "float16" and self.device != "cuda":
            raise ValueError("dtype=float16 needs device=cuda; use bfloat16 on CPU")
        if self.dtype == "int8" and (self.device != "cpu" or self.backend != "mineclip"):
            raise ValueError("dtype=int8 needs device=cpu and the mineclip backend")
        if self.model_preset == "tiny" and not (self.checkpoint or "").startswith("synthetic:"):
            raise ValueError("model_preset=tiny only works with checkpoint=synthetic:<seed>")
        kind = backend_kind(self.backend)  # the pattern above admits only the registry's
        if not kind.takes_model_preset and self.model_preset != "attn":
            raise ValueError(f"the {kind.name} backend takes no model_preset")
        if kind.needs_checkpoint and not self.checkpoint:
            raise ValueError(f"the {kind.name} backend needs a checkpoint: {kind.checkpoints}")
        if self.input_size is not None and not kind.takes_input_size:
            takers = ", ".join(k.name for k in BACKENDS if k.takes_input_size)
            raise ValueError(
                f"input_size applies to {takers} backends (the {kind.name} backend sees its "
                "model's own input size)"
            )
        if self.vocabulary_file is not None and not self.vocabulary_file.expanduser().is_file():
            raise ValueError(f"vocabulary_file {self.vocabulary_file} does not exist")
        if self.batching.max_queue_frames < self.batching.max_batch_frames:
            raise ValueError("batching.max_queue_frames must be >= batching.max_batch_frames")
        if (
            self.auth.api_keys_file is not None
            and not self.auth.api_keys_file.expanduser().is_file()
        ):
            raise ValueError(f"auth.api_keys_file {self.auth.api_keys_file} does not exist")
        if self.limits.max_frames_per_request > self.batching.max_queue_frames:
            raise ValueError("limits.max_frames_per_request must be <= batching.max_queue_frames")
        return self

    def weights_path(self) -> Path:
        """Where ``weights fetch`` puts the official checkpoint and ``serve`` looks for it."""
        return default_weights_path(self.cache_dir)


def _cuda_available() -> bool:
    """Imports torch only when CUDA is asked for: reading settings (``--help``, the weights
    commands) must not pay for torch."""
    import torch

    return bool(torch.cuda.is_available())
