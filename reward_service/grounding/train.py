"""Train a small OpenCLIP ViT from scratch to ground ViZDoom objects: ``reward-service
train-grounding``.

This is a **demo model trained on ViZDoom labels, not a CLIP**: it has seen a few thousand
frames of a handful of Doom maps and the object words of the word table, nothing else. It
exists so that the service's maps can be shown finding an object (no CLIP weights can be
downloaded here) and so that PPO can be run with a focal reward that means something.

What makes it useful to the service is that it is trained *through the service's own dense
path*, left unchanged: frames go through :meth:`OpenCLIPBackend.pixels`, patches through
:func:`~reward_service.backends.openclip.dense_features` (the last block's value path), words
through the backend's prompt templates, :func:`~reward_service.backends.openclip.encode_text`
and :func:`~reward_service.text.features.ensemble_mean`, and the per-patch softmax is the one
:func:`~reward_service.rewards.confidence.score_vocabulary` computes at serve time, with the
model's own logit scale. The losses:

* **dense** — for each object word *w*, the softmax over the backend's default vocabulary plus
  *w* (exactly the vocabulary a request for target *w* gets) should put *w* on patches that are
  mostly *w* (≥ :data:`OBJECT_FRACTION`) and a default (scenery) word on patches with none of
  *w*; positives and negatives are averaged separately so that small objects count; and a
  pointing term (:func:`pointing_loss`): the map's mass on the patches the object touches;
* **contrastive** — CLIP's image–text loss on the CLS embedding, against the object words
  present in each frame (multi-positive, both directions).

Templates are sampled per step (``--templates-per-step`` of the backend's 80, the same for
every word in a step), so the text tower learns words that hold across templates; the shipped
model is served with the full ensemble. The token embedding (49408 × width: nearly all of the
tiny arch's parameters, of which the prompts use about a hundred rows) keeps its seeded
initialisation: the text transformer learns the words from those fixed random vectors, and
updating the whole table was most of a step's optimizer time.

Seeded: the weights come from ``synthetic:<seed>``, the batch order, flips and template draws
from ``numpy.random.default_rng(seed)``; the same seed gives the same model up to
floating-point reduction order on another machine, provided every step runs. Budgeted by
``--steps`` (the learning-rate schedule); ``--minutes`` only caps wall time.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from ..backends.openclip import (
    DEFAULT_VOCABULARY,
    OpenCLIPBackend,
    dense_features,
    encode_text,
    load_openclip,
    resize_position_embedding,
)
from ..frames import frames_to_tensor
from ..labelled.words import WordTable
from ..text.features import ensemble_mean
from .config import TrainConfig
from .data import PatchTargets, episode_files, load_patch_targets

__all__ = ["OBJECT_FRACTION", "TrainConfig", "TrainResult", "save_checkpoint", "train"]

OBJECT_FRACTION = 0.5
"""A patch is trained to be its object's word when at least this share of it is the object."""
MAX_LOGIT_SCALE = math.log(100.0)
"""CLIP's clamp of the learned temperature (exp ≤ 100)."""


@dataclass(frozen=True)
class TrainResult:
    """The trained model (float32, eval) and what the run did."""

    model: Any
    words: tuple[str, ...]
    steps_done: int
    seconds: float
    final_losses: dict[str, float]
    cpu_seconds: float


