"""The Gymnasium views: registration, the checker, determinism, options, bad actions,
action_masks(), the GoalEnv view's compute_reward and the vector env."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import msrs_torchrl  # noqa: F401  (registers msrs_torchrl/MSRS-v0)
from msrs_torchrl import MSRSEnv, goal_reward, lattice
from msrs_torchrl.envs.gymnasium_env import MSRSGoalEnv
from msrs_torchrl.envs.gymnasium_vector import MSRSGoalVectorEnv, MSRSVectorEnv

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


# --------------------------------------------------------------------------- action_masks()


def _random_valid_rollout(env, seed, steps):
    """Random valid actions (by ``action_masks()``), resetting after each episode; yields
    ``(obs, action, next_obs, reward, terminated, truncated, info)``."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    for _ in range(steps):
        mask = env.unwrapped.action_masks()
        np.testing.assert_array_equal(mask, obs["action_mask"].astype(bool))
        assert mask.dtype == np.bool_
        action = int(rng.choice(np.flatnonzero(mask)))
        next_obs, reward, terminated, truncated, info = env.step(action)
        yield obs, action, next_obs, reward, terminated, truncated, info
        obs = env.reset()[0] if terminated or truncated else next_obs


def test_action_masks_equal_the_observed_mask():
    env = make()
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.action_masks()
    assert sum(1 for _ in _random_valid_rollout(env, seed=0, steps=40)) == 40
    # through Gymnasium's wrappers, as sb3-contrib looks it up
    env.reset(seed=1)
    assert env.get_wrapper_attr("action_masks")().shape == (193,)


# --------------------------------------------------------------------------- the GoalEnv view


def make_goal(**kwargs):
    return gymnasium.make("msrs_torchrl/MSRSGoal-v0", num_modules=4, **kwargs)


def test_goal_view_is_registered_and_passes_checker():
    env = make_goal()
    assert isinstance(env.unwrapped, MSRSGoalEnv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    complaints = [str(w.message) for w in caught if issubclass(w.category, UserWarning)]
    assert not complaints, complaints
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"observation", "achieved_goal", "desired_goal", "action_mask"}
    assert env.observation_space.contains(obs)
    np.testing.assert_array_equal(obs["observation"], LINE4)
    # the plain view is no GoalEnv: SB3 tells them apart by compute_reward
    assert not hasattr(make().unwrapped, "compute_reward")


def _goal_transitions(steps, seed=0, **kwargs):
    env = make_goal(**kwargs)
    return env, list(_random_valid_rollout(env, seed, steps))


def test_compute_reward_is_the_step_reward_one_by_one_and_batched():
    env, transitions = _goal_transitions(80, max_steps=6)
    compute = env.unwrapped.compute_reward
    for obs, _, next_obs, reward, _, _, info in transitions:
        np.testing.assert_array_equal(info["previous_achieved_goal"], obs["achieved_goal"])
        single = compute(next_obs["achieved_goal"], next_obs["desired_goal"], info)
        assert np.ndim(single) == 0 and single == reward
    rewards = np.array([t[3] for t in transitions])
    achieved = np.stack([t[2]["achieved_goal"] for t in transitions])
    desired = np.stack([t[2]["desired_goal"] for t in transitions])
    infos = [t[6] for t in transitions]
    assert -1.0 in rewards and len(set(rewards.tolist())) > 3  # no-ops and moves of several kinds
    for batch_info in (infos, np.array(infos, dtype=object),
                       {"previous_achieved_goal": np.stack([i["previous_achieved_goal"] for i in infos])}):
        batched = compute(achieved, desired, batch_info)
        assert batched.shape == (len(transitions),) and batched.dtype == np.float32
        np.testing.assert_array_equal(batched, rewards.astype(np.float32))
    # (batch, env) layouts keep their shape
    twice = compute(np.stack([achieved, achieved]), np.stack([desired, desired]), infos + infos)
    np.testing.assert_array_equal(twice, np.stack([rewards, rewards]).astype(np.float32))


def test_compute_reward_under_relabelled_goals_matches_goal_reward():
    env, transitions = _goal_transitions(30, seed=2)
    before = np.stack([t[0]["achieved_goal"] for t in transitions])
    after = np.stack([t[2]["achieved_goal"] for t in transitions])
    relabelled = after[::-1]  # goals HER could pick: configurations reached in the rollout
    infos = [t[6] for t in transitions]
    expected, _ = goal_reward(torch.as_tensor(before), torch.as_tensor(after), torch.as_tensor(relabelled.copy()))
    np.testing.assert_array_equal(env.unwrapped.compute_reward(after, relabelled, infos), expected[:, 0].numpy())
    # a relabelled goal reached by the step is a success
    assert env.unwrapped.compute_reward(after[0], after[0], infos[0]) == 10.0


