"""Tests of the exact planner (``msrs_torchrl.planner``).

The planner's plan lengths are checked against a plain, independent breadth-first search
over *labelled* configurations (one state at a time, straight from the lattice
functions), its plans are stepped through ``MSRSEnv``, and the spec's reachability facts
are reproduced.
"""

from __future__ import annotations

from collections import deque

import pytest
import torch
from tensordict import TensorDict

from msrs_torchrl import MSRSEnv, lattice
from msrs_torchrl.planning import (
    BFSResult,
    PathNotFoundError,
    bfs_distances_from,
    shortest_path,
    shortest_path_length,
    shortest_path_lengths,
)

# --------------------------------------------------------------------------- reference


def _cells(positions: torch.Tensor) -> frozenset:
    return frozenset(map(tuple, positions.tolist()))


def plain_bfs_length(start: torch.Tensor, goal: torch.Tensor, max_states: int | None = None):
    """Moves from the labelled ``start`` to ``goal``'s cell set by plain BFS over labelled
    states (positions tuples as keys; no canonicalisation, no bidirectional tricks).

    The goal test is applied when a state is generated. Returns ``None`` if more than
    ``max_states`` states were generated first, ``-1`` if the goal is unreachable.
    """
    goal_set = _cells(goal)
    if _cells(start) == goal_set:
        return 0
    seen = {tuple(map(tuple, start.tolist()))}
    queue = deque([(start, 0)])
    while queue:
        positions, depth = queue.popleft()
        actions = lattice.valid_action_mask(positions).nonzero().flatten()
        successors = lattice.apply_actions(positions.expand(actions.numel(), -1, -1), actions)
        for cells in successors.tolist():
            key = tuple(map(tuple, cells))
            if key in seen:
                continue
            if frozenset(key) == goal_set:
                return depth + 1
            seen.add(key)
            queue.append((torch.tensor(cells), depth + 1))
            if max_states is not None and len(seen) > max_states:
                return None
    return -1


def plain_bfs_all_sets(start: torch.Tensor) -> dict[frozenset, int]:
    """Distance from the labelled ``start`` to every reachable cell set (plain labelled BFS)."""
    seen = {tuple(map(tuple, start.tolist()))}
    best = {_cells(start): 0}
    queue = deque([(start, 0)])
    while queue:
        positions, depth = queue.popleft()
        actions = lattice.valid_action_mask(positions).nonzero().flatten()
        successors = lattice.apply_actions(positions.expand(actions.numel(), -1, -1), actions)
        for cells in successors.tolist():
            key = tuple(map(tuple, cells))
            if key not in seen:
                seen.add(key)
                best.setdefault(frozenset(key), depth + 1)
                queue.append((torch.tensor(cells), depth + 1))
    return best


def random_pairs(n: int, count: int, seed: int):
    generator = torch.Generator().manual_seed(seed)
    starts = lattice.random_configurations(n, count, generator=generator)
    goals = lattice.random_growth_goals(n, count, generator=generator)
    return list(zip(starts, goals, strict=True))


# --------------------------------------------------------------------------- exactness

# n -> (seed, pairs drawn, state budget of the reference BFS, pairs that must be checked).
# The reference is slow for far pairs at n = 6 (a 6-move pair takes > 10^5 labelled
# states); pairs over its budget are skipped, deterministically (seeded): at n = 6 the
# checked pairs are 4 or 5 moves apart. Longer plans are checked against the plain BFS in
# test_every_shape_distance_matches_plain_labelled_bfs (n <= 4, up to 6 moves) and against
# the one-sided BFS in test_bidirectional_matches_unidirectional_n6.
_PAIRS = {
    3: (103, 12, None, 12),
    4: (104, 12, None, 12),
    5: (105, 8, 12_000, 7),
    6: (100, 6, 16_000, 4),
}


@pytest.mark.parametrize("n", sorted(_PAIRS))
def test_lengths_match_plain_bfs(n):
    seed, count, budget, required = _PAIRS[n]
    checked = 0
    for start, goal in random_pairs(n, count, seed=seed):
        expected = plain_bfs_length(start, goal, max_states=budget)
        if expected is None:
            continue
        assert expected >= 0
        assert len(shortest_path(start, goal)) == expected
        checked += 1
    assert checked >= required


@pytest.mark.parametrize("n", [2, 3, 4])
def test_every_shape_distance_matches_plain_labelled_bfs(n):
    """From the line, every cell set's distance equals the plain labelled BFS's (which
    visits all 2064 labelled states for n = 4; n = 5's 64,080 take ~15-30 s, too slow)."""
    start = lattice.line_configuration(n)
    reference = plain_bfs_all_sets(start)
    shapes = lattice.all_shapes(n)
    assert set(reference) == {_cells(s) for s in shapes}
    expected = torch.tensor([reference[_cells(s)] for s in shapes])
    result = bfs_distances_from(start)
    assert torch.equal(result.distances(shapes), expected)
    assert torch.equal(shortest_path_lengths(start, shapes), expected)
    for shape, d in zip(shapes, expected.tolist(), strict=True):
        assert len(shortest_path(start, shape)) == d


