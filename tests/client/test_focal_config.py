"""``FocalConfig``: the one set of settings the three focal wrappers take, checked once.

The wrappers run over the mock service of ``test_wrappers_unit`` (``httpx.MockTransport``), which
records each rewards request's options: what a wrapper asks of the service is what is checked.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
from gymnasium.vector import SyncVectorEnv

from reward_client import FocalConfig
from reward_client.gym import FocalRewardWrapper, VectorFocalRewardWrapper
from tests.client.test_wrappers_unit import GRID, FakeService, FrameEnv, client_for

WRAPPERS = ("single", "vector", "sb3")


def wrapper_of(kind: str, service: FakeService, *args: Any, **keywords: Any) -> Any:
    """A ``kind`` focal wrapper over two sub-envs (one for ``single``) of :class:`FrameEnv`."""
    client = client_for(service)
    if kind == "single":
        return FocalRewardWrapper(FrameEnv(), client, *args, **keywords)
    if kind == "vector":
        return VectorFocalRewardWrapper(SyncVectorEnv([FrameEnv] * 2), client, *args, **keywords)
    from stable_baselines3.common.vec_env import DummyVecEnv

    from reward_client.sb3 import FocalRewardVecEnv

    return FocalRewardVecEnv(DummyVecEnv([FrameEnv] * 2), client, *args, **keywords)


def run_two_steps(kind: str, wrapper: Any) -> list[Any]:
    """The observations of a reset and two steps."""
    if kind == "sb3":
        observations = [wrapper.reset()]
        observations += [wrapper.step(np.zeros(2, np.int64))[0] for _ in range(2)]
    else:
        action = 0 if kind == "single" else np.zeros(2, np.int64)
        observations = [wrapper.reset(seed=0)[0]]
        observations += [wrapper.step(action)[0] for _ in range(2)]
    wrapper.close()
    return observations


# ------------------------------------------------------------------- one rule for the maps


@pytest.mark.parametrize("add_map_to_obs", [True, False])
@pytest.mark.parametrize("kind", WRAPPERS)
def test_every_wrapper_asks_for_maps_exactly_when_the_observation_carries_them(
    kind: str, add_map_to_obs: bool
):
    """The wrappers used to differ: SB3 asked for maps only with ``add_map_to_obs``, the
    Gymnasium ones always did (paying for maps nothing read)."""
    service = FakeService()
    wrapper = wrapper_of(kind, service, target="cow", add_map_to_obs=add_map_to_obs)
    observations = run_two_steps(kind, wrapper)
    sent = [options["return_maps"] for options in service.sent_options]
    assert len(sent) >= 2 and sent == [add_map_to_obs] * len(sent)  # SB3 skips reset's w/o maps
    assert (
        all(isinstance(obs, dict) and "confidence_map" in obs for obs in observations)
        is add_map_to_obs
    )


@pytest.mark.parametrize("kind", WRAPPERS)
def test_every_wrapper_takes_a_config_or_the_same_keywords_and_sends_its_reward_options(kind):
    config = FocalConfig(target="cow", delta=True, reward_options={"kernel": "linear"})
    by_config, by_keywords = FakeService(), FakeService()
    built = wrapper_of(kind, by_config, config)
    shortcut = wrapper_of(kind, by_keywords, target="cow", delta=True, kernel="linear")
    assert built.config == shortcut.config == config
    run_two_steps(kind, built)
    run_two_steps(kind, shortcut)
    assert by_config.sent_options == by_keywords.sent_options
    assert by_config.sent_options[0] == {"kernel": "linear", "return_maps": True}


def test_wrapper_keywords_override_the_config_and_a_task_replaces_the_other_kind():
    service = FakeService()
    config = FocalConfig(instruction="hunt a cow", coef=2.0, reward_options={"kernel": "none"})
    client = client_for(service)
    wrapped = FocalRewardWrapper(FrameEnv(), client, config, target="pig", binarize=0.5)
    wrapped.close()
    assert wrapped.config.target == "pig" and wrapped.config.instruction is None
    assert wrapped.config.coef == 2.0
    assert wrapped.config.reward_options == {"kernel": "none", "binarize": 0.5}
    assert "/v1/targets" not in service.paths  # the instruction was replaced, never resolved
    assert config.instruction == "hunt a cow"  # the given config is not changed


def test_wrapper_refuses_an_unknown_keyword_before_any_request():
    service = FakeService()
    with pytest.raises(TypeError, match=r"unknown focal wrapper arguments \['kernal'\]"):
        FocalRewardWrapper(FrameEnv(), client_for(service), target="cow", kernal="linear")
    assert service.paths == []  # it used to fail at the first reset, after /v1/model


# ------------------------------------------------------------------- the checks, once


@pytest.mark.parametrize(
    ("keywords", "error", "match"),
    [
        ({}, ValueError, "exactly one of instruction or target"),
        ({"target": "cow", "instruction": "hunt a cow"}, ValueError, "exactly one"),
        ({"target": ["cow", 3]}, TypeError, "one string per sub-env"),
        ({"target": "cow", "coef": "5"}, TypeError, "coef must be a number"),
        ({"target": "cow", "coef": float("nan")}, ValueError, "coef must be finite"),
        ({"target": "cow", "delta": "yes"}, TypeError, "delta must be True or False"),
        ({"target": "cow", "frame_key": 0}, TypeError, "frame_key must be a string"),
        ({"target": "cow", "breaker_cooldown_s": -1}, ValueError, "must be >= 0"),
        ({"target": "cow", "grid": (0, 3)}, ValueError, "grid must be positive"),
        ({"target": "cow", "grid": (2.5, 3)}, TypeError, r"grid must be \(rows, columns\)"),
        ({"target": "cow", "reward_options": {"kernal": 1}}, TypeError, r"\['kernal'\]"),
        ({"target": "cow", "reward_options": {"return_maps": False}}, ValueError,
         "exactly when add_map_to_obs"),
        ({"target": "cow", "reward_options": {"top_words": 3}}, ValueError, "top_words"),
    ],
)  # fmt: skip
def test_config_refuses_a_wrong_setting_with_a_typed_error_naming_it(keywords, error, match):
    with pytest.raises(error, match=match):
        FocalConfig(**keywords)
    with pytest.raises(error, match=match):  # the keywords of a wrapper go through the same
        FocalConfig.build(**keywords)


def test_config_build_takes_reward_options_as_keywords_but_not_the_wrappers_decisions():
    with pytest.raises(ValueError, match="return_maps is not a wrapper option"):
        FocalConfig.build(target="cow", return_maps=True)
    with pytest.raises(TypeError, match="config must be a FocalConfig"):
        FocalConfig.build({"target": "cow"})  # type: ignore[arg-type]
    built = FocalConfig.build(target="cow", argmax_mask=True)
    assert built.reward_options == {"argmax_mask": True}
    assert built.request_options() == {"argmax_mask": True, "return_maps": True}


def test_config_is_frozen_and_keeps_its_own_copies():
    targets, options = ["cow", "pig"], {"kernel": "linear"}
    config = FocalConfig(target=targets, grid=np.array(GRID), reward_options=options)
    targets.append("sheep")
    options["kernel"] = "none"
    assert config.target == ("cow", "pig") and config.reward_options == {"kernel": "linear"}
    assert config.grid == GRID and type(config.grid[0]) is int
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.coef = 1.0  # type: ignore[misc]
