"""Every code block of the README and the docs pages runs in a test, or is listed here with the
reason it cannot.

``BLOCKS`` names each block by a line of it and says which test runs it, or why none does; the
inventory test fails on a block that is not listed (a new example nobody runs) and on an entry
whose block is gone. The blocks no other test file runs are run here, as pasted (only the port,
the cache and the output paths differ): the quickstart's try-it path, the offline ``inspect``
report on the shipped frames and the ``/v1/visualize`` request.
"""

from __future__ import annotations

import ast
import contextlib
import json
import os
import re
import signal
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.markdown import markdown_files
from tests.paths import REPO
from tests.servers import ServerProcess, free_port


@dataclass(frozen=True)
class Runs:
    test: str  # "tests/file.py::test_name"


@dataclass(frozen=True)
class NotRun:
    reason: str


BLOCKS: dict[str, Runs | NotRun] = {
    'pip install torch==2.13.0 && pip install -e ".[test]"': NotRun(
        "installs packages and starts a foreground server; .ci/run installs the same way in a "
        "fresh venv, and the quickstart's first-run block below runs that serve line"
    ),
    "python -m pytest -q\n": Runs(
        "tests/test_repo.py::test_repo_ci_runs_exactly_the_readme_test_command"  # CI runs it
    ),
    "--checkpoint demo:vizdoom --port 8000 &": Runs(
        "tests/test_readme_blocks.py::test_readme_quickstart_demo_block_maps_the_medkit"
    ),
    "--model-preset tiny --port 8000 &": Runs(
        "tests/test_readme_blocks.py::test_readme_quickstart_try_it_block_runs_as_pasted"
    ),
    "reward-service serve --checkpoint synthetic:0 --port 8000\n": NotRun(
        "the full model's cold start (minutes on a CI machine) in a foreground server; the "
        "try-it block runs the same lines on the tiny model, test_repo the full model in process"
    ),
    '"instruction":"hunt a cow"}\' \\': Runs(
        "tests/test_repo.py::test_repo_readme_client_and_curl_examples_run_against_a_server"
    ),
    'client.rewards(frames, targets=["cow", "pig", "sheep", "cow"])': Runs(
        "tests/test_repo.py::test_repo_readme_client_and_curl_examples_run_against_a_server"
    ),
    "VectorFocalRewardWrapper(envs, client": Runs(
        "tests/test_readme_gym.py::test_readme_gym_snippet_runs_and_its_comments_hold"
    ),
    "FocalRewardVecEnv(venv, RewardClient(": Runs(
        "tests/test_readme_gym.py::test_readme_sb3_ppo_snippet_trains_on_vizdoom"
    ),
    'engine = from_checkpoint("synthetic:0")': Runs(
        "tests/test_repo.py::test_repo_readme_in_process_example_runs"
    ),
    "reward-service inspect tests/data/frames/cow_hunt": Runs(
        "tests/test_readme_blocks.py::test_readme_inspect_block_runs_on_the_shipped_frames"
    ),
    '"scale":"auto"}': Runs(
        "tests/test_readme_blocks.py::test_readme_visualize_block_writes_an_overlay_png"
    ),
    "error: checkpoint file not found: /weights/atn.pth": NotRun(
        "sample output, not a command; tests/test_cli.py checks these messages from real "
        "serve processes"
    ),
    "docker build -f docker/Dockerfile -t reward-service:cpu .": NotRun(
        "needs a Docker engine and the network for the weights; tests/deploy/test_docker.py "
        "builds the image with this build line and runs the compose stack offline "
        "(synthetic weights)"
    ),
    'openclip_backend("openclip:ViT-B-16", "pretrained:openai"': NotRun(
        "downloads pretrained:openai from the Hugging Face hub, unreachable in CI; "
        "tests/test_openclip_backend.py builds the same backend on synthetic weights"
    ),
    "serve run reward_service.ray:build num_replicas=2": NotRun(
        "starts a Ray cluster and a KubeRay deployment; tests/ray/test_serve.py deploys the "
        "same application on a local cluster"
    ),
    " RL trainer process                                reward-service (one per GPU": NotRun(
        "a diagram"
    ),
    "--checkpoint demo:vizdoom --port 8000\n": NotRun(
        "a foreground server; tests/test_grounding.py builds the same backend from demo:vizdoom "
        "and checks what /v1/model reports of it"
    ),
    "--checkpoint demo:vizdoom\n": NotRun(
        "a foreground server; tests/test_grounding.py builds the same backend from demo:vizdoom "
        "and checks what /v1/model reports of it"
    ),
    "RL trainer process                              reward-service process (one": NotRun(
        "a diagram (docs/architecture.md)"
    ),
    "client/reward_client/   the separate": NotRun("a diagram of the layers"),
    "reward-service record-vizdoom data/vizdoom --episodes 2": NotRun(
        "records ViZDoom episodes and starts a foreground server; tests/test_record_vizdoom.py "
        "runs record-vizdoom's CLI and tests/test_evaluate.py runs evaluate against a real "
        "server on the same tiny OpenCLIP model"
    ),
    "python -m pytest -q                       # everything": NotRun(
        "the development commands: the test suite itself and benchmarks of minutes"
    ),
}


