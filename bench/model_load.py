"""Measure memory and load time of the full MineCLIP model on this machine.

Writes a synthetic checkpoint in the official layout (634 MB, like attn.pth), then times
``load_model`` on it (md5 + torch.load + strict copy) and reports the process RSS.

    python bench/model_load.py [--json bench/results/model_load.json]
"""

from __future__ import annotations

import argparse
import json
import resource
import tempfile
import time
from pathlib import Path

import torch

from reward_service.models.checkpoint import file_md5, load_model, save_official_checkpoint
from reward_service.models.config import MINECLIP_ATTN
from reward_service.models.synthetic import synthetic_model


def rss_mb() -> float:
    with open("/proc/self/status") as handle:
        for line in handle:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(2)
    report: dict[str, float] = {"rss_start_mb": rss_mb()}
    started = time.perf_counter()
    model = synthetic_model(MINECLIP_ATTN, seed=0)
    report["synthetic_generate_s"] = time.perf_counter() - started
    report["parameters_millions"] = sum(p.numel() for p in model.parameters()) / 1e6
    report["rss_after_synthetic_mb"] = rss_mb()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "attn.pth"
        save_official_checkpoint(model, path)
        del model
        report["checkpoint_mb"] = path.stat().st_size / 2**20
        started = time.perf_counter()
        digest = file_md5(path)
        report["md5_s"] = time.perf_counter() - started
        started = time.perf_counter()
        loaded = load_model(path, allow_unknown_weights=True, expected_md5=digest)
        report["load_checkpoint_s"] = time.perf_counter() - started
        report["rss_after_load_mb"] = rss_mb()
        assert loaded.kind == "official"
    report["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    for key, value in report.items():
        print(f"{key:28s} {value:10.2f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
