"""Tests of the heuristic searches (``msrs_torchrl.planning.astar``): A* returns the exact
planner's optimum, its heuristic is ``moves_lower_bound``, admissible and consistent, weighted
(focal) search's certificates hold, budgets end with a clear error, and every plan is valid
move by move under the lattice's reference implementation."""

from __future__ import annotations

import pytest
import torch

from msrs_torchrl import lattice
from msrs_torchrl.evaluation.pairs import draw_pairs
from msrs_torchrl.lattice.reference import reference_valid_action_mask
from msrs_torchrl.planning import PathNotFoundError, moves_lower_bound, shortest_path_length
from msrs_torchrl.planning.astar import (
    AStarResult,
    Certificate,
    GoalBound,
    SearchBudgetExceeded,
    _cut_modules,
    _move_mask,
    astar_path,
    astar_search,
    heuristic_lower_bounds,
    weighted_astar_path,
)
from msrs_torchrl.planning.exact import bfs_distances_from

torch.set_num_threads(1)


def _cells(positions: torch.Tensor) -> frozenset:
    return frozenset(map(tuple, positions.tolist()))


def _replay_checked(start: torch.Tensor, actions: list[int]) -> torch.Tensor:
    """Play ``actions`` on ``start``, each checked against the reference mask; the final
    configuration (module 0 at the origin)."""
    current = start.clone()
    for step, action in enumerate(actions):
        mask = reference_valid_action_mask(current[None])[0]
        assert action < mask.numel() - 1, f"step {step}: action {action} is the no-op or out of range"
        assert bool(mask[action]), f"step {step}: action {action} is not valid"
        current = lattice.apply_actions(current[None], torch.tensor([action]))[0]
        assert bool(lattice.is_connected(current)), f"step {step}: disconnected"
        assert current[0].eq(0).all()
    return current


def _matches(final: torch.Tensor, goal: torch.Tensor) -> bool:
    return _cells(final) == _cells(lattice.origin_first(goal))


def _random_walk_states(start: torch.Tensor, walkers: int, steps: int, seed: int) -> torch.Tensor:
    """States along random walks from ``start``: ``(steps + 1, walkers, n, 3)``."""
    gen = torch.Generator().manual_seed(seed)
    current = start.expand(walkers, -1, -1).clone()
    out = [current]
    for _ in range(steps):
        mask = lattice.valid_action_mask(current)[:, :-1].float()
        action = torch.multinomial(mask, 1, generator=gen)[:, 0]
        current = lattice.apply_actions(current, action)
        out.append(current)
    return torch.stack(out)


# --------------------------------------------------------------------------- the heuristic


@pytest.mark.parametrize("n", [2, 3, 5, 7, 9, 10])
def test_heuristic_equals_moves_lower_bound(n):
    gen = torch.Generator().manual_seed(100 + n)
    states = lattice.random_configurations(n, 48, generator=gen)
    for goal in lattice.random_growth_goals(n, 2, generator=gen):
        expected = moves_lower_bound(states, lattice.origin_first(goal))
        assert torch.equal(heuristic_lower_bounds(states, goal), expected)
        # parent-style bounds (value +- 1) only prune: same values
        bound = GoalBound(goal)
        assert torch.equal(bound(states, upper=expected + 1, lower=expected - 1), expected)
        assert torch.equal(bound(states, upper=expected), expected)


def test_heuristic_is_zero_at_the_goal_and_rejects_a_too_low_upper_bound():
    goal = lattice.random_growth_goals(6, 1, generator=torch.Generator().manual_seed(1))[0]
    assert int(heuristic_lower_bounds(lattice.origin_first(goal), goal)) == 0
    start = lattice.line_configuration(6)
    value = int(heuristic_lower_bounds(start, goal))
    assert value >= 1
    with pytest.raises(RuntimeError, match="too low"):
        GoalBound(goal)(start[None], upper=torch.tensor([value - 1]))


