"""Planning with a policy: beam search, loop-free greedy rollouts, and the ``plan`` entry point."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from torch import nn

from msrs_torchrl import lattice
from msrs_torchrl.envs import MSRSEnv
from msrs_torchrl.evaluation import replay_states, run_episodes
from msrs_torchrl.networks import make_actor
from msrs_torchrl.planning import (
    PathNotFoundError,
    configuration_hash,
    drawn_ranking,
    loop_free_actions,
    plan,
    policy_rollout,
    policy_search,
    policy_search_batch,
    shortest_path,
)

torch.set_num_threads(1)


class Uniform(nn.Module):
    """Equal logits for every action: every valid move is equally likely."""

    def __init__(self, num_actions: int):
        super().__init__()
        self.num_actions = num_actions

    def forward(self, positions, desired_goal):
        return torch.zeros(*positions.shape[:-2], self.num_actions)


class Stubborn(nn.Module):
    """Prefers module 1's move 0 and then the lowest action numbers: a policy that loops."""

    def __init__(self, num_actions: int):
        super().__init__()
        self.num_actions = num_actions

    def forward(self, positions, desired_goal):
        return -torch.arange(self.num_actions, dtype=torch.float32).expand(*positions.shape[:-2], -1)


def policy_of(module_class, n: int):
    return make_actor(n, lattice.num_actions(n), module=module_class(lattice.num_actions(n)))


