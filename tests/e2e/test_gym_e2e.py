"""The Gymnasium and Stable-Baselines3 wrappers against a real server, checked number by number.

Sub-envs replay real frames (``tests/data/frames``) with different episode lengths, so autoresets
fall on different steps; the in-process ``reference_engine`` (same preset and seed as the server)
says what every focal reward, map and MineCLIP reward must be.
"""

from __future__ import annotations

import signal
import threading
import time
from dataclasses import dataclass, field
from functools import partial

import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from reward_client import RetryPolicy, RewardClient, UnavailableError
from reward_client.gym import FocalRewardWrapper, MineCLIPRewardWrapper, VectorFocalRewardWrapper
from reward_service.engine import RewardEngine

from .conftest import CountingTransport, ServerFactory, free_port
from .replay import ReplayEnv, expected_extrinsic

pytestmark = pytest.mark.slow

ATOL = 1e-5
STEPS = 60
COEF, EXTRINSIC_COEF = 5.0, 2.0
# (episode length, frame offset, terminated (else truncated)) per sub-env, and its target.
SPECS = ((5, 0, True), (7, 9, False), (9, 18, True), (12, 27, False))
TARGETS = ("pig", "cow", "sheep", "tree")
MODES = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)
REWARDS = "/v1/rewards"
CLEAN_EXIT = (0, -signal.SIGTERM)


def make_vector(frames, mode: AutoresetMode = AutoresetMode.NEXT_STEP) -> SyncVectorEnv:
    fns = [partial(ReplayEnv, frames, n, offset=o, terminate=t) for n, o, t in SPECS]
    return SyncVectorEnv(fns, autoreset_mode=mode)


def actions_at(t: int, count: int = len(SPECS)) -> np.ndarray:
    return np.array([(t + i) % 3 for i in range(count)], dtype=np.int64)


def reference(engine: RewardEngine, frames: list[np.ndarray], targets: list[str]):
    """The engine's (rewards [M], maps [M, 10, 16]) for frames with their targets."""
    result = engine.rewards(np.stack(frames), targets=targets)
    return result.rewards.astype(np.float64), result.maps


@dataclass
class Rollout:
    """One vector run: what the wrapper returned and what the engine says it should have."""

    mode: AutoresetMode
    obs_frames: np.ndarray  # [T+1, N, H, W, 3]: index 0 = reset
    obs_maps: np.ndarray  # [T+1, N, 10, 16]
    actions: np.ndarray  # [T+1, N] (row 0 unused)
    rewards: np.ndarray  # [T+1, N] totals (row 0 unused)
    done: np.ndarray  # [T+1, N]
    focal: np.ndarray  # info["focal_reward"], [T+1, N]
    intrinsic: np.ndarray
    extrinsic: np.ndarray
    missing: np.ndarray
    final: dict[tuple[int, int], np.ndarray]  # (t, i) → info["final_obs"][i] (SAME_STEP)
    requests_per_step: list[int]  # /v1/rewards attempts of reset and each step
    requests_sent: int
    in_space: list[bool]
    ref_obs: np.ndarray = field(init=False)  # engine reward of each returned frame [T+1, N]
    ref_maps: np.ndarray = field(init=False)
    ref_final: dict[tuple[int, int], float] = field(init=False)

    def score(self, engine: RewardEngine) -> Rollout:
        steps, count = self.obs_frames.shape[:2]
        keys = sorted(self.final)
        frames = [*self.obs_frames.reshape(-1, *self.obs_frames.shape[2:])]
        frames += [self.final[k] for k in keys]
        targets = list(TARGETS) * steps + [TARGETS[i] for _, i in keys]
        rewards, maps = reference(engine, frames, targets)
        self.ref_obs = rewards[: steps * count].reshape(steps, count)
        self.ref_maps = maps[: steps * count].reshape(steps, count, *maps.shape[1:])
        self.ref_final = dict(zip(keys, rewards[steps * count :].tolist(), strict=True))
        return self

    def reset_step(self, t: int, i: int) -> bool:
        """NEXT_STEP: step ``t`` of sub-env ``i`` only reset it (its previous step ended)."""
        return self.mode == AutoresetMode.NEXT_STEP and t >= 2 and bool(self.done[t - 1, i])

    def expected_focal(self, t: int, i: int) -> float:
        if (t, i) in self.ref_final:
            return self.ref_final[(t, i)]
        return float(self.ref_obs[t, i])


