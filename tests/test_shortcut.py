"""shortcut_plan: a plan shortened through its own configurations, valid move by move."""

import pytest
import torch

from msrs_torchrl import lattice
from msrs_torchrl.evaluation import draw_pairs
from msrs_torchrl.planning import configuration_hash, shortcut_plan, shortest_path


def _replay(start, plan):
    state = start
    for action in plan:
        assert bool(lattice.valid_action_mask(state[None])[0, action])
        state = lattice.apply_actions(state[None], torch.tensor([action]))[0]
    return state


def _random_walk(start, steps, generator):
    plan, state = [], start
    noop = lattice.noop_action(start.shape[0])
    for _ in range(steps):
        mask = lattice.valid_action_mask(state[None])[0]
        mask[noop] = False
        choices = mask.nonzero().flatten()
        action = int(choices[torch.randint(len(choices), (1,), generator=generator)])
        plan.append(action)
        state = lattice.apply_actions(state[None], torch.tensor([action]))[0]
    return plan, state


def _move_and_back(state):
    """A valid move out of ``state`` and the valid move that brings the same labelled
    configuration back."""
    noop = lattice.noop_action(state.shape[0])
    mask = lattice.valid_action_mask(state[None])[0]
    for out in mask.nonzero().flatten().tolist():
        if out == noop:
            continue
        moved = lattice.apply_actions(state[None], torch.tensor([out]))[0]
        back_mask = lattice.valid_action_mask(moved[None])[0]
        backs = back_mask.nonzero().flatten()
        backs = backs[backs != noop]
        again = lattice.apply_actions(moved[None].expand(len(backs), -1, -1), backs)
        home = (configuration_hash(again) == configuration_hash(state)).nonzero().flatten()
        if home.numel():
            return out, int(backs[home[0]])
    raise AssertionError("no move out and back")


def test_a_move_out_and_back_before_an_optimal_plan_is_cut_out():
    starts, goals = draw_pairs(6, 3, torch.Generator().manual_seed(0))
    for start, goal in zip(starts, goals, strict=True):
        optimal = shortest_path(start, goal)
        out, back = _move_and_back(start)
        padded = [out, back, *optimal]
        shortened = shortcut_plan(start, padded, goal)
        assert len(shortened) == len(optimal)  # no shorter plan exists
        assert bool(lattice.matches_goal(_replay(start, shortened), goal))


def test_random_walks_come_back_no_longer_valid_and_at_their_end():
    generator = torch.Generator().manual_seed(1)
    shorter = 0
    for n in (5, 8, 12):
        start = lattice.line_configuration(n)
        for _ in range(4):
            plan, end = _random_walk(start, 40, generator)
            if bool(lattice.matches_goal(start, end)):
                continue
            shortened = shortcut_plan(start, plan)
            assert len(shortened) <= len(plan)
            assert bool(lattice.matches_goal(_replay(start, shortened), end))
            shorter += len(shortened) < len(plan)
    assert shorter > 0  # random walks revisit their neighbourhood: some get shorter


def test_a_plan_past_its_goal_stops_at_the_first_arrival():
    starts, goals = draw_pairs(5, 1, torch.Generator().manual_seed(2))
    optimal = shortest_path(starts[0], goals[0])
    out, back = _move_and_back(_replay(starts[0], optimal))
    assert shortcut_plan(starts[0], [*optimal, out, back], goals[0]) == optimal
    assert shortcut_plan(starts[0], [], starts[0]) == []


def test_bad_plans_are_one_clear_error():
    start = lattice.line_configuration(4)
    noop = lattice.noop_action(4)
    mask = lattice.valid_action_mask(start[None])[0]
    invalid = int((~mask).nonzero().flatten()[0])
    with pytest.raises(ValueError, match="move 0 of the plan .* is not a valid move"):
        shortcut_plan(start, [invalid])
    with pytest.raises(ValueError, match=r"move 1 of the plan \(action .*\) is not a move index"):
        shortcut_plan(start, [int(mask.nonzero().flatten()[0]), noop])
    with pytest.raises(ValueError, match=r"the goal must have the start's shape \(4, 3\), got \(5, 3\)"):
        shortcut_plan(start, [], goal=lattice.line_configuration(5))
    valid = int(mask.nonzero().flatten()[0])
    with pytest.raises(ValueError, match="does not end at the goal"):
        shortcut_plan(start, [valid], goal=start)


def test_plan_with_details_shortens_learned_plans_only_when_asked():
    from msrs_torchrl.checkpoint import load_policy
    from msrs_torchrl.planning import plan_with_details

    policy = load_policy("pretrained/factorised4_paper.pt", num_modules=10)
    starts, goals = draw_pairs(10, 1, torch.Generator().manual_seed(15))
    options = {"max_steps": 400, "opening": True, "sampled": True, "seed": 5}
    episode = plan_with_details(starts[0], goals[0], "rollout", policy=policy, **options)
    short = plan_with_details(starts[0], goals[0], "rollout", policy=policy, shortcut=True, **options)
    assert short.actions == shortcut_plan(starts[0], episode.actions, goals[0])
    assert short.used == episode.used and episode.shortcut_cut is None
    assert short.shortcut_cut == len(episode.actions) - len(short.actions)
    assert short.certificate.length == len(short.actions) < len(episode.actions)  # 22 of 59 moves cut
    square = torch.tensor([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    exact = plan_with_details(lattice.line_configuration(4), square, "exact", shortcut=True)
    assert exact.used == "exact" and exact.optimal and exact.shortcut_cut is None
    with pytest.raises(ValueError, match="shortcut must be True or False"):
        plan_with_details(starts[0], goals[0], "rollout", policy=policy, shortcut="yes", **options)
