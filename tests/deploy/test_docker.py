"""The CPU image and the compose stack on a real Docker engine, as a user runs them.

The image is built from the repository as docs/deployment.md says (``docker build -f
docker/Dockerfile -t reward-service:cpu .``) and ``REWARD_SERVICE_CHECKPOINT=synthetic:0 docker
compose up`` runs the repository's compose.yaml unchanged: the full-size model on synthetic
weights, what a user without the checkpoint gets. The stack is reached only through the port
compose publishes on 127.0.0.1.

Two additions to the build, for CI machines: ``--network host`` (their daemon runs without a
default bridge, so a build container has no other way out) and, when ``TORCH_INDEX_URL`` is set,
that index instead of download.pytorch.org (unreachable there; .ci/run points it at PyPI and the
stand-in base image carries the CPU wheel on pip's find-links). Registry images cannot be pulled
there either: .ci/run tags a stand-in for ``python:3.11-slim`` built from Debian packages.

Without a daemon the module is skipped, except in CI (``CI`` set), where it fails.
"""

from __future__ import annotations

import base64
import hashlib
import os
import re
import shlex
import threading
from pathlib import Path

import httpx
import numpy as np
import pytest

from tests.conftest import read_frame
from tests.deploy.docker_stack import IMAGE, ComposeStack, inspect, run, unavailable_reason
from tests.paths import REPO
from tests.servers import free_port

pytestmark = [pytest.mark.docker, pytest.mark.slow]

DEPLOYMENT = (REPO / "docs/deployment.md").read_text()  # the Docker section
BUILD_COMMAND = f"docker build -f docker/Dockerfile -t {IMAGE} ."
BUILD_TIMEOUT_S = 1500.0  # cold: torch and the dependencies are installed from the index
HEALTHY_TIMEOUT_S = 600.0  # the image's HEALTHCHECK start period: a cold vocabulary, busy CPU
FRAMES = {"cow_hunt/040.png": "cow", "pig_hunt/004.png": "pig"}
# Same torch build, CPU and dtype as this process (checked below); what may differ is how
# OpenMP splits the reductions among threads, which moves float32 results at rounding level.
MAP_ATOL = 1e-5
REWARD_ATOL = 1e-6