def roll(envs: VectorFocalRewardWrapper, transport: CountingTransport, steps: int) -> Rollout:
    count = envs.num_envs
    sent_at_start = envs.scorer.client.requests_sent  # after construction's GET /v1/model
    obs, _ = envs.reset(seed=0)
    frames, maps, in_space = [obs["observation"].copy()], [obs["confidence_map"].copy()], []
    in_space.append(envs.observation_space.contains(obs))
    requests = [transport.paths[REWARDS]]
    shape = (steps + 1, count)
    actions, rewards, done = np.zeros(shape, np.int64), np.zeros(shape), np.zeros(shape, bool)
    focal, intrinsic, extrinsic = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    missing = np.zeros(shape, bool)
    final: dict[tuple[int, int], np.ndarray] = {}
    for t in range(1, steps + 1):
        actions[t] = actions_at(t, count)
        before = transport.paths[REWARDS]
        obs, reward, terminated, truncated, info = envs.step(actions[t])
        requests.append(transport.paths[REWARDS] - before)
        in_space.append(envs.observation_space.contains(obs))
        frames.append(obs["observation"].copy())
        maps.append(obs["confidence_map"].copy())
        rewards[t], done[t] = reward, np.logical_or(terminated, truncated)
        focal[t], intrinsic[t] = info["focal_reward"], info["intrinsic_reward"]
        extrinsic[t], missing[t] = info["extrinsic_reward"], info["reward_missing"]
        if "_final_obs" in info:
            for i in np.flatnonzero(info["_final_obs"]):
                final[(t, int(i))] = np.array(info["final_obs"][i], copy=True)
    return Rollout(
        envs.autoreset_mode,
        np.stack(frames),
        np.stack(maps),
        actions,
        rewards,
        done,
        focal,
        intrinsic,
        extrinsic,
        missing,
        final,
        requests,
        envs.scorer.client.requests_sent - sent_at_start,
        in_space,
    )


@pytest.fixture(scope="module")
def rollouts(server_url, replay_frames, reference_engine):
    """``rollouts(mode, delta=False)``: a cached, scored 60-step run of 4 sub-envs."""
    cache: dict[tuple[AutoresetMode, bool], Rollout] = {}

    def get(mode: AutoresetMode, delta: bool = False) -> Rollout:
        if (mode, delta) not in cache:
            transport = CountingTransport()
            client = RewardClient(server_url, transport=transport)
            envs = VectorFocalRewardWrapper(
                make_vector(replay_frames, mode),
                client,
                target=list(TARGETS),
                coef=COEF,
                extrinsic_coef=EXTRINSIC_COEF,
                delta=delta,
            )
            try:
                cache[(mode, delta)] = roll(envs, transport, STEPS).score(reference_engine)
            finally:
                envs.close()
                client.close()
        return cache[(mode, delta)]

    return get


# ----------------------------------------------------------------------- the replay env itself


def test_replay_env_passes_gymnasium_env_checker(replay_frames):
    check_env(ReplayEnv(replay_frames, 5, offset=3), skip_render_check=True)


def test_replay_env_vector_autoresets_at_different_steps(rollouts):
    run = rollouts(AutoresetMode.NEXT_STEP)
    ends = [tuple(np.flatnonzero(run.done[:, i])) for i in range(len(SPECS))]
    assert all(len(e) >= 4 for e in ends)
    assert len({e[0] for e in ends}) == len(SPECS)  # first episode ends differ per sub-env


