"""Unit tests of the focal wrappers over ``httpx.MockTransport``: frame formats, the circuit
breaker (on a fake clock), tasks, the synthetic flag, Gymnasium conventions and timings.

The mock service scores a frame by its brightness and its target's length
(``mean / 255 + len(target) / 100``) and answers maps of a 2×3 grid, so every reward differs
between the cases a test compares and nothing here can pass on a hard-coded 10×16.
"""

from __future__ import annotations

import copy
import json
import logging
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import httpx
import msgpack
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from reward_client import (
    FocalConfig,
    NotObjectCentricError,
    PayloadTooLargeError,
    RetryPolicy,
    RewardClient,
)
from reward_client._focal import FocalScorer, IntrinsicReward
from reward_client._tasks import TaskList
from reward_client.gym import FocalRewardWrapper, MineCLIPRewardWrapper, VectorFocalRewardWrapper

MSGPACK = "application/msgpack"
URL = "http://reward.test"
GRID = (2, 3)
SHAPE = (8, 10, 3)
TARGETS = {"hunt a cow": "cow", "shear a sheep": "sheep"}
BUDGET = RetryPolicy(max_attempts=3, backoff_s=0.0, max_backoff_s=0.0, jitter=0.0)


def focal_of(frame: np.ndarray, target: str) -> float:
    """The mock service's reward: brightness plus a per-target offset."""
    return float(frame.mean()) / 255.0 + len(target) / 100.0


def block(array: np.ndarray) -> dict[str, Any]:
    array = np.ascontiguousarray(array, dtype="<f4")
    return {"data": array.tobytes(), "shape": list(array.shape), "dtype": "<f4"}


class FakeService:
    """Plays /v1/model, /v1/targets, /v1/rewards and /v1/embeddings; ``down`` refuses
    connections. ``grid`` is the maps' shape; an embedding is ``embed_dim`` copies of the
    frame's brightness."""

    def __init__(
        self,
        synthetic: bool = False,
        max_frames: int | None = None,
        grid: tuple[int, int] = GRID,
        embed_dim: int = 5,
    ) -> None:
        self.synthetic, self.max_frames = synthetic, max_frames
        self.grid, self.embed_dim = grid, embed_dim
        self.down = False
        self.paths: list[str] = []
        self.sent_targets: list[list[str]] = []
        self.sent_frames: list[np.ndarray] = []
        self.sent_options: list[dict[str, Any]] = []  # each rewards request's options

    def __call__(self, request: httpx.Request) -> httpx.Response:
        self.paths.append(request.url.path)
        if self.down:
            raise httpx.ConnectError("connection refused")
        if request.url.path == "/v1/model":
            model = {"grid": list(self.grid), "synthetic": self.synthetic, "pad_embedding": None}
            return httpx.Response(200, json=model)
        if request.url.path == "/v1/targets":
            target = TARGETS.get(json.loads(request.content)["instruction"])
            body = {"target": target, "object_centric": target is not None, "source": "rules"}
            return httpx.Response(200, json=body)
        payload = msgpack.unpackb(request.content)
        shape = payload["frames"]["shape"]
        frames = np.frombuffer(payload["frames"]["data"], np.uint8).reshape(shape)
        fingerprint = "synthetic:0" if self.synthetic else "official"
        model = {"name": "m", "fingerprint": fingerprint, "synthetic": self.synthetic}
        if request.url.path == "/v1/embeddings":
            self.sent_frames.append(frames.copy())
            brightness = frames.reshape(len(frames), -1).mean(axis=1) / 255.0
            embeddings = np.repeat(brightness[:, None], self.embed_dim, axis=1)
            answer = {"embeddings": block(embeddings), "model": model, "timings_ms": {}}
            return httpx.Response(
                200, content=msgpack.packb(answer), headers={"Content-Type": MSGPACK}
            )
        targets = payload["targets"]
        if self.max_frames is not None and len(frames) > self.max_frames:
            error = {"code": "payload_too_large", "message": f"over {self.max_frames} frames"}
            return httpx.Response(413, json={"error": error})
        self.sent_frames.append(frames.copy())
        self.sent_targets.append(list(targets))
        self.sent_options.append(dict(payload["options"]))
        rewards = np.array([focal_of(f, t) for f, t in zip(frames, targets, strict=True)])
        maps = np.broadcast_to(rewards[:, None, None], (len(frames), *self.grid))
        answer = {
            "rewards": block(rewards),
            "maps": block(maps) if payload["options"].get("return_maps", True) else None,
            "embeddings": None,
            "targets": targets,
            "model": model,
            "timings_ms": {"total": 2.5, "model": 2.0},
        }
        return httpx.Response(200, content=msgpack.packb(answer), headers={"Content-Type": MSGPACK})

    def rewards_requests(self) -> int:
        return self.paths.count("/v1/rewards")