def pairs(n: int, count: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    starts = lattice.random_configurations(n, count, generator=g)
    return starts, lattice.uniform_shape_goals(n, count, generator=g, avoid=starts)


def play_in_env(start, goal, actions) -> bool:
    """Step ``MSRSEnv`` (which raises on a forbidden action) through ``actions``; reached?"""
    env = MSRSEnv(num_modules=start.shape[0], batch_size=(1,), max_steps=max(len(actions), 1), invalid_action="raise")
    from tensordict import TensorDict

    td = env.reset(TensorDict({"positions": start[None], "desired_goal": goal[None]}, batch_size=[1]))
    for action in actions:
        td["action"] = torch.tensor([action])
        td = env.step(td)["next"]
    return bool(td["terminated"].all()) if actions else bool(lattice.matches_goal(start, goal))


def test_search_plans_are_valid_move_by_move_and_reach_the_goal():
    policy = policy_of(Uniform, 5)
    starts, goals = pairs(5, 12)
    for start, goal in zip(starts, goals):
        found = policy_search(policy, start, goal, beam_width=4096, max_depth=40)
        assert play_in_env(start, goal, found)


def _one_at_a_time(policy, starts, goals, **options):
    plans = []
    for start, goal in zip(starts, goals, strict=True):
        try:
            plans.append(policy_search(policy, start, goal, **options))
        except PathNotFoundError:
            plans.append(None)
    return plans


def test_batched_search_gives_the_one_pair_plans():
    """Same log-probabilities, same plans, ties included: exactly so for policies whose
    outputs do not depend on the batch (a uniform and a stubborn one), including pairs that
    find nothing (None) and a pair already at its goal ([])."""
    starts, goals = pairs(5, 10, seed=11)
    goals[3] = starts[3]  # already there
    for module in (Uniform, Stubborn):
        policy = policy_of(module, 5)
        for width, depth in ((4, 3), (8, 12)):
            batched = policy_search_batch(policy, starts, goals, beam_width=width, max_depth=depth, chunk=4)
            assert batched == _one_at_a_time(policy, starts, goals, beam_width=width, max_depth=depth)
            assert batched[3] == []
    assert None in policy_search_batch(policy_of(Stubborn, 5), starts, goals, beam_width=1, max_depth=2)


def test_batched_search_breaks_ties_as_the_one_pair_search_with_many_pairs_in_a_chunk():
    """A uniform policy ties every move; with 12 pairs in a chunk the ties of pair k were once
    ordered by its state hash plus k times a constant, wrapping around int64, and 17 of these
    96 plans differed from the one-pair search's."""
    policy = policy_of(Uniform, 5)
    for seed in range(12, 20):
        starts, goals = pairs(5, 12, seed=seed)
        batched = policy_search_batch(policy, starts, goals, beam_width=8, max_depth=12, chunk=12)
        assert batched == _one_at_a_time(policy, starts, goals, beam_width=8, max_depth=12)


def test_batched_search_with_a_trained_policy_plans_validly_and_as_one_pair_does():
    from msrs_torchrl.checkpoint import load_policy
    from msrs_torchrl.pretrained import pretrained_path

    policy = load_policy(pretrained_path("factorised6_general.pt"), num_modules=6)
    starts, goals = pairs(6, 12, seed=2)
    batched = policy_search_batch(policy, starts, goals, beam_width=16, max_depth=25)
    single = _one_at_a_time(policy, starts, goals, beam_width=16, max_depth=25)
    for start, goal, found in zip(starts, goals, batched, strict=True):
        assert found is not None and play_in_env(start, goal, found)
    # Batched network outputs may differ from one-pair outputs in the last bits.
    assert sum(a == b for a, b in zip(batched, single, strict=True)) >= 10


def test_batched_search_bad_input_is_one_clear_error():
    policy = policy_of(Uniform, 4)
    starts, goals = pairs(4, 3)
    with pytest.raises(ValueError, match="starts and goals must both be"):
        policy_search_batch(policy, starts, goals[:2])
    with pytest.raises(ValueError, match="chunk must be an int >= 1"):
        policy_search_batch(policy, starts, goals, chunk=0)
    with pytest.raises(ValueError, match="disconnected|connected"):
        bad = goals.clone()
        bad[0, 1] = torch.tensor([5, 5, 5])
        policy_search_batch(policy, starts, bad)


def test_uniform_policy_and_a_wide_beam_give_the_exact_optimum():
    policy = policy_of(Uniform, 4)
    starts, goals = pairs(4, 15, seed=3)
    for start, goal in zip(starts, goals):
        assert len(policy_search(policy, start, goal, beam_width=100_000)) == len(shortest_path(start, goal))


def assert_never_revisits(starts, actions):
    """Each episode (``actions`` padded with -1, as ``run_episodes`` gives them) replayed, move
    by move checked, visits no configuration twice."""
    for start, episode in zip(starts, actions):
        hashes = configuration_hash(replay_states(start, episode)).tolist()
        assert len(hashes) == len(set(hashes)), "a loop-free episode came back to a configuration"


def test_loop_free_rollouts_never_revisit_a_configuration():
    policy = policy_of(Stubborn, 4)
    starts, goals = pairs(4, 16, seed=1)
    greedy = run_episodes(policy, starts, goals, max_steps=16, mode="greedy")
    loop_free = run_episodes(policy, starts, goals, max_steps=16, mode="loop_free")
    assert_never_revisits(starts, loop_free.actions)
    # the stubborn greedy policy loops (it revisits), the loop-free one explores instead
    assert loop_free.success.float().mean() >= greedy.success.float().mean()
    single = policy_rollout(policy, starts[0], goals[0], max_steps=200) if loop_free.success[0] else None
    if single is not None:
        assert play_in_env(starts[0], goals[0], single)


def _loop_free_by_every_successor(log_probs, mask, positions, visited):
    """The definition, every action's successor looked up (what loop_free_actions must equal)."""
    count, actions = mask.shape
    every = torch.arange(actions).expand(count, actions)
    successors = lattice.apply_actions(positions[:, None].expand(count, actions, *positions.shape[1:]), every)
    revisits = (configuration_hash(successors)[:, :, None] == visited[:, None, :]).any(-1)
    fresh = mask & ~revisits
    allowed = torch.where(fresh.any(-1, keepdim=True), fresh, mask)
    return log_probs.masked_fill(~allowed, -torch.inf).argmax(-1)


@pytest.mark.parametrize("n", [4, 8])
def test_loop_free_actions_from_a_few_candidates_equal_the_full_check(n):
    """Only the most probable valid actions' successors are built first; rows where they all
    lead back (here: visited holds the successors of most, or all, valid actions) fall back to
    every action. Ties in the log-probabilities go to the lower index, as argmax."""
    generator = torch.Generator().manual_seed(n)
    positions = lattice.random_configurations(n, 48, generator=generator)
    mask = lattice.valid_action_mask(positions)
    log_probs = torch.randint(0, 4, mask.shape, generator=generator).float()  # many ties
    count, actions = mask.shape
    every = torch.arange(actions).expand(count, actions)
    successors = configuration_hash(lattice.apply_actions(positions[:, None].expand(count, actions, n, 3), every))
    share = torch.tensor([0.0, 0.3, 0.9, 1.0]).repeat(count // 4)[:, None]  # of the valid successors visited
    seen = mask & (torch.rand(mask.shape, generator=generator) < share)
    visited = torch.where(seen, successors, configuration_hash(positions)[:, None])
    for candidates in (1, 3, 8):
        fast = loop_free_actions(log_probs, mask, positions, visited, candidates=candidates)
        assert torch.equal(fast, _loop_free_by_every_successor(log_probs, mask, positions, visited))
    assert bool(mask.gather(1, fast[:, None]).all())



def test_guarded_loop_free_never_walls_in_a_goal_cell_where_a_candidate_does_not():
    """From a configuration one move from walling in an empty goal cell (a displaced-module
    endgame at 50 modules with one wall moved away), with that move made the most probable:
    loop-free takes it, guarded takes the most probable candidate that walls nothing in."""
    from msrs_torchrl.evaluation import displaced_module_pairs
    starts, goals = displaced_module_pairs(50, 2, torch.Generator().manual_seed(0))
    start, goal = starts[:1], goals[:1]
    assert lattice.walled_in_cells(start, goal).tolist() == [1]

    def successors(positions):
        actions = lattice.valid_action_mask(positions)[0].nonzero().squeeze(-1)
        after = lattice.apply_actions(positions.expand(len(actions), -1, -1), actions)
        return actions, after, lattice.walled_in_cells(after, goal.expand(len(actions), -1, -1))

    _, after, walled = successors(start)
    opened = after[int((walled == 0).nonzero()[0, 0])][None]  # a wall moved away
    actions, _, walled = successors(opened)
    walling, safe = actions[walled > 0], actions[(walled == 0) & (actions != lattice.noop_action(50))]
    assert len(walling) and len(safe)
    mask = lattice.valid_action_mask(opened)
    log_probs = torch.zeros(mask.shape)
    log_probs[0, walling[0]] = 5.0  # the walling move first, then two safe ones, then the rest
    log_probs[0, safe[-1]], log_probs[0, safe[0]] = 4.0, 3.0
    visited = configuration_hash(opened)[:, None]
    assert loop_free_actions(log_probs, mask, opened, visited).tolist() == [int(walling[0])]
    assert loop_free_actions(log_probs, mask, opened, visited, goals=goal).tolist() == [int(safe[-1])]
    # a visited safe successor is skipped as loop-free skips it
    seen = configuration_hash(lattice.apply_actions(opened, safe[-1:]))
    assert loop_free_actions(log_probs, mask, opened, torch.cat([visited, seen[:, None]], 1), goals=goal).tolist() \
        == [int(safe[0])]
    # no safe candidate among the first k: loop-free's choice
    assert loop_free_actions(log_probs, mask, opened, visited, candidates=1, goals=goal).tolist() == [int(walling[0])]
    # opening: from the walled-in start, a move that keeps the cell walled in ranked first, one
    # that moves a wall away second: guarded takes the first, opening the second
    actions, _, walled = successors(start)
    keeping, opening = actions[(walled == 1) & (actions != lattice.noop_action(50))], actions[walled == 0]
    mask = lattice.valid_action_mask(start)
    log_probs = torch.zeros(mask.shape)
    log_probs[0, keeping[0]], log_probs[0, opening[0]] = 5.0, 4.0
    visited = configuration_hash(start)[:, None]
    assert loop_free_actions(log_probs, mask, start, visited, goals=goal).tolist() == [int(keeping[0])]
    assert loop_free_actions(log_probs, mask, start, visited, goals=goal, opening=True).tolist() == [int(opening[0])]
    with pytest.raises(ValueError, match="opening=True needs goals"):
        loop_free_actions(log_probs, mask, start, visited, opening=True)
    # run_episodes' "guarded" mode: where no cell can be walled in (6 modules), loop-free's episodes
    few_starts, few_goals = pairs(6, 12, seed=3)
    guarded, loop_free = (run_episodes(policy_of(Uniform, 6), few_starts, few_goals, max_steps=24, mode=mode, seed=1)
                          for mode in ("guarded", "loop_free"))
    assert torch.equal(guarded.success, loop_free.success) and torch.equal(guarded.moves, loop_free.moves)
    opened = run_episodes(policy_of(Uniform, 6), few_starts, few_goals, max_steps=24, mode="opening", seed=1)
    assert torch.equal(opened.actions, loop_free.actions)


def test_drawn_ranking_makes_the_first_fresh_candidate_a_draw_from_the_policy_over_the_fresh_actions():
    """Gumbel-top-k: with the most probable action's successor visited, loop_free_actions on
    drawn_ranking's scores picks each other valid action as often as the policy restricted to
    them says (20,000 draws, seeded: the counts are fixed, not flaky)."""
    positions = lattice.line_configuration(4)[None].expand(20_000, 4, 3)
    mask = lattice.valid_action_mask(positions)
    valid = mask[0].nonzero().squeeze(-1)[:4]  # four valid actions, the rest masked out
    mask = torch.zeros_like(mask)
    mask[:, valid] = True
    log_probs = torch.full(mask.shape, -torch.inf)
    log_probs[:, valid] = torch.log(torch.tensor([0.5, 0.3, 0.15, 0.05]))
    visited = configuration_hash(lattice.apply_actions(positions[:1], valid[:1])).expand(20_000, 1)
    chosen = loop_free_actions(drawn_ranking(log_probs, torch.Generator().manual_seed(0)), mask, positions, visited)
    share = (chosen[:, None] == valid[None]).double().mean(0)
    assert share[0] == 0.0  # leads back
    expected = torch.tensor([0.0, 0.6, 0.3, 0.1], dtype=torch.float64)  # 0.3, 0.15, 0.05 over 0.5
    assert torch.allclose(share, expected, atol=0.015), share  # 0.015: over 4 standard errors


@pytest.mark.parametrize("mode", ["loop_free_sampled", "guarded_sampled", "opening_sampled"])
def test_sampled_loop_free_modes_never_revisit_and_follow_their_seed(mode):
    policy = policy_of(Uniform, 5)
    starts, goals = pairs(5, 16, seed=1)
    first, again, other = (run_episodes(policy, starts, goals, max_steps=20, mode=mode, seed=seed) for seed in (3, 3, 4))
    assert torch.equal(first.actions, again.actions) and not torch.equal(first.actions, other.actions)
    assert_never_revisits(starts, first.actions)
    greedy = run_episodes(policy, starts, goals, max_steps=20, mode="loop_free", seed=3)
    assert not torch.equal(first.actions, greedy.actions)  # drawn, not the uniform policy's first index


def test_a_sampled_rollout_checks_its_options():
    policy = policy_of(Uniform, 5)
    start, goal = (x[0] for x in pairs(5, 1, seed=6))
    with pytest.raises(ValueError, match="need loop_free=True"):
        policy_rollout(policy, start, goal, max_steps=30, loop_free=False, sampled=True)
    with pytest.raises(ValueError, match="seed must be an int, got 'x'"):
        policy_rollout(policy, start, goal, max_steps=30, sampled=True, seed="x")
    with pytest.raises(PathNotFoundError, match="the loop-free sampled \\(guarded\\) policy did not reach the goal within 3 "
                       "moves; try another seed, more tries or method='search'"):
        policy_rollout(policy, start, goal, max_steps=3, guarded=True, sampled=True)
    for tries in (0, True, 1.5):
        with pytest.raises(ValueError, match=f"tries must be an int >= 1, got {tries!r}"):
            policy_rollout(policy, start, goal, max_steps=30, sampled=True, tries=tries)
    with pytest.raises(ValueError, match="tries=3 needs sampled=True"):
        policy_rollout(policy, start, goal, max_steps=30, guarded=True, tries=3)
    with pytest.raises(PathNotFoundError, match="none of the 4 loop-free sampled \\(opening\\) episodes reached the goal within 3 moves"):
        policy_rollout(policy, start, goal, max_steps=3, opening=True, sampled=True, tries=4)


def test_a_rollout_of_several_tries_returns_a_valid_plan_and_solves_more():
    policy = policy_of(Uniform, 4)
    starts, goals = pairs(4, 12, seed=8)

    def solved(tries, seed=0):
        plans = []
        for start, goal in zip(starts, goals):
            try:
                plans.append(policy_rollout(policy, start, goal, max_steps=20, guarded=True, sampled=True, seed=seed, tries=tries))
            except PathNotFoundError:
                plans.append(None)
        return plans

    one, six = solved(1), solved(6)
    assert solved(6) == six and solved(6, seed=1) != six  # seeded
    for (start, goal), actions in zip(zip(starts, goals), six):
        if actions is not None:
            states = replay_states(start, actions)  # every move valid
            assert lattice.matches_goal(states[-1], goal) and len(actions) <= 20
    found = [sum(p is not None for p in plans) for plans in (one, six)]
    assert found[0] < found[1]  # a uniform policy: more draws, more plans (measured: 0 and 6 of 12)


def test_search_mode_of_run_episodes_plays_the_plans_in_the_env():
    policy = policy_of(Uniform, 4)
    starts, goals = pairs(4, 10, seed=2)
    result = run_episodes(policy, starts, goals, max_steps=16, mode="search", beam_width=4096)
    assert result.success.all()
    optimal = torch.tensor([len(shortest_path(s, g)) for s, g in zip(starts, goals)])
    assert torch.equal(result.moves, optimal)


def test_plan_entry_point_methods_agree_on_validity():
    policy = policy_of(Uniform, 4)
    start, goal = (x[0] for x in pairs(4, 1, seed=4))
    for method in ("exact", "search", "rollout", "auto"):
        try:
            actions = plan(start, goal, method, policy=policy)
        except PathNotFoundError:
            assert method == "rollout"  # a uniform greedy rollout may not get there
            continue
        assert play_in_env(start, goal, actions), method
    assert plan(start, lattice.origin_first(start), "search", policy=policy) == []


@pytest.mark.parametrize(
    "start, goal, message",
    [
        ([[0, 0, 0], [0, 1, 0], [0, 3, 0], [0, 4, 0]], [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], "start is not face-connected"),
        ([[0, 0, 0], [0, 1, 0], [0, 1, 0], [0, 2, 0]], [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], "start puts two modules in one cell"),
        ([[0, 0, 0], [0, 1, 0], [0, 2, 0], [0, 3, 0]], [[0, 0, 0], [1, 0, 0], [2, 0, 0]], r"goal must have shape \(\*batch, 4, 3\)"),
        ([[0, 0, 0], [0, 1, 0], [0, 2, 0], [0, 3, 0]], [[0, 0, 0], [1, 0, 0], [3, 0, 0], [4, 0, 0]], "goal is not face-connected"),
        ([[1, 0, 0], [0, 1, 0], [0, 2, 0], [0, 3, 0]], [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], "module 0 must be at the origin"),
    ],
)
def test_bad_inputs_give_one_clear_error(start, goal, message):
    policy = policy_of(Uniform, 4)
    for method in ("exact", "search", "rollout", "auto"):
        with pytest.raises(ValueError, match=message):
            plan(torch.tensor(start), torch.tensor(goal), method, policy=policy)


def test_auto_falls_back_to_the_exact_planner_when_the_search_fails():
    policy = policy_of(Stubborn, 4)
    starts, goals = pairs(4, 6, seed=5)
    for start, goal in zip(starts, goals):
        optimum = len(shortest_path(start, goal))
        if optimum < 3:
            continue
        with pytest.raises(PathNotFoundError):
            policy_search(policy, start, goal, beam_width=1, max_depth=2)
        actions = plan(start, goal, "auto", policy=policy, beam_widths=(1,), max_depth=2)
        assert len(actions) == optimum and play_in_env(start, goal, actions)  # the exact planner's
        with pytest.raises(PathNotFoundError, match=r"beam widths \[1, 2\]; allow exact=True"):
            plan(start, goal, "auto", policy=policy, beam_widths=(1, 2), max_depth=2, exact=False)
        wide = plan(start, goal, "auto", policy=policy, max_depth=16)  # the search's own plan
        assert wide == policy_search(policy, start, goal, beam_width=512, max_depth=16)
        break
    else:
        pytest.fail("no pair with an optimum of 3 moves or more")
    with pytest.raises(ValueError, match="beam_widths"):
        plan(starts[0], goals[0], "auto", policy=policy, beam_widths=512)


def test_exhausted_budgets_and_missing_policy_are_clear_errors():
    policy = policy_of(Uniform, 6)
    start = lattice.line_configuration(6)
    goal = torch.tensor([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1], [1, 0, 1]])
    with pytest.raises(PathNotFoundError, match="no plan within 2 moves"):
        plan(start, goal, "search", policy=policy, max_depth=2)
    with pytest.raises(PathNotFoundError, match="did not reach the goal within 2 moves"):
        plan(start, goal, "rollout", policy=policy, max_steps=2)
    with pytest.raises(ValueError, match="no shipped model for 5 modules under the paper protocol: it serves 4, 6, 8, 9, 10"):
        plan(lattice.line_configuration(5), lattice.line_configuration(5), "search")  # no policy, no model
    with pytest.raises(ValueError, match="method must be one of"):
        plan(start, goal, "magic", policy=policy)
    with pytest.raises(ValueError, match="beam_width"):
        plan(start, goal, "search", policy=policy, beam_width=0)


def test_above_the_certified_range_auto_and_exact_say_so_in_one_line():
    """Past 13 modules (A*'s heuristic) ``auto`` ends after the policy search with a
    PathNotFoundError naming that limit, and ``exact`` / ``bounded`` refuse in one line."""
    n = 14
    policy = policy_of(Stubborn, n)
    start = lattice.line_configuration(n)
    goal = lattice.random_growth_goals(n, 1, generator=torch.Generator().manual_seed(0), avoid=start[None])[0]
    with pytest.raises(PathNotFoundError, match="certified search plans up to 13 modules"):
        plan(start, goal, "auto", policy=policy, beam_widths=(1,), max_depth=2)
    for method in ("exact", "bounded"):
        with pytest.raises(ValueError, match=rf"method='{method}' plans up to 13 modules") as err:
            plan(start, goal, method)
        assert "\n" not in str(err.value)


STRING_START = [["0", "0", "0"], ["0", "1", "0"], ["0", "2", "0"], ["0", "-1", "0"]]


@pytest.mark.parametrize("method", ["exact", "search", "rollout", "auto"])
def test_string_coordinates_are_the_same_value_error_from_every_method(method):
    policy = policy_of(Uniform, 4)
    line = lattice.line_configuration(4)
    with pytest.raises(ValueError, match=r"start must hold integer coordinates \[x, y, z\], got str '0'"):
        plan(STRING_START, line, method, policy=policy)
    with pytest.raises(ValueError, match=r"goal must hold integer coordinates \[x, y, z\], got str '0'"):
        plan(line, STRING_START, method, policy=policy)
    with pytest.raises(ValueError, match="integer coordinates"):
        plan(line, [[True, False, False]] * 4, method, policy=policy)


def test_string_coordinates_in_the_other_planning_functions():
    from msrs_torchrl.planning import bfs_distances_from, shortest_path_lengths

    line = lattice.line_configuration(4)
    for call in (lambda: shortest_path_lengths(line, [STRING_START]), lambda: bfs_distances_from(STRING_START),
                 lambda: policy_search(policy_of(Uniform, 4), STRING_START, line),
                 lambda: policy_rollout(policy_of(Uniform, 4), line, STRING_START, max_steps=4)):
        with pytest.raises(ValueError, match="integer coordinates"):
            call()


@pytest.mark.parametrize("method", ["search", "rollout", "auto"])
def test_a_policy_for_another_module_count_is_one_clear_error(method):
    """An MLP trained for 4 modules asked to plan for 6: one ValueError naming both counts (it
    used to be torch's "mat1 and mat2 shapes cannot be multiplied")."""
    import msrs_torchrl

    mlp4 = msrs_torchrl.load_policy(Path(__file__).resolve().parents[1] / "pretrained" / "mlp4_paper.pt")
    start = lattice.line_configuration(6)
    goal = torch.tensor([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1], [1, 0, 1]])
    with pytest.raises(ValueError, match="trained for 4 modules but the start has 6 modules"):
        plan(start, goal, method, policy=mlp4)
    # a bare actor that does not record its count: the same error type, from the forward pass
    bare = make_actor(4, lattice.num_actions(4))
    with pytest.raises(ValueError, match="the start has 6 modules"):
        plan(start, goal, method, policy=bare)
    with pytest.raises(ValueError, match="was trained for 4 modules, but 6 modules were asked for"):
        msrs_torchrl.load_policy(Path(__file__).resolve().parents[1] / "pretrained" / "mlp4_paper.pt", num_modules=6)


def test_a_factorised_policy_loaded_for_another_count_still_plans():
    """The factorised network's weights do not depend on n: loaded at 4, it plans at 6."""
    import msrs_torchrl

    f4 = msrs_torchrl.load_policy(Path(__file__).resolve().parents[1] / "pretrained" / "factorised4_paper.pt")
    start = lattice.line_configuration(6)
    goal = torch.tensor([[0, 0, 0], [0, 1, 0], [0, 2, 0], [0, 3, 0], [0, -1, 0], [1, -1, 0]])
    actions = plan(start, goal, "search", policy=f4, beam_width=16, max_depth=8)
    assert play_in_env(start, goal, actions)