# ----------------------------------------------------------------------- VectorFocalRewardWrapper


@pytest.mark.parametrize("mode", MODES, ids=lambda m: m.name)
def test_vector_wrapper_focal_rewards_equal_engine(rollouts, mode):
    run = rollouts(mode)
    for t in range(1, STEPS + 1):
        for i in range(len(SPECS)):
            expected = run.expected_focal(t, i)
            assert run.focal[t, i] == pytest.approx(expected, abs=ATOL), (t, i)
            if not run.reset_step(t, i):
                assert run.intrinsic[t, i] == pytest.approx(expected, abs=ATOL), (t, i)
            ext = (
                0.0
                if run.reset_step(t, i)
                else expected_extrinsic(run.actions[t, i], run.done[t, i])
            )
            assert run.extrinsic[t, i] == pytest.approx(ext)
            total = EXTRINSIC_COEF * ext + COEF * run.intrinsic[t, i]
            assert run.rewards[t, i] == pytest.approx(total, abs=COEF * ATOL)
    assert not run.missing.any()


def test_vector_wrapper_same_step_terminal_reward_is_the_true_last_frame(rollouts, replay_frames):
    run = rollouts(AutoresetMode.SAME_STEP)
    terminal = sorted((int(t), int(i)) for t, i in zip(*np.nonzero(run.done), strict=True))
    assert set(run.final) == set(terminal) and len(terminal) >= 4 * len(SPECS)
    episodes = [0] * len(SPECS)
    differs = 0
    for t, i in terminal:
        length, offset, _ = SPECS[i]
        last = (offset + 3 * episodes[i] + length) % len(replay_frames)
        first = (offset + 3 * (episodes[i] + 1)) % len(replay_frames)
        episodes[i] += 1
        # info["final_obs"] is the frame the episode really ended on; the returned observation
        # is already the next episode's first frame...
        np.testing.assert_array_equal(run.final[(t, i)], replay_frames[last])
        np.testing.assert_array_equal(run.obs_frames[t, i], replay_frames[first])
        # ...and the terminal step's focal reward is the last frame's, not the reset frame's.
        assert run.focal[t, i] == pytest.approx(run.ref_final[(t, i)], abs=ATOL)
        differs += abs(run.ref_final[(t, i)] - run.ref_obs[t, i]) > 10 * ATOL
    assert differs >= len(terminal) // 2  # the distinction is visible in the numbers


@pytest.mark.parametrize("mode", MODES, ids=lambda m: m.name)
def test_vector_wrapper_sends_one_request_per_step(rollouts, mode):
    run = rollouts(mode)
    assert run.requests_per_step == [1] * (STEPS + 1)  # reset + every step, all sub-envs at once
    assert run.requests_sent == STEPS + 1


def test_vector_wrapper_next_step_reset_step_has_zero_intrinsic(rollouts):
    run = rollouts(AutoresetMode.NEXT_STEP)
    reset_steps = [(t, i) for t in range(1, STEPS + 1) for i in range(4) if run.reset_step(t, i)]
    assert len(reset_steps) >= 4 * len(SPECS)
    for t, i in reset_steps:
        assert run.intrinsic[t, i] == 0.0
        assert run.extrinsic[t, i] == 0.0 and run.rewards[t, i] == 0.0
        assert not run.done[t, i]
        # The reset frame is still scored (it is the observation returned).
        assert run.focal[t, i] == pytest.approx(run.ref_obs[t, i], abs=ATOL)
    others = [(t, i) for t in range(1, STEPS + 1) for i in range(4) if (t, i) not in reset_steps]
    assert all(run.intrinsic[t, i] > 0.0 for t, i in others)  # focal rewards are positive


