"""A change against its baseline, served side by side: ``serve`` from this checkout and from
another source tree (a ``git worktree`` of the baseline), the same single-frame
``/v1/rewards`` request to each in alternating rounds.

    git worktree add /tmp/base HEAD~1
    python -m bench.ab_serve --base /tmp/base               # → bench/results/ab_serve.json
    python -m bench.ab_serve                                # A/A: this checkout twice (the noise)
    python -m bench.ab_serve --base-args "--omp-wait-policy libgomp"   # flags instead of code

Per side: ms per call, the model's time its replies report (``timings_ms.model``) and the rest;
then the medians of the per-round differences (this checkout − base). Read "outside the model":
a change to the request path moves it, and the model's own drift does not. Ad hoc, like the
changes it compares, so nothing renders its results into the docs; the request floor
(``bench.http_floor``) is the committed split.
"""

from __future__ import annotations

import argparse
import shlex
import signal
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import torch

from bench.http_floor import post, service_model_ms
from bench.machine import load_average, machine_facts
from bench.omp_wait import MODELS, TARGET
from bench.run import RESULTS, interleaved, stopped_after, write_results
from reward_client._transport import KeepAliveConnections
from reward_client._wire import encode_rewards_request
from reward_service.testing import ServerProcess

REPO = Path(__file__).resolve().parents[1]


def tree_python(tree: Path) -> list[str]:
    """A Python that imports ``reward_service`` from ``tree``: it first on the path, and ``-P``
    so that ``-m`` does not put the working directory (this checkout, maybe) before it."""
    return ["env", f"PYTHONPATH={tree}", sys.executable, "-P"]


def imported_from(tree: Path) -> Path:
    """Where :func:`tree_python` imports ``reward_service`` from (checked before a run: a side
    that silently ran this checkout's code would compare a change with itself)."""
    code = "import reward_service; print(reward_service.__file__)"
    found = subprocess.run([*tree_python(tree), "-c", code], capture_output=True, text=True)
    if found.returncode != 0:
        raise RuntimeError(f"no reward_service importable from {tree}: {found.stderr[-500:]}")
    return Path(found.stdout.strip()).resolve()


class TreeServer(ServerProcess):
    """``serve`` run from the source tree ``tree``."""

    def __init__(self, tree: Path, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.tree = tree

    def command(self) -> list[str]:
        python, *rest = super().command()
        assert python == sys.executable
        return [*tree_python(self.tree), *rest]


def commit_of(tree: Path) -> str:
    """The tree's commit, ``+`` if it has uncommitted changes (``?`` outside git)."""

    def git(*words: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(["git", "-C", str(tree), *words], text=True, capture_output=True)

    head = git("rev-parse", "--short", "HEAD")
    if head.returncode != 0:
        return "?"
    dirty = git("status", "--porcelain", "--untracked-files=no").stdout.strip()
    return head.stdout.strip() + ("+" if dirty else "")


def run(args: argparse.Namespace) -> dict[str, Any]:
    preset, flags, size = MODELS[args.model]
    trees = {"base": args.base.resolve(), "this": REPO}
    for side, tree in trees.items():
        found = imported_from(tree)
        if not found.is_relative_to(tree):
            raise RuntimeError(f"the {side} side would import reward_service from {found}")
    cache = Path(tempfile.mkdtemp(prefix="ab-serve-"))
    extra = {"base": tuple(shlex.split(args.base_args)), "this": tuple(shlex.split(args.args))}
    servers: dict[str, ServerProcess] = {
        side: TreeServer(tree, cache, preset=preset, args=(*flags, *extra[side]))
        for side, tree in trees.items()
    }
    frame = np.random.default_rng(0).integers(0, 256, (1, *size, 3), dtype=np.uint8)
    body, headers = encode_rewards_request(frame, {"targets": [TARGET]}, {}, "msgpack")
    connections = KeepAliveConnections(httpx.Timeout(60.0))
    model_ms: dict[str, list[float]] = {side: [] for side in servers}  # per round, per call

    def round_of(side: str) -> Any:
        def run_round() -> None:
            total = 0.0
            for _ in range(args.calls):
                answer = post(connections, servers[side].url, body, headers)
                total += service_model_ms(answer.content)
            model_ms[side].append(total / args.calls)

        return run_round

    with stopped_after({}, servers):
        try:
            for server in servers.values():
                server.start(timeout_s=900)
            runs = {side: round_of(side) for side in servers}
            durations = interleaved(runs, 0.0, min_rounds=args.rounds)  # exactly that many
        finally:
            connections.close()
    rounds = {  # (ms per call, the model's ms per call), per round; interleaved's warm-up dropped
        side: [
            (t / args.calls * 1000, m)
            for t, m in zip(durations[side], model_ms[side][1:], strict=True)
        ]
        for side in servers
    }
    return {
        "model": args.model,
        "calls_per_round": args.calls,
        "rounds": args.rounds,
        "sides": {
            side: {
                "tree": str(trees[side]),
                "commit": commit_of(trees[side]),
                "flags": list(extra[side]),
                "ms_per_call_median": statistics.median(w for w, _ in rounds[side]),
                "model_ms_median": statistics.median(m for _, m in rounds[side]),
                "outside_model_ms_median": statistics.median(w - m for w, m in rounds[side]),
            }
            for side in servers
        },
        "this_minus_base": {
            "ms_per_call_median": statistics.median(
                t[0] - b[0] for t, b in zip(rounds["this"], rounds["base"], strict=True)
            ),
            "outside_model_ms_median": statistics.median(
                (t[0] - t[1]) - (b[0] - b[1])
                for t, b in zip(rounds["this"], rounds["base"], strict=True)
            ),
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", type=Path, default=REPO, help="baseline source tree")
    parser.add_argument("--base-args", default="", help="serve flags of the base side only")
    parser.add_argument("--args", default="", help="serve flags of this checkout's side only")
    parser.add_argument("--model", choices=list(MODELS), default="openclip-tiny")
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--calls", type=int, default=40, help="per side and round")
    parser.add_argument("--output", type=Path, default=RESULTS)
    args = parser.parse_args()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # a timeout still stops the servers
    report: dict[str, Any] = {
        "what": "one frame per POST /v1/rewards to serve from two source trees, alternating "
        "rounds; synthetic weights, float32",
        "machine": machine_facts("cpu", torch.get_num_threads()),
        "load_before": load_average(),
    }
    report.update(run(args))
    diff = report["this_minus_base"]
    print(
        f"this - base per call: {diff['ms_per_call_median']:+.3f} ms, outside the model "
        f"{diff['outside_model_ms_median']:+.3f} ms",
        flush=True,
    )
    write_results(report, args.output, "ab_serve.json")


if __name__ == "__main__":
    main()