def train(config: TrainConfig, words_table: WordTable, *, progress: bool = True) -> TrainResult:
    """Train ``config.arch`` from ``synthetic:<seed>`` on the ``config.split`` episodes."""
    torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    loaded = load_openclip(config.arch, f"synthetic:{config.seed}")
    backend = OpenCLIPBackend(loaded, "cpu", "float32", config.input_size)
    data = load_patch_targets(
        episode_files(Path(config.episodes), config.split),
        words_table,
        backend.grid,
        max_frames_per_episode=config.max_frames_per_episode,
    )
    frames = frames_to_tensor(data.frames, backend.input_size).numpy()  # the service's resize
    data = dataclasses.replace(data, frames=frames)  # uint8 [N, *input_size, 3]
    model = loaded.model.train()
    vocabulary = (*DEFAULT_VOCABULARY, *(w for w in data.words if w not in DEFAULT_VOCABULARY))
    object_columns = torch.tensor([vocabulary.index(w) for w in data.words])  # [K]
    background = len(DEFAULT_VOCABULARY)
    model.token_embedding.requires_grad_(False)  # see the module docstring
    trained = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(trained, lr=config.lr, weight_decay=config.weight_decay)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, _warmup_cosine(config.steps))
    order = _batches(len(data.frames), config.batch, config.steps, rng)
    started, cpu_started = time.perf_counter(), time.process_time()
    losses: dict[str, float] = {}
    bar = _progress(config.steps, progress)
    steps_done = 0
    for indices in order:
        if time.perf_counter() - started > config.minutes * 60:
            break
        templates = rng.choice(len(backend.prompt_templates), config.templates_per_step, False)
        flip = rng.random(len(indices)) < 0.5
        gains = _jitter_gains(rng, len(indices), config.color_jitter)
        words = _word_features(model, backend, vocabulary, templates)  # [V, E]
        cls, patches = _image_features(model, backend, data, indices, flip, gains)
        fractions = torch.from_numpy(data.fractions[indices].astype(np.float32))
        fractions = torch.where(
            torch.from_numpy(flip)[:, None, None, None], fractions.flip(2), fractions
        )
        scale = model.logit_scale.exp()
        dense = dense_loss(patches, words[:background], words[object_columns], fractions, scale)
        contrastive = contrastive_loss(cls, words[object_columns], fractions, scale)
        loss = dense + config.contrastive_weight * contrastive
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        schedule.step()
        with torch.no_grad():
            model.logit_scale.clamp_(0, MAX_LOGIT_SCALE)
        steps_done += 1
        losses = {
            k: float(v.detach())
            for k, v in [("dense", dense), ("contrastive", contrastive), ("scale", scale)]
        }
        if bar is not None:
            bar.update(1)
            bar.set_postfix({k: f"{v:.3f}" for k, v in losses.items()}, refresh=False)
    if bar is not None:
        bar.close()
    seconds, cpu_seconds = time.perf_counter() - started, time.process_time() - cpu_started
    return TrainResult(model.eval(), data.words, steps_done, seconds, losses, cpu_seconds)


def dense_loss(
    patches: torch.Tensor,
    background: torch.Tensor,
    objects: torch.Tensor,
    fractions: torch.Tensor,
    scale: torch.Tensor,
) -> torch.Tensor:
    """Per-patch loss of the serve-time softmax, one vocabulary per object word.

    Args:
        patches: [B, rows, cols, E] unit patch features (:func:`dense_features`).
        background: [D, E] unit features of the default vocabulary.
        objects: [K, E] unit features of the object words.
        fractions: [B, rows, cols, K] object share of each patch.
        scale: the softmax temperature (``exp(logit_scale)``).

    For word k the softmax runs over the D default words and k (a request's vocabulary for
    target k): −log p(k) on patches ≥ :data:`OBJECT_FRACTION` k, −log Σ p(default) on patches
    with none of k, each averaged on its own, then over words.
    """
    scenery = torch.logsumexp(scale * (patches @ background.T), dim=-1, keepdim=True)  # [B,r,c,1]
    target = scale * (patches @ objects.T)  # [B, rows, cols, K]
    total = torch.logaddexp(scenery, target)
    log_object, log_scenery = target - total, scenery - total  # [B, rows, cols, K]
    positive = (fractions >= OBJECT_FRACTION).float()
    negative = (fractions == 0).float()
    per_word_pos = -(log_object * positive).sum((0, 1, 2)) / positive.sum((0, 1, 2)).clamp(min=1)
    per_word_neg = -(log_scenery * negative).sum((0, 1, 2)) / negative.sum((0, 1, 2)).clamp(min=1)
    has_positive = positive.sum((0, 1, 2)) > 0  # [K]
    pos = per_word_pos[has_positive].mean() if has_positive.any() else patches.new_zeros(())
    return pos + per_word_neg.mean() + pointing_loss(log_object, fractions)


def pointing_loss(log_object: torch.Tensor, fractions: torch.Tensor) -> torch.Tensor:
    """−log of the share of a map's mass on the object's patches (any fraction > 0), over the
    (frame, word) pairs where the object is visible: the map's argmax should land on it.

    Args:
        log_object: [B, rows, cols, K] log p(word k) per patch; fractions: the same shape.
    """
    logs = log_object.flatten(1, 2).transpose(1, 2)  # [B, K, patches]
    on = fractions.flatten(1, 2).transpose(1, 2) > 0
    visible = on.any(-1)  # [B, K]
    if not visible.any():
        return logs.new_zeros(())
    on_object = torch.logsumexp(logs.masked_fill(~on, -torch.inf), -1)
    return (torch.logsumexp(logs, -1) - on_object)[visible].mean()


def contrastive_loss(
    cls: torch.Tensor, objects: torch.Tensor, fractions: torch.Tensor, scale: torch.Tensor
) -> torch.Tensor:
    """CLIP's image–text loss on CLS [B, E] against the object words [K, E] present in each
    frame (any patch ≥ :data:`OBJECT_FRACTION`), multi-positive, image→text and text→image."""
    present = fractions.flatten(1, 2).amax(1) >= OBJECT_FRACTION  # [B, K]
    logits = scale * (F.normalize(cls, dim=-1) @ objects.T)  # [B, K]
    frames, words = present.any(1), present.any(0)
    if not frames.any():
        return logits.new_zeros(())
    masked = logits.masked_fill(~present, -torch.inf)
    to_text = (torch.logsumexp(logits, 1) - torch.logsumexp(masked, 1))[frames].mean()
    to_image = (torch.logsumexp(logits, 0) - torch.logsumexp(masked, 0))[words].mean()
    return (to_text + to_image) / 2


