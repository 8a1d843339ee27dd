"""Standing mutations: each must make the tests named with it fail (run by hand).

A test that still passes with its feature broken proves nothing. This script breaks features
one at a time — the reward math in a few well-known ways, and the features a mutation audit found
whose tests passed with them broken (issue 29) — in a *copy* of the working tree (the tree itself
is never touched, so it is safe while others work in it), runs the tests that should notice, and
reports every mutation that survived. Not part of CI: each mutation costs a pytest run, and a few
run a real server or Chromium (the browser mutation needs ``/usr/bin/chromium``).

Usage (from the repository root)::

    python -m bench.mutations            # all mutations
    python -m bench.mutations -k binar   # those whose name contains "binar"

Exit status 0 when every mutation was caught (and the unmutated copy passes), 1 otherwise.
Add a mutation when you add reward math, or when an audit finds a feature whose tests still pass
with it broken: name it, give the exact line it changes and the tests that must catch it (the
fast ones where one can: a mutation caught only by a slow suite is caught late).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
FOCAL = "reward_service/rewards/focal.py"
CONFIDENCE = "reward_service/rewards/confidence.py"
VIDEO = "reward_service/rewards/video.py"
TEXT_FEATURES = "reward_service/text/features.py"
CONTRACT_OPTIONS = "tests/contract/test_rewards.py::test_rewards_options_match_engine"
BREAKER = "client/reward_client/_breaker.py"
WRAPPERS_UNIT = "tests/client/test_wrappers_unit.py"
SB3 = "client/reward_client/sb3.py"
GYM = "client/reward_client/gym.py"
CODECS = "reward_service/api/codecs.py"
FRAME_LIMITS = "tests/contract/test_frame_limits.py"
GUARD = "reward_service/api/guard.py"
HOSTILE_CONNECTIONS = "tests/reliability/test_hostile_connections.py"
APP = "reward_service/app.py"
TEXT_CACHE = "reward_service/text/cache.py"
BATCHING = "reward_service/serving/batching.py"
LLM = "reward_service/targets/llm.py"
OBSERVE = "reward_service/api/observe.py"
API_GUARDS = "tests/test_api_guards.py"
PACKED = "reward_service/models/packed.py"
MINECLIP = "reward_service/models/mineclip.py"
OPENCLIP = "reward_service/backends/openclip.py"
INSPECTOR_JS = "reward_service/static/inspector/inspector.js"


@dataclass(frozen=True)
class Mutation:
    name: str
    path: str
    old: str  # must occur exactly once in the file
    new: str
    tests: tuple[str, ...]  # pytest arguments that must fail with the mutation in place


MUTATIONS = (
    Mutation(
        "gaussian sigma W/2 instead of W/3",
        FOCAL,
        'divisor = 3.0 if name == "gaussian" else 5.0',
        'divisor = 2.0 if name == "gaussian" else 5.0',
        ("tests/test_focal.py",),
    ),
    Mutation(
        "gaussian kernel not normalised to max 1",
        FOCAL,
        "        return kernel / kernel.max()",
        "        return kernel",
        ("tests/test_focal.py",),
    ),
    Mutation(
        "argmax mask ignored",
        FOCAL,
        "        maps = maps * argmax_masks",
        "        maps = maps",
        ("tests/test_focal.py", CONTRACT_OPTIONS, "-k", "asgi"),
    ),
    Mutation(
        "binarize threshold ignored",
        FOCAL,
        "    if binarize:",
        "    if False:",
        ("tests/test_focal.py", CONTRACT_OPTIONS, "-k", "asgi"),
    ),
    Mutation(
        "prompt denoising never applied",
        CONFIDENCE,
        "    if denoise:",
        "    if False:",
        ("tests/test_focal.py", CONTRACT_OPTIONS, "-k", "asgi"),
    ),
    Mutation(
        "prompt denoising thresholds the mean over patches, not the max",
        CONFIDENCE,
        "max_prob = probs.flatten(1, 2).amax(dim=1)",
        "max_prob = probs.flatten(1, 2).mean(dim=1)",
        ("tests/test_focal.py", "-k", "denoise"),
    ),
    Mutation(
        "softmax without MineCLIP's logit scale",
        CONFIDENCE,
        "    probs = torch.softmax(logit_scale * logits, dim=-1)\n    suppressed",
        "    probs = torch.softmax(logits, dim=-1)\n    suppressed",
        ("tests/test_focal.py", "tests/test_engine.py"),
    ),
    Mutation(
        "video reward: chance fixed at 1/32 whatever the prompt count",
        VIDEO,
        "(probs[:, 0] - 1.0 / logits.shape[-1])",
        "(probs[:, 0] - 1.0 / 32)",
        ("tests/test_focal.py", "tests/test_engine.py", "-k", "video or mineclip"),
    ),
    Mutation(
        "video reward: default negatives dropped",
        TEXT_FEATURES,
        "            negatives = self.negative_prompts",
        "            negatives = ()",
        ("tests/test_engine.py", "-k", "mineclip"),
    ),
    # ---- issue 29: features whose tests passed with them broken
    Mutation(
        "circuit breaker never closes after a good probe",
        BREAKER,
        "        self.started_at = None\n        return outage",
        "        return outage",
        (WRAPPERS_UNIT, "-k", "breaker"),
    ),
    Mutation(
        "SB3 wrapper: reward_missing always False",
        SB3,
        'info["reward_missing"] = source.missing',
        'info["reward_missing"] = False',
        (WRAPPERS_UNIT, "-k", "reward_missing"),
    ),
    Mutation(
        "gym wrapper: reward_missing always False",
        GYM,
        '            "reward_missing": score.missing,',
        '            "reward_missing": False,',
        (WRAPPERS_UNIT, "-k", "reward_missing"),
    ),
    Mutation(
        "vector wrapper: reward_missing always False",
        GYM,
        '"reward_missing": np.full(count, score.missing)',
        '"reward_missing": np.full(count, False)',
        (WRAPPERS_UNIT, "-k", "reward_missing"),
    ),
    Mutation(
        "vector wrapper, SAME_STEP: the terminal step rewards the reset frame",
        GYM,
        "        focal[final] = score.rewards[count:]",
        "        pass",
        (WRAPPERS_UNIT, "-k", "same_step"),
    ),
    Mutation(
        "vector wrapper, SAME_STEP: the next delta starts from the last frame",
        GYM,
        "next_baseline=current,",
        "next_baseline=None,",
        (WRAPPERS_UNIT, "-k", "same_step"),
    ),
    Mutation(
        "vector wrapper, NEXT_STEP: a truncated sub-env's reset step is rewarded",
        GYM,
        "self._resetting = np.logical_or(terminated, truncated)",
        "self._resetting = np.asarray(terminated, bool)",
        (WRAPPERS_UNIT, "-k", "truncation"),
    ),
    Mutation(
        "focal wrappers: maps asked for whatever add_map_to_obs says (issue 25's drift)",
        "client/reward_client/_config.py",
        '"return_maps": self.add_map_to_obs}',
        '"return_maps": True}',
        ("tests/client/test_focal_config.py", "-k", "maps_exactly"),
    ),
    Mutation(
        "clients: a request refused as too large is not split (the sync and async core)",
        "client/reward_client/_base.py",
        "                call.too_large(chunk, exc)\n",
        "                raise\n",
        ("tests/client/test_large_frames.py", "-k", "halves"),
    ),
    Mutation(
        "SB3 wrapper: terminal_observation keeps no map of its own",
        SB3,
        "            infos[i][TERMINAL] = with_map(infos[i][TERMINAL], score.maps[count + k])",
        "            infos[i][TERMINAL] = with_map(infos[i][TERMINAL], score.maps[i])",
        (WRAPPERS_UNIT, "-k", "terminal"),
    ),
    Mutation(
        "raw-block request pixels counted as N·W",
        CODECS,
        "check_request_pixels(shape[0] * shape[1] * shape[2], max_request_pixels)",
        "check_request_pixels(shape[0] * shape[2], max_request_pixels)",
        (FRAME_LIMITS,),
    ),
    Mutation(
        "JPEG header: height and width swapped",
        CODECS,
        'height, width = struct.unpack(">HH", data[offset + 5 : offset + 9])',
        'width, height = struct.unpack(">HH", data[offset + 5 : offset + 9])',
        (FRAME_LIMITS,),
    ),
    Mutation(
        "declared Content-Length over max_body_bytes not refused early",
        GUARD,
        "if declared.isdigit() and int(declared) > self.max_body_bytes:",
        "if False:",
        (HOSTILE_CONNECTIONS, "-k", "declared"),  # a real server: in process the body is whole
    ),
    Mutation(
        "body budget never given back",
        GUARD,
        "            self.budget.give_back(held)",
        "            pass",
        (API_GUARDS, "-k", "budget"),
    ),
    Mutation(
        "LLM circuit never half-opens (a new full streak after open_s)",
        LLM,
        "self._streak = self.failures - 1  # half open",
        "self._streak = 0  # half open",
        (API_GUARDS, "-k", "circuit"),
    ),
    Mutation(
        "LLM resolver queues for a call slot instead of using the rules",
        LLM,
        "if not self._slots.acquire(blocking=False):",
        "if not self._slots.acquire():",
        ("tests/reliability/test_hostile_llm.py", "-k", "cost_other"),  # a real server
    ),
    Mutation(
        "request-id validation loosened to anything but CR/LF",
        OBSERVE,
        'REQUEST_ID = re.compile(r"[A-Za-z0-9._-]{1,64}")',
        'REQUEST_ID = re.compile(r"[^\\r\\n]{1,64}")',
        (API_GUARDS, "-k", "request_id"),
    ),
    Mutation(
        "CORS allows any origin",
        APP,
        "allow_origins=settings.auth.cors_origins,",
        'allow_origins=["*"],',
        ("tests/reliability/test_auth.py", "-k", "cors"),
    ),
    Mutation(
        "disk bound evicts the newest file too",
        TEXT_CACHE,
        "while self._disk_bytes > self._max_disk_bytes and len(self._disk) > 1:",
        "while self._disk_bytes > self._max_disk_bytes and self._disk:",
        ("tests/test_text_cache.py", "-k", "disk_bound"),
    ),
    Mutation(
        "cohort heuristic expects only the last batch's size",
        BATCHING,
        "self.policy.batch_done(self._peak_in_flight)",
        "self.policy.batch_done(len(batch))",
        ("tests/test_batching.py", "-k", "cohort"),
    ),
    Mutation(
        "batcher never waits for company (max_wait ignored)",
        BATCHING,
        "            if wait > 0:",
        "            if False:",
        ("tests/test_batching.py", "-k", "max_wait"),
    ),
    Mutation(
        "OpenCLIP position embeddings resized bilinear instead of bicubic",
        OPENCLIP,
        'resized = F.interpolate(image, size=grid, mode="bicubic", align_corners=False)',
        'resized = F.interpolate(image, size=grid, mode="bilinear", align_corners=False)',
        ("tests/test_openclip_backend.py", "-k", "position_embedding"),
    ),
    Mutation(
        "packing decided for any dtype on CPU",
        PACKED,
        'return device.type == "cpu" and dtype == torch.bfloat16 and _packed_ops_work()',
        'return device.type == "cpu" and _packed_ops_work()',
        ("tests/test_packed.py",),
    ),
    Mutation(
        "packing probe lets oneDNN's refusal of this CPU escape",
        PACKED,
        "    except (RuntimeError, AttributeError) as exc:",
        "    except AttributeError as exc:",
        ("tests/test_packed.py",),
    ),
    Mutation(
        "bf16 towers packed whether or not packing is supported",
        MINECLIP,
        "        if packing_supported(self.logit_scale.device, dtype):",
        "        if True:",
        ("tests/test_packed.py",),
    ),
    Mutation(
        "inspector overlay colour map reversed (colour bar unchanged)",
        INSPECTOR_JS,
        "context.fillStyle = colour((p - low) / span);",
        "context.fillStyle = colour(1 - (p - low) / span);",
        ("tests/browser/test_inspector.py", "-k", "scores_an_episode"),  # Chromium
    ),
)


def copy_tree(destination: Path) -> None:
    """Tracked and untracked-but-not-ignored files of the working tree (no venv, no caches)."""
    listed = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard", "-z"],
        cwd=REPO,
        check=True,
        capture_output=True,
    ).stdout.split(b"\0")
    for raw in filter(None, listed):
        relative = raw.decode()
        source = REPO / relative
        if source.is_file():
            target = destination / relative
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)


def run_tests(root: Path, tests: tuple[str, ...]) -> int:
    """pytest in the copy: the copy's packages shadow the editable install and any PYTHONPATH
    (the client distribution lives in ``client/``, so it is put first too; servers the tests
    start inherit the same path)."""
    command = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests]
    inherited = os.environ.get("PYTHONPATH", "")
    path = os.pathsep.join(filter(None, [str(root), str(root / "client"), inherited]))
    environment = {**os.environ, "PYTHONPATH": path}
    return subprocess.run(command, cwd=root, capture_output=True, env=environment).returncode


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-k", default="", help="only mutations whose name contains this")
    args = parser.parse_args()
    chosen = [m for m in MUTATIONS if args.k.lower() in m.name.lower()]
    survived: list[str] = []
    baseline: dict[tuple[str, ...], int] = {}  # each selection runs unmutated once
    with tempfile.TemporaryDirectory(prefix="mutations-") as tmp:
        root = Path(tmp)
        copy_tree(root)
        for mutation in chosen:
            path = root / mutation.path
            original = path.read_text()
            if original.count(mutation.old) != 1:
                print(f"STALE   {mutation.name}: the line to mutate is not in {mutation.path}")
                survived.append(mutation.name)
                continue
            if mutation.tests not in baseline:
                baseline[mutation.tests] = run_tests(root, mutation.tests)
            if baseline[mutation.tests] != 0:
                print(f"BROKEN  {mutation.name}: the tests fail even without the mutation")
                survived.append(mutation.name)
                continue
            path.write_text(original.replace(mutation.old, mutation.new))
            try:
                caught = run_tests(root, mutation.tests) != 0
            finally:
                path.write_text(original)
            print(f"{'caught ' if caught else 'SURVIVED'} {mutation.name}")
            if not caught:
                survived.append(mutation.name)
    print(f"{len(chosen) - len(survived)} of {len(chosen)} mutations caught")
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