def readme_blocks() -> list[str]:
    """Every fenced block of README.md and docs/*.md, whatever its language (a diagram's bare
    fence included)."""
    return [
        found
        for page in markdown_files()
        for found in re.findall(r"^```[\w-]*\n(.*?)^```", page.read_text(), flags=re.S | re.M)
    ]


def block(key: str) -> str:
    (found,) = [b for b in readme_blocks() if key in b]
    return found


def test_readme_every_code_block_is_run_by_a_test_or_listed_with_its_reason():
    blocks = readme_blocks()
    for text in blocks:
        keys = [key for key in BLOCKS if key in text]
        assert len(keys) == 1, (
            f"README block not listed in tests/test_readme_blocks.py BLOCKS (run it in a test, "
            f"or say why it cannot run): {keys}\n{text[:300]}"
        )
    for key, how in BLOCKS.items():
        assert sum(key in text for text in blocks) == 1, f"no single README block holds {key!r}"
        if isinstance(how, Runs):  # the named test exists
            path, name = how.test.split("::")
            tree = ast.parse((REPO / path).read_text())
            names = {node.name for node in ast.walk(tree) if isinstance(node, ast.FunctionDef)}
            assert name in names, how.test


def run_shell(script: str, cwd: Path, env: dict[str, str], out: Path) -> tuple[int, str, str]:
    """``bash -c script`` in a process group of its own, output to files under ``out`` (a
    server the script leaves in the background would hold a pipe open): (exit code, stdout,
    stderr). What it leaves running is stopped with its group."""
    stdout_path, stderr_path = out / "stdout.txt", out / "stderr.txt"
    with stdout_path.open("w") as stdout, stderr_path.open("w") as stderr:
        process = subprocess.Popen(
            ["bash", "-c", script], cwd=cwd, env=env, stdout=stdout, stderr=stderr,
            start_new_session=True,
        )  # fmt: skip
        try:
            code = process.wait(timeout=300)
        finally:
            with contextlib.suppress(ProcessLookupError):  # the group may be gone already
                os.killpg(process.pid, signal.SIGTERM)
            process.wait(timeout=60)
    return code, stdout_path.read_text(), stderr_path.read_text()


