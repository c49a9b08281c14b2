"""MSRSEnv: specs, reward, done flags, resets, seeding, masks, collectors and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from reference import scipy_distance
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import Categorical
from torchrl.envs import TransformedEnv
from torchrl.envs.transforms import ActionMask
from torchrl.envs.utils import check_env_specs, step_mdp

from msrs_torchrl import MSRSEnv, lattice

LINE4 = lattice.line_configuration(4)
SQUARE4 = torch.tensor([[0, 0, 0], [1, 0, 0], [0, 0, 1], [1, 0, 1]])  # never one move from the line




def valid_moves(positions: torch.Tensor) -> list[int]:
    """Valid non-no-op actions of one configuration (n, 3)."""
    mask = lattice.valid_action_mask(positions)
    return mask[:-1].nonzero().flatten().tolist()


def given(env: MSRSEnv, positions=None, desired_goal=None) -> TensorDict:
    td = TensorDict({}, batch_size=env.batch_size)
    B, n = env.batch_size[0], env.num_modules
    if positions is not None:
        td["positions"] = torch.as_tensor(positions).expand(B, n, 3).clone()
    if desired_goal is not None:
        td["desired_goal"] = torch.as_tensor(desired_goal).expand(B, n, 3).clone()
    return td


def step(env, td, actions):
    td = td.clone()
    td["action"] = torch.as_tensor(actions, dtype=torch.int64).reshape(env.batch_size)
    return env.step(td)


def noop_policy(env):
    def policy(td):
        return td.set("action", torch.full(env.batch_size, lattice.noop_action(env.num_modules)))

    return policy


# --------------------------------------------------------------------------- specs


@pytest.mark.parametrize("B", [1, 7, 1024])
def test_check_env_specs(B):
    check_env_specs(TransformedEnv(MSRSEnv(4, batch_size=(B,), seed=0), ActionMask()), seed=0)
    check_env_specs(MSRSEnv(4, batch_size=(B,), invalid_action="noop", seed=0), seed=0)


@pytest.mark.parametrize("n", [2, 4, 6])
def test_keys_shapes_dtypes(n):
    B = 5
    env = MSRSEnv(n, batch_size=(B,), seed=1)
    A = 48 * n + 1
    assert isinstance(env.action_spec, Categorical) and env.action_spec.n == A
    assert env.action_spec.shape == (B,)
    td = env.reset()
    for key in ("positions", "achieved_goal", "desired_goal"):
        assert td[key].shape == (B, n, 3) and td[key].dtype == torch.int64, key
    assert torch.equal(td["achieved_goal"], td["positions"])
    assert td["action_mask"].shape == (B, A) and td["action_mask"].dtype == torch.bool
    assert torch.equal(td["action_mask"], lattice.valid_action_mask(td["positions"]))
    assert torch.equal(td["positions"], lattice.line_configuration(n).expand(B, n, 3))
    for key in ("done", "terminated", "truncated"):
        assert td[key].shape == (B, 1) and td[key].dtype == torch.bool and not td[key].any()
    out = step(env, td, [valid_moves(p)[0] for p in td["positions"]])["next"]
    assert out["reward"].shape == (B, 1) and out["reward"].dtype == torch.float32
    for key in ("done", "terminated", "truncated"):
        assert out[key].shape == (B, 1) and out[key].dtype == torch.bool
    for key in ("positions", "achieved_goal", "desired_goal"):
        assert out[key].shape == (B, n, 3) and out[key].dtype == torch.int64
    assert torch.equal(out["achieved_goal"], out["positions"])
    assert torch.equal(out["desired_goal"], td["desired_goal"])
    assert torch.equal(out["action_mask"], lattice.valid_action_mask(out["positions"]))
    assert env.observation_spec.is_in(out.select(*env.observation_spec.keys()))


# --------------------------------------------------------------------------- reward and done


def test_reward_matches_spec_on_hand_made_transitions():
    goal = torch.tensor([[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 1, 0]])
    env = MSRSEnv(4, batch_size=(3,), max_steps=50, seed=0)
    td = env.reset(given(env, LINE4, goal))
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(12):
        s = td["positions"]
        actions = []
        for b in range(3):
            moves = [a for a in valid_moves(s[b]) if not lattice.matches_goal(lattice.apply_actions(s[b], torch.tensor(a)), goal)]
            actions.append(int(rng.choice(moves)))
        out = step(env, td, actions)
        nxt = out["next"]
        for b in range(3):
            want = (scipy_distance(s[b], goal) - scipy_distance(nxt["positions"][b], goal)) / 40
            assert math.isclose(nxt["reward"][b, 0].item(), want, abs_tol=1e-6), (b, actions[b])
            assert torch.equal(nxt["positions"][b], lattice.apply_actions(s[b], torch.tensor(actions[b])))
            checked += 1
        assert not nxt["done"].any()
        td = step_mdp(out)
    assert checked == 36
    # the no-op before success: exactly -1, configuration unchanged
    out = step(env, td, [lattice.noop_action(4)] * 3)["next"]
    assert torch.equal(out["reward"], torch.full((3, 1), -1.0))
    assert torch.equal(out["positions"], td["positions"])


def test_success_terminates_with_reward_10():
    a = valid_moves(LINE4)[3]
    goal = lattice.apply_actions(LINE4, torch.tensor(a))
    # The goal as a cell set, relabelled: labels do not matter for matching.
    goal = goal[[0, 3, 1, 2]]
    env = MSRSEnv(4, batch_size=(2,), seed=0)
    td = env.reset(given(env, LINE4, goal))
    noop = lattice.noop_action(4)
    out = step(env, td, [a, noop])["next"]
    assert out["reward"][0, 0].item() == 10.0 and out["reward"][1, 0].item() == -1.0
    assert out["terminated"].flatten().tolist() == [True, False]
    assert out["done"].flatten().tolist() == [True, False]
    assert not out["truncated"].any()
    assert lattice.matches_goal(out["positions"][0], goal)


def test_truncated_at_max_steps_and_success_on_last_step_terminates():
    a = valid_moves(LINE4)[0]
    one_away = lattice.apply_actions(LINE4, torch.tensor(a))
    env = MSRSEnv(4, batch_size=(2,), max_steps=3, seed=0)
    goals = torch.stack([SQUARE4, one_away])
    td = env.reset(TensorDict({"positions": LINE4.expand(2, 4, 3).clone(), "desired_goal": goals}, [2]))
    noop = lattice.noop_action(4)
    for t in range(3):
        out = step(env, td, [noop, a if t == 2 else noop])
        nxt = out["next"]
        if t < 2:
            assert not nxt["done"].any() and not nxt["truncated"].any()
        td = step_mdp(out)
    assert nxt["truncated"].flatten().tolist() == [True, False]
    assert nxt["terminated"].flatten().tolist() == [False, True]
    assert nxt["done"].flatten().tolist() == [True, True]
    assert nxt["reward"].flatten().tolist() == [-1.0, 10.0]


# --------------------------------------------------------------------------- resets


def test_partial_reset_via_reset_key():
    env = MSRSEnv(4, batch_size=(4,), max_steps=2, seed=3)
    td = env.reset(given(env, LINE4, SQUARE4))
    out = step_mdp(step(env, td, [valid_moves(LINE4)[b] for b in range(4)]))
    moved = out["positions"].clone()
    assert not lattice.matches_goal(moved, LINE4.expand(4, 4, 3)).any()
    reset = torch.tensor([False, True, False, True])
    new = env.reset(TensorDict({"_reset": reset[:, None]}, batch_size=[4]))
    # TorchRL returns the new values where _reset is True (and pads the rest of a
    # tensordict that held only "_reset"); the environment keeps the others' state.
    assert torch.equal(new["positions"][reset], LINE4.expand(2, 4, 3))
    assert not lattice.matches_goal(new["desired_goal"][reset], SQUARE4.expand(2, 4, 3)).any()
    assert torch.equal(new["action_mask"][reset], lattice.valid_action_mask(LINE4).expand(2, -1))
    # A no-op shows the state: kept envs still at their moved positions, goals unchanged,
    # and on their second (last) step; the reset ones on their first.
    nxt = step(env, new, [lattice.noop_action(4)] * 4)["next"]
    assert torch.equal(nxt["positions"][~reset], moved[~reset])
    assert torch.equal(nxt["desired_goal"][~reset], SQUARE4.expand(2, 4, 3))
    assert torch.equal(nxt["positions"][reset], LINE4.expand(2, 4, 3))
    assert torch.equal(nxt["desired_goal"][reset], new["desired_goal"][reset])
    assert nxt["truncated"].flatten().tolist() == [True, False, True, False]


def test_step_and_maybe_reset_resets_only_done_envs():
    a0 = valid_moves(LINE4)[5]
    goals = torch.stack([lattice.apply_actions(LINE4, torch.tensor(a0)), SQUARE4, SQUARE4, SQUARE4])
    env = MSRSEnv(4, batch_size=(4,), seed=7)
    td = env.reset(TensorDict({"positions": LINE4.expand(4, 4, 3).clone(), "desired_goal": goals}, [4]))
    actions = [a0] + [valid_moves(LINE4)[b] for b in (1, 2, 3)]
    td["action"] = torch.tensor(actions)
    out, root = env.step_and_maybe_reset(td)
    assert out["next", "terminated"].flatten().tolist() == [True, False, False, False]
    assert torch.equal(root["positions"][0], LINE4)
    assert not lattice.matches_goal(root["desired_goal"][0], goals[0])
    assert torch.equal(root["positions"][1:], out["next", "positions"][1:])
    assert torch.equal(root["desired_goal"][1:], goals[1:])
    assert not root["done"].any()


def test_episodes_per_goal_keeps_the_goal_for_k_episodes():
    env = MSRSEnv(6, batch_size=(3,), max_steps=2, episodes_per_goal=3, seed=1)
    rollout = env.rollout(12, noop_policy(env), break_when_any_done=False)
    goals = rollout["desired_goal"]  # (3, 12, n, 3); episode e covers steps 2e, 2e + 1
    for t in range(12):
        assert torch.equal(goals[:, t], goals[:, 0 if t < 6 else 6]), t
    assert not lattice.matches_goal(goals[:, 0], goals[:, 6]).any()
    assert rollout["next", "truncated"][:, 1::2].all() and not rollout["next", "truncated"][:, ::2].any()
    # the same through explicit full resets
    env = MSRSEnv(6, batch_size=(3,), episodes_per_goal=2, seed=2)
    g = [env.reset()["desired_goal"] for _ in range(4)]
    assert torch.equal(g[0], g[1]) and torch.equal(g[2], g[3])
    assert not lattice.matches_goal(g[0], g[2]).any()


def test_reset_with_given_positions_only_draws_a_goal():
    start = torch.tensor([[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1]])
    env = MSRSEnv(4, batch_size=(16,), seed=0)
    td = env.reset(given(env, positions=start))
    assert torch.equal(td["positions"], start.expand(16, 4, 3))
    assert not lattice.matches_goal(td["desired_goal"], td["positions"]).any()
    assert lattice.is_connected(td["desired_goal"]).all()
    td = env.reset(given(env, desired_goal=SQUARE4))
    assert torch.equal(td["positions"], LINE4.expand(16, 4, 3))
    assert torch.equal(td["desired_goal"], SQUARE4.expand(16, 4, 3))


# --------------------------------------------------------------------------- seeding


def _seeded_rollout(seed):
    env = TransformedEnv(MSRSEnv(6, batch_size=(4,), max_steps=5, seed=seed), ActionMask())
    torch.manual_seed(123)
    return env.rollout(12, break_when_any_done=False)


def test_seeding_reproduces_goals_and_rollouts():
    a, b, c = _seeded_rollout(0), _seeded_rollout(0), _seeded_rollout(1)
    for key in ("positions", "desired_goal", "action", ("next", "reward"), ("next", "done"), ("next", "positions")):
        assert torch.equal(a[key], b[key]), key
    assert not torch.equal(a["desired_goal"], c["desired_goal"])
    assert not torch.equal(
        MSRSEnv(6, batch_size=(8,), seed=0).reset()["desired_goal"],
        MSRSEnv(6, batch_size=(8,), seed=1).reset()["desired_goal"],
    )
    # set_seed on a used environment replays a fresh one with that seed
    env = MSRSEnv(6, batch_size=(8,), seed=5)
    first = env.reset()["desired_goal"]
    env.reset()
    env.set_seed(5)
    assert torch.equal(env.reset()["desired_goal"], first)
    random_start = MSRSEnv(5, batch_size=(8,), start="random", seed=9).reset()
    again = MSRSEnv(5, batch_size=(8,), start="random", seed=9).reset()
    assert torch.equal(random_start["positions"], again["positions"])


def test_rng_state_round_trip_continues_the_draws():
    env = MSRSEnv(5, batch_size=(8,), start="random", episodes_per_goal=1, seed=3)
    env.reset()
    state = env.get_rng_state()
    expected = env.reset()
    other = MSRSEnv(5, batch_size=(8,), start="random", episodes_per_goal=1, seed=99)
    other.set_rng_state(state)
    got = other.reset()
    assert torch.equal(got["positions"], expected["positions"])
    assert torch.equal(got["desired_goal"], expected["desired_goal"])


# --------------------------------------------------------------------------- invalid actions


def test_forbidden_action_raises_naming_envs_and_actions():
    env = MSRSEnv(4, batch_size=(3,), seed=0)
    td = env.reset()
    # Module 0 is in the middle of the line (a cut module): all its moves are forbidden.
    noop = lattice.noop_action(4)
    with pytest.raises(ValueError, match=r"environments \[1\].*actions \[5\]"):
        step(env, td, [noop, 5, noop])
    with pytest.raises(ValueError, match=r"environments \[0, 2\].*actions \[0, 7\]"):
        step(env, td, [0, noop, 7])
    with pytest.raises(ValueError, match=r"out of range.*\[1\].*\[193\]"):
        step(env, td, [noop, 193, noop])
    with pytest.raises(ValueError, match="out of range"):
        step(env, td, [-1, noop, noop])
    # nothing changed: the state survived the errors
    out = step(env, td, [noop] * 3)["next"]
    assert torch.equal(out["positions"], LINE4.expand(3, 4, 3))


def test_invalid_action_noop_mode():
    env = MSRSEnv(4, batch_size=(2,), invalid_action="noop", seed=0)
    td = env.reset(given(env, LINE4, SQUARE4))
    a = valid_moves(LINE4)[0]
    assert not lattice.valid_action_mask(LINE4)[0]
    out = step(env, td, [0, a])["next"]
    assert torch.equal(out["positions"][0], LINE4)
    assert out["reward"][0, 0].item() == -1.0
    assert torch.equal(out["positions"][1], lattice.apply_actions(LINE4, torch.tensor(a)))
    assert out["reward"][1, 0].item() != -1.0
    assert not out["done"].any()


def test_action_mask_transform_only_takes_valid_actions():
    base = MSRSEnv(4, batch_size=(64,), max_steps=1000, seed=0)
    with pytest.raises(ValueError, match="forbidden by the action mask"):
        base.rand_step(base.reset())  # the raw spec ignores the mask
    env = TransformedEnv(MSRSEnv(4, batch_size=(64,), max_steps=1000, seed=0), ActionMask())
    td = env.reset()
    for _ in range(10):
        td = env.rand_step(td)
        assert td["action_mask"].gather(-1, td["action"][:, None]).all()
        td = step_mdp(td)
    masks = td["action_mask"]
    assert (masks != masks[:1]).any()  # per-env masks really differ
    env = TransformedEnv(MSRSEnv(3, batch_size=(16,), max_steps=6, seed=1), ActionMask())
    rollout = env.rollout(40, break_when_any_done=False)
    assert rollout["action_mask"].gather(-1, rollout["action"][..., None]).all()
    assert rollout["next", "done"].any()


def _check_collected(batch, n):
    assert batch["action_mask"].gather(-1, batch["action"][..., None]).all()
    assert torch.equal(batch["next", "positions"], lattice.apply_actions(batch["positions"], batch["action"]))
    # after a done step, the next row of that environment starts again from the line
    done = batch["next", "done"][:, :-1, 0]
    following = batch["positions"][:, 1:][done]
    assert done.any()
    assert torch.equal(following, lattice.line_configuration(n).expand_as(following))


def test_collector_random_frames_take_only_valid_actions():
    env = TransformedEnv(MSRSEnv(4, batch_size=(8,), max_steps=4, seed=0), ActionMask())
    collector = Collector(env, policy=None, frames_per_batch=64, total_frames=192, init_random_frames=192)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 3
    for batch in batches:
        assert batch.shape == (8, 8)
        _check_collected(batch, 4)

    # Past init_random_frames a policy is needed; one that samples from the mask works.
    def masked_random(td):
        return td.set("action", torch.multinomial(td["action_mask"].float(), 1).squeeze(-1))

    env = TransformedEnv(MSRSEnv(4, batch_size=(8,), max_steps=4, seed=0), ActionMask())
    collector = Collector(env, masked_random, frames_per_batch=64, total_frames=128)
    for batch in collector:
        _check_collected(batch, 4)
    collector.shutdown()


# --------------------------------------------------------------------------- HER contract


def test_compute_reward_reproduces_env_rewards():
    base = MSRSEnv(3, batch_size=(32,), max_steps=6, seed=4)
    env = TransformedEnv(base, ActionMask())
    torch.manual_seed(0)
    rollout = env.rollout(40, break_when_any_done=False)
    reward, terminated = base.compute_reward(rollout)
    assert reward.dtype == torch.float32 and terminated.dtype == torch.bool
    assert torch.equal(reward, rollout["next", "reward"])
    assert torch.equal(terminated, rollout["next", "terminated"])
    # the rollout covers every case: success, no-op, ordinary moves, truncation
    noop = rollout["action"] == lattice.noop_action(3)
    assert rollout["next", "terminated"].any() and noop.any() and (~noop).any()
    assert rollout["next", "truncated"].any()
    # relabelled with the achieved goal, every move is a success
    relabelled = rollout.clone()
    relabelled["desired_goal"] = rollout["next", "achieved_goal"]
    reward, terminated = base.compute_reward(relabelled)
    assert terminated.all() and (reward == 10.0).all()
    # on a flat batch too (replay-buffer layout)
    flat = rollout.reshape(-1)
    assert torch.equal(base.compute_reward(flat)[0], flat["next", "reward"])


# --------------------------------------------------------------------------- goals and starts


def test_uniform_goal_sampler_covers_every_shape():
    env = MSRSEnv(3, batch_size=(2000,), goal_sampler="uniform", seed=0)
    goals = env.reset()["desired_goal"]
    shapes = lattice.all_shapes(3)
    start = lattice.line_configuration(3)
    hits = lattice.matches_goal(goals[:, None], shapes[None]).sum(0)  # (num shapes,)
    assert (lattice.matches_goal(goals[:, None], shapes[None]).sum(-1) == 1).all()
    start_shape = lattice.matches_goal(shapes, start.expand_as(shapes))
    assert hits[start_shape].sum() == 0
    assert (hits[~start_shape] > 0).all()


@pytest.mark.parametrize("sampler", ["growth", "uniform"])
@pytest.mark.parametrize("start", ["line", "random", "given"])
def test_starts_and_goal_samplers(sampler, start):
    n, B = 5, 32
    chosen = torch.tensor([[0, 0, 0], [0, 0, 1], [0, 1, 1], [1, 1, 1], [-1, 0, 0]])
    kwargs = {"start_positions": chosen} if start == "given" else {}
    env = MSRSEnv(n, batch_size=(B,), goal_sampler=sampler, start=start, seed=0, **kwargs)
    td = env.reset()
    pos, goals = td["positions"], td["desired_goal"]
    assert lattice.is_connected(pos).all() and lattice.is_connected(goals).all()
    assert (pos[:, 0] == 0).all()
    assert ((goals == 0).all(-1).any(-1)).all()
    assert not lattice.matches_goal(pos, goals).any()
    if start == "line":
        assert torch.equal(pos, lattice.line_configuration(n).expand(B, n, 3))
    elif start == "given":
        assert torch.equal(pos, chosen.expand(B, n, 3))
    else:
        assert len({tuple(p.flatten().tolist()) for p in pos}) > 1
    # a rollout runs
    TransformedEnv(env, ActionMask()).rollout(5, break_when_any_done=False)


# --------------------------------------------------------------------------- bad input

BAD_CONFIGS = [
    ([[0, 0, 0], [0, 1, 0], [0, 3, 0], [0, 4, 0]], "not face-connected"),
    ([[0, 0, 0], [0, 1, 0], [0, 1, 0], [0, 2, 0]], "two modules in one cell"),
    ([[0, 0, 0], [0, 1, 0], [0, 2, 0]], r"shape \(\*batch, 4, 3\)"),
    ([[0, 0, 0], [0, 1, 0], [0, 2, 0], [0, 3, 0], [0, 4, 0]], r"shape \(\*batch, 4, 3\)"),
    ([[0, 0], [0, 1], [0, 2], [0, 3]], r"shape \(\*batch, 4, 3\)"),
    ([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 2.0, 0.0], [0.5, 3.0, 0.0]], "non-integer"),
    ([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, float("nan"), 0.0], [0.0, 3.0, 0.0]], "NaN"),
    ([[1, 0, 0], [1, 1, 0], [1, 2, 0], [1, 3, 0]], "module 0 must be at the origin"),
]


@pytest.mark.parametrize("config, message", BAD_CONFIGS)
def test_bad_positions_in_reset(config, message):
    env = MSRSEnv(4, batch_size=(2,), seed=0)
    value = torch.tensor(config)
    td = TensorDict({"positions": value.expand(2, *value.shape).clone()}, batch_size=[2])
    with pytest.raises(ValueError, match=f"positions.*{message}"):
        env.reset(td)


@pytest.mark.parametrize("config, message", BAD_CONFIGS)
def test_bad_start_positions(config, message):
    with pytest.raises(ValueError, match=f"start_positions.*{message}"):
        MSRSEnv(4, start="given", start_positions=config)
    with pytest.raises(ValueError, match=message):
        MSRSEnv(4, start="given", start_positions=np.asarray(config))


def test_bad_goals_in_reset():
    env = MSRSEnv(4, batch_size=(2,), seed=0)
    no_origin = torch.tensor([[1, 0, 0], [2, 0, 0], [3, 0, 0], [4, 0, 0]])
    with pytest.raises(ValueError, match="desired_goal must contain the origin"):
        env.reset(given(env, desired_goal=no_origin))
    # the origin need not be the first cell of a goal
    td = env.reset(given(env, desired_goal=SQUARE4[[1, 0, 2, 3]]))
    assert torch.equal(td["desired_goal"][0], SQUARE4[[1, 0, 2, 3]])
    for config, message in BAD_CONFIGS[:-1]:
        value = torch.tensor(config)
        with pytest.raises(ValueError, match=f"desired_goal.*{message}"):
            env.reset(TensorDict({"desired_goal": value.expand(2, *value.shape).clone()}, [2]))
    # a goal equal to the start, passed explicitly (relabelled or not)
    with pytest.raises(ValueError, match="desired_goal already matches the start"):
        env.reset(given(env, LINE4, LINE4[[0, 2, 3, 1]]))
    with pytest.raises(ValueError, match="desired_goal already matches the start"):
        env.reset(given(env, desired_goal=LINE4))  # start="line"
    with pytest.raises(TypeError, match="positions"):
        env.reset(TensorDict({"positions": torch.ones(2, 4, 3, dtype=torch.bool)}, [2]))


def test_mismatched_batch():
    env = MSRSEnv(4, batch_size=(4,), seed=0)
    three = TensorDict({"positions": LINE4.expand(3, 4, 3).clone()}, batch_size=[3])
    with pytest.raises(ValueError, match=r"batch.*\(4,\).*\(3,\)"):
        env.reset(three)
    unbatched = TensorDict({"positions": LINE4.expand(3, 4, 3).clone()}, batch_size=[])
    with pytest.raises(ValueError, match="batch"):
        env.reset(unbatched)
    # positions whose own batch dims do not match an env batch that does
    env2 = MSRSEnv(4, batch_size=(2, 2), seed=0)
    td = TensorDict({"positions": LINE4.expand(2, 2, 1, 4, 3).clone()}, batch_size=[2, 2])
    with pytest.raises(ValueError, match="positions"):
        env2.reset(td)


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        ({"num_modules": 1}, ValueError, "num_modules"),
        ({"num_modules": 0}, ValueError, "num_modules"),
        ({"num_modules": 2.5}, TypeError, "num_modules"),
        ({"max_steps": 0}, ValueError, "max_steps"),
        ({"max_steps": -3}, ValueError, "max_steps"),
        ({"episodes_per_goal": 0}, ValueError, "episodes_per_goal"),
        ({"goal_sampler": "random"}, ValueError, "goal_sampler"),
        ({"start": "circle"}, ValueError, "start must be one of"),
        ({"start": "given"}, ValueError, "start_positions"),
        ({"start_positions": LINE4}, ValueError, "start_positions"),
        ({"invalid_action": "ignore"}, ValueError, "invalid_action"),
        ({"distance_scale": 0.0}, ValueError, "distance_scale"),
        ({"batch_size": (0,)}, ValueError, "batch_size"),
    ],
)
def test_bad_constructor_arguments(kwargs, error, message):
    with pytest.raises(error, match=message):
        MSRSEnv(**kwargs)


def test_start_positions_wrong_shape_and_batch():
    with pytest.raises(ValueError, match="start_positions"):
        MSRSEnv(4, start="given", start_positions=LINE4.expand(2, 4, 3))
    with pytest.raises(TypeError, match="start_positions"):
        MSRSEnv(4, start="given", start_positions="line")


def test_mixed_starts_and_goals_draw_from_both_distributions():
    env = MSRSEnv(5, batch_size=(400,), start="mixed", goal_sampler="mixed", episodes_per_goal=1, seed=0)
    td = env.reset()
    line = lattice.line_configuration(5)
    from_line = (td["positions"] == line).flatten(1).all(-1).float().mean()
    assert 0.4 < float(from_line) < 0.6
    again = MSRSEnv(5, batch_size=(400,), start="mixed", goal_sampler="mixed", episodes_per_goal=1, seed=0).reset()
    assert torch.equal(again["desired_goal"], td["desired_goal"]) and torch.equal(again["positions"], td["positions"])
    assert not lattice.matches_goal(td["positions"], td["desired_goal"]).any()
    from torchrl.envs import ActionMask, TransformedEnv

    rollout = TransformedEnv(env, ActionMask()).rollout(5, break_when_any_done=False)
    assert rollout.shape == torch.Size([400, 5])
