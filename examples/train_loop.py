"""A minimal RL loop with COPL's focal reward from a running reward-service.

A random policy steps a Gymnasium vector env whose observations are Minecraft-sized RGB frames
(replayed from a folder of PNG/JPEG images, or random noise without one);
:class:`~reward_client.gym.VectorFocalRewardWrapper` adds the focal reward of every sub-env in ONE
request per step and puts the 10x16 confidence map into the observation. Swap the env and the
policy for yours; the wrapper lines stay the same.

Run a server first, e.g. the fast untrained twin::

    reward-service serve --checkpoint synthetic:0 --model-preset tiny --port 8000

then::

    python examples/train_loop.py --url http://127.0.0.1:8000 --steps 100 --envs 4 \\
        --frames-dir tests/data/frames --target pig
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from reward_client import RetryPolicy, RewardClient, RewardClientError
from reward_client.gym import VectorFocalRewardWrapper

FRAME_SHAPE = (160, 256, 3)  # MineCLIP's input: a 10x16 grid of 16-pixel patches


class FrameEnv(gym.Env[np.ndarray, np.int64]):
    """Shows ``frames`` in order from a random start; episodes last ``min_len..max_len`` steps."""

    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium's convention)

    def __init__(self, frames: Sequence[np.ndarray], min_len: int = 8, max_len: int = 24) -> None:
        self.frames = list(frames)
        self.min_len, self.max_len = min_len, max_len
        self.observation_space = spaces.Box(0, 255, FRAME_SHAPE, np.uint8)
        self.action_space = spaces.Discrete(4)
        self._index = self._left = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._index = int(self.np_random.integers(len(self.frames)))
        self._left = int(self.np_random.integers(self.min_len, self.max_len + 1))
        return self._obs(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self._index = (self._index + 1) % len(self.frames)
        self._left -= 1
        return self._obs(), 0.0, self._left <= 0, False, {}

    def _obs(self) -> np.ndarray:
        return self.frames[self._index].copy()


def load_frames(folder: Path | None, seed: int) -> list[np.ndarray]:
    """RGB frames resized to 160x256 from ``folder`` (recursively), or 32 random ones."""
    if folder is None:
        rng = np.random.default_rng(seed)
        return [rng.integers(0, 256, FRAME_SHAPE, dtype=np.uint8) for _ in range(32)]
    try:
        import cv2
    except ImportError:
        sys.exit("--frames-dir needs OpenCV: pip install opencv-python-headless")
    paths = sorted(p for p in folder.rglob("*") if p.suffix.lower() in {".png", ".jpg", ".jpeg"})
    if not paths:
        sys.exit(f"no PNG/JPEG images under {folder}")
    frames = []
    for path in paths:
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            sys.exit(f"cannot read {path}")
        if bgr.shape[:2] != FRAME_SHAPE[:2]:
            bgr = cv2.resize(bgr, FRAME_SHAPE[1::-1], interpolation=cv2.INTER_AREA)
        frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    return frames


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000", help="reward-service base URL")
    parser.add_argument("--steps", type=int, default=100, help="vector steps to run")
    parser.add_argument("--envs", type=int, default=4, help="number of sub-envs")
    parser.add_argument("--frames-dir", type=Path, default=None, help="images to replay")
    task = parser.add_mutually_exclusive_group()
    task.add_argument("--target", default=None, help='object to centre, e.g. "pig" (default)')
    task.add_argument("--instruction", default=None, help='e.g. "hunt a pig"')
    parser.add_argument("--delta", action="store_true", help="reward the change of focal reward")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.steps < 1 or args.envs < 1:
        parser.error("--steps and --envs must be >= 1")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        return run(args)
    except RewardClientError as exc:  # unreachable server, bad target, ...
        print(f"error: {type(exc).__name__} ({exc.code}): {exc.message}", file=sys.stderr)
        return 1


def run(args: argparse.Namespace) -> int:
    frames = load_frames(args.frames_dir, args.seed)
    envs = gym.vector.SyncVectorEnv([lambda: FrameEnv(frames) for _ in range(args.envs)])
    client = RewardClient(args.url, retry=RetryPolicy(max_attempts=4))
    task = (
        {"instruction": args.instruction} if args.instruction else {"target": args.target or "pig"}
    )
    envs = VectorFocalRewardWrapper(envs, client, delta=args.delta, **task)
    envs.action_space.seed(args.seed)
    try:
        if client.model().get("synthetic"):
            print("note: the server runs SYNTHETIC (untrained) weights: rewards are meaningless")
        sent_before = client.requests_sent  # the /v1/model reads above are not the loop's
        obs, _ = envs.reset(seed=args.seed)
        focal_sum, episodes, started = 0.0, 0, time.perf_counter()
        for step in range(1, args.steps + 1):
            actions = envs.action_space.sample()  # your policy(obs) goes here
            obs, reward, terminated, truncated, info = envs.step(actions)
            focal_sum += float(np.sum(info["focal_reward"]))
            episodes += int(np.sum(terminated | truncated))
            if step % max(1, args.steps // 5) == 0 or step == args.steps:
                print(
                    f"step {step:>5}/{args.steps}  reward {float(np.mean(reward)):+.5f}  "
                    f"map max {float(obs['confidence_map'].max()):.3f}"
                )
        elapsed = time.perf_counter() - started
        requests = client.requests_sent - sent_before
    finally:
        envs.close()
        client.close()
    count = args.steps * args.envs
    print(f"episodes finished: {episodes}")
    print(f"requests: {requests} ({elapsed / args.steps * 1000:.1f} ms per step)")
    timings = envs.timings()  # rolling per-step stats: where the step time goes
    print(
        "mean ms per step: env {:.1f}, reward request {:.1f} (server {:.1f})".format(
            timings["env_step"]["mean"],
            timings["request"]["mean"],
            timings.get("server_total", {}).get("mean", float("nan")),
        )
    )
    print(f"mean focal reward: {focal_sum / count:.6f} over {count} sub-env steps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
