"""Shared by the reliability tests: request bodies, Prometheus text, process memory."""

from __future__ import annotations

import re
from pathlib import Path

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
