"""The wrappers in real training loops against a real server: an outage behind the circuit
breaker, Gymnasium's env checker and re-creation from the spec, and SB3 PPO with the map.

Numbers come from the in-process ``reference_engine`` (the servers' twin); the breaker's
cooldown runs on a fake clock, so nothing here depends on how fast the machine is.
"""

from __future__ import annotations

import warnings
from functools import partial

import cv2
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from reward_client import PayloadTooLargeError, RetryPolicy, RewardClient
from reward_client.gym import FocalRewardWrapper, VectorFocalRewardWrapper
from tests.servers import ServerProcess

from .conftest import CountingTransport, ServerFactory, free_port
from .replay import ReplayEnv
from .test_gym_e2e import TARGETS, actions_at, make_vector, reference

pytestmark = pytest.mark.slow

ATOL = 1e-5
REWARDS = "/v1/rewards"
REPLAY_ID = "FocalReplayE2E-v0"


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_vector_wrapper_outage_fails_fast_after_one_budget_then_one_probe_recovers(
    server_factory: ServerFactory, replay_frames, reference_engine
):
    port = free_port()
    server = server_factory(port=port)
    transport, clock = CountingTransport(), FakeClock()
    budget = RetryPolicy(max_attempts=3, backoff_s=0.01, max_backoff_s=0.02)
    client = RewardClient(server.url, transport=transport, retry=budget)
    envs = VectorFocalRewardWrapper(
        make_vector(replay_frames), client, target=list(TARGETS), degrade=True,
        breaker_cooldown_s=60.0,
    )  # fmt: skip
    envs.scorer.breaker.clock = clock
    try:
        envs.reset(seed=0)
        _, _, _, _, live = envs.step(actions_at(1))
        assert not live["reward_missing"].any() and live["reward_missing_s"].tolist() == [0.0] * 4
        server.stop()
        before = transport.paths[REWARDS]
        _, _, _, _, first = envs.step(actions_at(2))
        assert transport.paths[REWARDS] - before == budget.max_attempts  # one budget, once
        down = []
        for t in range(3, 23):
            clock.now += 2.0
            down.append(envs.step(actions_at(t))[-1])
        assert transport.paths[REWARDS] - before == budget.max_attempts  # then no request
        server_factory(port=port)  # back, but the breaker is still cooling down
        clock.now += 2.0
        _, _, _, _, cooling = envs.step(actions_at(23))
        assert transport.paths[REWARDS] - before == budget.max_attempts
        clock.now += 60.0
        obs, _, _, _, back = envs.step(actions_at(24))
        assert transport.paths[REWARDS] - before == budget.max_attempts + 1  # the one probe
    finally:
        envs.close()
    for info in [first, *down, cooling]:
        assert info["reward_missing"].all() and not info["intrinsic_reward"].any()
    assert [d["reward_missing_s"][0] for d in down] == [2.0 * k for k in range(1, 21)]
    assert envs.scorer.missing_steps == 22
    assert not back["reward_missing"].any() and back["reward_missing_s"].tolist() == [0.0] * 4
    expected, maps = reference(reference_engine, list(obs["observation"]), list(TARGETS))
    np.testing.assert_allclose(back["focal_reward"], expected, atol=ATOL)
    np.testing.assert_allclose(obs["confidence_map"], maps, atol=ATOL)
    assert back["synthetic"].all()  # the test server runs synthetic weights, and says so


@pytest.fixture(scope="module")
def replay_env_id(replay_frames):
    gym.register(REPLAY_ID, entry_point=ReplayEnv, kwargs={"frames": replay_frames})
    yield REPLAY_ID
    gym.registry.pop(REPLAY_ID)


def test_focal_wrapper_passes_env_checker_and_is_recreated_from_its_spec(
    server_url, replay_env_id, reference_engine
):
    wrapped = FocalRewardWrapper(
        gym.make(replay_env_id, episode_length=6, offset=5),
        RewardClient(server_url),
        target="cow",
        delta=True,
    )
    try:
        with warnings.catch_warnings():  # the checker's advice to check unwrapped envs instead
            warnings.filterwarnings("ignore", message=".*different from the unwrapped version")
            # It re-creates the env from its spec (close check), deep-copying its kwargs.
            check_env(wrapped, skip_render_check=True)
        again = gym.make(wrapped.spec)
        try:
            first, _ = wrapped.reset(seed=0)
            second, _ = again.reset(seed=0)
            step = [env.step(1) for env in (wrapped, again)]
        finally:
            again.close()
    finally:
        wrapped.close()
    assert type(again) is FocalRewardWrapper and again.spec is not None and wrapped.spec is not None
    recorded = wrapped.spec.additional_wrappers[-1].kwargs
    assert again.spec.additional_wrappers[-1].kwargs == recorded
    assert recorded["client"]["base_url"] == [server_url] and recorded["config"].grid == (10, 16)
    np.testing.assert_array_equal(first["observation"], second["observation"])
    _, maps = reference(reference_engine, [first["observation"]], ["cow"])
    np.testing.assert_allclose(first["confidence_map"], maps[0], atol=ATOL)
    np.testing.assert_allclose(second["confidence_map"], maps[0], atol=ATOL)
    assert step[0][1] == pytest.approx(step[1][1], abs=ATOL) and step[0][1] != 0.0