def _word_features(
    model: Any, backend: OpenCLIPBackend, vocabulary: Sequence[str], templates: np.ndarray
) -> torch.Tensor:
    """Ensemble features [V, E] of ``vocabulary`` over the drawn templates, with gradients."""
    chosen = [backend.prompt_templates[i] for i in templates]
    ids = backend.tokenizer([t.format(w) for w in vocabulary for t in chosen])  # [V·S, context]
    embeddings = encode_text(model, ids).float()  # [V·S, E]
    return ensemble_mean(embeddings.reshape(len(vocabulary), len(chosen), -1))


def _jitter_gains(rng: np.random.Generator, count: int, jitter: float) -> np.ndarray | None:
    """Per-frame colour gains [B, 3]: a brightness factor in 1 ± ``jitter`` times a channel
    factor in 1 ± ``jitter``/2, or None (and no draw, so jitter 0 replays older runs)."""
    if jitter <= 0:
        return None
    brightness = rng.uniform(1 - jitter, 1 + jitter, (count, 1))
    return brightness * rng.uniform(1 - jitter / 2, 1 + jitter / 2, (count, 3))


def _image_features(
    model: Any,
    backend: OpenCLIPBackend,
    data: PatchTargets,
    indices: np.ndarray,
    flip: np.ndarray,
    gains: np.ndarray | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(CLS [B, E], unit patches [B, rows, cols, E]) of the batch, flipped where drawn and
    colour-scaled by ``gains`` [B, 3] (clipped to the uint8 range)."""
    frames = torch.from_numpy(data.frames[indices])  # uint8 [B, H, W, 3]
    frames = torch.where(torch.from_numpy(flip)[:, None, None, None], frames.flip(2), frames)
    if gains is not None:
        scale = torch.from_numpy(gains.astype(np.float32))[:, None, None, :]
        frames = (frames.float() * scale).clamp(0, 255)  # float [B, H, W, 3], pixels() takes it
    visual = model.visual
    positional = resize_position_embedding(
        visual.positional_embedding, tuple(visual.grid_size), backend.grid
    )
    return dense_features(visual, backend.pixels(frames), positional)


def _batches(count: int, batch: int, steps: int, rng: np.random.Generator) -> list[np.ndarray]:
    """``steps`` batches of frame indices, epoch after epoch of seeded permutations."""
    out: list[np.ndarray] = []
    while len(out) < steps:
        permutation = rng.permutation(count)
        out += [permutation[i : i + batch] for i in range(0, count - batch + 1, batch)]
        if count < batch:
            out.append(permutation)
    return out[:steps]


def _warmup_cosine(steps: int) -> Any:
    warmup = max(1, steps // 20)

    def factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        return 0.5 * (1 + math.cos(math.pi * min(1.0, (step - warmup) / max(1, steps - warmup))))

    return factor


def _progress(total: int, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc="train-grounding", unit="step", file=sys.stderr)


def save_checkpoint(model: Any, path: Path, *, half: bool = True) -> None:
    """An open_clip state dict (``open_clip.create_model(arch, pretrained=path)`` loads it),
    float16 by default: half the bytes, and maps within 1e-3 of the float32 model's."""
    state = {
        k: (v.half() if half and v.is_floating_point() else v)
        for k, v in model.state_dict().items()
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(state, path)


def git_commit() -> str:
    """The checkout's commit (``+dirty`` when the tree has changes), or ``unknown``."""
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root, capture_output=True, text=True, check=True,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return commit + ("+dirty" if dirty else "")


def provenance(config: TrainConfig, result: TrainResult, argv: Sequence[str]) -> dict[str, Any]:
    """What the shipped file says about itself (the metrics are added by the caller)."""
    manifest_path = Path(config.episodes) / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.is_file() else None
    return {
        "what": "a demo model trained on ViZDoom labels, not a CLIP: a local, non-official "
        "OpenCLIP checkpoint trained from scratch by reward-service train-grounding",
        "command": " ".join(["reward-service", "train-grounding", *argv]),
        "config": asdict(config),
        "arch": config.arch,
        "input_size": list(config.input_size),
        "words": list(result.words),
        "default_vocabulary": list(DEFAULT_VOCABULARY),
        "steps_done": result.steps_done,
        "train_seconds": round(result.seconds, 1),
        "train_cpu_seconds": round(result.cpu_seconds, 1),  # what a dedicated machine needs
        "final_losses": result.final_losses,
        "git_commit": git_commit(),
        "data_manifest": manifest,
    }
