"""Render the committed bench runs (docs/bench) as the generated sections of the docs.

python -m bench.report           # print the Markdown
python -m bench.report --write   # replace the text between each section's markers, in the file
                                 # (README.md or docs/*.md) that holds them
python -m bench.report --add bench/results/bench.json --write   # commit a fresh run, render

Each section renders one bench's runs (:data:`SECTIONS`): ``python -m bench.run`` (MineCLIP),
``bench.openclip_backends``, ``bench.int8_candidates``, ``bench.rl_loop``, ``bench.http_floor``, ``bench.omp_wait`` and
``bench.learning``.
Speed depends on the CPU kind more than on anything else (bf16 is native with AMX, emulated on
AVX2), so the speed sections keep one run per kind side by side: ``--add`` files a fresh run as
``<stem>-<kind>.json`` from the CPU it records.
"""

# ruff: noqa: E501  (the Markdown table rows of the template are long lines by nature)
from __future__ import annotations

import argparse
import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from bench.machine import describe
from bench.report_speed import (
    FLOOR_END,
    FLOOR_START,
    INT8_END,
    INT8_START,
    OMP_END,
    OMP_START,
    RL_END,
    RL_START,
    render_http_floor,
    render_int8,
    render_omp_wait,
    render_rl_loop,
)
from bench.run import DENSE_GFLOP_PER_FRAME, peak_for

REPO = Path(__file__).resolve().parent.parent
DOCS_BENCH = REPO / "docs" / "bench"
START, END = "<!-- perf:start -->", "<!-- perf:end -->"
OPENCLIP_START, OPENCLIP_END = "<!-- perf-openclip:start -->", "<!-- perf-openclip:end -->"
LEARNING_START, LEARNING_END = "<!-- learning:start -->", "<!-- learning:end -->"


def fps(value: float) -> str:
    return f"{value:.1f}"


