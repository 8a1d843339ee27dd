"""The OpenCLIP backend next to MineCLIP, in one run (issue 17's benchmark rows and roofline).

    python -m bench.openclip_backends            # writes bench/results/openclip_backends.json
    python -m bench.openclip_backends --quick    # shorter timings, no bfloat16 server

Measures, with synthetic weights (weights do not change speed):

* **image side**: frames/s of ``encode_frames`` (the dense path every reward costs; texts are
  cached; the median of alternating rounds) for the full-size MineCLIP at 160×256, OpenCLIP
  ViT-B-16 at its native 224×224 and at 240×320 (ViZDoom's screen: a 15×20 grid), and the tiny
  arch the tests use, float32;
* **roofline**: each row's FLOPs per frame (``bench/flops.py``, counted on a real call) against
  the float32 and bfloat16 matmul peaks measured in the same run;
* **ViT-B-16 at 240×320, in process**: ``RewardEngine.rewards`` in float32 and bfloat16, measured
  in alternating rounds (bfloat16 is emulated, and slower, on CPUs without AMX/AVX-512-BF16: the
  report says which this machine is), and bfloat16's deviation from float32 on real frames;
* **over HTTP**: the same model served by ``reward-service serve --backend openclip:ViT-B-16
  --input-size 240x320`` (msgpack, one client), each figure as a share of the in-process engine
  measured in the same rounds, per dtype.

Only ratios between figures of one run mean anything: the machine is shared.
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import tempfile
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import torch

from bench.flops import dense_gflop_per_frame
from bench.machine import machine_facts
from bench.run import (
    PEAK_DTYPES,
    frames_batch,
    interleaved,
    matmul_round,
    paired_ratio,
    peak_gflops,
    summary,
)
from reward_client import RewardClient
from reward_service.backends.mineclip import MineCLIPBackend
from reward_service.backends.openclip import TINY_ARCH, OpenCLIPBackend, load_openclip
from reward_service.engine import RewardEngine
from reward_service.models.checkpoint import LoadedModel
from reward_service.models.config import MINECLIP_ATTN
from reward_service.models.synthetic import synthetic_model
from reward_service.targets import TargetResolver
from reward_service.testing import ServerProcess

RESULTS = Path(__file__).parent / "results"
SCREEN = (240, 320)  # ViZDoom's 320×240 screen: a 15×20 grid at patch 16
TARGET = "door"
DTYPES = ("float32", "bfloat16")


def random_frames(backend, batch: int) -> torch.Tensor:
    height, width = backend.input_size
    rng = np.random.default_rng(0)
    return torch.from_numpy(rng.integers(0, 256, (batch, height, width, 3), dtype=np.uint8))


def screens(count: int) -> np.ndarray:
    """Real frames resized to the screen size (the service would resize them the same way)."""
    width_height = SCREEN[::-1]
    return np.stack(
        [cv2.resize(f, width_height, interpolation=cv2.INTER_AREA) for f in frames_batch(count)]
    )


def image_side(args: argparse.Namespace, vit, peak: dict[str, float]) -> dict:
    device = args.device
    mineclip = LoadedModel(
        synthetic_model(MINECLIP_ATTN), "synthetic", "synthetic:0", "synthetic:0"
    )
    backends = {
        "mineclip 160x256 (10x16)": MineCLIPBackend(mineclip, torch.device(device), "float32"),
        "openclip ViT-B-16 224x224 (14x14)": OpenCLIPBackend(vit, device),
        "openclip ViT-B-16 240x320 (15x20)": OpenCLIPBackend(vit, device, input_size=SCREEN),
        f"openclip {TINY_ARCH} 240x320 (15x20)": OpenCLIPBackend(
            load_openclip(TINY_ARCH, "synthetic:0"), device, input_size=SCREEN
        ),
    }
    inputs = {name: random_frames(backend, args.batch) for name, backend in backends.items()}
    calls: dict[str, Callable[[], object]] = {
        name: (lambda b=backend, f=inputs[name]: b.encode_frames(f))
        for name, backend in backends.items()
    }
    calls["peak/float32"] = matmul_round(torch.float32, device)  # the ceiling, same rounds
    durations = interleaved(calls, args.seconds * 2)  # alternating rounds: comparable rows
    peak["image_side_float32"] = peak_gflops(durations.pop("peak/float32"))
    rows = {}
    for name, backend in backends.items():
        fps = args.batch / statistics.median(durations[name])
        gflop = dense_gflop_per_frame(backend)
        rows[name] = {
            "frames_per_s": round(fps, 2),
            "gflop_per_frame": round(gflop, 2),
            "roofline_fraction_float32": round(fps * gflop / peak["image_side_float32"], 3),
        }
        print(
            f"{name:40s} {fps:8.2f} frames/s  {gflop:6.2f} GFLOP/frame  "
            f"{rows[name]['roofline_fraction_float32']:.0%} of the fp32 ceiling",
            flush=True,
        )
    return rows


def in_process(args: argparse.Namespace, engines: dict[str, RewardEngine]) -> dict:
    """ViT-B-16 at 240×320: float32 against bfloat16, alternating rounds, batch 1 and --batch."""
    out: dict = {}
    for batch in (1, args.batch):
        frames = screens(batch)
        fns: dict[str, Callable[[], object]] = {
            dtype: (lambda e=engine, f=frames: e.rewards(f, targets=TARGET))
            for dtype, engine in engines.items()
        }
        for dtype in engines:
            fns[f"peak/{dtype}"] = matmul_round(PEAK_DTYPES[dtype], args.device)
        durations = interleaved(fns, args.seconds * 2)
        for dtype in engines:
            out[f"{dtype}/{batch}"] = summary(durations[dtype], batch)
            out[f"{dtype}/{batch}"]["peak_gflops_in_rounds"] = peak_gflops(
                durations[f"peak/{dtype}"]
            )
        bf16, fp32 = out[f"bfloat16/{batch}"], out[f"float32/{batch}"]
        out[f"bf16_vs_fp32/{batch}"] = paired_ratio(bf16, fp32)
        print(
            f"in process batch {batch}: fp32 {out[f'float32/{batch}']['frames_per_s']:.2f}, "
            f"bf16 {out[f'bfloat16/{batch}']['frames_per_s']:.2f} frames/s "
            f"(bf16/fp32 {out[f'bf16_vs_fp32/{batch}']:.2f}x)",
            flush=True,
        )
    frames = screens(args.batch)
    results = {dtype: engine.rewards(frames, targets=TARGET) for dtype, engine in engines.items()}
    full, half = results["float32"], results["bfloat16"]
    out["bf16_deviation_from_fp32"] = {
        "max_abs_map": float(np.abs(half.maps - full.maps).max()),
        "max_abs_reward": float(np.abs(half.rewards - full.rewards).max()),
        "frames": args.batch,
    }
    print(f"bf16 against fp32 on {args.batch} real frames: {out['bf16_deviation_from_fp32']}")
    return out


def over_http(args: argparse.Namespace, engines: dict[str, RewardEngine], cache: Path) -> dict:
    """Each dtype's server against its in-process engine, in the same rounds (msgpack)."""
    out: dict = {}
    for dtype in ("float32",) if args.quick else DTYPES:
        server = ServerProcess(
            cache,
            preset="attn",
            dtype=dtype,
            args=(
                "--backend",
                "openclip:ViT-B-16",
                "--input-size",
                f"{SCREEN[0]}x{SCREEN[1]}",
                "--device",
                args.device,
            ),
        )
        server.start(timeout_s=600)
        try:
            with RewardClient(server.url, encoding="msgpack") as client:
                frames = screens(args.batch)
                durations = interleaved(
                    {
                        "in_process": lambda e=engines[dtype], f=frames: e.rewards(
                            f, targets=TARGET
                        ),
                        "http": lambda c=client, f=frames: c.rewards(f, target=TARGET),
                    },
                    args.seconds * 3,
                    min_rounds=6,  # a noisy VM: a share resting on three rounds swings widely
                )
        finally:
            server.stop()
        http = summary(durations["http"], args.batch)
        base = summary(durations["in_process"], args.batch)
        out[f"{dtype}/{args.batch}"] = {
            "http": http,
            "in_process": base,
            "share_of_in_process": paired_ratio(http, base),
        }
        print(
            f"HTTP {dtype} batch {args.batch}: {http['frames_per_s']:.2f} frames/s, "
            f"{out[f'{dtype}/{args.batch}']['share_of_in_process']:.0%} of in process "
            f"(p50 {http['p50_ms']:.0f} ms)",
            flush=True,
        )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--seconds", type=float, default=None, help="timing per configuration")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--threads", type=int, default=min(2, torch.get_num_threads()))
    parser.add_argument("--device", default="cpu", help="cpu or cuda (bench/gpu_check.sh)")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    args.seconds = args.seconds or (3.0 if args.quick else 8.0)
    torch.set_num_threads(args.threads)
    logging.getLogger("open_clip").setLevel(logging.ERROR)
    logging.getLogger().setLevel(logging.ERROR)  # open_clip's "no pretrained weights" warning

    peak: dict[str, float] = {}  # each timed in the rounds of the figures it bounds
    vit = load_openclip("ViT-B-16", "synthetic:0")
    report: dict = {
        "what": "synthetic weights; frames/s, FLOPs counted on a real call, shares in same rounds",
        "machine": machine_facts(args.device, torch.get_num_threads()),
        "batch": args.batch,
        "peak_gflops": peak,
        "image_side_float32": image_side(args, vit, peak),
    }
    cache = Path(tempfile.mkdtemp(prefix="bench-openclip-"))
    engines = {
        dtype: RewardEngine(
            OpenCLIPBackend(vit, args.device, dtype=dtype, input_size=SCREEN),
            cache_dir=cache / "text",
            resolver=TargetResolver(domain="general"),
        )
        for dtype in DTYPES
    }
    for engine in engines.values():
        engine.warm_up()  # the servers below read these text features from disk
    report["vit_b16_240x320_in_process"] = in_process(args, engines)
    gflop = report["image_side_float32"]["openclip ViT-B-16 240x320 (15x20)"]["gflop_per_frame"]
    fps = {
        dtype: report["vit_b16_240x320_in_process"][f"{dtype}/{args.batch}"]["frames_per_s"]
        for dtype in DTYPES
    }
    rows = report["vit_b16_240x320_in_process"]
    report["vit_b16_240x320_roofline_fraction"] = {
        dtype: fps[dtype] * gflop / rows[f"{dtype}/{args.batch}"]["peak_gflops_in_rounds"]
        for dtype in DTYPES
    }
    peak.update({dtype: rows[f"{dtype}/{args.batch}"]["peak_gflops_in_rounds"] for dtype in DTYPES})
    report["vit_b16_240x320_http"] = over_http(args, engines, cache)
    args.output.mkdir(parents=True, exist_ok=True)
    (args.output / "openclip_backends.json").write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.output / 'openclip_backends.json'}")


if __name__ == "__main__":
    main()
