"""Static checks of what CI cannot run: the CUDA image and the GPU profile (no GPU), the nginx
profile (its registry image cannot be pulled), the baked-weights image with real weights, and the
Kubernetes manifests (no cluster; validated against the Kubernetes schemas). Every referenced file
exists, every command and env var is one the CLI/settings accept, and ports, volumes and health
checks agree with the app. The CPU image and the default compose stack run for real in
test_docker.py."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import kubernetes_validate
import pytest
import yaml

from reward_service.app import create_app
from reward_service.cli import build_parser, env_name, settings_flags
from reward_service.config import Settings
from tests.paths import REPO

pytestmark = pytest.mark.slow

DOCKERFILES = [REPO / "docker/Dockerfile", REPO / "docker/Dockerfile.cuda"]
BAKED_DOCKERFILE = REPO / "docker/Dockerfile.baked"
SETTING_ENV_VARS = {env_name(path) for _, path, _ in settings_flags()}
APP_PATHS = set(create_app(Settings(checkpoint="synthetic:0")).openapi()["paths"])


def compose() -> dict:
    return yaml.safe_load((REPO / "compose.yaml").read_text())


def k8s_documents() -> list[dict]:
    docs = []
    for path in sorted((REPO / "docker/k8s").glob("*.yaml")):
        docs += [doc for doc in yaml.safe_load_all(path.read_text()) if doc]
    return docs


def dockerfile_instructions(path: Path) -> list[tuple[str, str]]:
    text = re.sub(r"\\\n", " ", path.read_text())
    lines = [line.strip() for line in text.splitlines()]
    return [
        (line.split(None, 1)[0].upper(), line.split(None, 1)[1] if " " in line else "")
        for line in lines
        if line and not line.startswith("#")
    ]


def dockerfile_args(path: Path) -> dict[str, str]:
    """The build arguments with a default (``ARG NAME=value``)."""
    return dict(re.findall(r"^ARG (\w+)=(\S+)$", path.read_text(), re.M))


def dockerfile_env(instructions: list[tuple[str, str]]) -> dict[str, str]:
    env: dict[str, str] = {}
    for op, arg in instructions:
        if op == "ENV":
            env.update(dict(re.findall(r"(\w+)=(\S+)", arg)))
    return env


def check_cli(args: list[str]) -> None:
    """The arguments parse with the real CLI parser (argparse exits on anything unknown)."""
    build_parser().parse_args(args)


def check_env(env: dict[str, str]) -> None:
    for name in env:
        if name.startswith("REWARD_SERVICE_"):
            assert name in SETTING_ENV_VARS, f"{name} is not a setting"


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda p: p.name)
def test_dockerfile_is_consistent_with_the_cli_and_settings(dockerfile, monkeypatch):
    instructions = dockerfile_instructions(dockerfile)
    stages = [arg for op, arg in instructions if op == "FROM"]
    assert len(stages) >= 2, "multi-stage build"
    for op, arg in instructions:
        if op == "COPY" and "--from" not in arg:
            for source in shlex.split(arg)[:-1]:
                assert (REPO / source).exists(), f"COPY source {source} missing"
    entrypoint = next(yaml.safe_load(arg) for op, arg in instructions if op == "ENTRYPOINT")
    command = next(yaml.safe_load(arg) for op, arg in instructions if op == "CMD")
    assert entrypoint == ["reward-service"], "exec form, so SIGTERM reaches the server"
    check_cli(command)
    env = dockerfile_env(instructions)
    check_env(env)
    user = [arg for op, arg in instructions if op == "USER"]
    assert user and user[-1] not in ("root", "0"), "runs as a non-root user"
    exposed = [arg for op, arg in instructions if op == "EXPOSE"]
    assert exposed == [env["REWARD_SERVICE_PORT"]]
    health = next(arg for op, arg in instructions if op == "HEALTHCHECK")
    assert "/readyz" in health and "/readyz" in APP_PATHS
    assert "--start-period" in health
    volumes = next(arg for op, arg in instructions if op == "VOLUME")
    assert "/weights" in volumes and "/cache" in volumes
    assert env["REWARD_SERVICE_CHECKPOINT"].startswith("/weights/")
    assert env["REWARD_SERVICE_CACHE_DIR"] == "/cache"
    for name, value in env.items():
        if name.startswith("REWARD_SERVICE_") and name != "REWARD_SERVICE_DEVICE":
            monkeypatch.setenv(name, value)
    Settings()  # the image's configuration validates (device=cuda is checked on a GPU host)


def test_compose_services_use_real_commands_files_and_settings():
    spec = compose()
    services = spec["services"]
    assert {"weights", "reward-service", "reward-service-gpu", "replica", "nginx"} <= set(services)
    for name, service in services.items():
        if "build" in service:
            assert (REPO / service["build"]["context"] / service["build"]["dockerfile"]).is_file()
        if service.get("image", "").startswith("reward-service"):
            check_cli(service["command"])
            check_env(service.get("environment", {}))
        for volume in service.get("volumes", []):
            source = volume.split(":")[0]
            if source.startswith("./"):
                assert (REPO / source).is_file(), f"{name}: {source} missing"
            else:
                assert source in spec["volumes"], f"{name}: volume {source} undeclared"
    assert services["weights"]["command"][:2] == ["weights", "fetch"]
    for name in ("reward-service", "reward-service-gpu", "replica"):
        needs = services[name]["depends_on"]["weights"]["condition"]
        assert needs == "service_completed_successfully", "the service waits for the weights"
    published = [port for service in services.values() for port in service.get("ports", [])]
    assert published and all(
        port.startswith("${REWARD_PUBLISH_ADDRESS:-127.0.0.1}:") for port in published
    ), "ports are published on the host's loopback unless the user asks for more"
    assert services["reward-service"]["ports"] == [
        "${REWARD_PUBLISH_ADDRESS:-127.0.0.1}:${REWARD_PUBLISH_PORT:-8000}:8000"
    ]
    gpu = services["reward-service-gpu"]
    assert gpu["profiles"] == ["gpu"]
    assert gpu["deploy"]["resources"]["reservations"]["devices"][0]["driver"] == "nvidia"
    assert services["replica"]["profiles"] == services["nginx"]["profiles"] == ["scale"]


def test_compose_nginx_matches_the_service_limits():
    services = compose()["services"]
    nginx_env = services["nginx"]["environment"]
    service_env = services["replica"]["environment"]
    body_bytes = int(service_env["REWARD_SERVICE_LIMITS__MAX_BODY_BYTES"])
    assert nginx_env["REWARD_MAX_BODY"] == f"{body_bytes // 2**20}m"
    assert "replica:8000" in nginx_env["REWARD_UPSTREAM_SERVERS"]
    template = (REPO / "docker/nginx/reward-service.conf.template").read_text()
    for name in nginx_env:
        assert "${" + name + "}" in template, f"template does not use {name}"


def pod_containers(pod: dict) -> list[dict]:
    return pod.get("initContainers", []) + pod["containers"]


def test_k8s_manifests_probe_real_endpoints_and_run_real_commands():
    documents = k8s_documents()
    kinds = {doc["kind"] for doc in documents}
    assert {"Deployment", "Service", "HorizontalPodAutoscaler", "Job"} <= kinds
    deployment = next(doc for doc in documents if doc["kind"] == "Deployment")
    pod = deployment["spec"]["template"]["spec"]
    for container in pod_containers(pod):
        check_cli(container["args"])
        check_env({item["name"]: item.get("value", "") for item in container.get("env", [])})
    main = pod["containers"][0]
    for probe in ("readinessProbe", "livenessProbe", "startupProbe"):
        assert main[probe]["httpGet"]["path"] in APP_PATHS
    assert main["readinessProbe"]["httpGet"]["path"] == "/readyz"
    port = main["ports"][0]["containerPort"]
    env = {item["name"]: item["value"] for item in main["env"]}
    assert str(port) == env["REWARD_SERVICE_PORT"]
    assert pod["securityContext"]["runAsNonRoot"] is True
    service = next(doc for doc in documents if doc["kind"] == "Service")
    assert service["spec"]["selector"] == deployment["spec"]["selector"]["matchLabels"]
    hpa = next(doc for doc in documents if doc["kind"] == "HorizontalPodAutoscaler")
    assert hpa["spec"]["scaleTargetRef"]["name"] == deployment["metadata"]["name"]


def volume_mount(pod: dict, container: dict, mount_path: str) -> tuple[str | None, bool]:
    """(claim name, read-only) of the volume ``container`` mounts at ``mount_path``."""
    mount = next(m for m in container["volumeMounts"] if m["mountPath"] == mount_path)
    volume = next(v for v in pod["volumes"] if v["name"] == mount["name"])
    claim = volume.get("persistentVolumeClaim", {}).get("claimName")
    return claim, bool(mount.get("readOnly", False))


def test_k8s_weights_job_seeds_the_claim_the_deployment_reads():
    """Pods only read the weights; one Job writes them, at the path the pods load."""
    documents = k8s_documents()
    deployment = next(doc for doc in documents if doc["kind"] == "Deployment")
    job = next(doc for doc in documents if doc["kind"] == "Job")
    claims = {d["metadata"]["name"] for d in documents if d["kind"] == "PersistentVolumeClaim"}
    pod = deployment["spec"]["template"]["spec"]
    job_pod = job["spec"]["template"]["spec"]
    assert all(c["args"][0] != "weights" for c in pod_containers(pod)), "pods never download"
    seeder = job_pod["containers"][0]
    assert seeder["args"][:2] == ["weights", "fetch"]
    check_cli(seeder["args"])
    main = pod["containers"][0]
    pod_claim, pod_read_only = volume_mount(pod, main, "/weights")
    job_claim, job_read_only = volume_mount(job_pod, seeder, "/weights")
    assert pod_claim == job_claim and pod_claim in claims
    assert (pod_read_only, job_read_only) == (True, False)
    checkpoint = {c["name"]: {e["name"]: e["value"] for e in c["env"]} for c in (main, seeder)}
    assert (
        checkpoint[main["name"]]["REWARD_SERVICE_CHECKPOINT"]
        == (checkpoint[seeder["name"]]["REWARD_SERVICE_CHECKPOINT"])
    )
    assert job_pod["restartPolicy"] in ("OnFailure", "Never")
    assert job_pod["securityContext"]["runAsUser"] == pod["securityContext"]["runAsUser"]


@pytest.mark.parametrize(
    "manifest", sorted((REPO / "docker/k8s").glob("*.yaml")), ids=lambda p: p.name
)
def test_k8s_manifests_validate_against_the_kubernetes_schemas(manifest: Path):
    """Strict: a misspelt or misplaced field is an error, as `kubectl apply` would make it."""
    version = kubernetes_validate.latest_version()
    for document in yaml.safe_load_all(manifest.read_text()):
        if document:
            kubernetes_validate.validate(document, version, strict=True)


def test_k8s_schema_validation_rejects_a_misspelt_field():
    """The validator used above does reject what kubectl would (so its passing means something)."""
    deployment = next(doc for doc in k8s_documents() if doc["kind"] == "Deployment")
    container = deployment["spec"]["template"]["spec"]["containers"][0]
    container["readinesProbe"] = container.pop("readinessProbe")
    with pytest.raises(kubernetes_validate.ValidationError, match="readinesProbe"):
        kubernetes_validate.validate(deployment, kubernetes_validate.latest_version(), strict=True)


def builder_stage(path: Path) -> list[tuple[str, str]]:
    """The instructions from the first FROM up to the runtime stage's FROM."""
    instructions = dockerfile_instructions(path)
    froms = [i for i, (op, _) in enumerate(instructions) if op == "FROM"]
    return instructions[froms[0] : froms[1]]


