"""Shared by the reliability tests: request bodies, Prometheus text, process memory."""

from __future__ import annotations

import re
import statistics
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import httpx
import msgpack
import numpy as np

MSGPACK_HEADERS = {"Content-Type": "application/msgpack", "Accept": "application/msgpack"}


def small_frames_body(count: int, seed: int = 0, target: str = "cow") -> bytes:
    """A msgpack /v1/rewards body of ``count`` random 16×16 frames. The model resizes every
    frame to 160×256, so each costs as much compute as a full frame while the bytes on the wire
    (and the client's CPU) stay small."""
    frames = np.random.default_rng(seed).integers(0, 256, (count, 16, 16, 3), dtype=np.uint8)
    block = {"data": frames.tobytes(), "shape": list(frames.shape)}
    return msgpack.packb({"frames": block, "target": target}, use_bin_type=True)


def metric(text: str, name: str, **labels: str) -> float:
    """Sum of the samples of ``name`` whose labels include ``labels`` (Prometheus text)."""
    total = 0.0
    for line in text.splitlines():
        match = re.match(rf"^{name}(?:\{{(.*)\}})? (\S+)$", line)
        if not match:
            continue
        found = dict(re.findall(r'(\w+)="([^"]*)"', match.group(1) or ""))
        if all(found.get(k) == v for k, v in labels.items()):
            total += float(match.group(2))
    return total


def rss_mb(pid: int) -> float:
    """Resident memory of a process (VmRSS), in MiB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for {pid}")


def reset_peak_rss(pid: int) -> None:
    """Restart a process's peak-RSS counter (VmHWM) at its current RSS (Linux clear_refs 5)."""
    Path(f"/proc/{pid}/clear_refs").write_text("5")


def peak_rss_mb(pid: int) -> float:
    """Peak resident memory (VmHWM) since the process started or ``reset_peak_rss``, in MiB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmHWM for {pid}")


@dataclass
class Beside:
    """An attack request and the normal requests sent one after another while it ran."""

    attack: httpx.Response
    attack_s: float
    normal_s: list[float]
    normal_status: list[int]
    unloaded_s: float

    def summary(self) -> str:
        beside = statistics.median(self.normal_s) if self.normal_s else float("nan")
        return (
            f"attack {self.attack.status_code} in {self.attack_s:.2f} s; {len(self.normal_s)} "
            f"normal requests beside it: median {beside * 1000:.0f} ms, max "
            f"{max(self.normal_s, default=float('nan')) * 1000:.0f} ms (unloaded median "
            f"{self.unloaded_s * 1000:.0f} ms)"
        )


def normal_request(client: httpx.Client) -> tuple[int, float]:
    """One model-size frame with an explicit, cached target: what a trainer sends each step."""
    frame = np.random.default_rng(7).integers(0, 256, (1, 160, 256, 3), dtype=np.uint8)
    body = msgpack.packb(
        {"frames": {"data": frame.tobytes(), "shape": list(frame.shape)}, "target": "cow"},
        use_bin_type=True,
    )
    started = time.perf_counter()
    response = client.post("/v1/rewards", content=body, headers=MSGPACK_HEADERS)
    return response.status_code, time.perf_counter() - started


def send_beside(url: str, attack: Callable[[httpx.Client], httpx.Response]) -> Beside:
    """Measure the normal request unloaded, then send ``attack`` and normal requests beside it
    (one at a time, on their own connection) until the attack is answered."""
    with httpx.Client(base_url=url, timeout=120) as client:
        normal_request(client)  # warm the connection
        unloaded = statistics.median(normal_request(client)[1] for _ in range(5))
    done = threading.Event()
    normal_s: list[float] = []
    normal_status: list[int] = []

    def normals() -> None:
        with httpx.Client(base_url=url, timeout=120) as client:
            while True:  # at least one, even beside an attack refused at once
                status, seconds = normal_request(client)
                normal_status.append(status)
                normal_s.append(seconds)
                if done.is_set():
                    break

    worker = threading.Thread(target=normals)
    with httpx.Client(base_url=url, timeout=300) as client:
        worker.start()
        started = time.perf_counter()
        try:
            response = attack(client)
        finally:
            attack_s = time.perf_counter() - started
            done.set()
            worker.join()
    return Beside(response, attack_s, normal_s, normal_status, unloaded)
