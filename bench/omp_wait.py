"""How long torch's OpenMP workers spin between ops, measured where RL users run the service: a
single-frame ``/v1/rewards`` call to ``serve`` with each ``--omp-wait-policy`` (``short-spin``,
the default; ``passive``; ``libgomp``, its own defaults, the baseline), on a quiet machine and
with other busy processes on the cores (an RL loop's envs, trainers, other services).

    python -m bench.omp_wait                  # writes bench/results/omp_wait.json
    python -m bench.omp_wait --quick          # the tiny OpenCLIP model only, short rounds

The servers run at once (synthetic weights, float32, torch's default threads) and are called
in alternating rounds (``bench.run.interleaved``), so the VM's drift hits both alike; "under
load" starts ``--busy`` processes that spin on the CPU for the whole measurement. Per policy:
the call's wall time, the server's CPU time per call (``/proc/<pid>/stat``: spinning workers
show here) and the median per-round ratio to ``libgomp``.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bench.machine import load_average, machine_facts
from bench.run import RESULTS, interleaved, stopped_after, write_results
from reward_client import RewardClient
from reward_service.backends.openclip import TINY_ARCH
from reward_service.testing import ServerProcess

POLICIES = ("libgomp", "short-spin", "passive")
MODELS: dict[str, tuple[str, tuple[str, ...], tuple[int, int]]] = {
    # name: (MineCLIP preset, flags, frame size)
    "openclip-tiny": ("attn", ("--backend", f"openclip:{TINY_ARCH}", "--input-size", "240x320"),
                      (240, 320)),
    "mineclip-tiny": ("tiny", (), (160, 256)),
    "mineclip": ("attn", (), (160, 256)),
}  # fmt: skip
TARGET = "monster"


def server_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process, all its threads."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@contextmanager
def busy_processes(count: int) -> Iterator[None]:
    """``count`` processes spinning on the CPU until the block ends."""
    spinning = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(count)]
    try:
        yield
    finally:
        for process in spinning:
            process.kill()
            process.wait()


def measure(
    clients: dict[str, RewardClient],
    pids: dict[str, int],
    frame: np.ndarray,
    calls: int,
    seconds: float,
) -> dict[str, Any]:
    cpu: dict[str, list[float]] = {name: [] for name in clients}

    def rounds_of(name: str) -> Any:
        def run() -> None:
            before = server_cpu_s(pids[name])
            for _ in range(calls):
                clients[name].rewards(frame, targets=[TARGET])
            cpu[name].append((server_cpu_s(pids[name]) - before) / calls)

        return run

    durations = interleaved({name: rounds_of(name) for name in clients}, seconds, min_rounds=5)
    out: dict[str, Any] = {"calls_per_round": calls, "rounds": len(durations["libgomp"])}
    for name, times in durations.items():
        out[name] = {
            "ms_per_call_median": statistics.median(times) / calls * 1000,
            "server_cpu_ms_per_call_median": statistics.median(cpu[name][1:]) * 1000,
            "speed_vs_libgomp": statistics.median(
                base / t for base, t in zip(durations["libgomp"], times, strict=True)
            ),
        }
    return out


def run_model(name: str, args: argparse.Namespace, cache: Path) -> dict[str, Any]:
    preset, flags, size = MODELS[name]
    servers = {
        policy: ServerProcess(cache, preset=preset, args=(*flags, "--omp-wait-policy", policy))
        for policy in POLICIES
    }
    clients: dict[str, RewardClient] = {}
    with stopped_after(clients, servers):
        for server in servers.values():
            server.start(timeout_s=900)
        clients.update({p: RewardClient(s.url, encoding="msgpack") for p, s in servers.items()})
        pids = {p: s.process.pid for p, s in servers.items() if s.process is not None}
        frame = np.random.default_rng(0).integers(0, 256, (1, *size, 3), dtype=np.uint8)
        per_call_s = 0.3 if name == "mineclip" else 0.01
        calls = max(1, round(args.round_s / per_call_s))
        out: dict[str, Any] = {}
        for busy in (0, args.busy):
            with busy_processes(busy):
                row = measure(clients, pids, frame, calls, args.seconds)
            row["busy_processes"] = busy
            out["quiet" if busy == 0 else "under_load"] = row
            print(f"{name} busy={busy}: {summary_line(row)}", flush=True)
        return out


def summary_line(row: dict[str, Any]) -> str:
    return "; ".join(
        f"{p} {row[p]['ms_per_call_median']:.1f} ms/call, server CPU "
        f"{row[p]['server_cpu_ms_per_call_median']:.1f} ms, {row[p]['speed_vs_libgomp']:.2f}x"
        for p in POLICIES
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--models", nargs="*", choices=list(MODELS), default=None)
    parser.add_argument("--busy", type=int, default=None, help="busy processes (default: cores)")
    parser.add_argument("--seconds", type=float, default=None, help="per row (default 20)")
    parser.add_argument("--round-s", type=float, default=None, help="per policy round")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # a timeout still stops the servers
    args.models = args.models or (["openclip-tiny"] if args.quick else list(MODELS))
    args.busy = args.busy or os.cpu_count() or 2
    args.seconds = args.seconds or (3.0 if args.quick else 20.0)
    args.round_s = args.round_s or (0.2 if args.quick else 0.5)
    cache = Path(tempfile.mkdtemp(prefix="omp-wait-cache-"))
    report: dict[str, Any] = {
        "what": "single-frame /v1/rewards wall and server CPU per call, serve's "
        "--omp-wait-policy short-spin, passive and libgomp, alternating rounds, quiet and "
        "under load; "
        "synthetic weights, float32",
        "machine": machine_facts("cpu", torch.get_num_threads()),
        "load_before": load_average(),
        "models": {name: run_model(name, args, cache) for name in args.models},
    }
    write_results(report, args.output, "omp_wait.json")


if __name__ == "__main__":
    main()