def render(report: dict, source: str, name: str = "bench") -> str:
    inproc, service, ratios = report["in_process"], report["service"], report["ratios"]
    peak = {dtype: peak_for(report, f"{dtype}/4") for dtype in ("float32", "bfloat16")}
    machine = report["machine"]
    cpu = (
        describe(machine)
        if "cpu" in machine
        else "a 2-core CPU with AMX/AVX-512-BF16 (the run predates reports naming their CPU)"
    )
    peak_timing = (
        "timed in the same alternating rounds as the batch-4 figures"
        if "peak_gflops_in_rounds" in report
        else "timed once before the model's figures"
    )
    rows = []
    for b in (1, 4, 16, 64):
        rows.append(
            f"| {b} | {fps(inproc[f'float32/{b}']['frames_per_s'])} "
            f"| {fps(inproc[f'bfloat16/{b}']['frames_per_s'])} "
            f"| {ratios[f'bf16_vs_fp32/batch{b}']:.2f}× "
            f"| {fps(service[f'float32/msgpack/{b}']['frames_per_s'])} "
            f"({ratios[f'service_float32_msgpack_vs_inprocess/batch{b}']:.0%}) "
            f"| {fps(service[f'bfloat16/msgpack/{b}']['frames_per_s'])} "
            f"({ratios[f'service_bfloat16_msgpack_vs_inprocess/batch{b}']:.0%}) "
            f"| {fps(service[f'bfloat16/json/{b}']['frames_per_s'])} "
            f"({ratios[f'service_bfloat16_json_vs_inprocess/batch{b}']:.0%}) "
            f"| {inproc[f'bfloat16/{b}']['p50_ms']:.0f} / "
            f"{service[f'bfloat16/msgpack/{b}']['p50_ms']:.0f} / "
            f"{service[f'bfloat16/msgpack/{b}']['p99_ms']:.0f} |"
        )
    concurrent = []
    for c in (1, 4, 16, 32):
        fp32, bf16 = service[f"float32/concurrent/{c}"], service[f"bfloat16/concurrent/{c}"]
        concurrent.append(
            f"| {c} | {fps(fp32['frames_per_s'])} "
            f"({ratios[f'service_float32_{c}_clients_vs_inprocess_batch16']:.0%}) "
            f"| {fps(bf16['frames_per_s'])} "
            f"({ratios[f'service_bfloat16_{c}_clients_vs_inprocess_batch16']:.0%}) "
            f"| {bf16['batch_frames_mean']:.1f} "
            f"| {bf16['p50_ms']:.0f} / {bf16['p95_ms']:.0f} / {bf16['p99_ms']:.0f} |"
        )
    fp32_service = [
        ratios[f"service_float32_msgpack_vs_inprocess/batch{b}"] for b in (1, 4, 16, 64)
    ]
    bf16_service = [
        ratios[f"service_bfloat16_msgpack_vs_inprocess/batch{b}"] for b in (1, 4, 16, 64)
    ]
    bf16_16 = service["bfloat16/concurrent/16"]
    text = report["text_per_word_s"]
    startup = report["startup_s"]
    return f"""One run of `python -m bench.run` (rendered by `python -m bench.report --write`) on
{cpu}, full-size MineCLIP with `synthetic:0` weights (weights do not change
speed). Throughput on this VM drifts by up to ~25 % over minutes, so every ratio
compares configurations measured **in alternating rounds** (one call of each per round, for
several seconds): fp32 against bf16 against the naive loop in-process, and each HTTP figure against
the in-process engine timed in the same rounds. The benchmark's clients run on the same 2 cores as
the server, so HTTP figures are conservative. Raw numbers:
[`{source}/{name}.json`]({source}/{name}.json), plot: [`{source}/{name}.png`]({source}/{name}.png).

Roofline: matmul peak ({peak_timing}) {peak["float32"]:.0f} GFLOP/s fp32 and
{peak["bfloat16"]:.0f} GFLOP/s bf16; the dense path costs {DENSE_GFLOP_PER_FRAME:.1f} GFLOP per
frame, so the ceilings are {peak["float32"] / DENSE_GFLOP_PER_FRAME:.1f} and
{peak["bfloat16"] / DENSE_GFLOP_PER_FRAME:.0f} frames/s. In-process fp32 reaches
{ratios["roofline_fraction/float32/4"]:.0%} of its ceiling at batch 4, bf16
{ratios["roofline_fraction/bfloat16/4"]:.0%} at batch 4 and {ratios["roofline_fraction/bfloat16/16"]:.0%} at batch 16 (attention, LayerNorm and the
elementwise work do not speed up with AMX).

Frames/s by batch size: in-process `RewardEngine.rewards`, and the service over loopback HTTP with
one client sending that many frames per request (% = share of the in-process engine measured in
the same rounds, same dtype and batch):

| batch | in-proc fp32 | in-proc bf16 | bf16 / fp32 | HTTP fp32 msgpack | HTTP bf16 msgpack | HTTP bf16 JSON | bf16 ms: in-proc p50 / HTTP p50 / HTTP p99 |
| --- | --- | --- | --- | --- | --- | --- | --- |
{chr(10).join(rows)}

Concurrent single-frame clients (msgpack; the micro-batcher merges them; % = share of in-process
batch 16 measured just before and after):

| clients | HTTP fp32 frames/s | HTTP bf16 frames/s | bf16 mean batch (frames) | bf16 latency ms p50 / p95 / p99 |
| --- | --- | --- | --- | --- |
{chr(10).join(concurrent)}

| target (issue #7) | achieved in this run |
| --- | --- |
| default configuration (bf16 here) ≥ 3× the naive COPL loop at 4 envs | **{ratios["default_vs_naive/4_envs"]:.2f}×** ({fps(inproc["bfloat16/4"]["frames_per_s"])} vs {fps(report["naive_copl_4_envs"]["frames_per_s"])} frames/s; fp32 alone {ratios["fp32_vs_naive/4_envs"]:.2f}×) |
| bf16 ≥ 3× fp32 | {ratios["bf16_vs_fp32/batch1"]:.2f}× / {ratios["bf16_vs_fp32/batch4"]:.2f}× / {ratios["bf16_vs_fp32/batch16"]:.2f}× / {ratios["bf16_vs_fp32/batch64"]:.2f}× at batch 1 / 4 / 16 / 64 |
| service ≥ 90 % of in-process at equal batch | fp32 {" / ".join(f"{r:.0%}" for r in fp32_service)}; bf16 {" / ".join(f"{r:.0%}" for r in bf16_service)} at batch 1 / 4 / 16 / 64 (msgpack) |
| 16 concurrent single-frame clients ≥ 75 % of in-process batch 16 | fp32 {ratios["service_float32_16_clients_vs_inprocess_batch16"]:.0%}, bf16 {ratios["service_bfloat16_16_clients_vs_inprocess_batch16"]:.0%} |
| default vocabulary cold < 1 min, from disk < 1 s | text ensemble cold **{report["text_warm_up_cold_s"]:.1f} s** (EOT truncation: {text["truncated"]:.2f} s/word vs {text["77_tokens"]:.2f} s at 77 tokens); read back from the disk cache by a new engine **{report["text_warm_up_from_disk_s"]:.2f} s**; server start to `/readyz` {startup["cold_text_cache"]:.1f} s cold, {startup["warm_text_cache"]:.1f} s with a warm cache (most of it generating the synthetic weights and converting the bf16 copy) |

With 16 concurrent clients the batches average {bf16_16["batch_frames_mean"]:.1f} frames (bf16). The batcher
expects as many requests as were in flight while the previous batch ran and waits for them up to
`max_wait_ms` (20 ms) from when the batch could start; a lone caller never waits. Without that
(expecting only the last batch's size, counting the wait from the oldest request) the 16 clients
split into a large and a small alternating cohort with batches averaging about half the clients.
What is left of the gap is the clients' round trip between batches, during which the model idles,
and the CPU the 16 client threads take from the server on these 2 cores.

What made it fast, without changing the numbers: one forward for CLS and dense features, the last
block computing only the CLS query and the patches' value path, the temporal encoder's exact
length-1 shortcut (no q/k), `scaled_dot_product_attention`, text truncated after the longest EOT,
bf16 weights converted once (instead of autocast on every call: +19 %). For bf16 on CPU, the
QuickGELU `h·σ(1.702h)` folded into one SiLU (1.702 moved into the weights before the cast, an exact
identity) and every linear layer's weight pre-packed once for oneDNN with the bias and SiLU fused
into the matmul (1.3× at batch 1, 1.5× at batch 16 over plain bf16 `F.linear`, measured in one
process). Server side: msgpack frames without base64, every torch op on one thread (two OpenMP
thread teams on 2 cores made the encoder ~45 % slower), a plain ASGI request observer instead of
Starlette's `BaseHTTPMiddleware`, no thread-pool hops for dependencies, raw frames or explicit
targets (single-frame request overhead 3.1 → 1.8 ms). torch.compile is not used: in fp32 it gave
nothing; in bf16 (inductor, with or without freezing) it took 16–31 s per batch size
to compile and then ran about as fast as the packed eager path, which needs no compiling (and
inductor cannot lower the packed weights). The bf16 precision bound is tested against the goldens.

On a CUDA machine: `bash bench/gpu_check.sh --prepare` where PyPI is reachable (the wheels the GPU
image lacks, into `bench/gpu_wheels/`), then `bash bench/gpu_check.sh` there with that folder
carried: MineCLIP and the OpenCLIP backend on CUDA, < 10 min, one summary line each (not run yet:
no GPU has been available to this project).
"""


