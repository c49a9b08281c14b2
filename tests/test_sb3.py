"""The Gymnasium views with their peers (``pip install -e ".[peers]"``): SB3's checker,
HerReplayBuffer's relabelled rewards, sb3-contrib's MaskablePPO and DQN with HER. Skipped when
stable-baselines3 / sb3-contrib are not installed (CI installs only ``.[test]``)."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
import torch

import msrs_torchrl  # noqa: F401  (registers the Gymnasium ids)
from msrs_torchrl import goal_reward

pytest.importorskip("stable_baselines3")
from stable_baselines3 import DQN, HerReplayBuffer  # noqa: E402
from stable_baselines3.common.env_checker import check_env as sb3_check_env  # noqa: E402

# SB3 recommends flat vectors; MultiInputPolicy flattens each (n, 3) key, so this one is expected.
EXPECTED_WARNING = "unconventional shape"


@pytest.mark.parametrize("env_id", ["msrs_torchrl/MSRS-v0", "msrs_torchrl/MSRSGoal-v0"])
def test_sb3_checker(env_id):
    env = gymnasium.make(env_id, num_modules=4)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # unwrapped: SB3 calls env.compute_reward, which Gymnasium 1.x wrappers do not forward
        sb3_check_env(env.unwrapped)
    complaints = [str(w.message) for w in caught if EXPECTED_WARNING not in str(w.message)]
    assert not complaints, complaints


def _her_dqn(copy_info_dict=True, **kwargs):
    env = gymnasium.make("msrs_torchrl/MSRSGoal-v0", num_modules=4, max_steps=8)
    replay = dict(n_sampled_goal=4, goal_selection_strategy="future", copy_info_dict=copy_info_dict)
    return DQN(
        "MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer, replay_buffer_kwargs=replay,
        buffer_size=10_000, seed=0, **kwargs,
    )


def test_her_replay_buffer_rewards_are_the_step_rewards_under_their_goals():
    model = _her_dqn(learning_starts=10_000)  # collect only
    model.learn(300)
    samples = model.replay_buffer.sample(256)
    obs, next_obs = samples.observations, samples.next_observations
    # obs["achieved_goal"] is the configuration before the step, obs["desired_goal"] the
    # (mostly relabelled) goal: the stored reward must be the spec's reward of that transition
    expected, _ = goal_reward(obs["achieved_goal"].long(), next_obs["achieved_goal"].long(), obs["desired_goal"].long())
    torch.testing.assert_close(samples.rewards, expected, rtol=0, atol=0)
    assert (samples.rewards == 10.0).any()  # relabelling reached goals that the random play did not
    assert set(obs) == {"observation", "achieved_goal", "desired_goal", "action_mask"}


def test_her_without_copied_infos_says_what_to_pass():
    model = _her_dqn(copy_info_dict=False, learning_starts=10_000)
    model.learn(50)
    with pytest.raises(ValueError, match="copy_info_dict=True"):
        model.replay_buffer.sample(8)


@pytest.mark.slow
def test_maskable_ppo_trains_on_the_view_without_a_wrapper():
    sb3_contrib = pytest.importorskip("sb3_contrib")
    # invalid_action="raise": one action outside the mask would stop the run
    env = gymnasium.make("msrs_torchrl/MSRS-v0", num_modules=4, invalid_action="raise")
    model = sb3_contrib.MaskablePPO("MultiInputPolicy", env, n_steps=512, batch_size=128, n_epochs=4, seed=0)
    model.learn(total_timesteps=3072)
    assert model.num_timesteps >= 3072
    obs, _ = env.reset(seed=1)
    for _ in range(16):
        action, _ = model.predict(obs, action_masks=env.unwrapped.action_masks(), deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert terminated or truncated


@pytest.mark.slow
def test_dqn_with_her_trains_on_the_goal_view():
    model = _her_dqn(learning_starts=100, train_freq=4, batch_size=64)
    model.learn(600)
    assert model.num_timesteps >= 600 and model._n_updates > 0
    env = model.get_env()
    obs = env.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert np.asarray(action).shape == (1,)


def test_peers_benchmark_evaluates_sb3_models_with_our_evaluation_code():
    """experiments/peers.py's adapter: an SB3 model as a policy for run_episodes, masked
    (MaskablePPO: never an action outside the mask) and unmasked (DQN's no-ops)."""
    import importlib.util
    from pathlib import Path

    from msrs_torchrl.evaluation import draw_pairs, run_episodes

    sb3_contrib = pytest.importorskip("sb3_contrib")
    spec = importlib.util.spec_from_file_location("peers", Path(__file__).resolve().parents[1] / "experiments" / "peers.py")
    peers = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(peers)
    starts, goals = draw_pairs(4, 32, torch.Generator().manual_seed(0))
    env = gymnasium.make("msrs_torchrl/MSRS-v0", num_modules=4)
    ppo = sb3_contrib.MaskablePPO("MultiInputPolicy", env, n_steps=64, batch_size=32, seed=0)
    for mode in ("sampled", "greedy"):
        # invalid_action="raise": an action outside the mask would stop the episode batch
        result = run_episodes(peers.SB3Policy(ppo, masked=True), starts, goals, 16, mode=mode, invalid_action="raise")
        assert result.success.shape == (32,) and (result.actions[:, 0] >= 0).all()
    dqn = _her_dqn(learning_starts=10_000)
    result = run_episodes(peers.SB3Policy(dqn, masked=False), starts, goals, 8, mode="greedy", invalid_action="noop")
    assert result.actions.shape == (32, 8)
