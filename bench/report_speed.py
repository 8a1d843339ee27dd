"""The generated sections of the CPU-speed benches (issue 28): int8 candidates, the RL loop, the
single request's floor and the OpenMP wait policy.

Rendered through :mod:`bench.report` (its ``SECTIONS``), one run per CPU kind.
"""

# ruff: noqa: E501  (the Markdown table rows of the template are long lines by nature)
from __future__ import annotations

from bench.machine import describe

INT8_START, INT8_END = "<!-- perf-int8:start -->", "<!-- perf-int8:end -->"
RL_START, RL_END = "<!-- perf-rl-loop:start -->", "<!-- perf-rl-loop:end -->"
OMP_START, OMP_END = "<!-- perf-omp:start -->", "<!-- perf-omp:end -->"
FLOOR_START, FLOOR_END = "<!-- perf-http-floor:start -->", "<!-- perf-http-floor:end -->"

# bf16's tested bound against the goldens (docs/fidelity.md, tests/golden/test_golden_bf16.py):
# the bound a precision must keep for ``--dtype auto`` to pick it.
DOCUMENTED_BOUND = {"vocabulary": 0.02, "map": 1e-2, "reward": 5e-4}
GOAL = {"speedup": 1.8, "map": 0.02}  # issue 28's goal at batch 4, MineCLIP image tower


def load_note(report: dict) -> str:
    before, after = report.get("load_before"), report.get("load_after")
    if not before:
        return ""
    return f" Load average (1, 5, 15 min) before the run: {before}; after: {after or '?'}."


def one_run(command: str, report: dict, source: str, name: str) -> str:
    """The lines a speed section opens with: the bench's command, its raw numbers, the machine
    and the load around the run."""
    return f"""One run of `python -m {command}` (rendered by `python -m bench.report --write`;
raw numbers: [`{source}/{name}.json`]({source}/{name}.json)) on {describe(report["machine"])}.{load_note(report)}"""


def notes(report: dict) -> str:
    """The run's notes (how it was run, what disturbed it), as a list after its table."""
    return "".join(f"\n- {note}" for note in report.get("notes", []))


def render_int8(report: dict, source: str, name: str = "int8_candidates") -> str:
    """The int8 candidates side by side: speed ratios to torch fp32, fidelity of whole maps."""
    rows = []
    for candidate, row in report["candidates"].items():
        fid = row["fidelity"]
        within = (
            fid["goldens_max_abs_vocabulary_probability"] <= DOCUMENTED_BOUND["vocabulary"]
            and fid["goldens_max_abs_target_map"] <= DOCUMENTED_BOUND["map"]
            and fid["goldens_max_abs_reward"] <= DOCUMENTED_BOUND["reward"]
        )
        goal = (
            row["speedup_vs_fp32_wall"] >= GOAL["speedup"]
            and fid["goldens_max_abs_target_map"] <= GOAL["map"]
        )
        rows.append(
            f"| {candidate} | {row['wall_ms_median']:.0f} | {row['speedup_vs_fp32_wall']:.2f}× "
            f"| {row['speedup_vs_fp32_cpu']:.2f}× "
            f"| {fid['goldens_max_abs_vocabulary_probability']:.1e} "
            f"| {fid['goldens_max_abs_target_map']:.1e} | {fid['goldens_max_abs_reward']:.1e} "
            f"| {fid['fp32_max_abs_map']:.1e} | {fid['fp32_max_abs_reward']:.1e} "
            f"| {'yes' if within else 'no'} | {'yes' if goal else 'no'} |"
        )
    missing = "".join(
        f"\n- {candidate}: not built ({why})" for candidate, why in report["not_built"].items()
    )
    versions = ", ".join(f"{lib} {v}" for lib, v in report["versions"].items())
    frames = next(iter(report["candidates"].values()))["fidelity"]["fp32_frames"]
    return f"""One run of `python -m bench.int8_candidates` (rendered by `python -m bench.report --write`;
raw numbers: [`{source}/{name}.json`]({source}/{name}.json)) on {describe(report["machine"])}.
Full-size MineCLIP image towers (`synthetic:0` weights), each candidate served inside a full
`RewardEngine`; batch {report["batch"]}, wall time per call in alternating rounds (median of the
per-round ratios) and the process's CPU time per call, both as ratios to torch fp32 measured in
the same run.{load_note(report)} Fidelity: whole maps and rewards through the service's own
scoring, against the goldens' 5 reference frames (the bound bf16 is held to: vocabulary
probabilities ≤ {DOCUMENTED_BOUND["vocabulary"]}, maps ≤ {DOCUMENTED_BOUND["map"]:.0e},
rewards ≤ {DOCUMENTED_BOUND["reward"]:.0e}) and against fp32 on {frames} shipped MineDojo frames
× cow / pig / sheep. Goal (issue 28): ≥ {GOAL["speedup"]}× fp32 with maps within {GOAL["map"]}
of the goldens.

| candidate | ms / call | × fp32 (wall) | × fp32 (CPU time) | Δ vocabulary p (goldens) | Δ map (goldens) | Δ reward (goldens) | Δ map (fp32, {frames} frames) | Δ reward (fp32) | within bf16's bound | meets the goal |
| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |
{chr(10).join(rows)}
{missing}{notes(report)}

Versions: {versions}.
"""


