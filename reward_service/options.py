"""The reward's domain facts, each defined once: option names and defaults, kernels, word limits,
weights kinds, precisions, and how a word or target is spelled.

Everything that lists one of these facts (the wire schemas, the CLI, the engine, the client's
contract test) derives it from here, so adding a kernel or changing a limit is a one-line edit.
This module imports neither torch nor numpy: ``config.py`` and the API schemas read it without
paying for the model stack. Facts of one model (its input size, patch grid, embedding width,
prompt templates) are not here: they belong to its backend (:mod:`reward_service.backends`).
"""

from __future__ import annotations

import unicodedata
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Literal, get_args

from .errors import InvalidInputError, UnknownOptionError

# ------------------------------------------------------------------------------ kernels

KernelName = Literal["gaussian", "gaussian_thin", "linear", "none"]
"""Focal kernels (:func:`reward_service.rewards.focal.focal_kernel` defines each)."""
KERNELS: tuple[str, ...] = get_args(KernelName)
DEFAULT_KERNEL: KernelName = "gaussian"

# ------------------------------------------------------------------------------ weights

WeightsKind = Literal["official", "unverified", "synthetic"]
"""What is known about loaded weights: ``official`` (the paper's file, by digest),
``unverified`` (the user allowed an unknown file), ``synthetic`` (generated, untrained: its
rewards are meaningless)."""
WEIGHTS_KINDS: tuple[str, ...] = get_args(WeightsKind)

# ------------------------------------------------------------------------------ targets

Domain = Literal["minecraft", "general"]
"""Which rules resolve instructions to targets: Minecraft knowledge or domain-independent ones
(each backend kind names its own in :data:`reward_service.backends.registry.BACKENDS`)."""

# ----------------------------------------------------------------------- caches, weights

DEFAULT_CACHE_DIR = Path("~/.cache/reward-service")
"""Where the official weights (``weights/``) and the text-feature caches (``text/``) live."""

# Google Drive's direct-download form of the link in the MineCLIP README (MineDojo/MineCLIP).
# Drive links are not stable for scripted downloads (quota pages, virus-scan interstitials), so
# this is only a default: pass ``url=`` (e.g. a mirror or an internal artifact store) to override.
OFFICIAL_ATTN_URL = (
    "https://drive.google.com/uc?export=download&id=1uaZM1ZLBz2dZWcn85rZmjP7LV6Sg5PZW"
)
OFFICIAL_ATTN_FILENAME = "attn.pth"


def default_weights_path(cache_dir: Path) -> Path:
    """Return where the official checkpoint lives inside ``cache_dir``.

    One fixed layout lets the CLI, the server and the docs agree on where to look
    without each carrying its own path logic (here, not in the downloader, so that the
    settings know it without loading an HTTP client).
    """
    return Path(cache_dir) / "weights" / OFFICIAL_ATTN_FILENAME


# ------------------------------------------------------------------------ precision, device

DtypeName = Literal["auto", "float32", "bfloat16", "float16", "int8"]
"""Image-encoder precision; ``auto`` = the fastest one within the documented fidelity bound on
the device (:func:`reward_service.backends.hardware.auto_dtype`). ``int8`` (CPU, MineCLIP,
opt-in: the ``int8`` extra) quantizes the image towers' matrix products
(:mod:`reward_service.models.int8`)."""
DTYPE_NAMES: tuple[str, ...] = get_args(DtypeName)
DeviceName = Literal["cpu", "cuda"]
DEVICE_NAMES: tuple[str, ...] = get_args(DeviceName)


def check_precision(device_type: str, dtype: str) -> None:
    """Refuse a device/precision pair that cannot run, whatever the machine (no torch needed;
    :func:`reward_service.backends.hardware.check_device` checks what this machine has).

    Raises:
        UnknownOptionError: an unknown dtype or device type.
        InvalidInputError: float16 off CUDA (CPUs have no fast float16 matmuls; use bfloat16),
            int8 off the CPU (its kernels are CPU ones).
    """
    if dtype not in DTYPE_NAMES:
        raise UnknownOptionError(
            f"unknown dtype {dtype!r}; expected one of {', '.join(DTYPE_NAMES)}",
            details={"option": "dtype", "value": dtype, "allowed": list(DTYPE_NAMES)},
        )
    if device_type not in DEVICE_NAMES:
        raise UnknownOptionError(
            f"unknown device {device_type!r}; expected one of {', '.join(DEVICE_NAMES)}",
            details={"option": "device", "value": device_type, "allowed": list(DEVICE_NAMES)},
        )
    if dtype == "float16" and device_type != "cuda":
        raise InvalidInputError("float16 is only supported on CUDA; use bfloat16 on CPU")
    if dtype == "int8" and device_type != "cpu":
        raise InvalidInputError("int8 is only supported on CPU; use bfloat16 or float16 on CUDA")


# -------------------------------------------------------------------------------- words

