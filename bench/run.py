"""One benchmark run, every figure side by side on the same machine, reported as ratios.

    python -m bench.run                      # full run (minutes), writes bench/results/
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
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import partial
from pathlib import Path

import cv2
import httpx
import numpy as np
import torch

from bench.machine import load_average, machine_facts
from bench.naive_copl import NaiveCOPL
from reward_client import RewardClient
from reward_service.backends.mineclip import place
from reward_service.engine import RewardEngine
from reward_service.models.checkpoint import LoadedModel
from reward_service.models.config import MINECLIP_ATTN
from reward_service.models.preprocess import preprocess
from reward_service.models.synthetic import synthetic_model
from reward_service.models.tokenizer import get_tokenizer
from reward_service.testing import ServerProcess
from reward_service.text.vocabulary import default_vocabulary

RESULTS = Path(__file__).parent / "results"


@contextmanager
def stopped_after(clients: dict, servers: dict[str, ServerProcess]) -> Iterator[None]:
    """Close ``clients`` (filled in the block) and stop ``servers`` when the block ends, however
    it ends: a failed run must not leave servers holding the cores of the next one."""
    try:
        yield
    finally:
        for client in clients.values():
            client.close()
        for server in servers.values():
            server.stop()


def write_results(report: dict, output: Path, name: str) -> Path:
    """Note the load after the run, write ``report`` as ``output/name`` and say where."""
    report["load_after"] = load_average()
    output.mkdir(parents=True, exist_ok=True)
    path = output / name
    path.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {path}")
    return path


PEAK_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16}
FRAMES_DIR = Path(__file__).resolve().parents[1] / "tests" / "data" / "frames"  # read as data
# The roofline's denominator: COPL's dense path per frame (bench/naive_copl.py), counted by hand at
# 2 FLOP per multiply-add, less the 1.1 GFLOP of its wasted passes that ours skips exactly.
DENSE_GFLOP_PER_FRAME = 33.97 - 1.1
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


def interleaved(
    fns: dict[str, Callable[[], object]], seconds: float, min_rounds: int = 3
) -> dict[str, list[float]]:
    """Per-call wall times of several configurations measured in alternating rounds.

    One warm-up call of each, then rounds of one call of each (the order rotating), until
    ``seconds`` have passed and at least ``min_rounds`` rounds ran. Throughput on a shared VM
    drifts over minutes; measured this way the drift hits every configuration alike, so their
    ratios hold even when the absolute figures move.
    """
    for fn in fns.values():
        fn()
    names = list(fns)
    durations: dict[str, list[float]] = {name: [] for name in names}
    started = time.perf_counter()
    rounds = 0
    while rounds < min_rounds or time.perf_counter() - started < seconds:
        for name in names[rounds % len(names) :] + names[: rounds % len(names)]:
            t0 = time.perf_counter()
            fns[name]()
            durations[name].append(time.perf_counter() - t0)
        rounds += 1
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
        "durations_ms": [round(d * 1000, 3) for d in durations],  # in call (= round) order
    }


def paired_ratio(numerator: dict, denominator: dict) -> float:
    """Throughput of ``numerator`` over ``denominator`` (summaries of interleaved calls with the
    same frames per call): the median over rounds of the per-round time ratio, so that a round
    the VM happened to slow down does not tip a ratio resting on a few large-batch calls."""
    slow, fast = denominator["durations_ms"], numerator["durations_ms"]
    return statistics.median(d / n for d, n in zip(slow, fast, strict=True))


def synchronize(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


MATMUL_SIZE = 2048
MATMUL_GFLOP = 10 * 2 * MATMUL_SIZE**3 / 1e9  # one call of :func:`matmul_round`


def matmul_round(dtype: torch.dtype, device: str = "cpu") -> Callable[[], None]:
    """Ten 2048² matrix products: the roofline's peak as one more configuration of an
    :func:`interleaved` run, so that it is timed in the same rounds as the model it bounds
    (timed minutes apart on a drifting VM, shares above 100 % appeared)."""
    a = torch.randn(MATMUL_SIZE, MATMUL_SIZE, dtype=dtype, device=device)
    b = torch.randn(MATMUL_SIZE, MATMUL_SIZE, dtype=dtype, device=device)

    def ten() -> None:
        for _ in range(10):
            torch.mm(a, b)
        synchronize(device)

    return ten


def peak_gflops(durations: list[float]) -> float:
    """GFLOP/s of :func:`matmul_round` calls (their median)."""
    return MATMUL_GFLOP / statistics.median(durations)


def matmul_peak(dtype: torch.dtype, seconds: float, device: str = "cpu") -> float:
    """The matmul peak timed alone (a first look; rooflines use the in-round figure)."""
    return peak_gflops(timed(matmul_round(dtype, device), seconds))


def read_frame(relative: str) -> np.ndarray:
    """A recorded MineDojo frame as uint8 [160, 256, 3] RGB."""
    bgr = cv2.imread(str(FRAMES_DIR / relative), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FileNotFoundError(FRAMES_DIR / relative)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def frames_batch(count: int) -> np.ndarray:
    base = np.stack([read_frame(name) for name in FRAME_NAMES])
    return np.ascontiguousarray(base[np.arange(count) % len(base)])


def concurrent_clients(url: str, clients: int, seconds: float, frames: np.ndarray) -> dict:
    """``clients`` threads, each sending single-frame msgpack requests for ``seconds``.

    Each client makes one untimed call first; the clock starts once all of them have, and
    throughput is the calls completed after that over the time until the last one returned.
    """
    durations: list[float] = []
    finished: list[float] = []
    lock = threading.Lock()
    window: dict[str, float] = {}

    def start_clock() -> None:  # run once, when every client has made its untimed call
        window["started"] = time.perf_counter()
        window["stop_at"] = window["started"] + seconds

    ready = threading.Barrier(clients, action=start_clock)

    def worker(index: int) -> None:
        with RewardClient(url) as client:
            frame = frames[index % len(frames)]
            client.rewards(frame, target="cow")
            ready.wait()
            local, ends = [], []
            while time.perf_counter() < window["stop_at"]:
                t0 = time.perf_counter()
                client.rewards(frame, target="cow")
                ends.append(time.perf_counter())
                local.append(ends[-1] - t0)
            with lock:
                durations.extend(local)
                finished.extend(ends)

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(clients)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    result = summary(durations, 1)
    result["frames_per_s"] = len(durations) / (max(finished) - window["started"])
    return result


def batch_counters(url: str) -> tuple[float, float]:
    """(frames, batches) the server's model has run so far, from its Prometheus histogram."""
    values = {}
    for line in httpx.get(f"{url}/metrics").text.splitlines():
        name, _, value = line.partition(" ")
        if name in ("reward_batch_frames_sum", "reward_batch_frames_count"):
            values[name] = float(value)
    return values["reward_batch_frames_sum"], values["reward_batch_frames_count"]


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
    report: dict = {"machine": machine_facts(device, args.threads)}
    print("matmul peak ...", flush=True)
    report["peak_gflops"] = {
        "float32": matmul_peak(torch.float32, seconds, device),
        "bfloat16": matmul_peak(torch.bfloat16, seconds, device),
    }
    model = synthetic_model(MINECLIP_ATTN, seed=0).to(device)
    loaded = LoadedModel(model, "synthetic", "synthetic:0", "synthetic:0")
    cache = Path(args.cache_dir or tempfile.mkdtemp(prefix="bench-cache-"))
    engines = {
        dtype: RewardEngine(place(loaded, device=device, dtype=dtype), cache_dir=cache / "text")
        for dtype in ("float32", "bfloat16")
    }
    print("text ensemble (cold, float32, truncated) ...", flush=True)
    t0 = time.perf_counter()
    engines["float32"].warm_up()
    report["text_warm_up_cold_s"] = time.perf_counter() - t0
    engines["bfloat16"].warm_up()
    fresh = RewardEngine(place(loaded, device=device), cache_dir=cache / "text")
    t0 = time.perf_counter()
    fresh.warm_up()  # a new engine on the same cache directory: what a restart reads from disk
    report["text_warm_up_from_disk_s"] = time.perf_counter() - t0
    words = ["cow", "oak wood or birch wood"]

    prompts = [t.format(w) for w in words for t in engines["float32"].backend.prompt_templates]
    tokens = get_tokenizer().tokenize(prompts).to(device)
    with torch.inference_mode():
        full = timed(lambda: model.encode_text(tokens, truncate=False), 0, min_calls=1)
        short = timed(lambda: model.encode_text(tokens, truncate=True), 0, min_calls=1)
    report["text_per_word_s"] = {
        "77_tokens": statistics.median(full) / len(words),
        "truncated": statistics.median(short) / len(words),
    }

    naive = NaiveCOPL(model)
    text = engines["float32"].text.vocabulary_features(default_vocabulary()).to(device)
    envs = frames_batch(4)

    def naive_step() -> None:
        naive.encode_and_segment(preprocess(torch.from_numpy(envs), device=device), text).cpu()

    report["in_process"], report["peak_gflops_in_rounds"] = {}, {}
    for batch in batches:
        print(f"in-process float32 / bfloat16 batch {batch} ...", flush=True)
        frames = frames_batch(batch)
        fns: dict[str, Callable[[], object]] = {
            dtype: (lambda e=engine, f=frames: e.rewards(f, targets="cow"))
            for dtype, engine in engines.items()
        }
        if batch == 4:
            fns["naive"] = naive_step
        for dtype, torch_dtype in PEAK_DTYPES.items():
            fns[f"peak/{dtype}"] = matmul_round(torch_dtype, device)
        durations = interleaved(fns, seconds * 2)
        for dtype in engines:
            report["in_process"][f"{dtype}/{batch}"] = summary(durations[dtype], batch)
            report["peak_gflops_in_rounds"][f"{dtype}/{batch}"] = peak_gflops(
                durations[f"peak/{dtype}"]
            )
        if batch == 4:
            report["naive_copl_4_envs"] = summary(durations["naive"], 4)

    # The service, each figure next to the in-process engine measured in the same rounds.
    report["service"], report["service_baseline"] = {}, {}
    for dtype in ("bfloat16",) if args.quick else ("float32", "bfloat16"):
        engine = engines[dtype]
        server = ServerProcess(cache, preset="attn", dtype=dtype, args=("--device", device))
        server.start(timeout_s=600)
        try:
            with (
                RewardClient(server.url, encoding="msgpack") as binary,
                RewardClient(server.url, encoding="json") as text,
            ):
                for batch in batches:
                    print(f"service {dtype} batch {batch} ...", flush=True)
                    frames = frames_batch(batch)
                    durations = interleaved(
                        {
                            "in_process": lambda e=engine, f=frames: e.rewards(f, targets="cow"),
                            "msgpack": lambda f=frames: binary.rewards(f, target="cow"),
                            "json": lambda f=frames: text.rewards(f, target="cow"),
                        },
                        seconds * 3,
                        min_rounds=5,
                    )
                    report["service_baseline"][f"{dtype}/{batch}"] = summary(
                        durations["in_process"], batch
                    )
                    for encoding in ("msgpack", "json"):
                        report["service"][f"{dtype}/{encoding}/{batch}"] = summary(
                            durations[encoding], batch
                        )
            baseline_16 = partial(engine.rewards, frames_batch(16), targets="cow")
            for clients in (1, 4, 16, 32):
                print(f"service {dtype} {clients} concurrent clients ...", flush=True)
                # in-process batch 16 just before and just after, averaged: the same minutes
                before = timed(baseline_16, seconds / 2)
                counted = batch_counters(server.url)
                result = concurrent_clients(server.url, clients, seconds * 2, frames_batch(4))
                frames_sum, batches_run = np.subtract(batch_counters(server.url), counted)
                after = timed(baseline_16, seconds / 2)
                result["batch_frames_mean"] = float(frames_sum / max(1.0, batches_run))
                report["service"][f"{dtype}/concurrent/{clients}"] = result
                report["service_baseline"][f"{dtype}/concurrent/{clients}"] = summary(
                    before + after, 16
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
    baseline = report["service_baseline"]
    fps = {key: value["frames_per_s"] for key, value in inproc.items()}
    out = {
        f"bf16_vs_fp32/batch{b}": paired_ratio(inproc[f"bfloat16/{b}"], inproc[f"float32/{b}"])
        for b in batches
    }
    naive = report["naive_copl_4_envs"]
    out["default_vs_naive/4_envs"] = paired_ratio(inproc["bfloat16/4"], naive)
    out["fp32_vs_naive/4_envs"] = paired_ratio(inproc["float32/4"], naive)
    for key, value in service.items():
        dtype, kind, size = key.split("/")
        if kind == "concurrent":  # not call-for-call: throughput against the batch-16 sandwich
            out[f"service_{dtype}_{size}_clients_vs_inprocess_batch16"] = (
                value["frames_per_s"] / baseline[key]["frames_per_s"]
            )
        else:
            out[f"service_{dtype}_{kind}_vs_inprocess/batch{size}"] = paired_ratio(
                value, baseline[f"{dtype}/{size}"]
            )
    for key, value in fps.items():
        out[f"roofline_fraction/{key}"] = value * DENSE_GFLOP_PER_FRAME / peak_for(report, key)
    return out


def peak_for(report: dict, key: str) -> float:
    """The matmul peak a ``dtype/batch`` figure is held against: the one timed in its own
    rounds where the run has it (since issue 28), else the run's up-front peak."""
    in_rounds = report.get("peak_gflops_in_rounds", {})
    return in_rounds[key] if key in in_rounds else report["peak_gflops"][key.split("/")[0]]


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