def user_env(cache_dir: Path) -> dict[str, str]:
    """A user's environment, with the tests' warm tiny text cache (the block's commands take
    no --cache-dir, so the setting's environment variable points them at it)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("REWARD_SERVICE_")}
    return {**env, "REWARD_SERVICE_CACHE_DIR": str(cache_dir)}


@pytest.mark.slow  # the block starts a server
def test_readme_quickstart_try_it_block_runs_as_pasted(tiny_engine, tiny_cache_dir, tmp_path):
    script = block("--model-preset tiny --port 8000 &").replace("8000", str(free_port()))
    code, stdout, stderr = run_shell(script, tmp_path, user_env(tiny_cache_dir), tmp_path)
    assert code == 0, stderr[-2000:]
    decoder = json.JSONDecoder()
    ready, end = decoder.raw_decode(stdout)
    assert ready == {"status": "ready"}  # the readiness loop's comment
    answer = decoder.raw_decode(stdout[end:].strip())[0]
    documented = json.loads(script.split("\n# ", 1)[1].splitlines()[0])  # the comment's answer
    assert documented["target"] == "sheep"
    assert documented.items() <= answer.items(), answer  # what the comment says, it holds


@pytest.mark.slow  # a scoring subprocess
def test_readme_inspect_block_runs_on_the_shipped_frames(tiny_engine, tiny_cache_dir, tmp_path):
    script = block("reward-service inspect tests/data/frames/cow_hunt")
    script = script.replace("--out reports/", f"--out {tmp_path / 'reports'}")
    code, stdout, stderr = run_shell(script, REPO, user_env(tiny_cache_dir), tmp_path)
    assert code == 0, stderr[-2000:]
    written = [Path(line) for line in stdout.split()]
    assert sorted(p.suffix for p in written) == [".csv", ".csv", ".gif", ".gif", ".html", ".html"]
    assert all(p.is_file() and p.stat().st_size > 0 for p in written)
    assert "synthetic" in stderr.lower()  # the tiny model says it is untrained


@pytest.mark.slow  # a real server
def test_readme_visualize_block_writes_an_overlay_png(tiny_engine, tiny_cache_dir, tmp_path):
    with ServerProcess(tiny_cache_dir) as server:
        script = block('"scale":"auto"}').replace("localhost:8000", f"127.0.0.1:{server.port}")
        script = script.replace("/tmp/vis.json", str(tmp_path / "vis.json"))
        script = script.replace("-o overlay.png", f"-o {tmp_path / 'overlay.png'}")
        code, _, stderr = run_shell(script, REPO, user_env(tiny_cache_dir), tmp_path)
    assert code == 0, stderr[-2000:]
    assert (tmp_path / "overlay.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow  # the block starts a server
def test_readme_quickstart_demo_block_maps_the_medkit(tmp_path):
    """The first run as pasted writes the overlay, and its comment holds: the demo model's
    medkit map of that frame is brightest on the medkit, by the ground truth of the labelled
    episode the frame comes from (``tests/data/frames/vizdoom``), computed in process on the
    same backend as the block's server."""
    import cv2
    import numpy as np

    from reward_service.backends.openclip import TINY_ARCH, openclip_backend
    from reward_service.engine import RewardEngine
    from reward_service.labelled.episodes import load_labelled, patch_fractions
    from reward_service.labelled.words import load_words

    script = block("--checkpoint demo:vizdoom --port 8000 &").replace("8000", str(free_port()))
    script = script.replace("/tmp/medkit.json", str(tmp_path / "medkit.json"))
    script = script.replace("-o medkit.png", f"-o {tmp_path / 'medkit.png'}")
    code, stdout, stderr = run_shell(script, REPO, user_env(tmp_path / "cache"), tmp_path)
    assert code == 0, stderr[-2000:]
    assert json.JSONDecoder().raw_decode(stdout)[0] == {"status": "ready"}
    overlay = cv2.imread(str(tmp_path / "medkit.png"))
    assert overlay is not None and overlay.shape[0] >= 240 and overlay.shape[1] >= 320

    frame_path = REPO / re.search(r"tests/data/frames/vizdoom/\S+\.png", script).group(0)
    episode = load_labelled(frame_path.parent.with_suffix(".npz"))
    index = int(frame_path.stem)
    frame = cv2.cvtColor(cv2.imread(str(frame_path)), cv2.COLOR_BGR2RGB)
    assert np.array_equal(frame, episode.frames[index])  # the PNG is that frame of the episode
    engine = RewardEngine(openclip_backend(f"openclip:{TINY_ARCH}", "demo:vizdoom"))
    (medkit_map,) = engine.rewards(frame[None], targets="medkit").maps  # [rows, cols]
    mask = episode.mask(index, load_words(None).classes_for("medkit"))
    fractions = patch_fractions(mask, medkit_map.shape)
    brightest = np.unravel_index(medkit_map.argmax(), medkit_map.shape)
    assert fractions[brightest] > 0, (brightest, medkit_map.max())