def render_openclip(report: dict, source: str, name: str = "openclip_backends") -> str:
    """The backends' section from ``bench.openclip_backends``'s report."""
    peak, batch = report["peak_gflops"], report["batch"]
    machine = report["machine"]
    fast_bf16 = machine["fast_bf16"]
    in_rounds = "peak_gflops_in_rounds" in report["vit_b16_240x320_in_process"][f"float32/{batch}"]
    cpu = describe(machine) if "cpu" in machine else "a 2-core CPU"
    ceiling_note = (
        "the peak is timed in the same alternating rounds as these figures"
        if in_rounds
        else "the peak is one 2048² matmul timed minutes earlier on a VM whose speed drifts\n"
        "by tens of percent, so a share near or above 100% means this ceiling is approximate, "
        "not that the\nmodel beats the matmul"
    )
    image = [
        f"| {name} | {row['frames_per_s']:.2f} | {row['gflop_per_frame']:.3g} "
        f"| {row['roofline_fraction_float32']:.0%} |"
        for name, row in report["image_side_float32"].items()
    ]
    inproc = report["vit_b16_240x320_in_process"]
    engine = [
        f"| {b} | {inproc[f'float32/{b}']['frames_per_s']:.2f} "
        f"| {inproc[f'bfloat16/{b}']['frames_per_s']:.2f} | {inproc[f'bf16_vs_fp32/{b}']:.2f}× |"
        for b in (1, batch)
    ]
    http = [
        f"| {key.split('/')[0]} | {row['http']['frames_per_s']:.2f} "
        f"({row['share_of_in_process']:.0%}) | {row['in_process']['frames_per_s']:.2f} "
        f"| {row['http']['p50_ms']:.0f} / {row['http']['p95_ms']:.0f} |"
        for key, row in report["vit_b16_240x320_http"].items()
    ]
    roof = report["vit_b16_240x320_roofline_fraction"]
    deviation = inproc["bf16_deviation_from_fp32"]
    bf16_note = (
        "with AMX/AVX-512-BF16"
        if fast_bf16
        else "**without** AMX/AVX-512-BF16: bf16 is emulated\nhere and slower than fp32, so "
        "`--dtype auto` picks fp32 on it; MineCLIP's bf16 figures above\nare from an AMX machine"
    )
    return f"""One run of `python -m bench.openclip_backends` (rendered by `python -m bench.report --write`;
raw numbers: [`{source}/{name}.json`]({source}/{name}.json))
on {cpu}, {bf16_note}; synthetic weights. FLOPs per frame are counted by torch's
`FlopCounterMode` on a real call (`bench/flops.py`: matrix products, convolutions and attention);
the ceiling is that count against the matmul peak measured in the same run
({peak["float32"]:.0f} GFLOP/s fp32, {peak["bfloat16"]:.0f} GFLOP/s bf16{"; each row's ceiling timed in its own rounds" if in_rounds else ""}).

Image side (`encode_frames`, fp32, batch {batch}, median of alternating rounds):

| backend, input (grid) | frames/s | GFLOP / frame | share of the fp32 ceiling |
| --- | --- | --- | --- |
{chr(10).join(image)}

OpenCLIP ViT-B-16 at 240×320 (15×20), the whole `RewardEngine.rewards` in process, fp32 and bf16
in alternating rounds (the ceiling shares at batch {batch}: fp32 {roof["float32"]:.0%}, bf16
{roof["bfloat16"]:.0%}; {ceiling_note}); bf16 against fp32 on {deviation["frames"]} real frames: maps differ by at most
{deviation["max_abs_map"]:.1e}, rewards by {deviation["max_abs_reward"]:.1e} (the tested bound: 1e-2 and 5e-4):

| batch | fp32 frames/s | bf16 frames/s | bf16 / fp32 |
| --- | --- | --- | --- |
{chr(10).join(engine)}

The same model served (`--backend openclip:ViT-B-16 --input-size 240x320`), one msgpack client
sending {batch} frames per request (% = share of the in-process engine measured in the same rounds):

| dtype | HTTP frames/s | in-process frames/s | HTTP ms p50 / p95 |
| --- | --- | --- | --- |
{chr(10).join(http)}
"""