@pytest.mark.parametrize("n,seed", [(5, 0), (6, 1)])
def test_heuristic_never_exceeds_the_distance(n, seed):
    """Admissibility on every state within 8 moves of a goal (exact distances by BFS)."""
    goal = lattice.random_growth_goals(n, 1, generator=torch.Generator().manual_seed(seed))[0]
    goal = lattice.origin_first(goal)
    result = bfs_distances_from(goal, max_depth=8, keep_configurations=True)
    bound = GoalBound(goal)
    for depth, states in enumerate(result.level_configurations):
        h = bound(states)
        assert (h <= depth).all(), f"h above the distance {depth}"
        if depth:
            assert (h >= 1).all()
    assert result.num_states > 1000


@pytest.mark.parametrize("n", [6, 9, 11])
def test_heuristic_is_consistent_on_random_walk_edges(n):
    """|h(s) - h(s')| <= 1 on every edge of random walks (so h(s) <= 1 + h(s'))."""
    goal = lattice.random_growth_goals(n, 1, generator=torch.Generator().manual_seed(n))[0]
    walks = _random_walk_states(lattice.line_configuration(n), walkers=24, steps=12, seed=n)
    bound = GoalBound(goal)
    h = bound(walks.reshape(-1, n, 3)).view(walks.shape[:2])
    assert (h[1:] - h[:-1]).abs().max() <= 1
    # and on all edges out of the walks' states
    states = walks[::4].reshape(-1, n, 3)
    row, action = lattice.valid_action_mask(states)[:, :-1].nonzero(as_tuple=True)
    children = lattice.apply_actions(states[row], action)
    assert (bound(children) - bound(states)[row]).abs().max() <= 1


# --------------------------------------------------------------------------- expansion helpers


@pytest.mark.parametrize("n", [3, 8, 9, 10, 12])
def test_move_mask_equals_the_lattice_mask(n):
    gen = torch.Generator().manual_seed(n)
    configs = torch.cat([lattice.random_configurations(n, 200, generator=gen), lattice.line_configuration(n)[None]])
    assert torch.equal(_move_mask(configs), lattice.valid_action_mask(configs)[:, :-1])
    assert torch.equal(_cut_modules(configs), lattice.cut_modules(configs))


# --------------------------------------------------------------------------- optimality


@pytest.mark.parametrize(
    "n,count,sampler,start",
    [
        (3, 8, "uniform", "random"),
        (4, 10, "growth", "line"),
        (4, 10, "uniform", "random"),
        (5, 8, "uniform", "random"),
        (6, 6, "growth", "line"),
        (6, 6, "uniform", "random"),
        (7, 3, "growth", "line"),
        (7, 3, "uniform", "random"),
        (8, 2, "growth", "line"),
    ],
)
def test_astar_equals_the_bfs_optimum_and_plans_are_valid(n, count, sampler, start):
    starts, goals = draw_pairs(n, count, torch.Generator().manual_seed(1000 + n), sampler, start)
    for s, g in zip(starts, goals):
        optimum = shortest_path_length(s, g)
        result = astar_search(s, g)
        assert isinstance(result, AStarResult)
        assert len(result.actions) == optimum
        assert result.certificate == Certificate(optimum, optimum, 1.0)
        assert _matches(_replay_checked(s, result.actions), g)
        assert result.nodes_expanded >= 1 and result.nodes_stored >= result.nodes_expanded


@pytest.mark.slow
@pytest.mark.parametrize("sampler,start", [("growth", "line"), ("uniform", "random")])
def test_astar_equals_the_bfs_optimum_at_nine_modules(sampler, start):
    starts, goals = draw_pairs(9, 1, torch.Generator().manual_seed(9), sampler, start)  # BFS: seconds a pair
    for s, g in zip(starts, goals):
        actions = astar_path(s, g)
        assert len(actions) == shortest_path_length(s, g)
        assert _matches(_replay_checked(s, actions), g)