def client_for(service: FakeService, retry: RetryPolicy = BUDGET) -> RewardClient:
    return RewardClient(URL, transport=httpx.MockTransport(service), retry=retry)


class FrameEnv(gym.Env):
    """Step ``k`` of an episode shows a frame of brightness ``10·(k + 1) + 60·episode``;
    episodes last ``length`` steps. ``make(frame)`` converts the uint8 frame to the env's format.
    """

    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium's convention)

    def __init__(
        self,
        length: int = 3,
        space: spaces.Space | None = None,
        make: Callable[[np.ndarray], Any] = lambda frame: frame,
    ) -> None:
        self.length, self.make = length, make
        self.observation_space = space or spaces.Box(0, 255, SHAPE, np.uint8)
        self.action_space = spaces.Discrete(2)
        self.episode, self.t = -1, 0

    def frame(self) -> np.ndarray:
        return np.full(SHAPE, 10 * (self.t + 1) + 60 * self.episode, np.uint8)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.episode = 0 if seed is not None else self.episode + 1
        self.t = 0
        return self.make(self.frame()), {"options": options}

    def step(self, action: Any):
        self.t += 1
        done = self.t >= self.length
        return self.make(self.frame()), float(action), done, False, {}


FRAME_ENV_ID = "FocalWrapperUnitFrameEnv-v0"
gym.register(FRAME_ENV_ID, entry_point=FrameEnv)


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


# --------------------------------------------------------------------------- frame formats


def test_wrapper_refuses_float_frames_at_construction_naming_the_option():
    space = spaces.Box(0.0, 1.0, SHAPE, np.float32)
    service = FakeService()
    with pytest.raises(TypeError, match="float_frames=True"):
        FocalRewardWrapper(FrameEnv(space=space), client_for(service), target="cow")
    assert service.paths == []  # refused before any request


def test_wrapper_float_frames_option_scales_unit_floats_by_255():
    space = spaces.Box(0.0, 1.0, SHAPE, np.float32)
    service = FakeService()
    env = FrameEnv(space=space, make=lambda frame: frame.astype(np.float32) / 255.0)
    wrapped = FocalRewardWrapper(env, client_for(service), target="cow", float_frames=True)
    wrapped.reset(seed=0)
    _, _, _, _, info = wrapped.step(0)
    wrapped.close()
    # Step 1 shows brightness 20: sent as 20 (not {0, 1} as a silent cast would make it).
    assert service.sent_frames[-1].max() == 20 and service.sent_frames[-1].min() == 20
    assert info["focal_reward"] == pytest.approx(20 / 255 + 0.03, abs=1e-6)


def test_wrapper_float_frames_outside_unit_range_are_refused_at_step():
    space = spaces.Box(0.0, 255.0, SHAPE, np.float32)
    env = FrameEnv(space=space, make=lambda frame: frame.astype(np.float32))
    wrapped = FocalRewardWrapper(env, client_for(FakeService()), target="cow", float_frames=True)
    with pytest.raises(ValueError, match=r"needs frames in \[0, 1\], got \[10.0, 10.0\]"):
        wrapped.reset(seed=0)
    wrapped.close()


@pytest.mark.parametrize(
    ("shape", "make"),
    [
        ((8, 10, 1), lambda frame: frame[:, :, :1]),
        ((1, 8, 10), lambda frame: frame[:, :, :1].transpose(2, 0, 1)),
        ((8, 10), lambda frame: frame[:, :, 0]),
    ],
    ids=["HW1", "1HW", "HW"],
)
def test_wrapper_grayscale_is_refused_unless_asked_then_repeated(shape, make):
    space = spaces.Box(0, 255, shape, np.uint8)
    with pytest.raises(ValueError, match="grayscale=True"):
        FocalRewardWrapper(FrameEnv(space=space, make=make), client_for(FakeService()), target="a")
    service = FakeService()
    wrapped = FocalRewardWrapper(
        FrameEnv(space=space, make=make), client_for(service), target="a", grayscale=True
    )
    wrapped.reset(seed=0)
    wrapped.close()
    assert service.sent_frames[-1].shape == (1, *SHAPE)
    assert (service.sent_frames[-1] == 10).all()