def plus_minus(stat: dict | None, digits: int = 0) -> str:
    return "n/a" if stat is None else f"{stat['mean']:.{digits}f} ± {stat['sd']:.{digits}f}"


def render_learning(report: dict, source: str, name: str = "learning") -> str:
    """The learning experiment's section from ``bench.learning``'s report."""
    settings, summary, model = report["settings"], report["summary"], report["model"]
    rows = []
    for arm, row in summary["arms"].items():
        mine = [run for run in report["runs"] if run["arm"] == arm]
        focal = sum(run["intrinsic_mean"] for run in mine) / len(mine)
        rhos = [run["served_vs_truth"]["spearman"] for run in mine if run.get("served_vs_truth")]
        rho = f"{sum(rhos) / len(rhos):.2f}" if rhos else "–"
        rho = "undefined (constant reward)" if rho == "nan" else rho
        rows.append(
            f"| {arm} | {', '.join(str(seed) for seed in row['seeds'])} "
            f"| {plus_minus(row['final_return'], 1)} "
            f"| {plus_minus(row['steps_to_threshold'])} ({row['reached']}) "
            f"| {plus_minus(row['steps_per_s'], 1)} | {focal:.4f} | {rho} |"
        )
    weights = (
        "**synthetic (untrained) weights: noise**" if model["synthetic"] else "trained weights"
    )
    binarize = settings["binarize"]
    shaping = ", ".join(
        [f"kernel `{settings['kernel']}`"]
        + [f"maps binarised at {binarize}" if binarize else "no binarisation"]
        + (["the argmax mask (model arm)"] if settings["argmax_mask"] else [])
        + ["delta" if settings["delta"] else "no delta"]
    )
    seeds = ", ".join(str(s) for s in settings["seeds"])
    notes = "".join(f"\n- {note}" for note in report.get("notes", []))
    return f"""One run of `python -m bench.learning` (rendered by `python -m bench.report --write`;
raw numbers: [`{source}/{name}.json`]({source}/{name}.json)). PPO on `{report["env_id"]}`
(frame skip {report["frame_skip"]}, {settings["n_envs"]} envs), target "{report["target"]}",
seeds {seeds} (the table says which each arm ran), {settings["steps"]} env steps per run. Reward: extrinsic ×
{settings["extrinsic_coef"]:g} + {settings["coef"]:g} × focal ({shaping}), everything ×
{settings["reward_scale"]:g} for PPO. The model arm's focal reward comes from the running service
(`{model["name"]}`, `--checkpoint {settings["checkpoint"]}`, {weights}, grid
{model["grid"][0]}×{model["grid"][1]}); the truth arm's from the target's labels-buffer mask
scored by the same kernel on the grid of its own invocation's server (the notes say where the
arms ran in different invocations). The policy sees {report["policy_input"]} in every
arm. Returns are the extrinsic ones; "steps to threshold": the env step at which the mean of
{summary["window"]} consecutive episodes first reaches {summary["threshold"]:g} (mean ± sd over
the seeds that reached it). ρ: Spearman's rank correlation of the served focal reward with the
ground-truth one on the frames the model arm saw.

![PPO learning curves per arm]({source}/{name}.png)

| arm | seeds | final return (last {summary["window"]} episodes) | env steps to threshold (seeds reaching it) | env steps/s | mean focal term | ρ served vs truth |
| --- | --- | --- | --- | --- | --- | --- |
{chr(10).join(rows)}

{report["outcome"]}
{notes}
"""