RL_CONFIGS = (
    ("in_process", "in process"),
    ("tcp", "HTTP (TCP)"),
    ("uds", "HTTP (Unix socket)"),
    ("tcp_httpx", "HTTP (TCP), httpx's transport"),
    ("uds_httpx", "HTTP (Unix socket), httpx's transport"),
)


def render_rl_loop(report: dict, source: str, name: str = "rl_loop") -> str:
    """Env-steps/s of the ViZDoom loop with the focal reward against the bare loop."""
    rows = []
    for model, result in report["models"].items():
        for key, row in result.items():
            if not key.endswith("_envs"):
                continue
            envs = key.removesuffix("_envs")
            for config, label in RL_CONFIGS:
                if config not in row:
                    continue
                r = row[config]
                over = r.get("ms_over_in_process_median")
                rows.append(
                    f"| {model} | {envs} | {label} | {row['bare']['env_steps_per_s']:.0f} "
                    f"| {r['env_steps_per_s']:.1f} | {r['share_of_bare']:.1%} "
                    f"| {r['waiting_share']:.0%} | {r['request_ms_per_step']:.1f} "
                    f"| {'–' if over is None else f'{over:+.2f}'} |"
                )
    return f"""{one_run("bench.rl_loop", report, source, name)}
`{report.get("env_id", "VizdoomBasic-v1")}` with random actions, 1 env through `FocalRewardWrapper`, 4 and 16 through
`VectorFocalRewardWrapper` over a `SyncVectorEnv`; the server on the same machine (float32,
synthetic weights, torch's default threads; the OpenCLIP models at ViZDoom's 240×320). Every
configuration steps the same env in alternating rounds with the bare loop (no reward), so
"share of bare" is the median per-round ratio of env-steps/s. "Waiting" is the share of the
loop's wall time spent in the client's `rewards` call; "over in-process" the median per-round
difference per step between the served loop and the same wrapper over the engine in the bench's
process (1 env only: that is where per-request overhead shows).

| model | envs | reward from | bare env-steps/s | env-steps/s | share of bare | waiting | ms / step in `rewards` | ms / step over in-process |
| --- | --- | --- | --- | --- | --- | --- | --- | --- |
{chr(10).join(rows)}
{notes(report)}
"""