@pytest.mark.parametrize("mode", MODES, ids=lambda m: m.name)
def test_vector_wrapper_delta_is_change_within_episode(rollouts, mode):
    run = rollouts(mode, delta=True)
    baseline = run.ref_obs[0].copy()  # each sub-env's reset frame
    for t in range(1, STEPS + 1):
        for i in range(len(SPECS)):
            # NEXT_STEP reset step: a new episode starts here, there was no transition.
            expected = 0.0 if run.reset_step(t, i) else run.expected_focal(t, i) - baseline[i]
            assert run.intrinsic[t, i] == pytest.approx(expected, abs=2 * ATOL), (t, i)
            # The next step's baseline: this observation (after SAME_STEP autoreset: the new
            # episode's first frame, so the baseline resets per sub-env at episode start).
            baseline[i] = run.ref_obs[t, i]
            total = EXTRINSIC_COEF * run.extrinsic[t, i] + COEF * expected
            assert run.rewards[t, i] == pytest.approx(total, abs=2 * COEF * ATOL)
    # Focal rewards themselves are unchanged by delta.
    assert np.allclose(run.focal, rollouts(mode).focal, atol=ATOL)


@pytest.mark.parametrize("mode", MODES, ids=lambda m: m.name)
def test_vector_wrapper_adds_confidence_map_matching_engine(
    rollouts, replay_frames, mode, server_url
):
    run = rollouts(mode)
    envs = VectorFocalRewardWrapper(
        make_vector(replay_frames, mode), RewardClient(server_url), target="pig"
    )
    try:
        single = envs.single_observation_space
        assert isinstance(single, spaces.Dict)
        assert single["confidence_map"] == spaces.Box(0.0, 1.0, (10, 16), np.float32)
        assert single["observation"] == spaces.Box(0, 255, (160, 256, 3), np.uint8)
        assert envs.observation_space["confidence_map"].shape == (len(SPECS), 10, 16)
    finally:
        envs.close()
        envs.scorer.client.close()
    assert all(run.in_space)
    # Every returned map (reset, steps, and the reset frame after a SAME_STEP terminal step).
    np.testing.assert_allclose(run.obs_maps, run.ref_maps, atol=ATOL)


# ----------------------------------------------------------------------- restart and outage


def test_vector_wrapper_survives_server_restart(
    server_factory: ServerFactory, replay_frames, reference_engine
):
    server = server_factory(port=free_port())
    transport = CountingTransport()
    patient = RetryPolicy(max_attempts=120, backoff_s=0.05, max_backoff_s=0.25, jitter=0.1)
    client = RewardClient(server.url, transport=transport, retry=patient)
    envs = VectorFocalRewardWrapper(make_vector(replay_frames), client, target=list(TARGETS))
    restarted, failures = threading.Event(), []
    exit_codes: list[int | None] = []

    def restart() -> None:
        try:
            exit_codes.append(server.stop())  # SIGTERM: drain, then exit
            time.sleep(1.0)
            server.start(wait=False)  # same port; the client's retries bridge the gap
        except BaseException as exc:
            failures.append(exc)
        finally:
            restarted.set()

    obs, _ = envs.reset(seed=0)
    frames, focal = [obs["observation"].copy()], []
    restarter = threading.Thread(target=restart, name="restart-server")
    after, deadline = 0, time.monotonic() + 60
    try:
        for t in range(1, 1000):
            if t == 10:
                restarter.start()
            obs, _, _, _, info = envs.step(actions_at(t))  # no exception, whatever happens
            frames.append(obs["observation"].copy())
            focal.append(info["focal_reward"].copy())
            assert not info["reward_missing"].any()
            after += restarted.is_set()  # steps since the new process was launched
            if after >= 15 or time.monotonic() > deadline:
                break
    finally:
        envs.close()
        client.close()
        restarter.join(timeout=30)
    assert not failures, failures
    assert restarted.is_set() and after >= 15
    # uvicorn re-raises the SIGTERM it handled after draining: -15 is a clean stop (not -9).
    assert len(server.history) == 2 and exit_codes[0] in CLEAN_EXIT
    server.wait_ready()  # the new process is up (the old one had exited: it answered the rest)
    steps = len(focal)
    assert transport.paths[REWARDS] > steps + 1  # some attempts failed and were retried
    expected, _ = reference(reference_engine, [*np.concatenate(frames[1:])], list(TARGETS) * steps)
    np.testing.assert_allclose(np.stack(focal), expected.reshape(steps, -1), atol=ATOL)