# How runs on different CPU kinds (bench.machine.cpu_kind) are titled, in the order shown.
CPU_KINDS = {
    "amx": "CPUs with AMX (bf16 native)",
    "avx512": "AVX-512 CPUs without AMX",
    "avx2": "AVX2 CPUs without AVX-512 or AMX (bf16 emulated)",
}


class Section(NamedTuple):
    """A generated docs section: its markers, the bench run it renders and how to make one.

    A ``per_cpu_kind`` section keeps one committed run per CPU kind, ``<stem>-<kind>.json``
    (``bench-amx.json``, ``bench-avx2.json``), and shows each under its own heading, so that a
    run on an AVX2 machine does not overwrite the AMX figures or pass for them.
    """

    results: str  # the run's file name as its bench writes it (bench.json)
    start: str
    end: str
    render: Callable[[dict, str, str], str]  # (report, link prefix, file stem) -> Markdown
    command: str
    title: str = ""  # what the per-kind headings name
    per_cpu_kind: bool = False

    @property
    def stem(self) -> str:
        return Path(self.results).stem

    def runs(self, folder: Path) -> list[tuple[str | None, Path]]:
        """(CPU kind or None, committed run) in display order."""
        if not self.per_cpu_kind:
            path = folder / self.results
            return [(None, path)] if path.exists() else []
        return [
            (kind, folder / f"{self.stem}-{kind}.json")
            for kind in CPU_KINDS
            if (folder / f"{self.stem}-{kind}.json").exists()
        ]

    def generated(self, folder: Path, source: str) -> str | None:
        """The section from its start marker up to its end marker (None: no run committed)."""
        runs = self.runs(folder)
        if not runs:
            return None
        parts = [self.start + "\n"]
        for kind, path in runs:
            if kind is not None:
                parts.append(f"### {self.title} on {CPU_KINDS[kind]}\n\n")
            parts.append(self.render(json.loads(path.read_text()), source, path.stem))
            if kind is not None and kind != runs[-1][0]:
                parts.append("\n")
        return "".join(parts)