MAX_WORD_CHARS = 64
"""Longest vocabulary word or target, after normalisation (:func:`normalize_word`)."""
MAX_VOCABULARY_WORDS = 512
"""Most words one frame's target competes against (base vocabulary + extra words + target)."""
MAX_EXTRA_WORDS = 64
"""Most ``extra_words`` one request may append to the vocabulary."""
MAX_TOP_WORDS = 10
"""Most competing words per patch a request may ask for (``top_words``): enough to see what
the target loses to, while the answer stays a few times the size of the map itself."""


def normalize_word(word: object, *, field: str = "word") -> str:
    """The one spelling of a vocabulary word or target: lowercase, ``_`` as a space, single
    spaces (``"Zombie_Pigman"`` → ``"zombie pigman"``).

    Why spaces: the vocabulary files, the prompt templates ("a photo of a {}") and the target
    resolver all spell multi-word objects with spaces (MineDojo's ids use underscores), and a
    target must be spelled exactly as its vocabulary word to be found in the softmax.

    Raises:
        InvalidInputError: not a string, empty, or longer than :data:`MAX_WORD_CHARS`.

    Example:
        >>> normalize_word("  Zombie_Pigman ")
        'zombie pigman'
    """
    if not isinstance(word, str):
        raise InvalidInputError(f"{field} must be a string, got {type(word).__name__}")
    word = unicodedata.normalize("NFKC", word)  # "ｃｏｗ" and "cow" are one word
    _refuse_invisible(word, field)
    cleaned = " ".join(word.replace("_", " ").lower().split())
    if not cleaned:
        raise InvalidInputError(f"{field} is empty")
    if len(cleaned) > MAX_WORD_CHARS:
        raise InvalidInputError(
            f"{field} is {len(cleaned)} characters long; at most {MAX_WORD_CHARS} are allowed"
        )
    _refuse_mixed_scripts(cleaned, field)
    return cleaned


# ---------------------------------------------------------------------- request bounds

MAX_INSTRUCTION_CHARS = 1000
"""Longest instruction or video-reward prompt: they are one sentence, and a bound keeps the
rules, the LLM and the tokenizer cheap."""

# Ceilings of the list limits: the wire schemas' ``max_length`` (so no configuration parses an
# unbounded list, and msgpack refuses longer arrays from their headers); the configured limits
# below them are checked once the bounded lists are parsed.
MAX_FRAMES_CEILING = 4096
"""Most frames (or instructions, targets) one request can list, whatever the settings."""
MAX_NEGATIVE_PROMPTS = 255
"""Most negative prompts one video-reward request may give."""
MAX_VIDEO_WINDOWS = 256
"""Most windows of embeddings one video-reward request may hold."""
MAX_WINDOW_FRAMES = 64
"""Longest window any backend's video reward can be sent; the model's own bound (its
``max_video_frames``) is the engine's check."""
MAX_EMBED_DIM = 2048
"""Widest embedding a video-reward window may carry (the backend's ``embed_dim`` is checked
by the engine)."""

IMAGE_PIXELS_PER_INPUT = 64
"""Default largest frame, in backend inputs: a frame is resized to the backend's input size
right after decoding, so a larger one only costs decoding time; 8× each side (64× the pixels)
fits common screen captures."""
REQUEST_PIXELS_PER_INPUT = 256
"""Default decoded pixels of one request's frames together, in backend inputs."""

RETRY_AFTER_S = 1.0
"""What ``Retry-After`` tells a caller refused as overloaded or not ready."""

HEAP_MAX_FREE_BYTES = 64 * 1024 * 1024
"""Free bytes the C allocator's heaps may keep resident before they are trimmed
(:mod:`reward_service.server.allocator`): without a bound they keep the high-water mark of
every burst of large requests or answers."""
HEAP_CHECK_S = 10.0
"""How often the heaps' free bytes are read."""

JSON_OFF_LOOP_VALUES = 20_000
"""Numbers in a JSON answer (maps, embeddings, top words) from which it is built on a decoding
thread instead of the event loop: a 256-frame answer with top words (10 MB) takes the loop
for over half a second to build, and ``/healthz`` and every other request wait behind it. Below
it the thread hop costs more than the building."""

# ---------------------------------------------------------------------------- batching

DEFAULT_MAX_BATCH_FRAMES = 32
"""Frames per model call."""
DEFAULT_MAX_WAIT_MS = 20.0
"""How long a batch waits for the rest of the expected concurrent requests. Only paid when more
concurrent callers are expected than are queued (a lone caller never waits); long enough for
single-frame clients answered together to come back into one batch (bench's concurrent-clients
rows measure it; too short a wait splits them in half batches)."""
DEFAULT_MAX_QUEUE_FRAMES = 512
"""Frames waiting for the model before new requests are refused as overloaded."""


def _refuse_invisible(word: str, field: str) -> None:
    """Control and format characters (zero-width spaces and joiners, direction marks, soft
    hyphens) do not change what a word looks like, only which cache entry it is: each such
    spelling would cost a new text encoding. Tabs and newlines count as spaces."""
    for char in word:
        if unicodedata.category(char) in ("Cc", "Cf") and char not in "\t\n\r":
            raise InvalidInputError(
                f"{field} holds the invisible character U+{ord(char):04X}; words are plain text",
                details={"field": field, "character": f"U+{ord(char):04X}"},
            )


