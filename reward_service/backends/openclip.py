"""Any OpenCLIP ViT as a :class:`~reward_service.backends.VisionLanguageBackend` (issue 17).

COPL's dense focal reward is not Minecraft-specific: the MaskCLIP-style value path of a CLIP ViT's
last block gives one feature per patch in the joint image/text space. This backend builds the
model with open_clip itself (``open_clip.create_model``: no ViT of ours) and runs open_clip's own
modules for every step (``conv1``, ``class_embedding``, ``ln_pre``, the residual blocks,
``ln_post``, ``proj``, ``encode_text``, the tokenizer), as the reference of
``tests/data/openclip_reference/README.md`` specifies:

* frames at the **input size** (default: the model's native one), normalised with OpenAI CLIP's
  mean/std; a grid other than the native one gets its patch position embeddings resized bicubic
  (the CLS position embedding unchanged), so 160×256 frames give a 10×16 map;
* the CLS embedding is open_clip's own path (equal to ``model.encode_image`` at the native size);
* dense features: the last block's value rows of ``in_proj``, ``out_proj``, the residual and MLP,
  ``ln_post``, ``proj``, L2-normalised (no temporal encoder: that is MineCLIP's);
* texts: the arch's tokenizer and ``encode_text``; the prompt ensemble is open_clip's 80
  OpenAI ImageNet templates.

Weights (:func:`check_openclip_checkpoint` reads every spec): ``synthetic:<seed>``
(``torch.manual_seed(seed)`` then ``create_model(arch, pretrained=None)``: untrained, for tests
and goldens), a local open_clip state-dict file (served as ``unverified``), ``demo:vizdoom`` (the
packaged demo model trained here on ViZDoom labels: a local file, not a CLIP) or
``pretrained:<tag>`` (open_clip downloads it; offline this fails with a clear error).
"""

from __future__ import annotations

import copy
import functools
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
import torch.nn.functional as F

from ..errors import CheckpointError, InvalidInputError
from ..models.digest import file_md5
from ..options import WeightsKind
from . import BackendInfo, FrameFeatures
from .hardware import resolve_precision
from .mineclip import TORCH_DTYPES
from .openclip_import import import_open_clip

if TYPE_CHECKING:
    from ..config import Settings

__all__ = [
    "DEFAULT_VOCABULARY",
    "DEMO_CHECKPOINTS",
    "MAX_BATCH_FRAMES",
    "TINY_ARCH",
    "LoadedOpenCLIP",
    "OpenCLIPBackend",
    "OpenCLIPCheckpoint",
    "build",
    "check",
    "check_openclip_checkpoint",
    "demo_checkpoint",
    "dense_features",
    "encode_text",
    "load_openclip",
    "openclip_backend",
    "parse_input_size",
    "resize_position_embedding",
]

DEFAULT_VOCABULARY: tuple[str, ...] = (
    "wall", "floor", "ceiling", "sky", "grass", "water",
    "tree", "door", "monster", "person", "weapon", "light",
)  # fmt: skip
"""Words a target competes with by default: the scenery and things of first-person games, no
Minecraft vocabulary (the reference's vocabulary)."""

MAX_BATCH_FRAMES = 32
"""The backend's ``max_batch_frames``: frames per call of the image tower (its peak memory)."""

TINY_ARCH = "reward-service-tiny-vit"
"""A two-layer 64-wide ViT/16 at 64×64 (a 4×4 grid), registered through open_clip's own model
config mechanism: the fast twin of a real arch for tests that need no golden."""
_TINY_CONFIG = Path(__file__).resolve().parents[1] / "data" / f"{TINY_ARCH}.json"
_SYNTHETIC_PREFIX = "synthetic:"
_SYNTHETIC = re.compile(r"synthetic:(\d+)")
_PRETRAINED = "pretrained:"
_DEMO = "demo:"
DEMO_CHECKPOINTS = {"vizdoom": "vizdoom-demo.pt"}
"""``demo:<name>`` → a checkpoint shipped in ``reward_service/data`` (its provenance beside it,
``.json``): demo models trained here on ViZDoom labels (``reward-service train-grounding``), not
CLIPs. Loaded as any local file (``unverified``), served at the input size they were trained at."""


