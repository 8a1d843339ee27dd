"""Score the target resolver on the labelled instruction → target benchmark.

Prints the overall pass rate, the pass rate per category and for object-centric vs not (the
README asks for all three: half the cases are easy craft/techtree negatives, so the overall
number alone flatters a resolver). Scoring follows
``tests/data/target_resolution/README.md`` exactly.

Usage::

    python bench/eval_targets.py                       # rules only, public split
    python bench/eval_targets.py --json out.json --failures
    python bench/eval_targets.py --domain general      # rules for non-MineCLIP backends on
                                                       # fpv_public.jsonl: development, held-out,
                                                       # and the blind heldout_r*.jsonl sets
    python bench/eval_targets.py --llm-base-url http://127.0.0.1:8000/v1 --llm-model m \\
        --llm-api-key-env OPENAI_API_KEY
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from collections import defaultdict
from pathlib import Path

from reward_service.targets import DOMAINS, LLMResolver, TargetResolver

DATA = Path(__file__).resolve().parents[1] / "tests/data/target_resolution"
DEFAULT_CASES = DATA / "public.jsonl"
FPV_CASES = DATA / "fpv_public.jsonl"
BLIND_CASES = tuple(sorted(DATA.glob("heldout_r*.jsonl")))
"""First-person sets written without reading the public lines (issue 27; their README says how)."""
HELD_OUT_EVERY = 3
"""Every third line of ``fpv_public.jsonl`` (index % 3 == 2) is held out from rule writing."""
ARTICLES = {"a", "an", "the"}


def norm(s: str) -> str:
    """The README's normaliser (kept verbatim so scores are comparable)."""
    s = s.lower()
    s = re.sub(r"[_\-]+", " ", s)
    s = re.sub(r"[^a-z0-9 ]+", " ", s)
    w = s.split()
    while w and w[0] in ARTICLES:
        w.pop(0)
    if w and len(w[-1]) > 3 and w[-1].endswith("s") and not w[-1].endswith(("ss", "us", "is")):
        w[-1] = w[-1][:-1]
    return " ".join(w)


def passes(case: dict, pred_object_centric: bool, pred_target: str | None) -> bool:
    """The README's pass rule."""
    if pred_object_centric != case["object_centric"]:
        return False
    if not case["object_centric"]:
        return True
    return pred_target is not None and norm(pred_target) in {norm(a) for a in case["accept"]}


def load_cases(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def split_held_out(cases: list[dict]) -> tuple[list[dict], list[dict]]:
    """(development, held-out) halves of a case list, by line number.

    Fixed before the general rules were written (tests/data/target_resolution/README.md): the
    held-out lines measure rules that were never adjusted to them.
    """
    dev = [c for i, c in enumerate(cases) if i % HELD_OUT_EVERY != HELD_OUT_EVERY - 1]
    held_out = [c for i, c in enumerate(cases) if i % HELD_OUT_EVERY == HELD_OUT_EVERY - 1]
    return dev, held_out


def evaluate(cases: list[dict], resolver: TargetResolver) -> dict:
    """Resolve every case and aggregate pass counts overall, per category and per OC label."""
    groups: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    failures = []
    start = time.perf_counter()
    for case in cases:
        res = resolver.resolve(case["instruction"])
        ok = passes(case, res.object_centric, res.target)
        oc = "object-centric" if case["object_centric"] else "not object-centric"
        for key in ("overall", f"category:{case['category']}", f"label:{oc}"):
            groups[key][0] += ok
            groups[key][1] += 1
        if not ok:
            failures.append({**case, "pred_target": res.target, "pred_oc": res.object_centric})
    elapsed = time.perf_counter() - start
    rates = {k: {"passed": p, "total": n, "rate": p / n} for k, (p, n) in sorted(groups.items())}
    return {"rates": rates, "failures": failures, "seconds": elapsed, "cases": len(cases)}


def format_table(report: dict) -> str:
    rows = [("group", "passed", "total", "rate")]
    order = sorted(report["rates"], key=lambda k: (k != "overall", not k.startswith("label"), k))
    for key in order:
        r = report["rates"][key]
        rows.append((key, str(r["passed"]), str(r["total"]), f"{100 * r['rate']:.1f}%"))
    widths = [max(len(row[i]) for row in rows) for i in range(4)]
    lines = [
        "  ".join(
            [row[0].ljust(widths[0])]
            + [c.rjust(w) for c, w in zip(row[1:], widths[1:], strict=True)]
        )
        for row in rows
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument(
        "--cases",
        type=Path,
        help="labelled JSONL file (default: public.jsonl for minecraft, fpv_public.jsonl for "
        "general, which is then scored on its development and held-out lines separately)",
    )
    ap.add_argument("--domain", choices=DOMAINS, default="minecraft", help="which rules answer")
    ap.add_argument("--json", type=Path, help="also write the report (rates and failures) here")
    ap.add_argument("--failures", action="store_true", help="print every failing case")
    ap.add_argument("--llm-base-url", help="OpenAI-compatible API root, e.g. http://host/v1")
    ap.add_argument("--llm-model", default="gpt-4o-mini")
    ap.add_argument("--llm-api-key-env", default="OPENAI_API_KEY", help="env var with the key")
    ap.add_argument("--llm-timeout-s", type=float, default=10.0)
    args = ap.parse_args(argv)

    llm = None
    if args.llm_base_url:
        key = os.environ.get(args.llm_api_key_env)
        llm = LLMResolver(args.llm_base_url, args.llm_model, key, timeout_s=args.llm_timeout_s)
    resolver = TargetResolver(llm=llm, domain=args.domain)
    cases = load_cases(args.cases or (FPV_CASES if args.domain == "general" else DEFAULT_CASES))
    report = evaluate(cases, resolver)
    print(format_table(report))
    print(f"\n{report['cases']} cases in {report['seconds'] * 1000:.1f} ms")
    if args.domain == "general" and args.cases is None:
        for name, part in zip(("development", "held-out"), split_held_out(cases), strict=True):
            report[name] = evaluate(part, resolver)
            print(f"\n{name} lines ({report[name]['cases']} cases):")
            print(format_table(report[name]))
        for path in BLIND_CASES:
            report[path.stem] = evaluate(load_cases(path), resolver)
            print(f"\n{path.name}, written blind ({report[path.stem]['cases']} cases):")
            print(format_table(report[path.stem]))
    if args.failures:
        for f in report["failures"]:
            print(
                f"FAIL [{f['category']}] {f['instruction']!r}: got "
                f"{f['pred_target']!r} (oc={f['pred_oc']}), want {f['accept'][:3]} "
                f"(oc={f['object_centric']})"
            )
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
