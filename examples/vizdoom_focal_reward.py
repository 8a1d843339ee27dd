"""COPL's focal reward in a first-person shooter: ViZDoom through the Gymnasium wrapper.

ViZDoom (``pip install vizdoom``: the game engine and its scenarios come in the wheel; it renders
headless) exposes Dict observations whose ``screen`` is a 240x320 RGB frame. A reward service on
the OpenCLIP backend at that input size sees a 15x20 grid of 16-pixel patches, and
:class:`~reward_client.gym.FocalRewardWrapper` adds the focal reward of each step and puts the
map into the observation (its shape read from ``/v1/model``, never assumed). A random policy
stands in for yours.

Run a server first. With ``synthetic:<seed>`` weights (untrained, for trying the plumbing: the
rewards mean NOTHING, and the service and this script say so)::

    reward-service serve --backend openclip:ViT-B-16 --checkpoint synthetic:0 \\
        --input-size 240x320 --port 8000

or with real weights where the hub is reachable (``--checkpoint pretrained:openai``), then::

    python examples/vizdoom_focal_reward.py --url http://127.0.0.1:8000 --steps 50 \\
        --instruction "shoot the monster"
"""

from __future__ import annotations

import argparse
import sys

import gymnasium as gym
import numpy as np

from reward_client import RewardClient, RewardClientError
from reward_client.gym import FocalRewardWrapper

MAP_KEY = "confidence_map"  # where the wrapper puts the map in Dict observations


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000", help="the reward service")
    parser.add_argument("--env", default="VizdoomBasic-v1", help="a ViZDoom Gymnasium env id")
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--instruction", default="shoot the monster")
    parser.add_argument("--seed", type=int, default=0)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    import vizdoom.gymnasium_wrapper  # noqa: F401  (registers the Vizdoom* env ids)

    client = RewardClient(args.url)
    try:
        model = client.model()
    except RewardClientError as exc:
        print(f"error: {exc}", file=sys.stderr)
        client.close()
        return 1
    env = FocalRewardWrapper(
        gym.make(args.env), client, instruction=args.instruction, frame_key="screen"
    )
    rewards: list[float] = []
    try:
        obs, _ = env.reset(seed=args.seed)
        env.action_space.seed(args.seed)
        synthetic = False
        for _ in range(args.steps):
            obs, _, terminated, truncated, info = env.step(env.action_space.sample())
            rewards.append(info["focal_reward"])
            synthetic = synthetic or info["synthetic"]
            if terminated or truncated:
                obs, _ = env.reset()
    except RewardClientError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        env.close()
    if synthetic:
        print("SYNTHETIC weights: these rewards are meaningless (untrained model)")
    grid = "x".join(str(n) for n in obs[MAP_KEY].shape)
    space = "x".join(str(n) for n in env.observation_space[MAP_KEY].shape)
    print(f"model: {model['name']}, screen {obs['screen'].shape[0]}x{obs['screen'].shape[1]}")
    print(f"target map: {grid} per step (observation space {space}), from {args.instruction!r}")
    print(f"mean focal reward: {np.mean(rewards):.6f} over {len(rewards)} steps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