@dataclass(frozen=True)
class LoadedOpenCLIP:
    """An open_clip model (eval, CPU, float32) and what is known about its weights.

    Attributes:
        model: the ``open_clip`` CLIP model.
        arch: the open_clip architecture name (``ViT-B-16``).
        kind: ``synthetic`` (untrained), ``official`` (an open_clip pretrained tag) or
            ``unverified`` (a local file: its origin is the user's word).
        fingerprint: ``synthetic:<seed>``, ``openclip:<arch>:<tag>`` or ``md5:<hex>``.
        source: the checkpoint spec as given.
    """

    model: Any
    arch: str
    kind: WeightsKind
    fingerprint: str
    source: str


@dataclass(frozen=True)
class OpenCLIPCheckpoint:
    """A ``--checkpoint`` spec resolved, before any model is built.

    Attributes:
        spec: the spec as given (``synthetic:0``, ``pretrained:openai``, a path).
        kind: what is known about the weights (``synthetic``, ``official``, ``unverified``).
        seed: the seed of ``synthetic:<seed>``; ``None`` = weights come from :attr:`file`.
        file: the state-dict file to load (a local file, or the hub's cached copy of a tag).
        fingerprint: a stable id of the weights; ``None`` = the file's md5 (hashed at load,
            not by the check, so the check stays cheap).
    """

    spec: str
    kind: WeightsKind
    seed: int | None = None
    file: Path | None = None
    fingerprint: str | None = None


def check_openclip_checkpoint(arch: str, checkpoint: str | Path) -> OpenCLIPCheckpoint:
    """The one reading of an OpenCLIP ``--checkpoint`` spec: refuse it, or say what to load.

    ``serve`` runs it before uvicorn starts (a refusal is one line on stderr, exit 2) and
    :func:`load_openclip` runs it again, so both give the same message. A new spec kind is one
    branch here.

    * ``synthetic:<seed>``: untrained weights from the seed;
    * ``pretrained:<tag>``: an open_clip tag of ``arch``, fetched into the hub's cache now
      (the file is found once per process); offline with ``HF_HUB_OFFLINE=1`` an uncached tag
      fails at once;
    * anything else: a local open_clip state-dict file (``torch.save(model.state_dict())``,
      or a ``{"state_dict": ...}`` checkpoint), served as ``unverified``.

    Raises:
        CheckpointError: unknown arch, a bad seed, an unknown tag, weights that cannot be
            fetched, or a path that is missing, a directory or unreadable.

    Example:
        >>> check_openclip_checkpoint(TINY_ARCH, "synthetic:3").seed
        3
    """
    open_clip = import_open_clip()
    if arch == TINY_ARCH and arch not in open_clip.list_models():
        open_clip.add_model_config(_TINY_CONFIG)
    if arch not in open_clip.list_models():
        raise CheckpointError(f"unknown open_clip architecture {arch!r} (open_clip.list_models())")
    spec = str(checkpoint)
    if spec.startswith(_SYNTHETIC_PREFIX):
        if not (match := _SYNTHETIC.fullmatch(spec)):
            raise CheckpointError(
                f"need a non-negative integer seed, got {spec!r}; use e.g. --checkpoint synthetic:0"
            )
        return OpenCLIPCheckpoint(spec, "synthetic", seed=int(match.group(1)), fingerprint=spec)
    if spec.startswith(_PRETRAINED):
        tag = spec[len(_PRETRAINED) :]
        file = _pretrained_file(arch, tag)
        return OpenCLIPCheckpoint(spec, "official", file=file, fingerprint=f"openclip:{arch}:{tag}")
    if spec.startswith(_DEMO):  # a demo model shipped in the package: a local file
        return OpenCLIPCheckpoint(spec, "unverified", file=_readable_file(demo_checkpoint(spec)[0]))
    return OpenCLIPCheckpoint(spec, "unverified", file=_readable_file(Path(spec).expanduser()))