SECTIONS = (
    Section("bench.json", START, END, render, "python -m bench.run", "MineCLIP", True),
    Section(
        "openclip_backends.json",
        OPENCLIP_START,
        OPENCLIP_END,
        render_openclip,
        "python -m bench.openclip_backends",
        "The OpenCLIP backend",
        True,
    ),
    Section(
        "int8_candidates.json",
        INT8_START,
        INT8_END,
        render_int8,
        "python -m bench.int8_candidates",
        "Int8 candidates",
        True,
    ),
    Section(
        "rl_loop.json", RL_START, RL_END, render_rl_loop, "python -m bench.rl_loop", "RL loop", True
    ),
    Section(
        "http_floor.json",
        FLOOR_START,
        FLOOR_END,
        render_http_floor,
        "python -m bench.http_floor",
        "Request floor",
        True,
    ),
    Section(
        "omp_wait.json",
        OMP_START,
        OMP_END,
        render_omp_wait,
        "python -m bench.omp_wait",
        "OpenMP wait policy",
        True,
    ),
    Section(
        "learning.json", LEARNING_START, LEARNING_END, render_learning, "python -m bench.learning"
    ),
)


def add_run(path: Path, folder: Path = DOCS_BENCH) -> list[Path]:
    """Commit a fresh run (and its plot) into ``folder`` under its CPU kind's name.

    Raises:
        ValueError: a file no per-kind section renders, or a run that does not record its CPU.
    """
    (section,) = [s for s in SECTIONS if s.results == path.name] or [None]
    if section is None or not section.per_cpu_kind:
        names = ", ".join(s.results for s in SECTIONS if s.per_cpu_kind)
        raise ValueError(f"{path.name} is not a per-CPU-kind run ({names})")
    kind = json.loads(path.read_text()).get("machine", {}).get("cpu_kind")
    if kind not in CPU_KINDS:
        raise ValueError(
            f"{path} records no CPU kind (bench.machine.machine_facts): name it by hand"
        )
    copied = []
    for source in (path, path.with_suffix(".png")):
        if source.exists():
            target = folder / f"{section.stem}-{kind}{source.suffix}"
            shutil.copyfile(source, target)
            copied.append(target)
    return copied


def markdown_files(root: Path = REPO) -> list[Path]:
    """Where generated sections may live: the README and the pages under docs/."""
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def holding(marker: str, root: Path = REPO) -> Path:
    """The one Markdown file holding ``marker``, so a section moves with its page, not its tool."""
    found = [path for path in markdown_files(root) if marker in path.read_text()]
    if len(found) != 1:
        raise LookupError(f"{marker} is in {len(found)} Markdown files, not one: {found}")
    return found[0]


def link_prefix(page: Path, root: Path = REPO) -> str:
    """How ``page`` links to the committed runs in docs/bench (``bench`` from docs/*.md)."""
    return Path(os.path.relpath(root / "docs" / "bench", page.parent)).as_posix()


def replace_between(text: str, start: str, end: str, section: str) -> str:
    """``section`` (its start marker included) in place of ``start`` … up to ``end``."""
    before, rest = text.split(start, 1)
    return before + section + end + rest.split(end, 1)[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument(
        "--results",
        type=Path,
        default=DOCS_BENCH,
        help="the committed runs' folder (or a file in it)",
    )
    parser.add_argument(
        "--add", type=Path, nargs="*", default=(), help="fresh runs to copy in under their CPU kind"
    )
    parser.add_argument(
        "--source", default=None, help="how links reach the runs (default: docs/bench, relative)"
    )
    parser.add_argument(
        "--write", action="store_true", help="update the Markdown file holding each section"
    )
    args = parser.parse_args()
    folder = args.results if args.results.is_dir() else args.results.parent
    for run in args.add:
        for copied in add_run(run, folder):
            print(f"copied {run} to {copied}")
    for section in SECTIONS:
        page = holding(section.start)
        text = section.generated(folder, args.source or link_prefix(page))
        if text is None:
            continue
        if not args.write:
            print(text + section.end)
            continue
        page.write_text(replace_between(page.read_text(), section.start, section.end, text))
        print(f"updated {page.relative_to(REPO)} ({section.results})")


if __name__ == "__main__":
    main()
