"""The lower bound on plan lengths: never above the exact optimum, exact in its shift search."""

from __future__ import annotations

import itertools

import pytest
import torch

from msrs_torchrl import lattice
from msrs_torchrl.evaluation.pairs import draw_pairs
from msrs_torchrl.planning import moves_lower_bound, shortest_path_length
from msrs_torchrl.planning.bounds import (
    _MAX_ENTRIES,
    _assignment_costs,
    _cost_matrices,
    _relaxed_costs,
    module_moves_needed,
)


def test_every_single_move_needs_exactly_one_move():
    assert module_moves_needed(lattice.MOVE_DISPLACEMENTS).eq(1).all()
    cases = torch.tensor([[0, 0, 0], [2, 0, 0], [1, 1, 0], [1, 1, 1], [-3, 1, 0], [2, 2, 2]])
    assert module_moves_needed(cases).tolist() == [0, 2, 1, 2, 3, 3]


@pytest.mark.parametrize(
    "n,sampler,start", [(3, "uniform", "random"), (4, "growth", "line"), (4, "uniform", "random")]
)
def test_bound_never_exceeds_the_exact_optimum(n, sampler, start):
    starts, goals = draw_pairs(n, 40, torch.Generator().manual_seed(n), sampler, start)
    bound = moves_lower_bound(starts, goals)
    optimum = torch.tensor([shortest_path_length(s, g) for s, g in zip(starts, goals)])
    assert (bound >= 1).all() and (bound <= optimum).all()
    assert (bound == optimum).any()  # not vacuous: it is often tight on small cases


def test_zero_exactly_at_the_goal_and_one_for_a_one_move_goal():
    start = lattice.line_configuration(5)
    assert int(moves_lower_bound(start, start)) == 0
    relabelled = start[[0, 3, 1, 4, 2]]
    assert int(moves_lower_bound(start, relabelled)) == 0
    action = int(lattice.valid_action_mask(start[None])[0, :-1].nonzero()[0, 0])
    one_move = lattice.apply_actions(start[None], torch.tensor([action]))[0]
    assert int(moves_lower_bound(start, one_move)) == 1


def test_shift_search_equals_a_brute_force_over_a_wide_box():
    starts, goals = draw_pairs(6, 12, torch.Generator().manual_seed(3), "uniform", "random")
    box = torch.tensor(list(itertools.product(range(-7, 8), repeat=3)))
    brute = (
        _assignment_costs(starts, goals, box[None].expand(len(starts), -1, -1))
        .amin(1)
        .round()
        .long()
    )
    assert torch.equal(moves_lower_bound(starts, goals, chunk=5), brute)


@pytest.mark.parametrize("n, start, reach", [(13, "line", 9), (14, "random", 6), (20, "line", 10)])
def test_pruned_shift_search_equals_the_whole_box_past_the_dynamic_programme(n, start, reach):
    """Shifts are pruned (by what the modules' mean displacement forces, then by the relaxed
    costs) before any assignment is solved; scipy solves them above 12 modules. The result is
    the minimum over every shift of a box around the centroid shift all the same."""
    starts, goals = draw_pairs(n, 3, torch.Generator().manual_seed(n), "growth", start)
    centre = torch.round(starts.double().mean(1) - goals.double().mean(1)).long()
    box = torch.tensor(list(itertools.product(range(-reach, reach + 1), repeat=3)))
    brute = _assignment_costs(starts, goals, centre[:, None, :] + box[None]).amin(1).round().long()
    assert torch.equal(moves_lower_bound(starts, goals), brute)


def _relaxed_costs_direct(starts, goals, shifts):
    """The relaxation by its definition: each module's cheapest goal cell in the full cost
    matrices, summed, ``T n^2`` entries a pair."""
    P, n, _ = starts.shape
    step = max(1, _MAX_ENTRIES // max(1, P * n * n))
    return torch.cat([_cost_matrices(starts, goals, shifts[:, t:t + step]).amin(-1).sum(-1)
                      for t in range(0, shifts.shape[1], step)], 1)


@pytest.mark.parametrize("n, start", [(4, "line"), (9, "random"), (20, "random"), (50, "line")])
def test_relaxation_from_the_distance_field_equals_the_cost_matrices(n, start):
    """The relaxation read off the goal's distance field is the one summed from the full cost
    matrices, shift by shift, module 0's term included (on far shifts too)."""
    starts, goals = draw_pairs(n, 3, torch.Generator().manual_seed(n), "growth", start)
    shifts = torch.randint(-12, 13, (3, 30, 3), generator=torch.Generator().manual_seed(1))
    fast = _relaxed_costs(starts.long(), goals.long(), shifts)
    assert torch.equal(fast, _relaxed_costs_direct(starts.long(), goals.long(), shifts))
    assert fast.shape == (3, 30) and fast.min() > 0


def test_bad_shape_is_a_clear_error():
    with pytest.raises(ValueError, match=r"\(P, n, 3\)"):
        moves_lower_bound(
            torch.zeros(2, 3, 2, dtype=torch.long), torch.zeros(2, 3, 2, dtype=torch.long)
        )
    line = lattice.line_configuration(3)
    with pytest.raises(ValueError, match="do not fit starts"):
        moves_lower_bound(line, lattice.line_configuration(4))
    with pytest.raises(ValueError, match="module 0 at the origin"):
        moves_lower_bound(line + 1, line)
    with pytest.raises(ValueError, match="contain the origin"):
        moves_lower_bound(line, line + torch.tensor([0, 0, 5]))