@functools.cache
def _pretrained_file(arch: str, tag: str) -> Path:
    """The hub's local copy of open_clip's ``arch``/``tag`` weights, fetched if need be (once per
    process: the check before uvicorn and the load after it ask the hub once)."""
    open_clip = import_open_clip()
    tags = open_clip.list_pretrained_tags_by_model(arch)
    if tag not in tags:
        known = ", ".join(tags) or "none"
        raise CheckpointError(f"open_clip has no pretrained {tag!r} for {arch} (known: {known})")
    try:
        file = open_clip.download_pretrained(open_clip.get_pretrained_cfg(arch, tag))
    except Exception as exc:  # hub/network errors come in many types
        reason = " ".join(f"{exc.__class__.__name__}: {exc}".split())  # one line
        raise CheckpointError(
            f"could not fetch open_clip weights {arch}/{tag}: {reason}. Fetch them where the hub "
            "is reachable, then pass the local file as --checkpoint (offline, HF_HUB_OFFLINE=1 "
            "makes this fail at once instead of after the hub's retries)"
        ) from exc
    if not file:
        raise CheckpointError(f"open_clip names no download for {arch}/{tag}")
    return Path(file)


def _readable_file(path: Path) -> Path:
    """``path`` if it is a file this process can read, else a one-line error naming the fix."""
    specs = (
        "--checkpoint takes synthetic:<seed>, pretrained:<tag>, demo:vizdoom or an open_clip "
        "state-dict file"
    )
    if path.is_dir():
        raise CheckpointError(f"checkpoint {path} is a directory; {specs}")
    try:
        with path.open("rb") as file:
            file.read(1)
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint file not found: {path}; {specs}") from None
    except OSError as exc:
        raise CheckpointError(f"cannot read checkpoint {path}: {exc.strerror or exc}") from None
    return path


def load_openclip(arch: str, checkpoint: str | Path) -> LoadedOpenCLIP:
    """Build ``arch`` with open_clip and load ``checkpoint`` into it.

    Args:
        arch: an open_clip model name (``open_clip.list_models()``) or :data:`TINY_ARCH`.
        checkpoint: a spec of :func:`check_openclip_checkpoint`.

    Raises:
        CheckpointError: what the check refuses, or a file that does not fit the arch.

    Example:
        >>> loaded = load_openclip(TINY_ARCH, "synthetic:0")
        >>> loaded.kind, loaded.fingerprint
        ('synthetic', 'synthetic:0')
    """
    resolved = check_openclip_checkpoint(arch, checkpoint)
    open_clip = import_open_clip()
    if resolved.seed is not None:
        with torch.random.fork_rng(devices=[]):  # the caller's RNG stream is left as it was
            torch.manual_seed(resolved.seed)
            model = open_clip.create_model(arch, pretrained=None)
    else:
        assert resolved.file is not None
        try:
            model = open_clip.create_model(
                arch, pretrained=str(resolved.file), require_pretrained=True
            )
        except Exception as exc:  # unpickling and shape errors come in many types
            reason = " ".join(str(exc).split())  # one line
            raise CheckpointError(
                f"{resolved.file} is not an open_clip {arch} checkpoint: {reason}"
            ) from exc
    fingerprint = resolved.fingerprint
    if fingerprint is None:
        assert resolved.file is not None
        fingerprint = f"md5:{file_md5(resolved.file)}"
    return LoadedOpenCLIP(model.eval(), arch, resolved.kind, fingerprint, resolved.spec)