def test_cuda_image_builds_its_package_like_the_cpu_image_ci_runs():
    """CI builds and runs only the CPU image; the CUDA one must install the package the same
    way (the broken dependency stub was in both), with only torch's index different."""
    cpu, cuda = builder_stage(DOCKERFILES[0]), builder_stage(DOCKERFILES[1])
    assert cpu == cuda
    args = {path.name: dockerfile_args(path) for path in DOCKERFILES}
    assert args["Dockerfile"].pop("TORCH_INDEX_URL").endswith("/cpu")
    assert args["Dockerfile.cuda"].pop("TORCH_INDEX_URL").endswith(("/cu128", "/cu126", "/cu129"))
    assert args["Dockerfile"] == args["Dockerfile.cuda"]
    for op, arg in cpu:
        assert not (op == "RUN" and "touch" in arg), "no stub package: its build/ outlives it"
    assert any(op == "RUN" and "reward_service.__version__" in arg for op, arg in cpu), (
        "the build fails if the installed package does not import"
    )


def test_baked_image_verifies_its_weights_and_serves_them_from_outside_the_volumes():
    instructions = dockerfile_instructions(BAKED_DOCKERFILE)
    assert dockerfile_args(BAKED_DOCKERFILE)["BASE_IMAGE"] == "reward-service:cpu"
    runs = [arg for op, arg in instructions if op == "RUN"]
    imports = [shlex.split(arg.split("&&")[0]) for arg in runs if "weights import" in arg]
    assert imports, "the file is md5-verified by `reward-service weights import`"
    check_cli(imports[0][1:])
    env = dockerfile_env(instructions)
    check_env(env)
    base = dockerfile_instructions(DOCKERFILES[0])
    base_volumes = next(arg for op, arg in base if op == "VOLUME")
    for volume in yaml.safe_load(base_volumes):
        assert not env["REWARD_SERVICE_CHECKPOINT"].startswith(volume + "/"), (
            "a build step's writes under a declared VOLUME are discarded"
        )
    final_copy = [arg for op, arg in instructions if op == "COPY"][-1]
    assert final_copy.startswith("--from=verify") and final_copy.endswith(
        env["REWARD_SERVICE_CHECKPOINT"]
    )