def test_bidirectional_matches_unidirectional_n6():
    """Bidirectional plans agree with the one-sided BFS's distances (random labelled starts)."""
    for start, _ in random_pairs(6, 3, seed=7):
        result = bfs_distances_from(start)
        assert result.complete and result.num_states == 20_886
        goals = lattice.uniform_shape_goals(6, 15, generator=torch.Generator().manual_seed(8))
        expected = result.distances(goals)
        got = torch.tensor([len(shortest_path(start, g)) for g in goals])
        assert torch.equal(got, expected)
        assert torch.equal(shortest_path_lengths(start, goals), expected)


def test_goal_labels_do_not_matter():
    start, goal = random_pairs(5, 1, seed=3)[0]
    permuted = goal[torch.randperm(5, generator=torch.Generator().manual_seed(0))]
    assert len(shortest_path(start, permuted)) == len(shortest_path(start, goal))


def test_already_matching_start_gives_empty_plan():
    start = lattice.random_configurations(5, 1, generator=torch.Generator().manual_seed(1))[0]
    assert shortest_path(start, start) == []
    assert shortest_path(start, start[torch.tensor([3, 1, 0, 4, 2])]) == []  # same set, other order
    assert shortest_path_length(start, start) == 0


# --------------------------------------------------------------------------- plans in the env


def _run_in_env(start, goal, plan):
    n = start.shape[0]
    env = MSRSEnv(num_modules=n, batch_size=(1,), max_steps=100)
    td = env.reset(
        TensorDict({"positions": start[None], "desired_goal": goal[None]}, batch_size=[1])
    )
    assert torch.equal(td["positions"][0], start)
    for t, action in enumerate(plan):
        assert not td["terminated"].any()
        assert td["action_mask"][0, action]
        td["action"] = torch.tensor([action])
        td = env.step(td)["next"]  # raises on an invalid action
        assert bool(td["terminated"].all()) == (t == len(plan) - 1)
    assert lattice.matches_goal(td["positions"][0], goal)


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6])
def test_plans_are_valid_in_env_random_starts(n):
    for start, goal in random_pairs(n, 6, seed=200 + n):
        if lattice.matches_goal(start, goal):
            continue
        plan = shortest_path(start, goal)
        assert plan and all(0 <= a < 48 * n for a in plan)
        _run_in_env(start, goal, plan)


@pytest.mark.parametrize("n", [4, 6, 8])
def test_plans_from_line_are_valid_in_env(n):
    start = lattice.line_configuration(n)
    goals = lattice.random_growth_goals(
        n, 4 if n == 8 else 8, generator=torch.Generator().manual_seed(n), avoid=start
    )
    for goal in goals:
        _run_in_env(start, goal, shortest_path(start, goal))


def test_replayed_plan_reaches_goal_with_lattice_functions():
    start, goal = random_pairs(6, 1, seed=11)[0]
    positions = start
    for action in shortest_path(start, goal):
        assert lattice.valid_action_mask(positions)[action]
        positions = lattice.apply_actions(positions, torch.tensor(action))
        assert torch.equal(positions[0], torch.zeros(3, dtype=torch.int64))
    assert lattice.matches_goal(positions, goal)


def test_larger_n_uses_multiword_keys():
    """n = 10 exceeds the single-int64 rank; the fallback keys must still give exact plans."""
    generator = torch.Generator().manual_seed(5)
    start = lattice.random_configurations(10, 1, generator=generator)[0]
    goal = start
    for _ in range(3):
        actions = lattice.valid_action_mask(goal)[:-1].nonzero().flatten()
        goal = lattice.apply_actions(
            goal, actions[torch.randint(actions.numel(), (1,), generator=generator)][0]
        )
    expected = plain_bfs_length(start, goal)
    plan = shortest_path(start, goal)
    assert len(plan) == expected <= 3
    assert shortest_path_lengths(start, goal[None]).tolist() == [expected]


# --------------------------------------------------------------------------- depth limit and errors


def test_max_depth():
    start, goal = random_pairs(5, 1, seed=21)[0]
    length = len(shortest_path(start, goal))
    assert length >= 2
    assert len(shortest_path(start, goal, max_depth=length)) == length
    with pytest.raises(PathNotFoundError, match="more than max_depth"):
        shortest_path(start, goal, max_depth=length - 1)
    assert shortest_path_lengths(start, goal[None], max_depth=length - 1).tolist() == [-1]
    with pytest.raises(ValueError, match="max_depth"):
        shortest_path(start, goal, max_depth=-1)


def test_unreachable_goal_is_reported(monkeypatch):
    """With every move forbidden (only the no-op valid), the search is exhausted at once."""

    def no_moves(positions):
        mask = torch.zeros(*positions.shape[:-2], 48 * positions.shape[-2] + 1, dtype=torch.bool)
        mask[..., -1] = True
        return mask

    monkeypatch.setattr(lattice, "valid_action_mask", no_moves)
    start = lattice.line_configuration(4)
    goal = torch.tensor([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0]])
    with pytest.raises(PathNotFoundError, match="unreachable"):
        shortest_path(start, goal)
    result = bfs_distances_from(start)
    assert result.complete and result.level_sizes == [1]
    assert shortest_path_lengths(start, goal[None]).tolist() == [-1]