def openclip_backend(
    spec: str,
    checkpoint: str,
    *,
    device: str = "cpu",
    dtype: str = "auto",
    input_size: str | None = None,
) -> OpenCLIPBackend:
    """The service's ``--backend openclip:<arch> --checkpoint ... --input-size HxW``.

    ``dtype="auto"`` follows MineCLIP's rule
    (:func:`reward_service.backends.hardware.resolve_precision`):
    bfloat16 on CUDA and on CPUs with AMX/AVX-512-BF16, float32 where bf16 would be emulated.

    Example:
        >>> backend = openclip_backend(f"openclip:{TINY_ARCH}", "synthetic:0", input_size="48x96")
        >>> backend.grid, backend.info.name
        ((3, 6), 'openclip:reward-service-tiny-vit')
    """
    kind, _, arch = spec.partition(":")
    if kind != "openclip" or not arch:
        raise InvalidInputError(f"backend must look like openclip:<arch>, got {spec!r}")
    size = parse_input_size(input_size) if input_size is not None else None
    if size is None and checkpoint.startswith(_DEMO):
        size = demo_checkpoint(checkpoint)[1]  # a demo model is served at its training size
    placed, precision = resolve_precision(device, dtype)
    return OpenCLIPBackend(load_openclip(arch, checkpoint), placed, precision, size)


def check(settings: Settings) -> None:
    """The registry's check of the arch and the spec (:func:`check_openclip_checkpoint`)."""
    assert settings.checkpoint is not None  # the settings refuse an openclip backend without one
    check_openclip_checkpoint(settings.backend.partition(":")[2], settings.checkpoint)


def build(settings: Settings) -> OpenCLIPBackend:
    """The registry's build: ``--backend openclip:<arch> --checkpoint ... --input-size HxW``."""
    assert settings.checkpoint is not None
    return openclip_backend(
        settings.backend,
        settings.checkpoint,
        device=settings.device,
        dtype=settings.dtype,
        input_size=settings.input_size,
    )


def demo_checkpoint(spec: str) -> tuple[Path, tuple[int, int]]:
    """``demo:<name>`` → (the packaged file, the input size its provenance records)."""
    name = spec[len(_DEMO) :]
    if name not in DEMO_CHECKPOINTS:
        raise CheckpointError(
            f"unknown demo checkpoint {spec!r} (known: "
            + ", ".join(f"demo:{n}" for n in DEMO_CHECKPOINTS)
            + ")"
        )
    path = _TINY_CONFIG.parent / DEMO_CHECKPOINTS[name]
    record = json.loads(path.with_suffix(".json").read_text())
    return path, (int(record["input_size"][0]), int(record["input_size"][1]))


@functools.cache
def tokenizer_for(arch: str) -> Any:
    """open_clip's tokenizer of ``arch``, built once per process: building it reads and merges
    the whole BPE vocabulary, and it keeps no state between calls but its own word cache."""
    return import_open_clip().get_tokenizer(arch)


def parse_input_size(text: str) -> tuple[int, int]:
    """``"160x256"`` → ``(160, 256)``."""
    match = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", text)
    if match is None:
        raise InvalidInputError(f"input size must look like HxW (e.g. 160x256), got {text!r}")
    return int(match.group(1)), int(match.group(2))


def resize_position_embedding(
    positional: torch.Tensor, native_grid: tuple[int, int], grid: tuple[int, int]
) -> torch.Tensor:
    """CLS + patch position embeddings [1 + h0·w0, D] for another grid → [1 + h·w, D].

    The patch part is laid out as the image [1, D, h0, w0] and resized bicubic (no antialias,
    ``align_corners=False``); the CLS row is kept. At the native grid it is returned unchanged.
    """
    if tuple(grid) == tuple(native_grid):
        return positional
    cls, patches = positional[:1], positional[1:]  # [1, D], [h0·w0, D]
    width = patches.shape[-1]
    image = patches.reshape(*native_grid, width).permute(2, 0, 1)[None]  # [1, D, h0, w0]
    resized = F.interpolate(image, size=grid, mode="bicubic", align_corners=False)
    return torch.cat([cls, resized[0].permute(1, 2, 0).reshape(-1, width)])  # [1 + h·w, D]