@pytest.fixture(scope="module")
def docker_log(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("docker") / "docker.log"


@pytest.fixture(scope="module")
def image(docker_log: Path) -> str:
    reason = unavailable_reason()
    if reason is not None:
        if os.environ.get("CI"):
            pytest.fail(f"CI must run the Docker tests, but {reason}")
        pytest.skip(reason)
    assert BUILD_COMMAND in DEPLOYMENT, "docs/deployment.md's build command changed: update this"
    ci_args = ["--network", "host"]
    if os.environ.get("TORCH_INDEX_URL"):
        ci_args += ["--build-arg", f"TORCH_INDEX_URL={os.environ['TORCH_INDEX_URL']}"]
    command = shlex.split(BUILD_COMMAND)
    run(
        [*command[:2], *ci_args, *command[2:]],
        env={"DOCKER_BUILDKIT": "0"},  # the builder docker-compose v1 uses; no frontend pull
        timeout_s=BUILD_TIMEOUT_S,
        log=docker_log,
    )
    return IMAGE


@pytest.fixture(scope="module")
def stack(image: str, docker_log: Path):
    compose = ComposeStack({"REWARD_SERVICE_CHECKPOINT": "synthetic:0"}, docker_log, free_port())
    compose.down()  # a crashed earlier run's containers and volumes
    try:
        compose("up", "-d", "--no-build", "reward-service")
        compose.wait_healthy("reward-service", HEALTHY_TIMEOUT_S)
        yield compose
    finally:
        compose.down()


def docker_exec(container: str, *command: str) -> str:
    return run(["docker", "exec", container, *command]).stdout


def text_cache_lookups(metrics: str, source: str) -> float:
    match = re.search(
        rf'^reward_text_cache_lookups_total{{cache="words",source="{source}"}} (\S+)$',
        metrics,
        re.MULTILINE,
    )
    assert match, f"no words/{source} counter in /metrics"
    return float(match.group(1))


def test_image_runs_as_its_non_root_user_with_the_cpu_torch_wheel(image: str):
    assert inspect(image)["Config"]["User"] == "app"
    uid = run(["docker", "run", "--rm", "--entrypoint", "id", image, "-u"]).stdout.strip()
    assert uid == "10001"
    help_text = run(["docker", "run", "--rm", image, "--help"]).stdout
    assert "serve" in help_text and "weights" in help_text
    versions = run(
        ["docker", "run", "--rm", "--entrypoint", "python", image, "-c",
         "import reward_service, torch; print(reward_service.__version__, torch.__version__)"]
    ).stdout.split()  # fmt: skip
    assert versions[0] == "0.1.0"
    assert versions[1].endswith("+cpu"), f"torch {versions[1]}: a CUDA build weighs gigabytes"


def test_compose_runs_the_weights_one_shot_then_a_healthy_service_on_loopback(stack):
    weights = inspect(stack.container("weights"))["State"]
    assert (weights["Status"], weights["ExitCode"]) == ("exited", 0)
    assert "no weights to fetch" in stack.logs("weights")
    service = stack.container("reward-service")
    bindings = inspect(service)["NetworkSettings"]["Ports"]["8000/tcp"]
    assert bindings == [{"HostIp": "127.0.0.1", "HostPort": str(stack.port)}]
    assert docker_exec(service, "id", "-u").strip() == "10001"
    model = httpx.get(f"{stack.url}/v1/model", timeout=10).json()
    assert model["synthetic"] is True and model["fingerprint"] == "synthetic:0"
    assert model["name"] == "mineclip-attn", "the full-size model, as users get it"


def test_compose_weights_import_takes_a_downloaded_file_into_the_volume_if_its_md5_is_known(
    stack, tmp_path: Path
):
    """docs/deployment.md's way around Drive's quota: `compose run ... weights weights import`."""
    downloaded = tmp_path / "attn.pth"
    content = np.random.default_rng(1).bytes(100_000)  # not the official file
    downloaded.write_bytes(content)
    command = ["run", "--rm", "-v", f"{downloaded}:/tmp/attn.pth:ro",
               "-e", "REWARD_SERVICE_CHECKPOINT=/weights/attn.pth",  # the default, real weights
               "weights", "weights", "import", "/tmp/attn.pth", "--no-progress"]  # fmt: skip
    refused = stack(*command, check=False)
    assert refused.returncode == 2, refused.stdout + refused.stderr
    assert "not the official MineCLIP" in refused.stdout + refused.stderr
    stack(*command, "--allow-unknown-weights")
    listing = stack("run", "--rm", "--entrypoint", "md5sum", "weights", "/weights/attn.pth")
    assert hashlib.md5(content).hexdigest() in listing.stdout


def test_compose_rewards_equal_the_in_process_engine(stack, full_model, full_cache_dir):
    from reward_service.backends.mineclip import place
    from reward_service.engine import RewardEngine
    from reward_service.models.checkpoint import LoadedModel

    frames = np.stack([read_frame(name) for name in FRAMES])  # uint8 [2, 160, 256, 3]
    body = {
        "frames": [{"raw": base64.b64encode(f.tobytes()).decode(), "shape": list(f.shape)}
                   for f in frames],
        "targets": list(FRAMES.values()),
    }  # fmt: skip
    response = httpx.post(f"{stack.url}/v1/rewards", json=body, timeout=120)
    assert response.status_code == 200, response.text
    served = response.json()["results"]
    dtype = httpx.get(f"{stack.url}/v1/model", timeout=10).json()["dtype"]
    loaded = LoadedModel(full_model, "synthetic", "synthetic:0", "synthetic:0")
    # full_engine's text cache: the full-size vocabulary is computed once per session (text
    # features are float32 whatever the served image dtype)
    engine = RewardEngine(place(loaded, dtype=dtype), cache_dir=full_cache_dir / "text")
    expected = engine.rewards(frames, targets=list(FRAMES.values()))
    assert [r["target"] for r in served] == expected.targets
    served_maps = np.array([r["map"] for r in served], dtype=np.float32)
    np.testing.assert_allclose(served_maps, expected.maps, rtol=0, atol=MAP_ATOL)
    rewards = np.array([r["reward"] for r in served])
    np.testing.assert_allclose(rewards, expected.rewards, rtol=0, atol=REWARD_ATOL)
    assert rewards.min() > 0 and abs(rewards[0] - rewards[1]) > 100 * REWARD_ATOL


def test_compose_stop_drains_and_a_restart_reads_the_text_cache_volume(stack):
    metrics = httpx.get(f"{stack.url}/metrics", timeout=10).text
    assert text_cache_lookups(metrics, "computed") > 0, "the first start encodes the vocabulary"
    service = stack.container("reward-service")
    cached = docker_exec(service, "find", "/cache/text", "-name", "*.npy").split()
    cached_words = [path for path in cached if "/prompts/" not in path]  # not video prompts
    assert cached_words, "the text cache is written to the cache volume"

    # A request still running when `stop` sends SIGTERM must be answered, then the server exits 0.
    frame = read_frame("cow_hunt/040.png")
    body = {"frames": [{"raw": base64.b64encode(frame.tobytes()).decode(), "shape": [160, 256, 3]}]
            * 16, "target": "cow"}  # fmt: skip
    answers: list[httpx.Response] = []
    sender = threading.Thread(
        target=lambda: answers.append(httpx.post(f"{stack.url}/v1/rewards", json=body, timeout=300))
    )
    sender.start()
    for _ in range(200):  # this scrape counts itself: 2 means the reward request is in flight
        in_flight = re.search(
            r"^reward_in_flight_requests (\S+)$",
            httpx.get(f"{stack.url}/metrics", timeout=10).text,
            re.MULTILINE,
        )
        if in_flight and float(in_flight.group(1)) >= 2:
            break
    else:
        pytest.fail("the 16-frame request was never seen in flight")
    stack("stop", "reward-service")
    sender.join(300)
    assert answers and answers[0].status_code == 200, answers
    assert len(answers[0].json()["results"]) == 16
    state = inspect(service)["State"]
    assert (state["Status"], state["ExitCode"]) == ("exited", 0)
    assert "draining" in stack.logs("reward-service")

    stack("start", "reward-service")
    stack.wait_healthy("reward-service", HEALTHY_TIMEOUT_S)
    metrics = httpx.get(f"{stack.url}/metrics", timeout=10).text
    assert text_cache_lookups(metrics, "computed") == 0, "a warm start encodes no word again"
    assert text_cache_lookups(metrics, "disk") >= len(cached_words)


def test_baked_image_holds_only_verified_weights(image: str, tmp_path: Path, docker_log: Path):
    """docker/Dockerfile.baked refuses a file of unknown md5, and bakes it only when told to,
    readable by the image's user at the path the image's checkpoint setting names."""
    context = tmp_path / "bake"
    context.mkdir()
    weights = np.random.default_rng(0).bytes(1 << 20)  # not a checkpoint: its md5 is unknown
    (context / "attn.pth").write_bytes(weights)
    baked = "reward-service:cpu-baked-test"
    build = ["docker", "build", "--force-rm", "-f", str(REPO / "docker/Dockerfile.baked"),
             "-t", baked, "--build-arg", f"BASE_IMAGE={image}"]  # fmt: skip
    env = {"DOCKER_BUILDKIT": "0"}
    refused = run([*build, str(context)], env=env, check=False, timeout_s=600, log=docker_log)
    assert refused.returncode != 0
    assert "md5" in refused.stdout + refused.stderr
    try:
        run([*build, "--build-arg", "ALLOW_UNKNOWN_WEIGHTS=true", str(context)],
            env=env, timeout_s=600, log=docker_log)  # fmt: skip
        script = (
            "import hashlib, os; from reward_service.config import Settings; s = Settings(); "
            "print(hashlib.md5(open(s.checkpoint, 'rb').read()).hexdigest(), "
            "s.allow_unknown_weights, os.getuid())"
        )
        out = run(["docker", "run", "--rm", "--entrypoint", "python", baked, "-c", script])
        md5, allowed, uid = out.stdout.split()
        assert md5 == hashlib.md5(weights).hexdigest()
        assert (allowed, uid) == ("True", "10001")
    finally:
        run(["docker", "rmi", "-f", baked], check=False)
