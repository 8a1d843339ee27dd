"""Bounded soak: 8 clients below capacity for ~90 s against a real server.

Zero errors; every request is answered exactly once and with its own result (each response
echoes its own request id and carries the in-process tiny engine's rewards for exactly its frames
and targets, and the server's request and frame counters equal what the clients sent); memory
stays flat. Prints one summary line for the README. ``REWARD_SOAK_SECONDS`` shortens or
lengthens it (default 90).
"""

from __future__ import annotations

import base64
import json
import os
import random
import statistics
import threading
import time
import uuid
from pathlib import Path

import httpx
import msgpack
import numpy as np
import pytest

from reward_service.engine import RewardEngine
from tests.contract.helpers import frames as real_frames
from tests.reliability.helpers import metric, rss_mb
from tests.servers import ServerProcess

SOAK_S = float(os.environ.get("REWARD_SOAK_SECONDS", "90"))
CLIENTS = 8
TARGETS = ("cow", "pig", "sheep", "tree", "water", "grass")
ATOL = 1e-5


def encode(frames: np.ndarray, task: dict, fmt: str) -> tuple[bytes, dict[str, str]]:
    if fmt == "msgpack":
        block = {"data": frames.tobytes(), "shape": list(frames.shape)}
        payload = {"frames": block, **task, "options": {"return_maps": False}}
        kind = "application/msgpack"
        return msgpack.packb(payload, use_bin_type=True), {"Content-Type": kind, "Accept": kind}
    listed = [
        {"raw": base64.b64encode(f.tobytes()).decode(), "shape": list(f.shape)} for f in frames
    ]
    payload = {"frames": listed, **task, "options": {"return_maps": False}}
    kind = "application/json"
    return json.dumps(payload).encode(), {"Content-Type": kind, "Accept": kind}


def decode(response: httpx.Response) -> tuple[np.ndarray, list[str]]:
    if response.headers["content-type"].startswith("application/msgpack"):
        body = msgpack.unpackb(response.content)
        rewards = np.frombuffer(body["rewards"]["data"], "<f4")
        return rewards, body["targets"]
    results = response.json()["results"]
    return np.asarray([r["reward"] for r in results], np.float32), [r["target"] for r in results]


@pytest.mark.slow
def test_soak_eight_clients_get_their_own_results_with_flat_memory(
    tiny_engine: RewardEngine, warm_cache_dir: Path
):
    pool = np.stack(real_frames(12))  # 12 distinct real 160×256 frames
    engine = tiny_engine  # the server's twin: tiny synthetic:0 in float32
    expected = {
        target: engine.rewards(pool, targets=target).rewards for target in TARGETS
    }  # expected[target][frame index]

    server = ServerProcess(warm_cache_dir, args=("--log-level", "error")).start()
    assert server.process is not None
    pid = server.process.pid
    stop = threading.Event()
    lock = threading.Lock()
    errors: list[str] = []
    latencies: list[float] = []
    replies_per_client = [0] * CLIENTS
    frames_sent = [0]
    rss: list[tuple[float, float]] = []
    started = time.monotonic()

    def client(seed: int) -> None:
        rng = random.Random(seed)
        with httpx.Client(base_url=server.url, timeout=30) as http:
            for _ in range(100_000):  # bounded; the clock stops it long before
                if stop.is_set():
                    return
                picks = rng.sample(range(len(pool)), rng.randint(1, 6))
                if rng.random() < 0.5:
                    targets = [rng.choice(TARGETS)] * len(picks)
                    task: dict = {"target": targets[0]}
                else:
                    targets = [rng.choice(TARGETS) for _ in picks]
                    task = {"targets": targets}
                body, headers = encode(pool[picks], task, rng.choice(["msgpack", "json"]))
                rid = uuid.uuid4().hex
                began = time.perf_counter()
                try:
                    response = http.post("/v1/rewards", content=body, headers={**headers,
                                         "X-Request-ID": rid})  # fmt: skip
                    took = time.perf_counter() - began
                    problem = None
                    if response.status_code != 200:
                        problem = f"{response.status_code} {response.text[:200]}"
                    elif response.headers.get("x-request-id") != rid:
                        problem = f"request id {response.headers.get('x-request-id')} != {rid}"
                    else:
                        rewards, got_targets = decode(response)
                        want = np.asarray(
                            [expected[t][i] for t, i in zip(targets, picks, strict=True)]
                        )
                        if got_targets != targets:
                            problem = f"targets {got_targets} != {targets}"
                        elif not np.allclose(rewards, want, rtol=0, atol=ATOL):
                            problem = f"rewards {rewards} != {want} for {picks} {targets}"
                except httpx.HTTPError as exc:
                    took, problem = time.perf_counter() - began, f"{type(exc).__name__}: {exc}"
                with lock:
                    latencies.append(took)
                    replies_per_client[seed] += 1
                    frames_sent[0] += len(picks)
                    if problem:
                        errors.append(problem)
                time.sleep(rng.uniform(0.05, 0.25))  # think time: below capacity

    def sample_rss() -> None:
        while not stop.wait(1.0):
            rss.append((time.monotonic() - started, rss_mb(pid)))

    threads = [threading.Thread(target=client, args=(i,), daemon=True) for i in range(CLIENTS)]
    sampler = threading.Thread(target=sample_rss, daemon=True)
    try:
        sampler.start()
        for thread in threads:
            thread.start()
        stop.wait(SOAK_S)
        stop.set()
        for thread in threads:
            thread.join(30)
        sampler.join(5)
        duration = time.monotonic() - started
        alive = server.process.poll() is None
        metrics = httpx.get(server.url + "/metrics", timeout=10).text
    finally:
        stop.set()
        server.stop()

    early = [mb for t, mb in rss if t >= min(30.0, SOAK_S / 3)]
    # both ends are the median of five 1 s samples: RSS swings by tens of MB within seconds as
    # the allocator takes and returns pages, so one sample at the start can sit in a trough
    at_half_minute = statistics.median(early[:5])
    at_end = statistics.median([mb for _, mb in rss[-5:]])
    growth = at_end - at_half_minute
    requests = len(latencies)
    print(
        f"\nsoak: {requests} requests ({frames_sent[0]} frames) from {CLIENTS} clients in "
        f"{duration:.0f} s, {len(errors)} errors, latency p50 "
        f"{statistics.median(latencies) * 1000:.0f} ms p99 "
        f"{float(np.percentile(latencies, 99)) * 1000:.0f} ms, RSS {at_half_minute:.0f} MB at "
        f"{min(30.0, SOAK_S / 3):.0f} s -> {at_end:.0f} MB at the end ({growth:+.1f} MB, peak "
        f"{max(mb for _, mb in rss):.0f})"
    )
    assert not errors, errors[:5]
    assert alive and not any(t.is_alive() for t in threads)
    # every client was answered repeatedly (how many times depends on the machine, not the code)
    assert min(replies_per_client) >= 2, replies_per_client
    # the server saw each request once and computed each frame once (each reply's own id and
    # rewards were checked above)
    served = metric(metrics, "reward_http_requests_total", route="/v1/rewards", status="200")
    assert served == requests, (served, requests)
    assert metric(metrics, "reward_frames_total") == frames_sent[0]
    assert growth < 100, rss