def dense_features(
    visual: Any, pixels: torch.Tensor, positional: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """open_clip ``VisionTransformer`` on normalised pixels → (CLS [n, E], unit patches
    [n, h, w, E]), with ``positional`` from :func:`resize_position_embedding`."""
    x = visual.conv1(pixels)  # [n, D, h, w]
    rows, cols = x.shape[-2:]
    x = x.flatten(2).permute(0, 2, 1)  # [n, h·w, D]
    cls_token = visual.class_embedding.to(x.dtype).expand(x.shape[0], 1, -1)
    x = torch.cat([cls_token, x], dim=1) + positional.to(x.dtype)  # [n, 1 + h·w, D]
    x = visual.ln_pre(visual.patch_dropout(x))
    transformer = visual.transformer
    if not transformer.batch_first:
        raise CheckpointError("open_clip transformers with batch_first=False are not supported")
    *blocks, last = transformer.resblocks
    for block in blocks:
        x = block(x)
    cls = (visual.ln_post(last(x)[:, 0]) @ visual.proj).float()  # [n, E]
    width = x.shape[-1]
    values = F.linear(
        last.ln_1(x), last.attn.in_proj_weight[2 * width :], last.attn.in_proj_bias[2 * width :]
    )  # [n, 1 + h·w, D]: the value path, each token attending only to itself
    v = x + last.ls_1(last.attn.out_proj(values))
    v = v + last.ls_2(last.mlp(last.ln_2(v)))
    projected = (visual.ln_post(v[:, 1:]) @ visual.proj).float()  # normalised in float32
    patches = F.normalize(projected, dim=-1)  # [n, h·w, E]
    return cls, patches.reshape(x.shape[0], rows, cols, -1)


def encode_text(model: Any, ids: torch.Tensor) -> torch.Tensor:
    """open_clip's ``model.encode_text(ids)``, run only up to the batch's last pooled token.

    A CLIP text tower is causal and pools the row at its end-of-text token (``argmax`` / ``eos``
    pooling), so the padding after the longest prompt of the batch never reaches a pooled row:
    cutting the sequence there (and the position embeddings and causal mask with it) gives the
    same features at a fraction of the full context's cost, as MineCLIP's text tower does.
    Towers where the padding can matter (no causal mask, ``first``/``last`` pooling, custom
    text towers) run open_clip's own ``encode_text`` on the full context.
    """
    pool = getattr(model, "text_pool_type", None)
    mask = getattr(model, "attn_mask", None)
    if pool not in ("argmax", "eos") or mask is None or not hasattr(model, "token_embedding"):
        return model.encode_text(ids)
    open_clip = import_open_clip()
    ends = ids.argmax(dim=-1) if pool == "argmax" else (ids == model.text_eos_id).int().argmax(-1)
    length = int(ends.max()) + 1 if ids.shape[0] else ids.shape[1]
    ids = ids[:, :length]
    cast_dtype = model.transformer.get_cast_dtype()
    x = model.token_embedding(ids).to(cast_dtype)  # [P, length, width]
    x = x + model.positional_embedding[:length].to(cast_dtype)
    x = model.ln_final(model.transformer(x, attn_mask=mask[:length, :length]))
    x = open_clip.transformer.text_global_pool(x, ids, pool, eos_token_id=model.text_eos_id)
    projection = model.text_projection
    if projection is None:
        return x
    return projection(x) if isinstance(projection, torch.nn.Linear) else x @ projection


class OpenCLIPBackend:
    """An open_clip model on a device, seeing frames at one input size.

    Args:
        loaded: from :func:`load_openclip`.
        device: a torch device.
        dtype: the image tower's precision, a concrete one (``float32``, ``bfloat16``,
            ``float16``; see :func:`openclip_backend` for ``auto``). As for MineCLIP, the image
            tower runs in it (a converted copy; the loaded model stays float32) and the text
            tower stays float32, so cached text features do not depend on it.
        input_size: (height, width), multiples of the patch size; ``None`` = the model's own.
        max_batch_frames: the most frames one :meth:`encode_frames` call gets.
    """

    def __init__(
        self,
        loaded: LoadedOpenCLIP,
        device: torch.device | str = "cpu",
        dtype: str = "float32",
        input_size: tuple[int, int] | None = None,
        *,
        max_batch_frames: int = MAX_BATCH_FRAMES,
    ) -> None:
        if dtype not in TORCH_DTYPES or dtype == "int8":  # int8: MineCLIP's towers only
            floats = ", ".join(name for name in TORCH_DTYPES if name != "int8")
            raise InvalidInputError(f"dtype must be one of {floats}, not {dtype}")
        open_clip = import_open_clip()
        self.loaded = loaded
        self.device = torch.device(device)
        self.model = loaded.model.to(self.device).eval()
        visual = self.model.visual
        self.compute_dtype = TORCH_DTYPES[dtype]
        self.visual = (
            visual
            if self.compute_dtype == torch.float32
            else copy.deepcopy(visual).to(self.compute_dtype).eval()
        )
        patch = tuple(visual.patch_size)
        native_grid = tuple(visual.grid_size)
        self.native_size: tuple[int, int] = tuple(visual.image_size)
        size = tuple(input_size) if input_size is not None else self.native_size
        if len(size) != 2 or any(s <= 0 or s % p for s, p in zip(size, patch, strict=True)):
            raise InvalidInputError(
                f"input size {size} must be positive multiples of the patch size {patch}"
            )
        self.input_size: tuple[int, int] = (int(size[0]), int(size[1]))
        self.grid: tuple[int, int] = (size[0] // patch[0], size[1] // patch[1])
        self.positional = resize_position_embedding(
            visual.positional_embedding.detach(), native_grid, self.grid
        )
        self.embed_dim: int = int(visual.proj.shape[1])
        self.logit_scale: float = float(self.model.logit_scale.detach().exp().cpu())
        self.prompt_templates: tuple[str, ...] = tuple(
            t("{}") for t in open_clip.OPENAI_IMAGENET_TEMPLATES
        )
        self.default_vocabulary: tuple[str, ...] = DEFAULT_VOCABULARY
        self.max_batch_frames = max_batch_frames
        self.tokenizer = tokenizer_for(loaded.arch)
        mean = torch.tensor(open_clip.OPENAI_DATASET_MEAN, device=self.device)
        std = torch.tensor(open_clip.OPENAI_DATASET_STD, device=self.device)
        self._mean, self._std = mean[:, None, None], std[:, None, None]  # [3, 1, 1]
        self.info = BackendInfo(
            name=f"openclip:{loaded.arch}",
            fingerprint=loaded.fingerprint,
            weights=loaded.kind,
            source=loaded.source,
            device=str(self.device),
            dtype=dtype,
            backend="openclip",
            architecture=loaded.arch,
        )

    def pixels(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 [n, H, W, 3] → normalised float32 [n, 3, H, W] on the device."""
        x = frames.to(self.device).permute(0, 3, 1, 2).float() / 255.0
        return (x - self._mean) / self._std

    def image_features(self, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised float32 pixels → (CLS [n, E], unit patches [n, h, w, E]), float32, the
        image tower run in :attr:`compute_dtype`."""
        return dense_features(self.visual, pixels.to(self.compute_dtype), self.positional)

    @torch.inference_mode()
    def encode_frames(self, frames: torch.Tensor) -> FrameFeatures:
        """uint8 [n, H, W, 3] at :attr:`input_size` → patches [n, h, w, E] (unit), CLS [n, E]."""
        if tuple(frames.shape[1:3]) != self.input_size:
            raise InvalidInputError(
                f"frames are {tuple(frames.shape[1:3])}, the backend takes {self.input_size}"
            )
        cls, patches = self.image_features(self.pixels(frames))
        return FrameFeatures(patches.cpu(), cls.cpu())

    @torch.inference_mode()
    def encode_texts(self, texts: Sequence[str]) -> torch.Tensor:
        """Prompts → raw text embeddings float32 [P, E] (the arch's tokenizer and context)."""
        ids = self.tokenizer(list(texts)).to(self.device)  # [P, context]
        return encode_text(self.model, ids).float().cpu()

    @torch.inference_mode()
    def encode_image(self, frames: torch.Tensor) -> torch.Tensor:
        """open_clip's own ``encode_image`` on frames at the native size (a cross-check)."""
        return self.model.encode_image(self.pixels(frames)).float().cpu()
