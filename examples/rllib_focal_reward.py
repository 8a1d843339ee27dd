"""PPO on RLlib's new API stack with the focal reward from the reward service's Ray Serve app.

Every EnvRunner's environment is wrapped in ``reward_client.gym.FocalRewardWrapper`` holding a
``reward_client.ray.RayRewardClient``: each step sends the frame to the deployment by handle
(a numpy array through Ray's object store: no HTTP, no JSON), adds ``coef`` × the focal reward
to the environment's reward, and puts the confidence map into the observation beside the
frame (a Dict observation, flattened for RLlib's default MLP by ``FlattenObservations``). A
callback logs the focal part of the reward on its own (``env_runners/focal_reward``), so a
run's results show how much of the return the service gave.

The environment is a stand-in for a first-person game: a camera pans over a fixed random
scene (actions: left, stay, right). Use your own env in ``focal_env`` instead.

Run it on a laptop (it starts ``ray.init()``, deploys the tiny synthetic model, trains):

    pip install -e ".[ray,rllib]" -e "./client[gym]"
    python examples/rllib_focal_reward.py --iterations 2

Synthetic (untrained) weights make the reward noise: the plumbing is real, the reward is not;
the summary says ``"synthetic": true``. For a real run, deploy the real weights
(``--checkpoint /path/to/attn.pth --preset attn``) or point ``--app`` at a running deployment
(``serve run reward_service.ray:build ...``) with ``--no-deploy``.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import tempfile
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

APP_NAME = "reward-service"
VIEW = (40, 64)  # frame height, width (the service resizes frames to its model input)
SCENE_WIDTH = 256
EPISODE_STEPS = 16


class PanoramaEnv(gym.Env[np.ndarray, np.int64]):
    """A camera panning over a fixed random scene: ``VIEW``-sized uint8 RGB frames.

    Actions 0/1/2 move the view left, keep it, move it right; episodes last
    ``EPISODE_STEPS`` steps; the environment's own reward is 0 (all reward is the focal one).
    """

    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium's convention)

    def __init__(self, config: dict[str, Any] | None = None) -> None:
        seed = int((config or {}).get("scene_seed", 0))
        self.scene = np.random.default_rng(seed).integers(
            0, 256, (VIEW[0], SCENE_WIDTH, 3), dtype=np.uint8
        )
        self.observation_space = spaces.Box(0, 255, (*VIEW, 3), np.uint8)
        self.action_space = spaces.Discrete(3)
        self.position = 0
        self.steps = 0

    def _frame(self) -> np.ndarray:
        return self.scene[:, self.position : self.position + VIEW[1]].copy()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.position = int(self.np_random.integers(0, SCENE_WIDTH - VIEW[1] + 1))
        self.steps = 0
        return self._frame(), {}

    def step(self, action: np.int64) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        shift = (int(action) - 1) * 8
        self.position = int(np.clip(self.position + shift, 0, SCENE_WIDTH - VIEW[1]))
        self.steps += 1
        return self._frame(), 0.0, False, self.steps >= EPISODE_STEPS, {}


def focal_env(config: dict[str, Any]) -> gym.Env:
    """The env an EnvRunner builds: ``PanoramaEnv`` with the focal reward and map, by handle.

    ``config``: ``app_name`` (the Serve application), ``target`` (what to look for),
    ``coef`` (weight of the focal reward), ``scene_seed``.
    """
    from reward_client.gym import FocalRewardWrapper
    from reward_client.ray import RayRewardClient

    client = RayRewardClient(config.get("app_name", APP_NAME))  # looks the app up in Serve
    return FocalRewardWrapper(
        PanoramaEnv(config),
        client,
        target=config.get("target", "cow"),
        coef=float(config.get("coef", 5.0)),
    )


def focal_callback() -> type:
    """An RLlib callback logging each step's focal reward (``info["focal_reward"]``)."""
    from ray.rllib.callbacks.callbacks import RLlibCallback

    class FocalRewardMetrics(RLlibCallback):
        def on_episode_step(self, *, episode: Any, metrics_logger: Any = None, **_: Any) -> None:
            info = episode.get_infos(-1)
            if metrics_logger is not None and "focal_reward" in info:
                metrics_logger.log_value("focal_reward", float(info["focal_reward"]), window=1000)

    return FocalRewardMetrics


