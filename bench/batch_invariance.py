"""Batch invariance: how much a frame's result depends on its batch, and what removing that costs.

    python -m bench.batch_invariance                  # full model, float32 and bfloat16
    python -m bench.batch_invariance --frames 4 --rounds 2 --dtypes bfloat16

For each precision, on the full MineCLIP architecture with synthetic weights and real frames:

* **deviation**: every frame encoded alone vs inside one batch of all frames, by the default
  engine (chunks of up to 32 frames per encoder call) and by ``batch_invariant=True`` (one frame
  per call): the largest difference in patch features, CLS embeddings, confidence maps (against
  ``--words`` words, the default vocabulary when 67) and rewards.
* **cost**: the two engines encode the same batch in alternating rounds (so machine load hits
  both alike); the figure is the median over rounds of the paired ratio of their throughputs.

Writes ``bench/results/batch_invariance.json`` and prints it.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from reward_service.backends import FrameFeatures
from reward_service.backends.mineclip import MineCLIPBackend
from reward_service.engine import RewardEngine, RewardOptions
from reward_service.models.checkpoint import load_model
from reward_service.models.config import PRESETS

RESULTS = Path(__file__).parent / "results"
FRAMES_DIR = Path(__file__).resolve().parents[1] / "tests" / "data" / "frames"  # read as data
TARGET = "cow"


def real_frames(count: int) -> np.ndarray:
    """``count`` distinct 160×256 RGB frames from the test data, uint8 [N, 160, 256, 3]."""
    frames = []
    for path in sorted(FRAMES_DIR.rglob("*.png")):
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is not None and bgr.shape[:2] == (160, 256):
            frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        if len(frames) == count:
            return np.stack(frames)
    raise SystemExit(f"only {len(frames)} 160×256 frames under {FRAMES_DIR}")


def largest_differences(
    engine: RewardEngine, batch: FrameFeatures, alone: FrameFeatures, vocabulary: tuple[str, ...]
) -> dict[str, float]:
    """Largest differences between frames encoded in one batch and the same frames alone."""
    targets = [TARGET] * len(batch)
    options = RewardOptions(vocabulary=vocabulary)
    scored = [engine.score(features, targets, options) for features in (batch, alone)]
    return {
        "patch_feature": float((batch.patch_features - alone.patch_features).abs().max()),
        "cls": float((batch.cls_embeddings - alone.cls_embeddings).abs().max()),
        "map": float(np.abs(scored[0].maps - scored[1].maps).max()),
        "reward": float(np.abs(scored[0].rewards - scored[1].rewards).max()),
    }


def measure(
    preset: str, dtype: str, frames: np.ndarray, rounds: int, words: int, cache_dir: Path
) -> dict[str, object]:
    """Both engines on one backend, alternating; the invariant engine's calls are the frames
    alone (one frame per call), so its first round is the reference the default batch is
    compared with, and its later rounds show the lone result is reproducible."""
    backend = MineCLIPBackend(
        load_model("synthetic:0", config=PRESETS[preset]), torch.device("cpu"), dtype
    )
    vocabulary = tuple(dict.fromkeys((*backend.default_vocabulary[: words - 1], TARGET)))
    fast = RewardEngine(backend, cache_dir=cache_dir)  # text features: float32 in every dtype
    invariant = RewardEngine(backend, batch_invariant=True)
    fast.text.vocabulary_features(vocabulary)
    invariant.text = fast.text  # the same words, computed once
    seconds: dict[str, list[float]] = {"default": [], "invariant": []}
    outputs: dict[str, list[FrameFeatures]] = {"default": [], "invariant": []}
    for round_index in range(rounds):
        order = ["default", "invariant"] if round_index % 2 == 0 else ["invariant", "default"]
        for name in order:
            engine = fast if name == "default" else invariant
            started = time.perf_counter()
            outputs[name].append(engine.encode_frames(frames))
            seconds[name].append(time.perf_counter() - started)
    alone = outputs["invariant"][0]
    ratios = [d / i for d, i in zip(seconds["default"], seconds["invariant"], strict=True)]
    return {
        "vocabulary_words": len(vocabulary),
        "batch_vs_alone_default": largest_differences(
            fast, outputs["default"][0], alone, vocabulary
        ),
        "batch_vs_alone_invariant": largest_differences(
            fast, outputs["invariant"][-1], alone, vocabulary
        ),
        "frames_per_s": {
            name: len(frames) / statistics.median(values) for name, values in seconds.items()
        },
        "invariant_throughput_ratio": statistics.median(ratios),
        "ratios": ratios,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="attn", choices=sorted(PRESETS))
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument(
        "--words", type=int, default=67, help="vocabulary size for the maps (67 = the default)"
    )
    parser.add_argument("--dtypes", default="float32,bfloat16")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    frames = real_frames(args.frames)
    report: dict[str, object] = {
        "preset": args.preset,
        "frames": args.frames,
        "rounds": args.rounds,
        "note": "batch = all frames in one call; alone = one frame per call",
        "threads": torch.get_num_threads(),
        "cpu": torch.backends.cpu.get_cpu_capability(),
        "torch": torch.__version__,
    }
    with tempfile.TemporaryDirectory() as cache_dir:
        for dtype in args.dtypes.split(","):
            report[dtype] = measure(
                args.preset, dtype, frames, args.rounds, args.words, Path(cache_dir)
            )
            print(dtype, json.dumps(report[dtype], indent=1), flush=True)
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / "batch_invariance.json"
    out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