def test_sb3_ppo_trains_on_the_confidence_map_with_frame_stack_and_transpose(
    server_url, replay_frames, reference_engine
):
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack, VecTransposeImage

    from reward_client.sb3 import FocalRewardVecEnv

    targets = ["pig", "cow"]
    # Sub-env 1 truncates: PPO bootstraps from info["terminal_observation"], which needs a map.
    specs = ((7, 0, True), (9, 11, False))
    venv = DummyVecEnv(
        [partial(ReplayEnv, replay_frames, n, offset=o, terminate=t) for n, o, t in specs]
    )
    venv = VecFrameStack(venv, n_stack=2)  # [H, W, 6]: the wrapper scores the newest frame
    transport = CountingTransport()
    client = RewardClient(server_url, transport=transport)
    focal = FocalRewardVecEnv(venv, client, target=targets, stacked=True)
    envs = VecTransposeImage(focal)  # transposes the frames, not the map

    class Record(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.seen: list[tuple[np.ndarray, np.ndarray, list[dict]]] = []

        def _on_step(self) -> bool:
            obs = self.locals["new_obs"]
            self.seen.append(
                (obs["observation"].copy(), obs["confidence_map"].copy(), self.locals["infos"])
            )
            return True

    record = Record()
    model = PPO(
        "MultiInputPolicy", envs, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu"
    )
    try:
        model.learn(total_timesteps=256, callback=record)
        obs = envs.reset()
        action, _ = model.predict(obs, deterministic=True)
    finally:
        envs.close()
    map_space = envs.observation_space["confidence_map"]
    assert map_space.shape == (10, 16) and envs.observation_space["observation"].shape[0] == 6
    assert action.shape == (2,) and len(record.seen) == 128
    assert transport.paths[REWARDS] == 128 + 2  # one per step, one per reset (learn, and ours)
    truncations = sum(
        info.get("TimeLimit.truncated", False) for _, _, infos in record.seen for info in infos
    )
    assert truncations >= 10
    # The map in the policy's input is the newest stacked frame's map (every 16th step checked).
    frames, maps, names = [], [], []
    for stacked, step_maps, _ in record.seen[::16]:
        for i in range(2):
            frames.append(np.ascontiguousarray(stacked[i, 3:].transpose(1, 2, 0)))
            maps.append(step_maps[i])
            names.append(targets[i])
    _, expected = reference(reference_engine, frames, names)
    np.testing.assert_allclose(np.stack(maps), expected, atol=ATOL)
    rewards = [info["intrinsic_reward"] for _, _, infos in record.seen for info in infos]
    assert min(rewards) > 0.0  # every step earned the source frame's focal reward


def test_sb3_map_is_stacked_by_a_frame_stack_after_the_wrapper(server_url, replay_frames):
    from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack

    from reward_client.sb3 import FocalRewardVecEnv

    venv = DummyVecEnv([partial(ReplayEnv, replay_frames, 5)] * 2)
    envs = VecFrameStack(FocalRewardVecEnv(venv, RewardClient(server_url), target="pig"), 3)
    try:
        obs = envs.reset()
        obs, _, _, _ = envs.step(np.array([0, 1]))
    finally:
        envs.close()
    assert envs.observation_space["confidence_map"].shape == (10, 48)
    assert obs["confidence_map"].shape == (2, 10, 48) and obs["confidence_map"][:, :, -16:].any()


def test_vector_wrapper_splits_requests_over_the_server_pixel_budget(
    e2e_cache_dir, tmp_path, replay_frames, reference_engine
):
    two_frames = str(2 * 160 * 256)  # the server takes at most two 160×256 frames per request
    limits = ("--limits-max-request-pixels", two_frames, "--limits-max-image-pixels", two_frames)
    transport = CountingTransport()
    with ServerProcess(e2e_cache_dir, args=limits, log_path=tmp_path / "server.log") as server:
        client = RewardClient(server.url, transport=transport)
        envs = VectorFocalRewardWrapper(make_vector(replay_frames), client, target=list(TARGETS))
        try:
            envs.reset(seed=0)
            steps = [envs.step(actions_at(t)) for t in range(1, 4)]
        finally:
            envs.close()
    # per call (reset, 3 steps): 2 + 2 frames, planned from the limits /v1/model advertises
    assert transport.paths[REWARDS] == 4 * 2
    frames = [frame for obs, *_ in steps for frame in obs["observation"]]
    expected, _ = reference(reference_engine, frames, list(TARGETS) * 3)
    focal = np.concatenate([info["focal_reward"] for *_, info in steps])
    np.testing.assert_allclose(focal, expected, atol=ATOL)


# --------------------------------------------------------------------------- large frames

SCREEN = (1080, 1920)
SCREEN_ENVS = 12
# Client-downsized vs the server's own resize of the full frame: the filters agree up to float
# summation order (28 of 1.5 M uint8 values off by one on these twelve screens), which moves the
# tiny model's rewards by ~1e-7 and its maps by ~3e-5 (measured); the bounds leave headroom.
DOWNSIZE_REWARD_ATOL = 1e-6
DOWNSIZE_MAP_ATOL = 1e-4


def screens(replay_frames, count: int = SCREEN_ENVS) -> list[np.ndarray]:
    """``count`` distinct 1080×1920 screens: real frames enlarged as a desktop capture is."""
    return [
        cv2.resize(frame, SCREEN[::-1], interpolation=cv2.INTER_CUBIC)
        for frame in replay_frames[:count]
    ]


class ScreenEnv(gym.Env):
    """Shows ``frames[(offset + t) % len]`` at step ``t``: large screens, as a desktop env."""

    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium's convention)

    def __init__(self, frames: list[np.ndarray], offset: int = 0) -> None:
        self.frames, self.offset, self.t = frames, offset, 0
        self.observation_space = gym.spaces.Box(0, 255, (*SCREEN, 3), np.uint8)
        self.action_space = gym.spaces.Discrete(2)

    def frame(self) -> np.ndarray:
        return self.frames[(self.offset + self.t) % len(self.frames)]

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.frame(), {}

    def step(self, action):
        self.t += 1
        return self.frame(), 0.0, False, False, {}


def test_large_frames_downsized_by_the_client_score_as_the_server_scores_the_full_frames(
    server_url, replay_frames, reference_engine
):
    large = np.stack(screens(replay_frames))
    targets = [TARGETS[i % len(TARGETS)] for i in range(SCREEN_ENVS)]
    sent = CountingTransport()
    with RewardClient(server_url, transport=sent) as client:
        small = client.rewards(large, targets=targets)
    whole = CountingTransport()
    with RewardClient(server_url, transport=whole, downsize_frames=False) as client:
        full = client.rewards(large, targets=targets)
    expected = reference_engine.rewards(large, targets=targets)  # the service's resize
    assert sent.paths[REWARDS] == 1  # twelve 160×256 frames: one request
    assert whole.paths[REWARDS] == 3  # 5 + 5 + 2 full screens within the pixel budget
    np.testing.assert_allclose(full.rewards, expected.rewards, atol=ATOL)
    np.testing.assert_allclose(full.maps, expected.maps, atol=ATOL)
    np.testing.assert_allclose(small.rewards, expected.rewards, atol=DOWNSIZE_REWARD_ATOL, rtol=0)
    np.testing.assert_allclose(small.maps, expected.maps, atol=DOWNSIZE_MAP_ATOL, rtol=0)
    assert np.ptp(expected.rewards) > 100 * DOWNSIZE_REWARD_ATOL  # the frames differ far more


def test_twelve_envs_of_1080p_screens_step_through_the_vector_wrapper(
    server_url, replay_frames, reference_engine
):
    frames = screens(replay_frames)
    fns = [partial(ScreenEnv, frames, i) for i in range(SCREEN_ENVS)]
    transport = CountingTransport()
    client = RewardClient(server_url, transport=transport)
    envs = VectorFocalRewardWrapper(gym.vector.SyncVectorEnv(fns), client, target="pig")
    try:
        envs.reset(seed=0)
        obs, _, _, _, info = envs.step(np.zeros(SCREEN_ENVS, np.int64))
    finally:
        envs.close()
    assert transport.paths[REWARDS] == 2  # reset and step: one request each
    assert obs["confidence_map"].shape == (SCREEN_ENVS, 10, 16)
    shown = [frames[(i + 1) % SCREEN_ENVS] for i in range(SCREEN_ENVS)]
    expected = reference_engine.rewards(np.stack(shown), targets="pig").rewards
    np.testing.assert_allclose(info["focal_reward"], expected, atol=DOWNSIZE_REWARD_ATOL, rtol=0)


def test_large_frames_over_a_small_body_limit_name_the_fix_or_pass_downsized(
    e2e_cache_dir, tmp_path, replay_frames
):
    large = np.stack(screens(replay_frames, 4))
    limit = ("--limits-max-body-bytes", str(1_000_000))  # under one 1080p frame (6.2 MB)
    with ServerProcess(e2e_cache_dir, args=limit, log_path=tmp_path / "server.log") as server:
        with RewardClient(server.url, downsize_frames=False) as client:
            assert client.server_info().limits.max_body_bytes == 1_000_000
            with pytest.raises(PayloadTooLargeError) as caught:
                client.rewards(large, target="pig")
        with RewardClient(server.url) as client:
            result = client.rewards(large, target="pig")
    message = caught.value.message
    assert "one 1080×1920 frame is over the service's limits" in message
    assert "downsize_frames=True" in message and "160×256" in message
    assert result.rewards.shape == (4,) and np.isfinite(result.rewards).all()