def test_vector_wrapper_degrades_or_raises_when_server_is_down(
    server_factory: ServerFactory, replay_frames
):
    server = server_factory()
    short = RetryPolicy(max_attempts=2, backoff_s=0.01, max_backoff_s=0.02)
    clients = [RewardClient(server.url, retry=short) for _ in range(2)]
    degraded = VectorFocalRewardWrapper(
        make_vector(replay_frames), clients[0], target=list(TARGETS), degrade=True
    )
    strict = VectorFocalRewardWrapper(make_vector(replay_frames), clients[1], target=list(TARGETS))
    try:
        degraded.reset(seed=0)
        strict.reset(seed=0)
        for t in range(1, 4):  # live: real rewards
            _, _, _, _, info = degraded.step(actions_at(t))
            assert not info["reward_missing"].any() and (info["focal_reward"] != 0).any()
            strict.step(actions_at(t))
        assert server.stop() in CLEAN_EXIT
        for t in range(4, 9):
            obs, reward, _, _, info = degraded.step(actions_at(t))
            assert info["reward_missing"].tolist() == [True] * len(SPECS)
            assert info["intrinsic_reward"].tolist() == [0.0] * len(SPECS)
            # Only the environment's own reward is left (extrinsic_coef 1).
            np.testing.assert_allclose(reward, info["extrinsic_reward"])
            assert info["extrinsic_reward"].any()
            assert not obs["confidence_map"].any()
        assert degraded.scorer.missing_steps == 5
        sent = clients[1].requests_sent
        with pytest.raises(UnavailableError):
            strict.step(actions_at(4))
        # it gave up after the policy's attempts (no clock: a count that holds under any load)
        assert clients[1].requests_sent - sent == short.max_attempts
    finally:
        for envs in (degraded, strict):
            envs.close()
        for client in clients:
            client.close()


# ----------------------------------------------------------------------- single-env wrappers


@pytest.mark.parametrize("delta", [False, True], ids=["focal", "delta"])
def test_focal_wrapper_single_env_rewards_equal_engine(
    server_url, replay_frames, reference_engine, delta
):
    transport = CountingTransport()
    client = RewardClient(server_url, transport=transport)
    env = FocalRewardWrapper(
        ReplayEnv(replay_frames, 6, offset=4, terminate=False),
        client,
        target="pig",
        coef=2.0,
        extrinsic_coef=0.5,
        delta=delta,
    )
    try:
        assert env.observation_space["confidence_map"] == spaces.Box(0, 1, (10, 16), np.float32)
        obs, _ = env.reset(seed=0)
        frames, maps, episode_start = [obs["observation"]], [obs["confidence_map"]], [True]
        got: list[tuple[float, float, int, bool]] = []
        for t in range(1, 16):
            action = t % 3
            obs, reward, terminated, truncated, info = env.step(action)
            assert env.observation_space.contains(obs)
            frames.append(obs["observation"])
            maps.append(obs["confidence_map"])
            episode_start.append(False)
            got.append((reward, info["focal_reward"], action, terminated or truncated))
            if terminated or truncated:
                assert truncated and not terminated
                obs, _ = env.reset()
                frames.append(obs["observation"])
                maps.append(obs["confidence_map"])
                episode_start.append(True)
        requests = transport.paths[REWARDS]
    finally:
        env.close()
        client.close()
    assert requests == len(frames)  # one per reset and per step
    ref, ref_maps = reference(reference_engine, frames, ["pig"] * len(frames))
    np.testing.assert_allclose(np.stack(maps), ref_maps, atol=ATOL)
    step_index = [k for k, start in enumerate(episode_start) if not start]
    assert len(step_index) == len(got)
    for k, (reward, focal, action, done) in zip(step_index, got, strict=True):
        assert focal == pytest.approx(ref[k], abs=ATOL)
        intrinsic = ref[k] - ref[k - 1] if delta else ref[k]  # k - 1: same episode's previous
        expected = 0.5 * expected_extrinsic(action, done) + 2.0 * intrinsic
        assert reward == pytest.approx(expected, abs=4 * ATOL)