def ppo_config(
    app_name: str = APP_NAME,
    target: str = "cow",
    *,
    env_runners: int = 1,
    batch_size: int = 64,
    minibatch_size: int = 32,
) -> Any:
    """A small PPO (new API stack) whose env steps are scored by the deployment."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.connectors.env_to_module import FlattenObservations
    from ray.tune.registry import register_env

    register_env("focal-panorama", focal_env)
    return (
        PPOConfig()
        .api_stack(enable_rl_module_and_learner=True, enable_env_runner_and_connector_v2=True)
        .environment("focal-panorama", env_config={"app_name": app_name, "target": target})
        .env_runners(
            num_env_runners=env_runners,
            num_envs_per_env_runner=1,
            rollout_fragment_length=batch_size // max(1, env_runners),
            env_to_module_connector=lambda env, spaces=None, device=None: FlattenObservations(),
        )
        .training(
            train_batch_size_per_learner=batch_size,
            minibatch_size=minibatch_size,
            num_epochs=1,
        )
        .rl_module(model_config={"fcnet_hiddens": [64]})
        .callbacks(focal_callback())
    )


def deploy(app_name: str, settings: dict[str, Any]) -> None:
    """The reward service as a Serve application (one replica), HTTP on ``/`` as well."""
    from ray import serve

    from reward_service.ray import build

    serve.run(
        build({"num_replicas": 1, "num_cpus": 0.5, "settings": settings}),
        name=app_name,
        route_prefix="/",
        logging_config={"log_level": "WARNING"},  # Serve logs every call at INFO: one per step
    )


def handle_calls(port: int) -> int:
    """Handle calls to ``/v1/rewards`` the deployment counted (its ``/metrics``)."""
    import httpx

    text = httpx.get(f"http://127.0.0.1:{port}/metrics", timeout=10).text
    pattern = re.compile(r"^reward_http_requests_total\{(.*)\} (\S+)$", re.MULTILINE)
    total = 0.0
    for labels, value in pattern.findall(text):
        if 'method="handle"' in labels and 'route="/v1/rewards"' in labels:
            total += float(value)
    return int(total)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--iterations", type=int, default=2)
    parser.add_argument("--target", default="cow")
    parser.add_argument("--app", default=APP_NAME, help="the Serve application to call")
    parser.add_argument("--no-deploy", action="store_true", help="use a running deployment")
    parser.add_argument("--checkpoint", default="synthetic:0")
    parser.add_argument("--preset", default="tiny", help="model_preset (attn: the real MineCLIP)")
    parser.add_argument("--port", type=int, default=8000, help="Serve's HTTP proxy port")
    parser.add_argument("--cache-dir", default=None, help="the service's cache (default: new)")
    parser.add_argument(
        "--address",
        default=None,
        help="ray.init(address=...): 'local' starts "
        "a new cluster, default: a running one if any, else a new one",
    )
    parser.add_argument("--num-cpus", type=int, default=None, help="for a new cluster")
    parser.add_argument("--batch-size", type=int, default=64)
    args = parser.parse_args(argv)

    import ray
    from ray import serve

    ray.init(address=args.address, num_cpus=args.num_cpus, include_dashboard=False)
    try:
        serve.start(http_options={"host": "127.0.0.1", "port": args.port})
        if not args.no_deploy:
            settings = {
                "checkpoint": args.checkpoint,
                "model_preset": args.preset,
                "cache_dir": args.cache_dir or tempfile.mkdtemp(prefix="rllib-focal-"),
            }
            deploy(args.app, settings)
        algo = ppo_config(args.app, args.target, batch_size=args.batch_size).build_algo()
        focal = env_steps = math.nan
        for iteration in range(args.iterations):
            result = algo.train()
            runners = result.get("env_runners", {})
            focal = float(runners.get("focal_reward", math.nan))
            env_steps = int(runners.get("num_env_steps_sampled_lifetime", 0))
            print(f"iteration {iteration + 1}: env steps {env_steps}, focal reward {focal:.4f}")
        algo.stop()
        from reward_client.ray import RayRewardClient

        summary = {
            "iterations": args.iterations,
            "env_steps": env_steps,
            "focal_reward_mean": focal,
            "handle_calls": handle_calls(args.port),
            "synthetic": bool(RayRewardClient(args.app).model()["synthetic"]),
        }
        print(json.dumps(summary))
        return summary
    finally:
        serve.shutdown()
        ray.shutdown()


if __name__ == "__main__":
    main()