def test_compute_reward_bad_input():
    env, transitions = _goal_transitions(3)
    _, _, next_obs, _, _, _, info = transitions[0]
    compute = env.unwrapped.compute_reward
    with pytest.raises(ValueError, match="copy_info_dict=True"):
        compute(next_obs["achieved_goal"], next_obs["desired_goal"], {})
    with pytest.raises(ValueError, match="copy_info_dict=True"):
        compute(next_obs["achieved_goal"][None], next_obs["desired_goal"][None], [{}])
    with pytest.raises(ValueError, match="one info per transition"):
        compute(np.stack([next_obs["achieved_goal"]] * 2), np.stack([next_obs["desired_goal"]] * 2), [info])
    with pytest.raises(ValueError, match=r"achieved_goal must have shape \(\*batch, 4, 3\)"):
        compute(next_obs["achieved_goal"][:3], next_obs["desired_goal"], info)
    with pytest.raises(ValueError, match="they must match"):
        compute(next_obs["achieved_goal"], next_obs["desired_goal"][None], info)
    with pytest.raises(ValueError, match="integer coordinates"):
        compute(next_obs["achieved_goal"] + 0.5, next_obs["desired_goal"], info)


def test_unknown_reset_option_raises():
    with pytest.raises(ValueError, match="unknown reset options"):
        make().reset(options={"goal": SQUARE4})


# --------------------------------------------------------------------------- the vector env


def make_vec(num_envs=4, **kwargs):
    return gymnasium.make_vec(
        "msrs_torchrl/MSRS-v0", num_envs=num_envs, vectorization_mode="vector_entry_point", num_modules=4, **kwargs
    )


def test_make_vec_builds_one_batched_env():
    envs = make_vec(8)
    assert isinstance(envs, MSRSVectorEnv) and envs.num_envs == 8
    assert envs.unwrapped._env.batch_size == torch.Size([8])  # one MSRSEnv, not 8 copies
    assert envs.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert isinstance(gymnasium.make_vec("msrs_torchrl/MSRS-v0", num_envs=2), MSRSVectorEnv)  # the default
    goal_envs = gymnasium.make_vec("msrs_torchrl/MSRSGoal-v0", num_envs=3)
    assert isinstance(goal_envs, MSRSGoalVectorEnv)
    obs, info = envs.reset(seed=0)
    assert envs.observation_space.contains(obs) and info == {}
    assert obs["positions"].shape == (8, 4, 3) and obs["action_mask"].shape == (8, 193)
    assert envs.single_action_space == gymnasium.spaces.Discrete(193)
    np.testing.assert_array_equal(envs.action_masks(), obs["action_mask"].astype(bool))
    obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
    assert envs.observation_space.contains(obs)
    assert reward.shape == (8,) and reward.dtype == np.float64
    assert terminated.dtype == truncated.dtype == np.bool_
    assert set(info) == {"is_success", "_is_success"} and info["_is_success"].all()
    np.testing.assert_array_equal(envs.action_masks(), obs["action_mask"].astype(bool))
    # Gymnasium's own vectorisers still build N single views
    sync = gymnasium.make_vec("msrs_torchrl/MSRS-v0", num_envs=2, vectorization_mode="sync", num_modules=4)
    sync.reset(seed=0)
    assert [mask.shape for mask in sync.call("action_masks")] == [(193,), (193,)]


def _vector_valid_actions(envs, rng):
    masks = envs.action_masks()
    return np.array([rng.choice(np.flatnonzero(m)) for m in masks])


def test_one_vector_env_is_the_single_env_autoresets_included():
    single, vector = make(max_steps=4), make_vec(1, max_steps=4)
    obs, _ = single.reset(seed=5)
    vobs, _ = vector.reset(seed=5)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(30):
        for key in obs:
            np.testing.assert_array_equal(vobs[key][0], obs[key])
        action = int(rng.choice(np.flatnonzero(obs["action_mask"])))
        obs, reward, terminated, truncated, _ = single.step(action)
        vobs, vreward, vterminated, vtruncated, _ = vector.step(np.array([action]))
        assert (vreward[0], vterminated[0], vtruncated[0]) == (reward, terminated, truncated)
        if terminated or truncated:
            ended += 1
            for key in obs:
                np.testing.assert_array_equal(vobs[key][0], obs[key])
            obs, _ = single.reset()
            vobs, vreward, vterminated, vtruncated, vinfo = vector.step(np.array([0]))  # ignored
            assert (vreward[0], vterminated[0], vtruncated[0], vinfo["_is_success"][0]) == (0.0, False, False, False)
    assert ended >= 3