def test_mineclip_wrapper_reward_equals_engine_window(server_url, replay_frames, reference_engine):
    transport = CountingTransport()
    client = RewardClient(server_url, transport=transport)
    # The untrained twin's 32-prompt softmax sits just under chance (reward 0 everywhere), so
    # one chosen negative makes the rewards non-zero and distinct from window to window.
    prompt, negatives = "hunt a cow", ["hunt a pig"]
    env = MineCLIPRewardWrapper(
        ReplayEnv(replay_frames, 40, offset=2),
        client,
        prompt,
        coef=3.0,
        extrinsic_coef=0.5,
        negative_prompts=negatives,
    )
    steps = 20  # > 16: the padding is pushed out of the window
    try:
        obs, _ = env.reset(seed=0)
        frames, clip, rewards, actions = [obs], [], [], []
        for t in range(1, steps + 1):
            obs, reward, _, _, info = env.step(t % 3)
            frames.append(obs)
            clip.append(info["mineclip_reward"])
            rewards.append(reward)
            actions.append(t % 3)
    finally:
        env.close()
        client.close()
    # the embeddings route, no stand-in target: /v1/rewards is never asked
    embeddings_calls = {"/v1/embeddings": steps + 1, "/v1/mineclip-rewards": steps}
    assert transport.paths == {"/v1/model": 1, **embeddings_calls}
    pad = reference_engine.pad_embedding()
    np.testing.assert_allclose(env._pad, pad, atol=1e-6)
    embeddings = reference_engine.rewards(
        np.stack(frames), targets="scene", return_embeddings=True
    ).embeddings
    assert embeddings is not None
    history = [pad] * 15 + list(embeddings)
    windows = np.stack([np.stack(history[t : t + 16]) for t in range(1, steps + 1)])
    expected = reference_engine.mineclip_rewards(windows, prompt, negatives)
    assert (expected > 0).all() and len(set(np.round(expected, 5))) > steps // 2
    np.testing.assert_allclose(clip, expected, atol=ATOL)
    totals = 0.5 * np.array([expected_extrinsic(a, False) for a in actions]) + 3.0 * expected
    np.testing.assert_allclose(rewards, totals, atol=3 * ATOL)


def test_mineclip_wrapper_works_while_server_warms_up(
    server_factory: ServerFactory, replay_frames, reference_engine, tmp_path
):
    # An empty text cache: the server answers requests while its warm-up takes seconds, and
    # /v1/model has no pad_embedding yet.
    server = server_factory(cache_dir=tmp_path / "cold-cache", wait=False)
    server.wait_ready("/healthz")
    client = RewardClient(server.url)
    # "a cow" beats chance against the 31 default negatives on this window of the tiny model
    # ("hunt a cow" scores exactly 0, which a server dropping the negatives would also give).
    prompt = "a cow"
    env = MineCLIPRewardWrapper(ReplayEnv(replay_frames, 10), client, prompt)
    try:
        model = client.model()
        assert model["ready"] is False and model["pad_embedding"] is None
        first, _ = env.reset(seed=0)
        second, _, _, _, info = env.step(1)
    finally:
        env.close()
        client.close()
    assert env._pad is not None
    pad = reference_engine.pad_embedding()
    np.testing.assert_allclose(env._pad, pad, atol=ATOL)
    embeddings = reference_engine.rewards(
        np.stack([first, second]), targets="scene", return_embeddings=True
    ).embeddings
    assert embeddings is not None
    window = np.stack([pad] * 14 + list(embeddings))[None]  # [1, 16, E]: 14 pads, 2 frames
    expected = reference_engine.mineclip_rewards(window, prompt)
    assert expected[0] > 0.05
    assert info["mineclip_reward"] == pytest.approx(float(expected[0]), abs=ATOL)


