"""Handle path vs HTTP on the same Serve replica: per-call latency and their ratio.

    python -m bench.ray_handle                     # tiny model: the transport's own cost
    python -m bench.ray_handle --preset attn       # full-size MineCLIP (synthetic weights)

One replica (so both paths reach the same engine and batcher), one caller at a time, the same
frames. Rounds alternate handle / HTTP within one run so that drift of a shared machine hits both
alike; the figure is the median per-call time of each path and handle ÷ HTTP. Writes
``bench/results/ray_handle.json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import ray
from ray import serve

from reward_client import RewardClient
from reward_client.ray import RayRewardClient
from reward_service.ray import build
from reward_service.testing import free_port

RESULTS = Path(__file__).parent / "results"
APP = "reward-service-bench"


def timed_calls(call: Callable[[], Any], count: int) -> list[float]:
    times = []
    for _ in range(count):
        started = time.perf_counter()
        call()
        times.append(time.perf_counter() - started)
    return times


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=["tiny", "attn"], default="tiny")
    parser.add_argument("--frames", type=int, nargs="+", default=[1, 8], help="frames per call")
    parser.add_argument("--rounds", type=int, default=6, help="alternating rounds per path")
    parser.add_argument("--calls", type=int, default=20, help="calls per round")
    parser.add_argument("--num-cpus", type=int, default=2)
    args = parser.parse_args(argv)

    port = free_port()
    ray.init(num_cpus=args.num_cpus, include_dashboard=False, log_to_driver=False)
    report: dict[str, Any] = {"preset": args.preset, "rounds": args.rounds, "calls": args.calls}
    try:
        serve.start(http_options={"host": "127.0.0.1", "port": port})
        with tempfile.TemporaryDirectory() as cache:
            settings = {
                "checkpoint": "synthetic:0",
                "model_preset": args.preset,
                "dtype": "float32",
                "cache_dir": cache,
                "log_level": "warning",
            }
            serve.run(
                build({"num_replicas": 1, "num_cpus": 1, "settings": settings}),
                name=APP,
                route_prefix="/",
            )
            handle_client = RayRewardClient(APP)
            rng = np.random.default_rng(0)
            with RewardClient(f"http://127.0.0.1:{port}") as http:
                for count in args.frames:
                    batch = rng.integers(0, 256, (count, 160, 256, 3), dtype=np.uint8)
                    paths: dict[str, Callable[[], Any]] = {
                        "handle": lambda b=batch: handle_client.rewards(b, target="cow"),
                        "http": lambda b=batch: http.rewards(b, target="cow"),
                    }
                    for call in paths.values():
                        timed_calls(call, 3)  # warm: connections, text cache, handle routing
                    samples: dict[str, list[float]] = {name: [] for name in paths}
                    for _ in range(args.rounds):
                        for name, call in paths.items():
                            samples[name] += timed_calls(call, args.calls)
                    medians = {name: statistics.median(s) * 1000 for name, s in samples.items()}
                    report[f"frames_{count}"] = {
                        "handle_ms": round(medians["handle"], 3),
                        "http_ms": round(medians["http"], 3),
                        "handle_over_http": round(medians["handle"] / medians["http"], 3),
                    }
                    print(f"{count} frame(s)/call: {report[f'frames_{count}']}")
            serve.delete(APP)
    finally:
        serve.shutdown()
        ray.shutdown()
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "ray_handle.json").write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {RESULTS / 'ray_handle.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