def test_vector_env_is_the_batched_env_on_the_same_seed():
    B = 6
    envs = make_vec(B, max_steps=8)
    batched = MSRSEnv(4, batch_size=(B,), max_steps=8, invalid_action="noop", seed=0)
    batched.set_seed(3)
    td = batched.reset()
    obs, _ = envs.reset(seed=3)
    rng = np.random.default_rng(1)
    for _ in range(8):  # one episode: every environment ends at step 8 at the latest
        for key in ("positions", "desired_goal", "action_mask"):
            np.testing.assert_array_equal(obs[key], td[key].numpy())
        actions = _vector_valid_actions(envs, rng)
        td["action"] = torch.as_tensor(actions)
        td = batched.step(td)["next"]
        obs, reward, terminated, truncated, _ = envs.step(actions)
        np.testing.assert_array_equal(reward, td["reward"][:, 0].numpy())
        np.testing.assert_array_equal(terminated, td["terminated"][:, 0].numpy())
        np.testing.assert_array_equal(truncated, td["truncated"][:, 0].numpy())
        if (terminated | truncated).any():
            break


def test_vector_env_is_n_single_envs_on_given_goals():
    B = 5
    line = lattice.line_configuration(4).expand(B, 4, 3)
    goals = lattice.sample_goals("growth", 4, B, torch.Generator().manual_seed(0), avoid=line).numpy()
    singles = [make(max_steps=6) for _ in range(B)]
    obs = [env.reset(options={"desired_goal": goal})[0] for env, goal in zip(singles, goals)]
    envs = make_vec(B, max_steps=6)
    vobs, _ = envs.reset(options={"desired_goal": goals})
    live = np.ones(B, dtype=bool)
    rng = np.random.default_rng(2)
    while live.any():
        for i in np.flatnonzero(live):
            for key in vobs:
                np.testing.assert_array_equal(vobs[key][i], obs[i][key])
        actions = _vector_valid_actions(envs, rng)
        vobs, vreward, vterminated, vtruncated, _ = envs.step(actions)
        for i in np.flatnonzero(live):
            obs[i], reward, terminated, truncated, _ = singles[i].step(int(actions[i]))
            assert (vreward[i], vterminated[i], vtruncated[i]) == (reward, terminated, truncated)
            for key in vobs:
                np.testing.assert_array_equal(vobs[key][i], obs[i][key])
            live[i] = not (terminated or truncated)


def test_vector_next_step_autoreset():
    B = 4
    envs = make_vec(B, max_steps=3, episodes_per_goal=1)
    obs, _ = envs.reset(seed=0)
    noop = np.full(B, 192)
    for _ in range(2):
        obs, reward, terminated, truncated, _ = envs.step(noop)
    obs, reward, terminated, truncated, info = envs.step(noop)
    assert truncated.all() and not terminated.any() and (reward == -1.0).all()
    final = obs
    # the next step resets every environment and ignores the actions (forbidden ones included)
    obs, reward, terminated, truncated, info = envs.step(np.zeros(B, dtype=np.int64))
    assert (reward == 0.0).all() and not terminated.any() and not truncated.any()
    assert not info["_is_success"].any()
    np.testing.assert_array_equal(obs["positions"], np.broadcast_to(LINE4, (B, 4, 3)))
    assert not np.array_equal(obs["desired_goal"], final["desired_goal"])  # new goals were drawn
    obs, reward, *_ , info = envs.step(noop)
    assert (reward == -1.0).all() and info["_is_success"].all()


def test_vector_autoreset_of_some_environments_only():
    B = 3
    envs = make_vec(B, max_steps=5)
    action = int(np.flatnonzero(lattice.valid_action_mask(lattice.line_configuration(4)).numpy())[0])
    one_move = lattice.apply_actions(lattice.line_configuration(4), torch.tensor(action)).numpy()
    goals = np.stack([one_move, SQUARE4, SQUARE4])
    obs, _ = envs.reset(seed=0, options={"desired_goal": goals})
    obs, reward, terminated, truncated, info = envs.step(np.array([action, 192, 192]))
    np.testing.assert_array_equal(terminated, [True, False, False])
    np.testing.assert_array_equal(reward, [10.0, -1.0, -1.0])
    np.testing.assert_array_equal(info["is_success"], [True, False, False])
    obs, reward, terminated, truncated, info = envs.step(np.array([192, action, 192]))
    np.testing.assert_array_equal(reward[0], 0.0)
    np.testing.assert_array_equal(obs["positions"][0], LINE4)  # env 0 restarted
    np.testing.assert_array_equal(obs["positions"][1], one_move)  # env 1 moved
    np.testing.assert_array_equal(obs["desired_goal"][1:], goals[1:])  # the others kept their goals
    np.testing.assert_array_equal(info["_is_success"], [False, True, True])