# Scripts written together in one word: Japanese mixes kana and kanji, Korean hangul and hanja.
_SCRIPT_FAMILIES = {"HIRAGANA": "CJK", "KATAKANA": "CJK", "HANGUL": "CJK", "IDEOGRAPHIC": "CJK"}


def _script(char: str) -> str:
    """A letter's script, from the first word of its Unicode name ("LATIN SMALL LETTER C")."""
    first = unicodedata.name(char, "?").split(" ")[0]
    return _SCRIPT_FAMILIES.get(first, first)


def _refuse_mixed_scripts(word: str, field: str) -> None:
    """A word whose letters come from more than one script ("сow" with a Cyrillic "с") looks
    like another word but is a new one to encode (and never matches the vocabulary's)."""
    scripts = {_script(char) for char in word if char.isalpha()}
    if len(scripts) > 1:
        raise InvalidInputError(
            f"{field} mixes letters of several scripts ({', '.join(sorted(scripts))}): "
            "a look-alike of another word",
            details={"field": field, "scripts": sorted(scripts)},
        )


# ------------------------------------------------------------------------------- frames

MAX_JPEG_SCANS = 100
"""Scans a JPEG may hold (the default of ``limits.max_jpeg_scans``): a baseline JPEG has one, a
progressive one about ten; each costs a pass over every block of the image, so thousands of
repeated scans in a few hundred KB cost seconds of CPU to decode at a size the pixel limits
allow."""


# ------------------------------------------------------------------------------ options


def check_top_words(count: object) -> int:
    """``count`` if it is a whole number in [0, :data:`MAX_TOP_WORDS`] (0 = none), else
    :class:`InvalidInputError` naming the bound.

    ``top_words`` is an output option (like returning maps), not a scoring one: it never
    changes a reward, so it is not a :class:`RewardOptions` field.
    """
    if isinstance(count, bool) or not isinstance(count, int) or not 0 <= count <= MAX_TOP_WORDS:
        raise InvalidInputError(
            f"top_words must be an integer in [0, {MAX_TOP_WORDS}], got {count!r}",
            details={"option": "top_words", "value": count, "max": MAX_TOP_WORDS},
        )
    return count


def check_kernel(name: object) -> KernelName:
    """``name`` if it is one of :data:`KERNELS`, else :class:`UnknownOptionError` naming them."""
    if name not in KERNELS:
        raise UnknownOptionError(
            f"unknown kernel {name!r}; expected one of {', '.join(KERNELS)}",
            details={"option": "kernel", "value": name, "allowed": list(KERNELS)},
        )
    return name  # type: ignore[return-value]


@dataclass(frozen=True)
class RewardOptions:
    """How maps become rewards (COPL ``--ir_*`` flags) and which words compete.

    The field names and defaults here are the wire contract's ``options`` (minus what to
    return): :data:`REWARD_OPTION_NAMES`, :data:`REWARD_OPTION_DEFAULTS`.

    Attributes:
        kernel: one of :data:`KERNELS`; ``gaussian`` (σ = (W/3, H/3)) is COPL's default.
        argmax_mask: only count patches where the target is the most likely word.
        binarize: threshold in [0, 1) or ``None``; COPL's hunt setting is argmax + 0.2.
        denoise: prompt-denoising threshold in [0, 1] or ``None`` (COPL default 0.5).
        vocabulary: replaces the backend's default words, or ``None``.
        extra_words: appended to the vocabulary (at most :data:`MAX_EXTRA_WORDS`).
    """

    kernel: KernelName = DEFAULT_KERNEL
    argmax_mask: bool = False
    binarize: float | None = None
    denoise: float | None = None
    vocabulary: tuple[str, ...] | None = None
    extra_words: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        check_kernel(self.kernel)
        if self.binarize is not None and not 0.0 <= self.binarize < 1.0:
            raise InvalidInputError(f"binarize must be in [0, 1), got {self.binarize}")
        if self.denoise is not None and not 0.0 <= self.denoise <= 1.0:
            raise InvalidInputError(f"denoise must be in [0, 1], got {self.denoise}")
        if self.vocabulary is not None:
            words = tuple(normalize_word(w, field="vocabulary word") for w in self.vocabulary)
            object.__setattr__(self, "vocabulary", tuple(dict.fromkeys(words)))
        if len(self.extra_words) > MAX_EXTRA_WORDS:
            raise InvalidInputError(f"at most {MAX_EXTRA_WORDS} extra_words are allowed")
        extra = tuple(normalize_word(w, field="extra word") for w in self.extra_words)
        object.__setattr__(self, "extra_words", extra)


REWARD_OPTION_NAMES: tuple[str, ...] = tuple(f.name for f in fields(RewardOptions))
"""The scoring options, in the order the wire schema lists them."""
REWARD_OPTION_DEFAULTS: dict[str, object] = {f.name: f.default for f in fields(RewardOptions)}
"""Each option's default."""
