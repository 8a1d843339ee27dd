"""Docker cannot run here, so the images, compose file and k8s manifests are checked statically:
every referenced file exists, every command and env var is one the CLI/settings accept, and ports,
volumes and health checks agree with the app."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
import yaml

from reward_service.app import create_app
from reward_service.cli import build_parser, env_name, settings_flags
from reward_service.config import Settings
from tests.servers import REPO

DOCKERFILES = [REPO / "docker/Dockerfile", REPO / "docker/Dockerfile.cuda"]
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
    env: dict[str, str] = {}
    for op, arg in instructions:
        if op == "ENV":
            env.update(dict(re.findall(r"(\w+)=(\S+)", arg)))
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
    assert services["reward-service"]["ports"] == ["8000:8000"]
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


def test_k8s_manifests_probe_real_endpoints_and_run_real_commands():
    documents = k8s_documents()
    kinds = {doc["kind"] for doc in documents}
    assert {"Deployment", "Service", "HorizontalPodAutoscaler"} <= kinds
    deployment = next(doc for doc in documents if doc["kind"] == "Deployment")
    pod = deployment["spec"]["template"]["spec"]
    for container in pod["initContainers"] + pod["containers"]:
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