def stack_of(frame: np.ndarray) -> np.ndarray:
    """Four frames, oldest first, the last one the current frame (the others darker)."""
    return np.stack([frame // 4, frame // 3, frame // 2, frame])


@pytest.mark.parametrize(
    ("shape", "make"),
    [
        ((4, *SHAPE), stack_of),
        ((8, 10, 12), lambda frame: np.concatenate(list(stack_of(frame)), axis=-1)),
        ((12, 8, 10), lambda frame: np.concatenate(list(stack_of(frame)), -1).transpose(2, 0, 1)),
    ],
    ids=["kHW3", "HW3k", "3kHW"],
)
def test_wrapper_stacked_frames_score_the_newest_frame(shape, make):
    space = spaces.Box(0, 255, shape, np.uint8)
    with pytest.raises(ValueError, match="stacked=True"):
        FocalRewardWrapper(FrameEnv(space=space, make=make), client_for(FakeService()), target="a")
    service = FakeService()
    wrapped = FocalRewardWrapper(
        FrameEnv(space=space, make=make), client_for(service), target="a", stacked=True
    )
    wrapped.reset(seed=0)
    wrapped.step(0)
    wrapped.close()
    sent = service.sent_frames
    assert [f.shape for f in sent] == [(1, *SHAPE)] * 2
    assert [(int(f.min()), int(f.max())) for f in sent] == [(10, 10), (20, 20)]  # the newest


def test_wrapper_dict_observation_without_or_with_wrong_frame_key_names_the_keys():
    space = spaces.Dict({"rgb": spaces.Box(0, 255, SHAPE, np.uint8), "pos": spaces.Discrete(3)})
    env = FrameEnv(space=space, make=lambda frame: {"rgb": frame, "pos": 0})
    with pytest.raises(ValueError, match=r"keys \['pos', 'rgb'\]: pass frame_key="):
        FocalRewardWrapper(env, client_for(FakeService()), target="cow")
    with pytest.raises(ValueError, match=r"frame_key 'screen' is not in .* \['pos', 'rgb'\]"):
        FocalRewardWrapper(env, client_for(FakeService()), target="cow", frame_key="screen")
    wrapped = FocalRewardWrapper(env, client_for(FakeService()), target="cow", frame_key="rgb")
    obs, _ = wrapped.reset(seed=0)
    wrapped.close()
    assert set(obs) == {"rgb", "pos", "confidence_map"}


def test_wrapper_map_space_is_the_server_grid():
    wrapped = FocalRewardWrapper(FrameEnv(), client_for(FakeService()), target="cow")
    obs, _ = wrapped.reset(seed=0)
    wrapped.close()
    assert wrapped.observation_space["confidence_map"] == spaces.Box(0, 1, GRID, np.float32)
    assert obs["confidence_map"].shape == GRID and wrapped.observation_space.contains(obs)


OTHER_GRID = (15, 20)  # an OpenCLIP ViT-B/16 at 240×320: nothing may assume MineCLIP's 10×16


def test_every_wrapper_takes_its_map_shape_and_space_from_the_server_grid():
    from stable_baselines3.common.vec_env import DummyVecEnv

    from reward_client.sb3 import FocalRewardVecEnv

    service = FakeService(grid=OTHER_GRID)
    single = FocalRewardWrapper(FrameEnv(), client_for(service), target="cow")
    vector = VectorFocalRewardWrapper(
        SyncVectorEnv([FrameEnv] * 3), client_for(service), target="cow"
    )
    sb3 = FocalRewardVecEnv(DummyVecEnv([FrameEnv] * 2), client_for(service), target="cow")
    obs_single, _ = single.reset(seed=0)
    obs_vector, _ = vector.reset(seed=0)
    obs_sb3 = sb3.reset()
    step_single = single.step(0)[0]
    step_vector = vector.step(np.zeros(3, np.int64))[0]
    step_sb3 = sb3.step(np.zeros(2, np.int64))[0]
    for wrapper in (single, vector, sb3):
        wrapper.close()
    box = spaces.Box(0.0, 1.0, OTHER_GRID, np.float32)
    assert single.observation_space["confidence_map"] == box
    assert vector.single_observation_space["confidence_map"] == box
    assert vector.observation_space["confidence_map"].shape == (3, *OTHER_GRID)
    assert sb3.observation_space["confidence_map"] == box
    assert obs_single["confidence_map"].shape == step_single["confidence_map"].shape == OTHER_GRID
    assert obs_vector["confidence_map"].shape == step_vector["confidence_map"].shape
    assert step_vector["confidence_map"].shape == (3, *OTHER_GRID)
    assert obs_sb3["confidence_map"].shape == step_sb3["confidence_map"].shape == (2, *OTHER_GRID)
    assert single.observation_space.contains(step_single)


def test_scorer_degraded_maps_have_the_server_grid():
    service = FakeService(grid=OTHER_GRID)
    client = client_for(service)
    wrapped = FocalRewardWrapper(FrameEnv(), client, target="cow", degrade=True)
    service.down = True
    obs, _ = wrapped.reset(seed=0)  # no answer: zeros, in the grid's shape
    wrapped.close()
    assert obs["confidence_map"].shape == OTHER_GRID and not obs["confidence_map"].any()


def test_mineclip_wrapper_takes_embeddings_from_the_embeddings_route():
    service = FakeService(embed_dim=7)
    windows: list[np.ndarray] = []

    def handler(request: httpx.Request) -> httpx.Response:
        if request.url.path != "/v1/mineclip-rewards":
            return service(request)
        body = msgpack.unpackb(request.content)
        window = np.frombuffer(body["embeddings"]["data"], "<f4").reshape(
            body["embeddings"]["shape"]
        )
        windows.append(window)
        answer = {"rewards": block(window[:, -1, :1].sum(axis=1)), "model": {}}
        return httpx.Response(200, content=msgpack.packb(answer), headers={"Content-Type": MSGPACK})

    client = RewardClient(URL, transport=httpx.MockTransport(handler), retry=BUDGET)
    env = MineCLIPRewardWrapper(FrameEnv(), client, "hunt a cow", window=4)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(0)
    env.close()
    # no pad embedding on /v1/model: a black frame's embedding pads the window; then the
    # reset frame (brightness 10) and the step's frame (20), all 7 wide (the server's embed_dim)
    assert service.paths.count("/v1/embeddings") == 3 and "/v1/rewards" not in service.paths
    assert [int(f.max()) for f in service.sent_frames] == [0, 10, 20]
    assert windows[0].shape == (1, 4, 7)
    np.testing.assert_allclose(windows[0][0, :, 0], [0, 0, 10 / 255, 20 / 255], atol=1e-6)
    np.testing.assert_allclose(windows[0][0, 2], np.full(7, 10 / 255), atol=1e-6)
    assert info["mineclip_reward"] == pytest.approx(20 / 255, abs=1e-6)
    assert reward == pytest.approx(0.0 + 20 / 255, abs=1e-6)


# --------------------------------------------------------------------------- circuit breaker


def test_scorer_breaker_fails_fast_after_one_budget_then_probes_once(caplog):
    service, clock = FakeService(), FakeClock()
    client = client_for(service)
    tasks = TaskList(client, 2, target="cow")
    scorer = FocalScorer(client, tasks, GRID, degrade=True, breaker_cooldown_s=30.0, clock=clock)
    frames = [np.full(SHAPE, 50, np.uint8)] * 2
    assert not scorer.score(frames, [0, 1]).missing
    service.down = True
    with caplog.at_level(logging.INFO, logger="reward_client"):
        first = scorer.score(frames, [0, 1])
        attempts = service.rewards_requests()
        clock.now += 10.0
        fast = [scorer.score(frames, [0, 1]) for _ in range(50)]
        assert service.rewards_requests() == attempts  # cooling down: no request at all
        clock.now += 25.0  # cooldown over: one probe, one attempt, fails
        probe = scorer.score(frames, [0, 1])
        assert service.rewards_requests() == attempts + 1
        assert scorer.score(frames, [0, 1]).missing  # cooling down again
        assert service.rewards_requests() == attempts + 1
        service.down = False
        clock.now += 30.0
        back = scorer.score(frames, [0, 1])
    assert first.missing and all(s.missing for s in fast) and probe.missing
    assert attempts == 1 + BUDGET.max_attempts  # the live call, then one whole budget
    assert not back.missing and back.rewards[0] == pytest.approx(50 / 255 + 0.03, abs=1e-6)
    assert first.missing_s == 0.0 and fast[-1].missing_s == 10.0 and probe.missing_s == 35.0
    assert back.missing_s == 0.0 and scorer.missing_steps == 53
    warnings = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 2, [r.getMessage() for r in warnings]  # outage start, and its end
    assert "back after 65.0 s: 53 steps had no intrinsic reward (2 probes)" in warnings[1].message


@pytest.mark.parametrize("vector", [False, True], ids=["single", "vector"])
def test_wrapper_outage_line_counts_exactly_the_steps_marked_missing(caplog, vector):
    """Resets during an outage are not steps: the end-of-outage line counts the steps whose
    ``info["reward_missing"]`` was set, as a user summing them would (8 steps and 3 resets,
    single-env, or 1 reset, vector, here: counting the resets' requests too said 11 and 9)."""
    service, clock = FakeService(), FakeClock()
    client = client_for(service)
    env = SyncVectorEnv([lambda: FrameEnv(length=4)] * 2) if vector else FrameEnv(length=4)
    wrapper = VectorFocalRewardWrapper if vector else FocalRewardWrapper
    wrapped = wrapper(env, client, target="cow", degrade=True, breaker_cooldown_s=0.0)
    wrapped.scorer.breaker.clock = clock
    wrapped.reset(seed=0)
    service.down = True
    marked = 0
    with caplog.at_level(logging.WARNING, logger="reward_client"):
        for _ in range(8):
            clock.now += 1.0
            _, _, terminated, truncated, info = wrapped.step(wrapped.action_space.sample())
            marked += int(np.all(info["reward_missing"]))
            if not vector and (terminated or truncated):
                wrapped.reset()  # the vector env resets itself (NEXT_STEP: a step of its own)
        clock.now += 1.0
        wrapped.reset()  # one more reset before the service answers
        service.down = False
        clock.now += 1.0
        _, _, _, _, back = wrapped.step(wrapped.action_space.sample())
    wrapped.close()
    assert not np.any(back["reward_missing"]) and marked == 8
    assert wrapped.scorer.missing_steps == marked
    lines = [r.getMessage() for r in caplog.records if "back after" in r.getMessage()]
    assert len(lines) == 1 and f": {marked} steps had no intrinsic reward" in lines[0], lines


def test_scorer_breaker_closes_after_a_good_probe_so_a_new_outage_costs_a_full_budget():
    service, clock = FakeService(), FakeClock()
    client = client_for(service)
    scorer = FocalScorer(client, TaskList(client, 1, target="cow"), GRID, degrade=True,
                         breaker_cooldown_s=30.0, clock=clock)  # fmt: skip
    frame = [np.full(SHAPE, 50, np.uint8)]
    service.down = True
    assert scorer.score(frame, [0]).missing  # outage: one whole budget, breaker open
    service.down = False
    clock.now += 31.0
    assert not scorer.score(frame, [0]).missing  # the probe succeeds
    assert not scorer.breaker.is_open
    service.down = True
    before = service.rewards_requests()
    second = scorer.score(frame, [0])  # closed again: a normal call, not a single probe
    assert second.missing and second.missing_s == 0.0
    assert service.rewards_requests() - before == BUDGET.max_attempts


def test_scorer_without_degrade_raises_every_time_with_a_full_budget():
    service = FakeService()
    service.down = True
    client = client_for(service)
    scorer = FocalScorer(client, TaskList(client, 1, target="cow"), GRID)
    for _ in range(2):
        with pytest.raises(Exception, match="failed after 3 attempts"):
            scorer.score([np.zeros(SHAPE, np.uint8)], [0])
    assert service.rewards_requests() == 2 * BUDGET.max_attempts


def test_intrinsic_reward_missing_episode_start_gives_no_full_focal_value():
    state = IntrinsicReward(2, delta=True)
    state.start(np.zeros(2, np.float32), missing=True)  # a degraded reset
    first = state.step(np.array([0.4, 0.5], np.float32), missing=False)
    second = state.step(np.array([0.6, 0.45], np.float32), missing=False)
    assert first.tolist() == [0.0, 0.0]  # not 0.4 / 0.5: the baseline was unknown
    assert second == pytest.approx([0.2, -0.05])


def test_wrapper_degraded_reset_then_delta_step_earns_zero_then_the_change():
    service = FakeService()
    wrapped = FocalRewardWrapper(
        FrameEnv(length=10), client_for(service), target="cow", delta=True, degrade=True,
        breaker_cooldown_s=0.0,
    )  # fmt: skip
    service.down = True
    _, _ = wrapped.reset(seed=0)
    service.down = False
    _, reward1, _, _, info1 = wrapped.step(0)
    _, _, _, _, info2 = wrapped.step(0)
    wrapped.close()
    assert info1["focal_reward"] > 0.05 and info1["intrinsic_reward"] == 0.0 and reward1 == 0.0
    assert info2["intrinsic_reward"] == pytest.approx(10 / 255, abs=1e-6)  # 30 - 20 brightness


@pytest.mark.parametrize("kind", ["single", "vector", "sb3"])
def test_every_wrapper_says_reward_missing_and_earns_zero_while_the_service_is_down(kind):
    """Degraded, a step without an answer is flagged in ``info`` and earns no intrinsic reward
    (only the env's own reward, here the action 1); with the service back the flag is down."""
    service = FakeService()
    client = client_for(service)
    degraded = {"degrade": True, "breaker_cooldown_s": 0.0}
    if kind == "single":
        wrapper: Any = FocalRewardWrapper(FrameEnv(length=10), client, target="cow", **degraded)
    elif kind == "vector":
        envs = SyncVectorEnv([lambda: FrameEnv(length=10)] * 2)
        wrapper = VectorFocalRewardWrapper(envs, client, target="cow", **degraded)
    else:
        from stable_baselines3.common.vec_env import DummyVecEnv

        from reward_client.sb3 import FocalRewardVecEnv

        envs = DummyVecEnv([lambda: FrameEnv(length=10)] * 2)
        wrapper = FocalRewardVecEnv(envs, client, target="cow", **degraded)

    def step() -> tuple[list[bool], list[float], list[float]]:
        """(reward_missing, intrinsic_reward, total reward) per sub-env, for action 1."""
        if kind == "single":
            _, total, _, _, info = wrapper.step(1)
            return [info["reward_missing"]], [info["intrinsic_reward"]], [total]
        if kind == "vector":
            _, totals, _, _, info = wrapper.step(np.ones(2, np.int64))
            return list(info["reward_missing"]), list(info["intrinsic_reward"]), list(totals)
        wrapper.step_async(np.ones(2, np.int64))
        _, totals, _, infos = wrapper.step_wait()
        missing = [info["reward_missing"] for info in infos]
        return missing, [info["intrinsic_reward"] for info in infos], list(totals)

    service.down = True
    wrapper.reset(seed=0) if kind != "sb3" else wrapper.reset()
    down = [step() for _ in range(2)]
    service.down = False
    step()  # SB3 rewards the source state: its first step back still rewards a missing frame
    up = step()
    wrapper.close()
    for missing, intrinsic, total in down:
        assert all(flag is True or flag == np.True_ for flag in missing), missing
        assert intrinsic == [0.0] * len(intrinsic) and total == pytest.approx([1.0] * len(total))
    missing, intrinsic, total = up
    assert not any(missing) and all(value > 0.05 for value in intrinsic)
    assert total == pytest.approx([1.0 + 5.0 * value for value in intrinsic])


# --------------------------------------------------------------------------- large requests


def test_vector_wrapper_splits_a_request_the_service_refuses_as_too_large(caplog):
    service = FakeService(max_frames=2)
    envs = SyncVectorEnv([lambda: FrameEnv(length=10)] * 5)
    wrapped = VectorFocalRewardWrapper(envs, client_for(service), target="cow")
    with caplog.at_level(logging.WARNING, logger="reward_client"):
        obs, _ = wrapped.reset(seed=0)
        _, _, _, _, info = wrapped.step(np.zeros(5, np.int64))
    wrapped.close()
    # 5 refused → 2 + 3; 3 refused → 1 + 2: five attempts, three answers, per call.
    assert [len(t) for t in service.sent_targets] == [2, 1, 2, 2, 1, 2]
    assert service.rewards_requests() == 10
    np.testing.assert_allclose(info["focal_reward"], 20 / 255 + 0.03, atol=1e-6)
    assert obs["confidence_map"].shape == (5, *GRID)
    split = [r for r in caplog.records if "splitting" in r.getMessage()]
    assert len(split) == 1


def test_wrapper_single_frame_too_large_says_what_to_do():
    wrapped = FocalRewardWrapper(FrameEnv(), client_for(FakeService(max_frames=0)), target="cow")
    with pytest.raises(PayloadTooLargeError, match=r"one 8×10 frame .*: send smaller frames"):
        wrapped.reset(seed=0)
    wrapped.close()


# --------------------------------------------------------------------------- synthetic weights


@pytest.mark.parametrize("synthetic", [True, False])
def test_wrapper_info_says_synthetic_and_client_warns_once(caplog, synthetic):
    service = FakeService(synthetic=synthetic)
    wrapped = FocalRewardWrapper(FrameEnv(length=10), client_for(service), target="cow")
    with caplog.at_level(logging.WARNING, logger="reward_client"):
        wrapped.reset(seed=0)
        infos = [wrapped.step(0)[-1] for _ in range(3)]
    wrapped.close()
    assert [info["synthetic"] for info in infos] == [synthetic] * 3
    warned = [r for r in caplog.records if "SYNTHETIC" in r.getMessage()]
    assert len(warned) == (1 if synthetic else 0)


# --------------------------------------------------------------------------- tasks


def test_wrapper_instruction_naming_no_object_fails_at_construction():
    service = FakeService()
    with pytest.raises(NotObjectCentricError, match="craft a sword"):
        FocalRewardWrapper(FrameEnv(), client_for(service), instruction="craft a sword")
    assert "/v1/rewards" not in service.paths


def test_vector_wrapper_set_task_and_reset_options_change_the_sent_targets():
    service = FakeService()
    envs = SyncVectorEnv([lambda: FrameEnv(length=10)] * 3)
    wrapped = VectorFocalRewardWrapper(envs, client_for(service), instruction="hunt a cow")
    wrapped.reset(seed=0)
    wrapped.set_task(1, instruction="shear a sheep")
    _, _, _, _, info = wrapped.step(np.zeros(3, np.int64))
    wrapped.set_task(2, target="zombie")
    wrapped.step(np.zeros(3, np.int64))
    with pytest.raises(NotObjectCentricError):
        wrapped.set_task(0, instruction="dig a hole")
    with pytest.raises(IndexError):
        wrapped.set_task(3, target="pig")
    wrapped.reset(options={"target": ["pig", "cow", "tree"]})
    wrapped.close()
    assert service.sent_targets == [
        ["cow"] * 3,
        ["cow", "sheep", "cow"],
        ["cow", "sheep", "zombie"],
        ["pig", "cow", "tree"],
    ]
    assert info["focal_reward"][1] - info["focal_reward"][0] == pytest.approx(0.02, abs=1e-6)


def test_wrapper_reset_options_target_is_checked_and_not_passed_to_the_env():
    service = FakeService()
    wrapped = FocalRewardWrapper(FrameEnv(), client_for(service), target="cow")
    _, info = wrapped.reset(seed=0, options={"target": "sheep", "level": 2})
    with pytest.raises(ValueError, match="non-empty string"):
        wrapped.reset(options={"target": ""})
    wrapped.close()
    assert info["options"] == {"level": 2}
    assert service.sent_targets == [["sheep"]]


# --------------------------------------------------------------------------- Gymnasium conventions


def test_wrapper_spec_records_the_client_config_and_deep_copies():
    env = gym.make(FRAME_ENV_ID)
    service = FakeService()
    wrapped = FocalRewardWrapper(env, client_for(service), target="cow", delta=True)
    spec = wrapped.spec
    wrapped.close()
    assert spec is not None
    kwargs = spec.additional_wrappers[-1].kwargs
    assert kwargs["client"]["base_url"] == [URL] and kwargs["client"]["retry"] == BUDGET
    assert kwargs["config"] == FocalConfig(target="cow", delta=True, grid=GRID)  # grid as read
    assert copy.deepcopy(spec).additional_wrappers[-1].kwargs == kwargs


def test_wrapper_close_closes_the_client_unless_asked_not_to():
    clients = [client_for(FakeService()) for _ in range(4)]
    FocalRewardWrapper(FrameEnv(), clients[0], target="cow").close()
    FocalRewardWrapper(FrameEnv(), clients[1], target="cow", close_client=False).close()
    MineCLIPRewardWrapper(FrameEnv(), clients[2], "hunt a cow").close()
    MineCLIPRewardWrapper(FrameEnv(), clients[3], "hunt a cow", close_client=False).close()
    assert [client._http.is_closed for client in clients] == [True, False, True, False]
    clients[1].close()
    clients[3].close()


def test_vector_wrapper_autoreset_disabled_reset_mask_starts_new_baselines():
    service = FakeService()
    envs = SyncVectorEnv([lambda: FrameEnv(length=2), lambda: FrameEnv(length=5)],
                         autoreset_mode=AutoresetMode.DISABLED)  # fmt: skip
    wrapped = VectorFocalRewardWrapper(envs, client_for(service), target="cow", delta=True)
    wrapped.reset(seed=0)
    steps = [wrapped.step(np.zeros(2, np.int64)) for _ in range(2)]
    assert steps[-1][2].tolist() == [True, False]  # sub-env 0 ended, nobody reset it
    wrapped.reset(options={"reset_mask": np.array([True, False])})
    _, _, _, _, info = wrapped.step(np.zeros(2, np.int64))
    wrapped.close()
    step = 10 / 255
    np.testing.assert_allclose([s[-1]["intrinsic_reward"] for s in steps], step, atol=1e-6)
    # Sub-env 0: new episode (brightness 70 → 80), sub-env 1: its 4th frame (30 → 40).
    assert info["intrinsic_reward"] == pytest.approx([step, step], abs=1e-6)
    assert info["focal_reward"][0] == pytest.approx(80 / 255 + 0.03, abs=1e-6)


def test_vector_wrapper_same_step_rewards_the_true_last_frame_and_rebases_on_the_reset_one():
    """SAME_STEP autoreset returns the next episode's first frame at the terminal step: the
    reward is the last frame's (in ``final_obs``), the next delta starts from the reset frame."""
    service = FakeService()
    envs = SyncVectorEnv([lambda: FrameEnv(length=2), lambda: FrameEnv(length=5)],
                         autoreset_mode=AutoresetMode.SAME_STEP)  # fmt: skip
    wrapped = VectorFocalRewardWrapper(envs, client_for(service), target="cow", delta=True)
    wrapped.reset(seed=0)
    infos = [wrapped.step(np.zeros(2, np.int64))[-1] for _ in range(3)]
    wrapped.close()
    step = 10 / 255
    # sub-env 0's 2nd step ends its episode on brightness 30; the obs returned is 70 (episode 1)
    assert [len(frames) for frames in service.sent_frames] == [2, 2, 3, 2]
    assert infos[1]["focal_reward"][0] == pytest.approx(30 / 255 + 0.03, abs=1e-6)
    assert infos[1]["intrinsic_reward"][0] == pytest.approx(step, abs=1e-6)  # 30 - 20
    assert infos[2]["intrinsic_reward"] == pytest.approx([step, step], abs=1e-6)  # 80 - 70


def test_vector_wrapper_next_step_truncation_gives_the_reset_step_no_reward():
    """NEXT_STEP autoreset spends one step on resetting a sub-env that ended, truncated as
    well as terminated: that step is no transition and earns no intrinsic reward."""
    service = FakeService()
    envs = SyncVectorEnv([lambda: gym.wrappers.TimeLimit(FrameEnv(length=10), 2)] * 2)
    wrapped = VectorFocalRewardWrapper(envs, client_for(service), target="cow")
    wrapped.reset(seed=0)
    steps = [wrapped.step(np.zeros(2, np.int64)) for _ in range(3)]
    wrapped.close()
    assert steps[1][3].tolist() == [True, True] and not steps[1][2].any()  # truncated
    assert steps[1][-1]["intrinsic_reward"] == pytest.approx([30 / 255 + 0.03] * 2, abs=1e-6)
    assert steps[2][-1]["intrinsic_reward"].tolist() == [0.0, 0.0]  # the reset step
    assert steps[2][1].tolist() == [0.0, 0.0]


def test_sb3_wrapper_terminal_observation_gets_its_own_map():
    """SB3 keeps the last observation of an episode in ``info["terminal_observation"]`` (PPO
    bootstraps from it): it gets the map of that frame, not of the reset frame returned."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from reward_client.sb3 import FocalRewardVecEnv

    service = FakeService()
    venv = DummyVecEnv([lambda: FrameEnv(length=2), lambda: FrameEnv(length=5)])
    wrapped = FocalRewardVecEnv(venv, client_for(service), target="cow")
    wrapped.reset()
    results = [wrapped.step(np.zeros(2, np.int64)) for _ in range(2)]
    wrapped.close()
    obs, _, dones, infos = results[1]
    assert dones.tolist() == [True, False] and "terminal_observation" not in infos[1]
    terminal = infos[0]["terminal_observation"]
    assert int(terminal["observation"].max()) == 30
    np.testing.assert_allclose(terminal["confidence_map"], 30 / 255 + 0.03, atol=1e-6)
    np.testing.assert_allclose(obs["confidence_map"][0], 70 / 255 + 0.03, atol=1e-6)


# --------------------------------------------------------------------------- timings


def test_wrapper_timings_in_info_and_rolling_summary():
    service = FakeService()
    wrapped = FocalRewardWrapper(FrameEnv(length=10), client_for(service), target="cow",
                                 timings_in_info=True)  # fmt: skip
    wrapped.reset(seed=0)
    infos = [wrapped.step(0)[-1] for _ in range(4)]
    summary = wrapped.timings()
    wrapped.close()
    assert set(infos[0]["timings_ms"]) == {"env_step", "request", "server_total", "server_model"}
    assert infos[0]["timings_ms"]["server_total"] == 2.5
    assert summary["server_model"]["mean"] == 2.0
    assert summary["env_step"]["count"] == 4 and summary["request"]["count"] == 5  # + reset
    plain = FocalRewardWrapper(FrameEnv(), client_for(FakeService()), target="cow")
    plain.reset(seed=0)
    assert "timings_ms" not in plain.step(0)[-1]
    plain.close()