def test_start_already_at_the_goal_and_a_relabelled_goal():
    start = lattice.line_configuration(5)
    result = astar_search(start, start[[0, 3, 1, 4, 2]])
    assert result.actions == [] and result.certificate == Certificate(0, 0, 1.0)
    # a goal given with the origin anywhere in its list, and a labelled random start
    starts, goals = draw_pairs(5, 3, torch.Generator().manual_seed(5), "uniform", "random")
    for s, g in zip(starts, goals):
        shuffled = g[torch.randperm(5, generator=torch.Generator().manual_seed(0))]
        actions = astar_path(s, shuffled)
        assert len(actions) == shortest_path_length(s, g)
        assert _matches(_replay_checked(s, actions), g)


def test_larger_module_counts_give_valid_plans_that_meet_their_bound():
    """10 and 11 modules (multi-word keys, the mask without a cut table), easy goals."""
    for n in (10, 11):
        start = lattice.line_configuration(n)
        goal = _random_walk_states(start, walkers=1, steps=5, seed=n)[-1, 0]
        result = astar_search(start, goal, time_limit=60)
        assert len(result.actions) <= 5
        assert result.certificate.lower_bound == len(result.actions)
        assert _matches(_replay_checked(start, result.actions), goal)


# --------------------------------------------------------------------------- certificates


@pytest.mark.parametrize("weight", [1.1, 1.5, 2.0])
def test_weighted_search_certificates_hold(weight):
    starts, goals = draw_pairs(6, 6, torch.Generator().manual_seed(66), "uniform", "random")
    line_starts, line_goals = draw_pairs(7, 2, torch.Generator().manual_seed(67), "growth", "line")
    for s, g in list(zip(starts, goals)) + list(zip(line_starts, line_goals)):
        optimum = shortest_path_length(s, g)
        actions, cert = weighted_astar_path(s, g, weight)
        assert cert.length == len(actions)
        assert cert.lower_bound <= optimum <= cert.length <= weight * optimum + 1e-9
        assert cert.ratio >= 1.0 and cert.ratio == pytest.approx(cert.length / cert.lower_bound)
        assert cert.ratio <= weight + 1e-9
        assert cert.lower_bound >= int(moves_lower_bound(s, lattice.origin_first(g)))
        assert _matches(_replay_checked(s, actions), g)


# --------------------------------------------------------------------------- budgets and inputs


def _far_pair():
    start = lattice.line_configuration(8)
    goal = lattice.random_growth_goals(8, 1, generator=torch.Generator().manual_seed(7), avoid=start)[0]
    return start, goal


@pytest.mark.parametrize(
    "budget,reason",
    [({"max_expansions": 3}, "max_expansions=3"), ({"max_nodes": 40}, "max_nodes=40"),
     ({"time_limit": 1e-6}, "time_limit")],
)
def test_budgets_end_with_a_clear_error(budget, reason):
    start, goal = _far_pair()
    bound = int(moves_lower_bound(start, lattice.origin_first(goal)))
    with pytest.raises(SearchBudgetExceeded, match=reason) as info:
        astar_search(start, goal, **budget)
    err = info.value
    assert isinstance(err, PathNotFoundError)
    assert "expanding" in str(err) and f"at least {err.lower_bound} moves" in str(err)
    assert bound <= err.lower_bound <= shortest_path_length(start, goal)
    assert err.best_length is None and err.nodes_stored >= 1


def test_invalid_arguments_are_value_errors():
    start, goal = _far_pair()
    for kwargs in ({"weight": 0.5}, {"weight": float("inf")}, {"batch_size": 0},
                   {"max_nodes": 0}, {"time_limit": -1.0}, {"max_expansions": 1.5}):
        with pytest.raises(ValueError):
            astar_search(start, goal, **kwargs)
    with pytest.raises(ValueError):
        astar_search(start, goal[:5])
    with pytest.raises(ValueError):
        astar_search(start + 1, goal)  # module 0 not at the origin
