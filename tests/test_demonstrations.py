"""Planner demonstrations (exact or policy search): the planner policy, their collection and
behaviour cloning."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from msrs_torchrl import lattice
from msrs_torchrl.config import ConfigError, compose_config, demo_batch_size, validate_config
from msrs_torchrl.envs import MSRSEnv
from msrs_torchrl.networks import make_actor
from msrs_torchrl.planning import shortest_path_length
from msrs_torchrl.training import make_demo_buffer, make_env
from msrs_torchrl.training.demonstrations import (
    PlannerPolicy,
    behaviour_cloning_loss,
    collect_demonstrations,
)


def demo_config(n=4, max_steps=16, rows=6, **demos):
    cfg = compose_config("config", [f"env.num_modules={n}"])
    cfg.env.max_steps = max_steps
    cfg.buffer.batch_size, cfg.buffer.slice_len = 64, 8
    cfg.demos.rows = rows
    for key, value in demos.items():
        cfg.demos[key] = value
    return cfg


def test_planner_play_reaches_every_goal_in_the_optimal_number_of_moves():
    env = make_env(demo_config(), 6, seed=3)
    data = collect_demonstrations(env, 16)
    assert data.batch_size == torch.Size([6, 16])
    done = data["next", "done"].squeeze(-1)
    assert done.sum() >= 6
    assert data["next", "terminated"].squeeze(-1)[done].all(), "a demonstrated episode failed"
    assert not data["next", "truncated"].any()
    # Every row starts a fresh episode, so each episode that ends inside its row is whole:
    # it must be exactly as long as the planner's optimum from its start.
    traj = data["collector", "traj_ids"]
    checked = 0
    for row in range(6):
        for tid in traj[row].unique():
            steps = (traj[row] == tid).nonzero().squeeze(-1)
            if not bool(done[row, steps[-1]]):
                continue  # cut off by the end of the row
            start, goal = data["positions"][row, steps[0]], data["desired_goal"][row, steps[0]]
            assert len(steps) == shortest_path_length(start, goal)
            checked += 1
    assert checked == int(done.sum())


def test_planner_policy_follows_its_plan_and_replans_when_the_state_leaves_it():
    n = 4
    start = lattice.line_configuration(n)[None]
    goal = lattice.random_growth_goals(n, 1, generator=torch.Generator().manual_seed(0), avoid=start)
    policy = PlannerPolicy(n)
    td = TensorDict({"positions": start.clone(), "desired_goal": goal}, batch_size=[1])
    first = policy(td.clone())["action"]
    assert policy.plans_made == 1
    moved = lattice.apply_actions(start, first)
    if not bool(lattice.matches_goal(moved, goal)):
        policy(TensorDict({"positions": moved, "desired_goal": goal}, batch_size=[1]))
        assert policy.plans_made == 1, "replanned although the state followed the plan"
    policy(td.clone())  # back at the start (a reset): the cached plan no longer applies
    assert policy.plans_made == 2


def test_planner_policy_plays_the_noop_at_the_goal():
    n = 3
    policy = PlannerPolicy(n)
    goal = lattice.line_configuration(n)[None]
    td = TensorDict({"positions": goal.clone(), "desired_goal": goal.clone()}, batch_size=[1])
    assert int(policy(td)["action"]) == lattice.noop_action(n)


def test_a_planner_that_finds_nothing_is_asked_once_per_episode():
    """A failed plan (say, a search that ran out of depth) gives no-ops until the episode
    ends, not one replanning per step."""
    calls = []

    def nothing(starts, goals):
        calls.append(len(starts))
        return [[] for _ in starts]

    env = make_env(demo_config(), 2, seed=0)
    data = collect_demonstrations(env, 16, planner=nothing)
    assert (data["action"] == lattice.noop_action(4)).all()
    assert calls == [2]  # both environments at once, once: each row is one 16-step episode


def test_behaviour_cloning_raises_the_likelihood_of_the_planner_actions():
    n = 4
    env = make_env(demo_config(n), 8, seed=1)
    data = collect_demonstrations(env, 16).reshape(-1)
    actor = make_actor(n, lattice.num_actions(n), env.action_spec, hidden_sizes=(64,))
    optim = torch.optim.Adam(actor.parameters(), lr=1e-2)
    before = float(behaviour_cloning_loss(actor, data).detach())
    for _ in range(30):
        optim.zero_grad()
        behaviour_cloning_loss(actor, data).backward()
        optim.step()
    after = float(behaviour_cloning_loss(actor, data).detach())
    assert after < 0.5 * before
    # Against a direct computation: masked log-softmax at the demonstrated actions.
    logits = actor.module[0](data.clone())["logits"].masked_fill(~data["action_mask"], -1e9)
    direct = -torch.log_softmax(logits, -1).gather(-1, data["action"][:, None]).mean()
    assert after == pytest.approx(float(direct), rel=1e-4)


def test_demo_buffer_holds_every_row_and_samples_whole_slices():
    cfg = demo_config(rows=5, batch_fraction=0.25)
    buffer, stats = make_demo_buffer(cfg, MSRSEnv(num_modules=4).reward_function(), seed=0)
    assert len(buffer) == 5 * 16 == stats["demo_frames"]
    assert stats["demo_success_rate"] == 1.0
    batch = buffer.sample()
    assert batch.shape == torch.Size([demo_batch_size(64, 8, 0.25)]) == torch.Size([16])
    assert make_demo_buffer(demo_config(rows=0), None, seed=0) == (None, {})


def test_demonstrations_are_kept_for_a_resume_and_replanned_when_anything_changes(tmp_path):
    cache = tmp_path / "checkpoints" / "demos.pt"
    reward = MSRSEnv(num_modules=4).reward_function()
    first, stats = make_demo_buffer(demo_config(rows=3), reward, seed=0, cache=cache)
    assert cache.is_file() and "demo_cached" not in stats
    again, cached = make_demo_buffer(demo_config(rows=3), reward, seed=0, cache=cache)
    assert cached["demo_cached"] and cached["demo_frames"] == stats["demo_frames"]
    assert (again.storage[:] == first.storage[:]).all()
    other, fresh = make_demo_buffer(demo_config(rows=2), reward, seed=0, cache=cache)  # another setting
    assert "demo_cached" not in fresh and len(other) == 2 * 16
    cache.write_bytes(b"not a checkpoint")  # damaged: planned again, not trusted
    _, replanned = make_demo_buffer(demo_config(rows=2), reward, seed=0, cache=cache)
    assert "demo_cached" not in replanned and not (tmp_path / "checkpoints" / "demos.pt.partial").exists()


@pytest.mark.parametrize(
    "demos, message",
    [
        ({"rows": -1}, "demos.rows"),
        ({"rows": 0, "bc_weight": 1.0}, "demos.bc_weight"),
        ({"rows": 4, "batch_fraction": 1.0}, "demos.batch_fraction"),
        ({"rows": 4, "batch_fraction": 0.01}, "demos.batch_fraction"),  # rounds to no slice
        ({"rows": 4, "bc_weight": -0.5}, "demos.bc_weight"),
        ({"rows": 4, "planner": "search"}, "demos.planner"),  # no network.init_from to search with
        ({"rows": 4, "planner": "greedy"}, "demos.planner"),
        ({"rows": 4, "planner": "search", "beam_width": 0}, "demos.beam_width"),
    ],
)
def test_bad_demo_settings_fail_with_the_key_named(demos, message):
    cfg = demo_config()
    for key, value in demos.items():
        cfg.demos[key] = value
    with pytest.raises(ConfigError, match=message):
        validate_config(cfg)


def test_search_demonstrations_play_valid_searched_plans_to_their_goals():
    """demos.planner=search: beam search with the init_from policy. Every demonstrated move is
    legal, and every whole episode ends at its goal in exactly as many moves as a fresh
    search's plan, never fewer than the lower bound on the optimum."""
    from msrs_torchrl.checkpoint import load_policy
    from msrs_torchrl.planning import moves_lower_bound, policy_search
    from msrs_torchrl.pretrained import pretrained_path

    n, steps, rows = 6, 25, 3
    cfg = demo_config(n=n, max_steps=steps, rows=rows, planner="search", beam_width=16)
    cfg.network.kind = "factorised"
    cfg.network.init_from = str(pretrained_path("factorised6_general.pt"))
    validate_config(cfg)
    buffer, stats = make_demo_buffer(cfg, MSRSEnv(num_modules=n).reward_function(), seed=1)
    assert stats["demo_frames"] == rows * steps and stats["demo_episodes"] >= rows
    assert stats["demo_success_rate"] == 1.0
    data = buffer.storage[:].reshape(rows, steps)  # as stored (no relabelling), row after row
    legal = lattice.valid_action_mask(data["positions"]).gather(-1, data["action"][..., None]).squeeze(-1)
    assert legal.all(), "a demonstrated move is illegal"
    assert (lattice.apply_actions(data["positions"], data["action"]) == data["next", "positions"]).all()
    guide = load_policy(cfg.network.init_from, num_modules=n)
    done, traj = data["next", "done"].squeeze(-1), data["collector", "traj_ids"]
    checked = 0
    for row in range(rows):
        for tid in traj[row].unique():
            at = (traj[row] == tid).nonzero().squeeze(-1)
            if not bool(done[row, at[-1]]):
                continue  # cut off by the end of the row
            start, goal = data["positions"][row, at[0]], data["desired_goal"][row, at[0]]
            assert len(at) >= int(moves_lower_bound(start, goal))
            assert len(at) == len(policy_search(guide, start, goal, beam_width=16, max_depth=steps))
            checked += 1
    assert checked == int(done.sum()) >= rows


def test_demo_batch_size_is_whole_slices():
    assert demo_batch_size(256, 16, 0.25) == 64
    assert demo_batch_size(256, 16, 0.3) == 80
    assert demo_batch_size(64, 8, 0.05) == 0


def test_demonstrations_show_a_progress_bar_over_their_steps(capsys):
    env = make_env(compose_config("config", ["modules=3", "env.max_steps=6"]), 2, seed=0)
    data = collect_demonstrations(env, 6, progress=True)
    assert data.shape == torch.Size([2, 6])
    err = capsys.readouterr().err
    assert "planning demonstrations" in err and "6/6" in err and "plans=" in err