_LINE4 = [[0, 0, 0], [0, 1, 0], [0, 2, 0], [0, -1, 0]]


@pytest.mark.parametrize(
    "goal, match",
    [
        ([[0, 0, 0], [0, 1, 0], [0, 3, 0], [0, -1, 0]], "not face-connected"),
        ([[1, 0, 0], [1, 1, 0], [1, 2, 0], [1, -1, 0]], "must contain the origin"),
        ([[0, 0, 0], [0, 1, 0], [0, 2, 0]], r"shape \(\*batch, 4, 3\)"),
        ([[0, 0, 0], [0, 1, 0], [0, 1, 0], [0, -1, 0]], "two modules in one cell"),
    ],
    ids=["disconnected", "no-origin", "wrong-size", "overlapping"],
)
def test_bad_goal(goal, match):
    with pytest.raises(ValueError, match=match):
        shortest_path(torch.tensor(_LINE4), torch.tensor(goal))


@pytest.mark.parametrize(
    "start, match",
    [
        ([[0, 1, 0], [0, 0, 0], [0, 2, 0], [0, -1, 0]], "module 0 must be at the origin"),
        ([[0, 0, 0], [0, 2, 0], [0, 3, 0], [0, -1, 0]], "not face-connected"),
        ([[0, 0, 0], [0, 1, 0], [0, 1, 0], [0, -1, 0]], "two modules in one cell"),
        ([[[0, 0, 0], [0, 1, 0]]], r"start must be one configuration of shape \(n, 3\)"),
    ],
    ids=["module0-off-origin", "disconnected", "overlapping", "batched"],
)
def test_bad_start(start, match):
    with pytest.raises(ValueError, match=match):
        shortest_path(torch.tensor(start), torch.tensor(_LINE4))


def test_start_and_goal_as_lists():
    goal = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0]]
    assert len(shortest_path(_LINE4, goal)) == shortest_path_lengths(_LINE4, [goal]).item()


def test_thread_setting_is_restored():
    before = torch.get_num_threads()
    shortest_path(torch.tensor(_LINE4), torch.tensor([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0]]))
    assert torch.get_num_threads() == before
    with pytest.raises(ValueError, match="num_threads"):
        shortest_path(torch.tensor(_LINE4), torch.tensor(_LINE4), num_threads=0)


# --------------------------------------------------------------------------- the spec's facts


@pytest.mark.parametrize("n, count, farthest", [(4, 344, 6), (6, 20_886, 12)])
def test_spec_reachability_from_line(n, count, farthest):
    """Every cell set containing the origin is reachable from the line; the farthest is
    6 moves away for n = 4 and 12 for n = 6 (the spec, from the paper)."""
    shapes = lattice.all_shapes(n)
    assert len(shapes) == count
    result = bfs_distances_from(lattice.line_configuration(n), keep_configurations=True)
    assert isinstance(result, BFSResult)
    assert result.complete
    assert result.num_states == count
    assert result.max_distance == farthest
    assert sum(result.level_sizes) == count and result.level_sizes[0] == 1
    # The reached sets are exactly all_shapes(n), each once.
    reached = torch.cat(result.level_configurations)
    assert (reached[:, 0] == 0).all()
    reached_sets = lattice.cell_keys(reached).sort(-1).values
    expected_sets = lattice.cell_keys(shapes).sort(-1).values
    assert torch.equal(torch.unique(reached_sets, dim=0), torch.unique(expected_sets, dim=0))
    assert torch.unique(reached_sets, dim=0).shape[0] == count
    # The farthest sets are really that far: a plan to one of them has `farthest` moves.
    far = result.level_configurations[-1][0]
    assert len(shortest_path(lattice.line_configuration(n), far)) == farthest


def test_bfs_max_depth_stops_early():
    result = bfs_distances_from(lattice.line_configuration(6), max_depth=3)
    assert not result.complete
    assert result.level_sizes == [1, 8, 24, 60]
    assert result.max_distance == 3


@pytest.mark.parametrize(
    "start, goal",
    [
        ([["0", "0", "0"], ["0", "1", "0"], ["0", "2", "0"], ["0", "-1", "0"]], _LINE4),
        (_LINE4, [["0", "0", "0"], ["1", "0", "0"], ["0", "1", "0"], ["0", "-1", "0"]]),
        (_LINE4, "a goal"),
        (_LINE4, [[0, 0, 0], [1, 0, 0], [0, 1, 0], [None, -1, 0]]),
    ],
    ids=["string-start", "string-goal", "a-string", "none"],
)
def test_non_numeric_coordinates_are_a_value_error(start, goal):
    with pytest.raises(ValueError, match="integer coordinates"):
        shortest_path(start, goal)