def test_vector_disabled_autoreset_and_reset_mask():
    B = 3
    envs = make_vec(B, max_steps=1, autoreset_mode="Disabled")
    assert envs.metadata["autoreset_mode"] is AutoresetMode.DISABLED
    obs, _ = envs.reset(seed=0)
    obs, reward, terminated, truncated, _ = envs.step(np.full(B, 192))
    assert truncated.all()
    with pytest.raises(ValueError, match=r"environments \[0, 1, 2\] have ended"):
        envs.step(np.full(B, 192))
    goals = obs["desired_goal"].copy()
    mask = np.array([True, False, True])
    obs, _ = envs.reset(options={"reset_mask": mask, "desired_goal": SQUARE4})
    np.testing.assert_array_equal(obs["desired_goal"][mask], np.stack([SQUARE4, SQUARE4]))
    np.testing.assert_array_equal(obs["desired_goal"][1], goals[1])
    np.testing.assert_array_equal(obs["positions"][1], LINE4)  # env 1 kept its (finished) state
    with pytest.raises(ValueError, match=r"environments \[1\] have ended"):
        envs.step(np.full(B, 192))
    envs.reset(options={"reset_mask": ~mask})
    envs.step(np.full(B, 192))


def test_vector_seed_is_deterministic():
    def trace(seed):
        envs = make_vec(4, max_steps=3)
        obs, _ = envs.reset(seed=seed)
        out = [obs["desired_goal"].tolist()]
        for _ in range(8):
            obs, reward, *_ = envs.step(np.full(4, 192))
            out.append((obs["desired_goal"].tolist(), reward.tolist()))
        return out

    assert trace(7) == trace(7)
    assert trace(7) != trace(8)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"autoreset_mode": "SameStep"}, "autoreset_mode must be one of"),
        ({"autoreset_mode": "later"}, "autoreset_mode must be one of"),
        ({"num_envs": 0}, "num_envs must be an int >= 1"),
        ({"num_envs": True}, "num_envs must be an int >= 1"),
    ],
)
def test_vector_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MSRSVectorEnv(**{"num_envs": 2, **kwargs})


def test_vector_bad_actions_and_options():
    envs = make_vec(3)
    with pytest.raises(RuntimeError, match="reset"):
        envs.step(np.zeros(3, dtype=np.int64))
    envs.reset(seed=0)
    for actions, match in [
        (np.zeros(2, dtype=np.int64), r"shape \(3,\)"),
        (np.zeros(3), "integer array"),
        (np.array([0, 193, -1]), r"got \[193, -1\] at environments \[1, 2\]"),
    ]:
        with pytest.raises(ValueError, match=match):
            envs.step(actions)
    with pytest.raises(ValueError, match="reset_mask"):
        envs.reset(options={"reset_mask": np.array([1, 0, 1])})
    with pytest.raises(ValueError, match="reset_mask"):
        envs.reset(options={"reset_mask": np.zeros(3, dtype=bool)})
    with pytest.raises(ValueError, match="unknown reset options"):
        envs.reset(options={"goal": SQUARE4})
    with pytest.raises(ValueError, match="batch shape"):
        envs.reset(options={"desired_goal": np.stack([SQUARE4, SQUARE4])})
    with pytest.raises(ValueError, match="seed must be an int"):
        envs.reset(seed=[1, 2, 3])
    strict = make_vec(3, invalid_action="raise")
    strict.reset(seed=0)
    with pytest.raises(ValueError, match="forbidden by the action mask"):
        strict.step(np.zeros(3, dtype=np.int64))


def test_goal_vector_env_compute_reward_on_its_own_info():
    envs = gymnasium.make_vec("msrs_torchrl/MSRSGoal-v0", num_envs=5, num_modules=4, max_steps=3)
    obs, _ = envs.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(7):
        before = obs["achieved_goal"]
        obs, reward, terminated, truncated, info = envs.step(_vector_valid_actions(envs, rng))
        stepped = info["_previous_achieved_goal"]
        np.testing.assert_array_equal(info["previous_achieved_goal"][stepped], before[stepped])
        recomputed = envs.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        np.testing.assert_array_equal(recomputed[stepped], reward[stepped].astype(np.float32))