def render_omp_wait(report: dict, source: str, name: str = "omp_wait") -> str:
    """Single-frame calls with each OpenMP wait policy, quiet and under load."""
    policies = ("libgomp", "short-spin", "passive")
    rows = []
    for model, conditions in report["models"].items():
        for row in conditions.values():
            busy = row["busy_processes"]
            cells = [model, "quiet" if busy == 0 else f"{busy} busy processes"]
            cells += [f"{row[p]['ms_per_call_median']:.1f}" for p in policies]
            cells += [f"{row[p]['speed_vs_libgomp']:.2f}×" for p in policies[1:]]
            cells += [f"{row[p]['server_cpu_ms_per_call_median']:.1f}" for p in policies]
            rows.append("| " + " | ".join(cells) + " |")
    return f"""{one_run("bench.omp_wait", report, source, name)}
One frame per `/v1/rewards` call (msgpack, loopback TCP) to three servers started alike but for
`--omp-wait-policy`, called in alternating rounds; "busy processes" spin on the cores for the
whole measurement, as an RL loop's envs and trainer would. Speed is the median per-round ratio
of call rates to `libgomp`'s; server CPU counts all the server's threads.

| model | machine | ms / call: libgomp | short-spin | passive | speed: short-spin | passive | server CPU ms / call: libgomp | short-spin | passive |
| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |
{chr(10).join(rows)}
{notes(report)}
"""


FLOOR_ROWS = (
    ("asyncio", "a bare `asyncio.Protocol`: reads the request, writes the canned answer"),
    (
        "uvicorn",
        "`serve`'s uvicorn (its bounded h11 protocol, asyncio's loop), an ASGI app that reads the body",
    ),
    ("uvicorn-uvloop", "the same on uvloop"),
    ("service", "`serve`: `POST /v1/rewards` with the frame the client sends"),
    (
        "service-client",
        "the same through `RewardClient.rewards` on the 240×320 frame (downsized to the input, arrays out)",
    ),
    ("in_process", "`RewardEngine.rewards` on the 240×320 frame in the bench's process, no HTTP"),
)


FLOOR_SPLIT = (
    (
        "event_loop_kernel_client",
        "Python's event loop, the kernel's loopback and the client's connection (`asyncio`)",
    ),
    ("uvicorn_h11", "uvicorn and h11 (`uvicorn` − `asyncio`)"),
    (
        "service_layers",
        "the service's own layers: middleware, routing, parsing, the batcher's thread hop, the "
        "reply (`service` − `uvicorn` − the model's time its replies report)",
    ),
    ("model_in_server", "the model in the server (its replies' `timings_ms.model`)"),
    (
        "client_arrays",
        "the client's side: the downsize to the model input where the frame is larger, the "
        "request from the array, the reply into arrays (`service-client` − `service`)",
    ),
)


def render_http_floor(report: dict, source: str, name: str = "http_floor") -> str:
    """A single-frame call's time, split by servers that do less and less of the work."""
    rows, splits = [], []
    for model, result in report["models"].items():
        sent = "×".join(str(side) for side in result["sent_frame"])
        for key, what in FLOOR_ROWS:
            row = result["rows"][key]
            rows.append(
                f"| {model} | `{key}` | {what} | {row['ms_per_call_median']:.2f} "
                f"| {row['client_minor_faults_per_call_median']:.1f} |"
            )
        split = result["split_ms"]
        items = "\n".join(f"  - {what}: {split[key]:.2f} ms" for key, what in FLOOR_SPLIT)
        splits.append(
            f"- **{model}** (sends {sent}: {result['body_bytes'] / 1000:.0f} kB up, "
            f"{result['reply_bytes'] / 1000:.1f} kB back; {result['rounds']} rounds of "
            f"{result['calls_per_round']} calls), {split['over_in_process']:+.2f} ms per call over "
            f"the engine in process, the model in the server "
            f"{split['model_in_server_over_in_process']:+.2f} ms of it:\n{items}"
        )
    return f"""{one_run("bench.http_floor", report, source, name)}
The same request, one 240×320 frame (ViZDoom's) as msgpack, on the client's own kept-alive
connection over loopback TCP, to servers that do less and less of the work, in alternating
rounds; the servers but `service` send the service's own answer, canned. Medians per call, and
the page faults of the bench's (the client's) process:

| model | configuration | what answers | ms / call | client page faults / call |
| --- | --- | --- | --- | --- |
{chr(10).join(rows)}

Where the time of a `RewardClient.rewards` call goes (medians of the differences within rounds).
Where the model's input is smaller than the frame (tiny MineCLIP: 160×256), the client downsizes
it, so the served model's time leaves out the resize that the in-process engine's includes:

{chr(10).join(splits)}
{notes(report)}
"""
