"""Batch invariance: how much a frame's result depends on its batch, and what removing that costs.

    python -m bench.batch_invariance                  # full model, float32 and bfloat16
    python -m bench.batch_invariance --frames 4 --rounds 2 --dtypes bfloat16

For each precision, on the full MineCLIP architecture with synthetic weights and real frames:

* **deviation**: every frame encoded alone vs inside one batch of all frames, by the default
  engine (chunks of up to 32 frames per encoder call) and by ``batch_invariant=True`` (one frame
  per call): the largest difference in the confidence maps, the rewards and the CLS embeddings.
* **cost**: the two engines encode the same batch in alternating rounds (so machine load hits
  both alike); the figure is the median over rounds of the paired ratio of their throughputs.

Writes ``bench/results/batch_invariance.json`` and prints it.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from reward_service.backends.mineclip import MineCLIPBackend
from reward_service.engine import RewardEngine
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


def deviation(engine: RewardEngine, frames: np.ndarray, alone: list) -> dict[str, float]:
    """Largest difference between ``frames`` scored as one batch and each frame scored alone."""
    features = engine.encode_frames(frames)
    batch = engine.score(features, [TARGET] * len(frames), return_embeddings=True)
    assert batch.embeddings is not None
    return {
        "map": max(float(np.abs(batch.maps[i] - a.maps[0]).max()) for i, a in enumerate(alone)),
        "reward": max(abs(float(batch.rewards[i] - a.rewards[0])) for i, a in enumerate(alone)),
        "cls": max(
            float(np.abs(batch.embeddings[i] - a.embeddings[0]).max()) for i, a in enumerate(alone)
        ),
    }


def measure(preset: str, dtype: str, frames: np.ndarray, rounds: int) -> dict[str, object]:
    backend = MineCLIPBackend(
        load_model("synthetic:0", config=PRESETS[preset]), torch.device("cpu"), dtype
    )
    fast = RewardEngine(backend)
    invariant = RewardEngine(backend, batch_invariant=True)
    fast.text.vocabulary_features((*backend.default_vocabulary, TARGET))
    invariant.text = fast.text  # same words, computed once
    alone = [
        fast.rewards(frames[i : i + 1], targets=TARGET, return_embeddings=True)
        for i in range(len(frames))
    ]
    result: dict[str, object] = {
        "deviation_default": deviation(fast, frames, alone),
        "deviation_invariant": deviation(invariant, frames, alone),
    }
    seconds: dict[str, list[float]] = {"default": [], "invariant": []}
    for round_index in range(rounds):
        order = ["default", "invariant"] if round_index % 2 == 0 else ["invariant", "default"]
        for name in order:
            engine = fast if name == "default" else invariant
            started = time.perf_counter()
            engine.encode_frames(frames)
            seconds[name].append(time.perf_counter() - started)
    ratios = [d / i for d, i in zip(seconds["default"], seconds["invariant"], strict=True)]
    result["frames_per_s"] = {
        name: len(frames) / statistics.median(values) for name, values in seconds.items()
    }
    result["invariant_throughput_ratio"] = statistics.median(ratios)
    result["ratios"] = ratios
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="attn", choices=sorted(PRESETS))
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=3)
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
        "threads": torch.get_num_threads(),
        "cpu": torch.backends.cpu.get_cpu_capability(),
        "torch": torch.__version__,
    }
    for dtype in args.dtypes.split(","):
        report[dtype] = measure(args.preset, dtype, frames, args.rounds)
        print(dtype, json.dumps(report[dtype], indent=1), flush=True)
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / "batch_invariance.json"
    out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