# ----------------------------------------------------------------------- Stable-Baselines3


@pytest.mark.parametrize("delta", [False, True], ids=["focal", "delta"])
def test_sb3_vec_env_rewards_source_state(server_url, replay_frames, reference_engine, delta):
    from stable_baselines3.common.vec_env import DummyVecEnv

    from reward_client.sb3 import FocalRewardVecEnv

    specs, targets = SPECS[:3], list(TARGETS[:3])
    venv = DummyVecEnv(
        [partial(ReplayEnv, replay_frames, n, offset=o, terminate=t) for n, o, t in specs]
    )
    transport = CountingTransport()
    client = RewardClient(server_url, transport=transport)
    env = FocalRewardVecEnv(
        venv, client, target=targets, coef=2.0, extrinsic_coef=1.0, delta=delta,
        add_map_to_obs=False,
    )  # fmt: skip
    steps = 30
    sources, actions, totals, dones, infos = [], [], [], [], []
    try:
        obs = env.reset()
        for t in range(1, steps + 1):
            sources.append(obs.copy())  # the frames the actions are taken from
            actions.append(actions_at(t, len(specs)))
            obs, reward, done, info = env.step(actions[-1])
            assert transport.paths[REWARDS] == t  # one request per step, none at reset
            totals.append(reward)
            dones.append(done)
            infos.append(info)
    finally:
        env.close()
        client.close()
    assert np.stack(dones).sum(axis=0).min() >= 2  # autoresets happened in every sub-env
    flat = [*np.concatenate(sources)]
    ref, _ = reference(reference_engine, flat, targets * steps)
    focal = ref.reshape(steps, len(specs))
    for t in range(steps):
        for i in range(len(specs)):
            assert infos[t][i]["focal_reward"] == pytest.approx(focal[t, i], abs=ATOL)
            episode_start = t == 0 or bool(dones[t - 1][i])
            if not delta:
                intrinsic = focal[t, i]
            else:
                intrinsic = 0.0 if episode_start else focal[t, i] - focal[t - 1, i]
            extrinsic = expected_extrinsic(actions[t][i], bool(dones[t][i]))
            assert infos[t][i]["extrinsic_reward"] == pytest.approx(extrinsic)
            assert totals[t][i] == pytest.approx(2.0 * intrinsic + extrinsic, abs=4 * ATOL)
            assert infos[t][i]["reward_missing"] is False


def test_single_wrapper_delta_restarts_its_baseline_after_an_outage(
    server_factory: ServerFactory, replay_frames
):
    """After degraded steps the old baseline is stale: the first answered step gives 0, not
    the whole focal reward (or a change spanning the outage)."""
    port = free_port()
    server = server_factory(port=port)
    short = RetryPolicy(max_attempts=2, backoff_s=0.01, max_backoff_s=0.02)
    with RewardClient(server.url, retry=short) as client:
        env = FocalRewardWrapper(
            ReplayEnv(replay_frames, episode_length=50), client, target="cow", delta=True,
            degrade=True, breaker_cooldown_s=0.0,  # probe at once: the restarted server answers
        )  # fmt: skip
        env.reset(seed=0)
        _, _, _, _, live = env.step(0)
        assert not live["reward_missing"]
        server.stop()
        _, _, _, _, down = env.step(0)
        assert down["reward_missing"] and down["intrinsic_reward"] == 0.0
        server_factory(port=port)
        _, _, _, _, back = env.step(0)
        assert not back["reward_missing"] and back["intrinsic_reward"] == 0.0
        _, _, _, _, later = env.step(0)
        assert later["intrinsic_reward"] == pytest.approx(
            later["focal_reward"] - back["focal_reward"], abs=1e-7
        )
