"""The lattice, the samplers, the environment and search at 20, 50 and 150 modules (issue 24's
sizes): the batched rules against the plain-Python model of ``test_lattice`` and against the
reference implementation (``lattice/reference.py``), on random configurations of those sizes."""

from __future__ import annotations

import pytest
import torch
from reference import scipy_distance
from test_lattice import py_connected, py_mask, random_walk
from torchrl.envs.utils import step_mdp

from msrs_torchrl import lattice
from msrs_torchrl.envs import MSRSEnv
from msrs_torchrl.lattice import reference

torch.set_num_threads(1)
SIZES = [20, 50, 150]  # 150: past the 60 modules the cell keys once allowed (ESA's smallest SpOC-3 target has 148 cubes)


def _configurations(n: int, seed: int, batch: int = 3) -> torch.Tensor:
    """Random grown shapes, relabelled (the random starts), then a short random walk."""
    gen = torch.Generator().manual_seed(seed)
    return random_walk(lattice.random_configurations(n, batch, generator=gen), 4, gen)


@pytest.mark.parametrize("n", SIZES)
def test_mask_cut_and_moves_match_the_plain_model_and_the_reference(n):
    positions = _configurations(n, seed=n)
    mask = lattice.valid_action_mask(positions)
    assert mask.shape == (3, 48 * n + 1)
    assert torch.equal(mask, reference.reference_valid_action_mask(positions))
    assert mask.tolist() == [py_mask(c) for c in positions.tolist()]
    assert torch.equal(lattice.cut_modules(positions), reference.reference_cut_modules(positions))
    rows, actions = mask.nonzero(as_tuple=True)
    nxt = lattice.apply_actions(positions[rows], actions)
    assert torch.equal(nxt, reference.reference_apply_actions(positions[rows], actions))
    assert lattice.is_connected(nxt).all() and (nxt[:, 0] == 0).all()
    for config in nxt[:: max(1, len(nxt) // 40)].tolist():  # a sample, in plain Python
        cells = [tuple(c) for c in config]
        assert len(set(cells)) == n and py_connected(cells)


@pytest.mark.parametrize("n", SIZES)
def test_distance_matches_scipy(n):
    gen = torch.Generator().manual_seed(100 + n)
    positions = lattice.random_configurations(n, 4, generator=gen)
    goals = lattice.random_growth_goals(n, 4, generator=gen)
    got = lattice.assignment_distance(positions, goals, dtype=torch.float64)
    want = torch.tensor([scipy_distance(p, g) for p, g in zip(positions.tolist(), goals.tolist(), strict=True)],
                        dtype=torch.float64)
    torch.testing.assert_close(got, want, rtol=0, atol=1e-9)


@pytest.mark.parametrize("n", SIZES)
def test_growth_goals_and_random_starts_are_valid_shapes(n):
    gen = torch.Generator().manual_seed(200 + n)
    line = lattice.line_configuration(n)
    goals = lattice.random_growth_goals(n, 16, generator=gen, avoid=line[None])
    starts = lattice.random_configurations(n, 16, generator=gen)
    for shape in (goals, starts):
        assert shape.shape == (16, n, 3)
        for cells in shape.tolist():
            cells = [tuple(c) for c in cells]
            assert len(set(cells)) == n and py_connected(cells) and (0, 0, 0) in cells
    assert (starts[:, 0] == 0).all()
    assert not lattice.matches_goal(line.expand_as(goals), goals).any()


@pytest.mark.parametrize("n", SIZES)
def test_environment_steps_follow_the_rules(n):
    """Random valid actions in the batched environment (random starts): its masks and next
    positions equal the reference's on every step."""
    env = MSRSEnv(num_modules=n, batch_size=[4], max_steps=6, seed=n, start="random")
    td = env.reset()
    gen = torch.Generator().manual_seed(n)
    for _ in range(6):
        positions = td["positions"].clone()
        assert torch.equal(td["action_mask"], reference.reference_valid_action_mask(positions))
        action = torch.multinomial(td["action_mask"].double(), 1, generator=gen).squeeze(-1)
        td["action"] = action
        td = env.step(td)
        assert torch.equal(td["next", "positions"], reference.reference_apply_actions(positions, action))
        td = step_mdp(td)


def test_policy_search_plans_are_valid_move_by_move_at_20_modules():
    from msrs_torchrl.checkpoint import load_policy
    from msrs_torchrl.planning import moves_lower_bound, policy_search
    from msrs_torchrl.pretrained import pretrained_path

    n = 20
    policy = load_policy(pretrained_path("factorised10_paper.pt"), num_modules=n)  # zero-shot at 20
    start = lattice.line_configuration(n)
    goal = lattice.random_growth_goals(n, 1, generator=torch.Generator().manual_seed(7), avoid=start[None])[0]
    plan = policy_search(policy, start, goal, beam_width=16, max_depth=160)
    assert len(plan) >= int(moves_lower_bound(start, goal))
    positions = start
    for action in plan:
        assert py_mask(positions.tolist())[action], f"illegal move {action}"
        positions = reference.reference_apply_actions(positions[None], torch.tensor([action]))[0]
    assert bool(lattice.matches_goal(positions, goal))
