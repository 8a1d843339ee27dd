"""One benchmark run, every figure side by side on the same machine, reported as ratios.

    python -m bench.run                      # full run (~6 min on 2 cores), writes bench/results/
    python -m bench.run --quick              # shorter timings, smaller batches

Measures: the matmul peak (roofline), the naive COPL loop, the in-process RewardEngine in float32
and bfloat16 at several batch sizes, the HTTP service (msgpack and JSON, batched requests and
concurrent single-frame clients, latency percentiles), and start-up time cold / with a warm text
cache. Writes ``bench/results/bench.json`` and ``bench/results/bench.png``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from bench.naive_copl import NaiveCOPL
from reward_client import RewardClient
from reward_service.engine import RewardEngine
from reward_service.models.checkpoint import LoadedModel
from reward_service.models.config import MINECLIP_ATTN
from reward_service.models.preprocess import preprocess
from reward_service.models.synthetic import synthetic_model
from reward_service.models.tokenizer import get_tokenizer
from reward_service.vocabulary import default_vocabulary
from tests.conftest import read_frame
from tests.servers import ServerProcess

RESULTS = Path(__file__).parent / "results"
IMAGE_GFLOP_PER_FRAME = 28.49  # ViT-B/16 at 160×256 (PERF_NOTES §1)
DENSE_GFLOP_PER_FRAME = 33.97 - 1.1  # COPL dense path minus the work we skip exactly (§4)
FRAME_NAMES = ["pig_hunt/000.png", "pig_hunt/030.png", "cow_hunt/040.png", "cow_hunt/120.png"]


def timed(fn: Callable[[], object], seconds: float, min_calls: int = 2) -> list[float]:
    """Per-call wall times after one warm-up call."""
    fn()
    durations: list[float] = []
    started = time.perf_counter()
    while len(durations) < min_calls or time.perf_counter() - started < seconds:
        t0 = time.perf_counter()
        fn()
        durations.append(time.perf_counter() - t0)
    return durations


def summary(durations: list[float], frames_per_call: int) -> dict[str, float]:
    ms = sorted(d * 1000 for d in durations)

    def pct(p: float) -> float:
        return ms[min(len(ms) - 1, round(p / 100 * (len(ms) - 1)))]

    return {
        "frames_per_s": frames_per_call * len(durations) / sum(durations),
        "p50_ms": pct(50),
        "p95_ms": pct(95),
        "p99_ms": pct(99),
        "calls": len(durations),
    }


def synchronize(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def matmul_peak(dtype: torch.dtype, seconds: float, device: str = "cpu") -> float:
    a = torch.randn(2048, 2048, dtype=dtype, device=device)
    b = torch.randn(2048, 2048, dtype=dtype, device=device)

    def ten() -> None:
        for _ in range(10):
            torch.mm(a, b)
        synchronize(device)

    durations = timed(ten, seconds)
    return 10 * 2 * 2048**3 / statistics.median(durations) / 1e9


def frames_batch(count: int) -> np.ndarray:
    base = np.stack([read_frame(name) for name in FRAME_NAMES])
    return np.ascontiguousarray(base[np.arange(count) % len(base)])


def concurrent_clients(url: str, clients: int, seconds: float, frames: np.ndarray) -> dict:
    """``clients`` threads, each sending single-frame msgpack requests for ``seconds``."""
    durations: list[float] = []
    lock = threading.Lock()
    stop_at = time.perf_counter() + seconds

    def worker(index: int) -> None:
        with RewardClient(url) as client:
            frame = frames[index % len(frames)]
            client.rewards(frame, target="cow")
            local = []
            while time.perf_counter() < stop_at:
                t0 = time.perf_counter()
                client.rewards(frame, target="cow")
                local.append(time.perf_counter() - t0)
            with lock:
                durations.extend(local)

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(clients)]
    started = time.perf_counter()
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    elapsed = time.perf_counter() - started
    result = summary(durations, 1)
    result["frames_per_s"] = len(durations) / elapsed
    return result


def startup_seconds(cache_dir: Path, dtype: str, device: str) -> float:
    started = time.perf_counter()
    server = ServerProcess(cache_dir, preset="attn", dtype=dtype, args=("--device", device))
    server.start(timeout_s=600)
    elapsed = time.perf_counter() - started
    server.stop()
    return elapsed


def run(args: argparse.Namespace) -> dict:
    torch.set_num_threads(args.threads)
    seconds = args.seconds
    batches = [1, 4, 16] if args.quick else [1, 4, 16, 64]
    device = args.device
    report: dict = {
        "machine": {"threads": args.threads, "torch": torch.__version__, "device": device}
    }
    if device.startswith("cuda"):
        report["machine"]["gpu"] = torch.cuda.get_device_name()
    print("matmul peak ...", flush=True)
    report["peak_gflops"] = {
        "float32": matmul_peak(torch.float32, seconds, device),
        "bfloat16": matmul_peak(torch.bfloat16, seconds, device),
    }
    model = synthetic_model(MINECLIP_ATTN, seed=0).to(device)
    loaded = LoadedModel(model, "synthetic", "synthetic:0", "synthetic:0")
    cache = Path(args.cache_dir or tempfile.mkdtemp(prefix="bench-cache-"))
    engines = {
        dtype: RewardEngine(loaded, dtype=dtype, device=device, cache_dir=cache / "text")
        for dtype in ("float32", "bfloat16")
    }
    print("text ensemble (cold, float32, truncated) ...", flush=True)
    t0 = time.perf_counter()
    engines["float32"].warm_up()
    report["text_warm_up_cold_s"] = time.perf_counter() - t0
    engines["bfloat16"].warm_up()
    words = ["cow", "oak wood or birch wood"]

    prompts = [t.format(w) for w in words for t in engines["float32"].templates]
    tokens = get_tokenizer().tokenize(prompts).to(device)
    with torch.inference_mode():
        full = timed(lambda: model.encode_text(tokens, truncate=False), 0, min_calls=1)
        short = timed(lambda: model.encode_text(tokens, truncate=True), 0, min_calls=1)
    report["text_per_word_s"] = {
        "77_tokens": statistics.median(full) / len(words),
        "truncated": statistics.median(short) / len(words),
    }

    print("naive COPL loop ...", flush=True)
    naive = NaiveCOPL(model)
    text = engines["float32"].vocabulary_features(default_vocabulary()).to(device)
    envs = frames_batch(4)

    def naive_step() -> None:
        naive.encode_and_segment(preprocess(torch.from_numpy(envs), device=device), text).cpu()

    report["naive_copl_4_envs"] = summary(timed(naive_step, seconds), 4)

    report["in_process"] = {}
    for dtype, engine in engines.items():
        for batch in batches:
            print(f"in-process {dtype} batch {batch} ...", flush=True)
            frames = frames_batch(batch)
            durations = timed(lambda e=engine, f=frames: e.rewards(f, targets="cow"), seconds)
            report["in_process"][f"{dtype}/{batch}"] = summary(durations, batch)

    report["service"] = {}
    for dtype in ("bfloat16",) if args.quick else ("float32", "bfloat16"):
        server = ServerProcess(
            cache,
            preset="attn",
            dtype=dtype,
            args=("--device", device),
        ).start(timeout_s=600)
        try:
            for encoding in ("msgpack", "json"):
                with RewardClient(server.url, encoding=encoding) as client:
                    for batch in batches:
                        print(f"service {dtype} {encoding} batch {batch} ...", flush=True)
                        frames = frames_batch(batch)
                        durations = timed(
                            lambda c=client, f=frames: c.rewards(f, target="cow"), seconds
                        )
                        report["service"][f"{dtype}/{encoding}/{batch}"] = summary(durations, batch)
            for clients in (1, 4, 16, 32):
                print(f"service {dtype} {clients} concurrent clients ...", flush=True)
                report["service"][f"{dtype}/concurrent/{clients}"] = concurrent_clients(
                    server.url, clients, seconds * 1.5, frames_batch(4)
                )
        finally:
            server.stop()

    print("start-up ...", flush=True)
    report["startup_s"] = {
        "cold_text_cache": startup_seconds(
            Path(tempfile.mkdtemp(prefix="bench-cold-")), "auto", device
        ),
        "warm_text_cache": startup_seconds(cache, "auto", device),
    }
    report["ratios"] = ratios(report, batches)
    return report


def ratios(report: dict, batches: list[int]) -> dict[str, float]:
    inproc, service = report["in_process"], report["service"]
    fps = {key: value["frames_per_s"] for key, value in inproc.items()}
    out = {f"bf16_vs_fp32/batch{b}": fps[f"bfloat16/{b}"] / fps[f"float32/{b}"] for b in batches}
    naive = report["naive_copl_4_envs"]["frames_per_s"]
    out["default_vs_naive/4_envs"] = fps["bfloat16/4"] / naive
    out["fp32_vs_naive/4_envs"] = fps["float32/4"] / naive
    for key, value in service.items():
        dtype, kind, size = key.split("/")
        if kind == "concurrent":
            if size == "16":
                out[f"service_{dtype}_16_clients_vs_inprocess_batch16"] = (
                    value["frames_per_s"] / fps[f"{dtype}/16"]
                )
        else:
            out[f"service_{dtype}_{kind}_vs_inprocess/batch{size}"] = (
                value["frames_per_s"] / fps[f"{dtype}/{size}"]
            )
    peak = report["peak_gflops"]
    for key, value in fps.items():
        dtype = key.split("/")[0]
        out[f"roofline_fraction/{key}"] = value * DENSE_GFLOP_PER_FRAME / peak[dtype]
    return out


def plot(report: dict, path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed (pip install -e '.[bench]'): no plot")
        return
    fig, ax = plt.subplots(figsize=(8, 4.5))
    labels, values = [], []
    labels.append("naive COPL\n4 envs")
    values.append(report["naive_copl_4_envs"]["frames_per_s"])
    for key, value in report["in_process"].items():
        labels.append("in-proc\n" + key.replace("bfloat16", "bf16").replace("float32", "fp32"))
        values.append(value["frames_per_s"])
    for key, value in report["service"].items():
        if "/msgpack/" in key or "/concurrent/" in key:
            labels.append("http\n" + key.replace("bfloat16", "bf16").replace("float32", "fp32"))
            values.append(value["frames_per_s"])
    ax.bar(range(len(values)), values, color="#4477aa")
    peak = report["peak_gflops"]["bfloat16"] / DENSE_GFLOP_PER_FRAME
    ax.axhline(peak, color="#cc3311", linestyle="--", label=f"bf16 matmul roofline {peak:.0f}/s")
    ax.set_xticks(range(len(values)), labels, rotation=90, fontsize=7)
    ax.set_ylabel("frames / s")
    ax.set_title("reward-service throughput (same machine, same run)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--seconds", type=float, default=None, help="timing per configuration")
    parser.add_argument("--threads", type=int, default=min(2, torch.get_num_threads()))
    parser.add_argument("--cache-dir", type=Path, default=None)
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    args.seconds = args.seconds or (2.0 if args.quick else 5.0)
    report = run(args)
    args.output.mkdir(parents=True, exist_ok=True)
    (args.output / "bench.json").write_text(json.dumps(report, indent=2))
    plot(report, args.output / "bench.png")
    print(json.dumps(report["ratios"], indent=2))


if __name__ == "__main__":
    main()
