"""Static checks of the Ray deployment files (no cluster: KubeRay cannot run here).

``docker/ray/serve_config.yaml`` builds with the real application builder and settings;
``docker/ray/rayservice.yaml`` embeds the same application, its pod templates validate against
the Kubernetes schemas (kubernetes-validate does not know the RayService CRD itself), and it
mounts the weights claim that ``docker/k8s/weights-job.yaml`` seeds.
"""

from __future__ import annotations

import importlib
from typing import Any

import kubernetes_validate
import pytest
import yaml

from reward_service.cli import env_name, settings_flags
from reward_service.config import Settings
from tests.paths import REPO

pytest.importorskip("ray", reason="the ray extra is not installed")

from ray.serve import Application

from reward_service.ray import ServeArgs

pytestmark = pytest.mark.slow

SERVE_CONFIG = REPO / "docker/ray/serve_config.yaml"
RAYSERVICE = REPO / "docker/ray/rayservice.yaml"


def serve_config() -> dict[str, Any]:
    return yaml.safe_load(SERVE_CONFIG.read_text())


def rayservice() -> dict[str, Any]:
    return yaml.safe_load(RAYSERVICE.read_text())


def pod_templates(service: dict[str, Any]) -> list[dict[str, Any]]:
    cluster = service["spec"]["rayClusterConfig"]
    return [cluster["headGroupSpec"]["template"]] + [
        group["template"] for group in cluster["workerGroupSpecs"]
    ]


def test_ray_serve_config_builds_with_the_real_builder_and_settings():
    (app,) = serve_config()["applications"]
    module, _, name = app["import_path"].partition(":")
    builder = getattr(importlib.import_module(module), name)
    assert isinstance(builder(app["args"]), Application)
    args = ServeArgs.model_validate(app["args"])  # extra="forbid": a misspelt arg fails
    # device=cuda is refused on a machine without CUDA; every other field must validate
    Settings.model_validate({**args.settings, "device": "cpu"})
    settings_env = {env_name(path) for _, path, _ in settings_flags()}
    assert set(app["runtime_env"]["env_vars"]) <= settings_env
    assert app["route_prefix"] == "/", "the service's own paths (/v1/rewards) through the proxy"


def test_ray_serve_config_refuses_a_misspelt_arg():
    (app,) = serve_config()["applications"]
    with pytest.raises(ValueError, match="num_gpu"):
        ServeArgs.model_validate({**app["args"], "num_gpu": 1})


def test_ray_rayservice_embeds_the_serve_config_application():
    service = rayservice()
    assert service["apiVersion"] == "ray.io/v1" and service["kind"] == "RayService"
    embedded = yaml.safe_load(service["spec"]["serveConfigV2"])
    assert embedded["applications"] == serve_config()["applications"]


def test_ray_rayservice_pods_validate_and_fit_the_replicas():
    service = rayservice()
    version = kubernetes_validate.latest_version()
    for template in pod_templates(service):
        pod = {"apiVersion": "v1", "kind": "Pod", "metadata": {"name": "x"}, **template}
        kubernetes_validate.validate(pod, version, strict=True)
    (app,) = serve_config()["applications"]
    args = ServeArgs.model_validate(app["args"])
    cluster = service["spec"]["rayClusterConfig"]
    assert cluster["headGroupSpec"]["rayStartParams"]["num-cpus"] == "0"
    for group in cluster["workerGroupSpecs"]:
        (container,) = group["template"]["spec"]["containers"]
        resources = container["resources"]
        cpus = float(resources["requests"]["cpu"])
        gpus = float(resources["limits"]["nvidia.com/gpu"])
        per_pod = min(cpus // args.num_cpus, gpus // args.num_gpus if args.num_gpus else cpus)
        assert per_pod >= 1, "a worker pod must fit one replica"
        assert args.autoscaling is not None
        assert group["maxReplicas"] * per_pod >= args.autoscaling.max_replicas
        mounts = {mount["mountPath"]: mount for mount in container["volumeMounts"]}
        assert args.settings["checkpoint"].startswith(mounts["/weights"]["mountPath"] + "/")
        assert mounts["/weights"]["readOnly"] is True


def test_ray_rayservice_mounts_the_claim_the_weights_job_seeds():
    job_claims = {
        volume["persistentVolumeClaim"]["claimName"]
        for doc in yaml.safe_load_all((REPO / "docker/k8s/weights-job.yaml").read_text())
        if doc and doc["kind"] == "Job"
        for volume in doc["spec"]["template"]["spec"]["volumes"]
        if "persistentVolumeClaim" in volume
    }
    for template in pod_templates(rayservice())[1:]:
        claims = {
            volume["persistentVolumeClaim"]["claimName"]
            for volume in template["spec"]["volumes"]
            if "persistentVolumeClaim" in volume
        }
        assert claims and claims <= job_claims
