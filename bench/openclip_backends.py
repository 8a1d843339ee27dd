"""Image-side throughput of the backends, side by side in one run (issue 17's benchmark rows).

    python -m bench.openclip_backends            # writes bench/results/openclip_backends.json

Frames/s of ``encode_frames`` (the dense path: what every reward costs; texts are cached) for the
full-size MineCLIP at 160×256, OpenCLIP ViT-B-16 at its native 224×224 and at 240×320 (ViZDoom's
screen: a 15×20 grid, 300 patches), and the tiny open_clip arch the tests use, all with synthetic
weights in float32 on this machine's CPU, same batch, best of a few rounds. Only ratios between
rows of one run mean anything: the machine is shared.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import torch

from reward_service.backends.mineclip import MineCLIPBackend
from reward_service.backends.openclip import TINY_ARCH, OpenCLIPBackend, load_openclip
from reward_service.models.checkpoint import LoadedModel
from reward_service.models.config import MINECLIP_ATTN
from reward_service.models.synthetic import synthetic_model

RESULTS = Path(__file__).parent / "results"


def frames_per_second(backend, batch: int, rounds: int) -> float:
    """Best of ``rounds`` timed ``encode_frames`` calls on random frames (after one warm-up)."""
    height, width = backend.input_size
    frames = torch.from_numpy(
        np.random.default_rng(0).integers(0, 256, (batch, height, width, 3), dtype=np.uint8)
    )
    backend.encode_frames(frames)
    best = float("inf")
    for _ in range(rounds):
        started = time.perf_counter()
        backend.encode_frames(frames)
        best = min(best, time.perf_counter() - started)
    return batch / best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    mineclip = LoadedModel(
        synthetic_model(MINECLIP_ATTN), "synthetic", "synthetic:0", "synthetic:0"
    )
    vit = load_openclip("ViT-B-16", "synthetic:0")
    backends = {
        "mineclip 160x256 (10x16)": MineCLIPBackend(mineclip, torch.device("cpu"), "float32"),
        "openclip ViT-B-16 224x224 (14x14)": OpenCLIPBackend(vit),
        "openclip ViT-B-16 240x320 (15x20)": OpenCLIPBackend(vit, input_size=(240, 320)),
        f"openclip {TINY_ARCH} 240x320 (15x20)": OpenCLIPBackend(
            load_openclip(TINY_ARCH, "synthetic:0"), input_size=(240, 320)
        ),
    }
    rows = {}
    for name, backend in backends.items():
        rows[name] = round(frames_per_second(backend, args.batch, args.rounds), 2)
        print(f"{name:40s} {rows[name]:8.2f} frames/s (fp32, batch {args.batch})")
    report = {
        "what": "encode_frames frames/s, float32, synthetic weights, best of rounds",
        "batch": args.batch,
        "rounds": args.rounds,
        "threads": torch.get_num_threads(),
        "machine": platform.processor() or platform.machine(),
        "frames_per_second": rows,
    }
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "openclip_backends.json").write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
