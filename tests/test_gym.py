"""The Gymnasium view: registration, the checker, determinism, options and bad actions."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import msrs_torchrl  # noqa: F401  (registers msrs_torchrl/MSRS-v0)
from msrs_torchrl import lattice

LINE4 = lattice.line_configuration(4).numpy()
SQUARE4 = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 1], [1, 0, 1]])


def make(**kwargs):
    return gymnasium.make("msrs_torchrl/MSRS-v0", num_modules=4, **kwargs)


def test_registered_and_passes_checker():
    assert "msrs_torchrl/MSRS-v0" in gymnasium.registry
    env = make()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    complaints = [str(w.message) for w in caught if issubclass(w.category, UserWarning)]
    assert not complaints, complaints


def test_observation_is_a_dict_with_the_action_mask():
    env = make()
    obs, info = env.reset(seed=0)
    assert isinstance(env.observation_space, gymnasium.spaces.Dict)
    assert set(obs) == {"positions", "achieved_goal", "desired_goal", "action_mask"}
    assert env.observation_space.contains(obs)
    assert isinstance(env.action_space, gymnasium.spaces.Discrete) and env.action_space.n == 48 * 4 + 1
    assert obs["action_mask"].shape == (193,)
    np.testing.assert_array_equal(obs["positions"], LINE4)
    np.testing.assert_array_equal(obs["achieved_goal"], obs["positions"])
    np.testing.assert_array_equal(
        obs["action_mask"].astype(bool), lattice.valid_action_mask(lattice.line_configuration(4)).numpy()
    )


def _episode(seed, steps=20):
    env = make()
    obs, _ = env.reset(seed=seed)
    trace = [obs["desired_goal"].tolist()]
    rng = np.random.default_rng(0)
    for _ in range(steps):
        action = int(rng.choice(np.flatnonzero(obs["action_mask"])))
        obs, reward, terminated, truncated, info = env.step(action)
        trace.append((action, obs["positions"].tolist(), reward, terminated, truncated))
        if terminated or truncated:
            obs, _ = env.reset()
            trace.append(obs["desired_goal"].tolist())
    return trace


def test_reset_seed_is_deterministic():
    assert _episode(3) == _episode(3)
    goals = {str(make().reset(seed=s)[0]["desired_goal"].tolist()) for s in range(8)}
    assert len(goals) > 1
    env = make()
    first, _ = env.reset(seed=11)
    env.reset()
    again, _ = env.reset(seed=11)
    for key in first:
        np.testing.assert_array_equal(first[key], again[key])


def test_reset_options_and_success():
    env = make(max_steps=5)
    start = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1]])
    obs, _ = env.reset(seed=0, options={"positions": start, "desired_goal": SQUARE4})
    np.testing.assert_array_equal(obs["positions"], start)
    np.testing.assert_array_equal(obs["desired_goal"], SQUARE4)
    # one move from the goal: success terminates with +10
    action = int(np.flatnonzero(lattice.valid_action_mask(lattice.line_configuration(4)).numpy())[0])
    goal = lattice.apply_actions(lattice.line_configuration(4), torch.tensor(action)).numpy()
    obs, _ = env.reset(options={"positions": LINE4.tolist(), "desired_goal": goal})
    obs, reward, terminated, truncated, info = env.step(action)
    assert (reward, terminated, truncated, info["is_success"]) == (10.0, True, False, True)
    # only a goal: the start is the line
    obs, _ = env.reset(options={"desired_goal": SQUARE4})
    np.testing.assert_array_equal(obs["positions"], LINE4)
    with pytest.raises(ValueError, match="not face-connected"):
        env.reset(options={"positions": [[0, 0, 0], [0, 1, 0], [0, 3, 0], [0, 4, 0]]})
    with pytest.raises(ValueError, match="already matches"):
        env.reset(options={"desired_goal": LINE4})


def test_truncation_and_forbidden_actions():
    env = make(max_steps=2)
    obs, _ = env.reset(seed=0)
    assert not obs["action_mask"][0]  # module 0 is a cut module of the line
    obs, reward, terminated, truncated, _ = env.step(0)  # forbidden: ignored, no-op reward
    np.testing.assert_array_equal(obs["positions"], LINE4)
    assert (reward, terminated, truncated) == (-1.0, False, False)
    obs, reward, terminated, truncated, _ = env.step(192)
    assert (reward, terminated, truncated) == (-1.0, False, True)

    strict = make(invalid_action="raise")
    strict.reset(seed=0)
    with pytest.raises(ValueError, match="forbidden by the action mask"):
        strict.step(0)


@pytest.mark.parametrize("action", [-1, 193, 10_000, 1.5, np.float64(2.0), "3", True, np.array([1, 2]), None])
def test_bad_action_raises(action):
    env = make()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be an integer"):
        env.step(action)


@pytest.mark.parametrize("action", [192, np.int64(192), np.array(192), np.int32(192), torch.tensor(192)])
def test_integer_actions_of_any_kind_are_accepted(action):
    env = make()
    env.reset(seed=0)
    obs, reward, *_ = env.step(action)
    assert reward == -1.0


def test_step_before_reset_raises():
    env = make()
    with pytest.raises((RuntimeError, gymnasium.error.ResetNeeded)):
        env.step(192)
