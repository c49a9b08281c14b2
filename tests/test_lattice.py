"""The pivoting cube lattice: conformance vectors, scipy cross-checks and property tests."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reference import scipy_distance

from msrs_torchrl import lattice

# --------------------------------------------------------------------------- plain-Python model
# Written from the spec's tables, independently of msrs_torchrl.lattice.

PY_FACES = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, -1), (0, -1, 0), (-1, 0, 0)]


def _add(*vectors):
    return tuple(sum(c) for c in zip(*vectors, strict=True))


def _neg(v):
    return tuple(-c for c in v)


def _twice(v):
    return tuple(2 * c for c in v)


def py_connected(cells) -> bool:
    cells = set(cells)
    if not cells:
        return True
    start = next(iter(cells))
    seen, frontier = {start}, [start]
    while frontier:
        cell = frontier.pop()
        for face in PY_FACES:
            neighbour = _add(cell, face)
            if neighbour in cells and neighbour not in seen:
                seen.add(neighbour)
                frontier.append(neighbour)
    return seen == cells


def py_move(k: int):
    """(displacement, must-be-occupied offsets, must-be-free offsets) of move k."""
    p, j, half_turn = k % 6, (k // 6) % 4, k // 24
    perpendicular = [f for f in range(6) if f not in (p, 5 - p)]
    P, D = PY_FACES[p], PY_FACES[perpendicular[j]]
    mP = _neg(P)
    if not half_turn:
        return D, [P, _add(P, D)], [mP, _add(mP, D), D]
    return (
        _add(P, D),
        [P],
        [mP, _add(mP, D), D, _twice(D), _add(P, _twice(D)), _add(P, D)],
    )


def py_cut(config) -> list[bool]:
    cells = [tuple(c) for c in config]
    return [not py_connected(cells[:i] + cells[i + 1 :]) for i in range(len(cells))]


def py_mask(config) -> list[bool]:
    """Brute-force action mask of one labelled configuration (list of 3-tuples)."""
    cells = [tuple(c) for c in config]
    cut = py_cut(cells)
    mask = []
    for i, m in enumerate(cells):
        others = set(cells[:i] + cells[i + 1 :])
        for k in range(48):
            _, occupied, free = py_move(k)
            ok = (
                not cut[i]
                and all(_add(m, o) in others for o in occupied)
                and not any(_add(m, f) in others for f in free)
            )
            mask.append(ok)
    mask.append(True)  # the no-op
    return mask




def random_walk(positions: torch.Tensor, steps: int, generator: torch.Generator) -> torch.Tensor:
    """Take ``steps`` random valid actions in every configuration (no-op rarely)."""
    for _ in range(steps):
        mask = lattice.valid_action_mask(positions)
        weights = mask.double()
        weights[..., -1] = 1e-3
        action = torch.multinomial(weights, 1, generator=generator).squeeze(-1)
        assert mask.gather(-1, action[:, None]).all()
        positions = lattice.apply_actions(positions, action)
    return positions


# --------------------------------------------------------------------------- conformance


def _by_n(vectors):
    groups = defaultdict(list)
    for row in vectors:
        groups[row["n"]].append(row)
    return dict(sorted(groups.items()))


def test_conformance_file_is_complete(conformance_vectors):
    assert len(conformance_vectors) == 280
    groups = _by_n(conformance_vectors)
    assert sorted(groups) == list(range(2, 9))
    for n, rows in groups.items():
        for row in rows:
            assert set(row) >= {"n", "positions", "goal", "distance", "mask", "next"}
            assert np.asarray(row["positions"]).shape == (n, 3)
            assert np.asarray(row["goal"]).shape == (n, 3)
            assert len(row["mask"]) == lattice.num_actions(n)
            valid = {a for a, flag in enumerate(row["mask"]) if flag}
            assert {int(a) for a in row["next"]} == valid
            assert row["mask"][-1] == 1  # the no-op


def test_conformance_masks_batched(conformance_vectors):
    for n, rows in _by_n(conformance_vectors).items():
        positions = torch.tensor([r["positions"] for r in rows])
        expected = torch.tensor([r["mask"] for r in rows], dtype=torch.bool)
        mask = lattice.valid_action_mask(positions)
        assert mask.dtype == torch.bool and mask.shape == (len(rows), 48 * n + 1)
        mismatch = (mask != expected).nonzero().tolist()
        assert not mismatch, f"n={n}: mask differs at (row, action) {mismatch[:10]}"


def test_conformance_next_positions_batched(conformance_vectors):
    for n, rows in _by_n(conformance_vectors).items():
        starts, actions, expected = [], [], []
        for r in rows:
            for a, nxt in r["next"].items():
                starts.append(r["positions"])
                actions.append(int(a))
                expected.append(nxt["positions"])
        out = lattice.apply_actions(torch.tensor(starts), torch.tensor(actions))
        assert out.dtype == torch.int64
        wrong = (out != torch.tensor(expected)).flatten(-2).any(-1).nonzero().flatten().tolist()
        assert not wrong, f"n={n}: wrong next positions for actions {[actions[w] for w in wrong[:10]]}"


def _distance_table(rows):
    positions, goals, distances = [], [], []
    for r in rows:
        positions.append(r["positions"])
        goals.append(r["goal"])
        distances.append(r["distance"])
        for nxt in r["next"].values():
            positions.append(nxt["positions"])
            goals.append(r["goal"])
            distances.append(nxt["distance"])
    return torch.tensor(positions), torch.tensor(goals), torch.tensor(distances, dtype=torch.float64)


def test_conformance_distances_batched(conformance_vectors):
    for n, rows in _by_n(conformance_vectors).items():
        positions, goals, expected = _distance_table(rows)
        d64 = lattice.assignment_distance(positions, goals, dtype=torch.float64)
        assert d64.dtype == torch.float64
        torch.testing.assert_close(d64, expected, rtol=0, atol=1e-12, msg=f"n={n} float64")
        d32 = lattice.assignment_distance(positions, goals)
        assert d32.dtype == torch.float32
        torch.testing.assert_close(d32.double(), expected, rtol=0, atol=1e-5, msg=f"n={n} float32")
        # D = 0 exactly when the configuration matches the goal.
        assert torch.equal(d64 == 0, lattice.matches_goal(positions, goals))


def test_batching_does_not_change_results(conformance_vectors):
    for n, rows in _by_n(conformance_vectors).items():
        positions = torch.tensor([r["positions"] for r in rows])
        goals = torch.tensor([r["goal"] for r in rows])
        mask = lattice.valid_action_mask(positions)
        dist = lattice.assignment_distance(positions, goals, dtype=torch.float64)
        moves = lattice.valid_move_mask(positions)
        cut = lattice.cut_modules(positions)
        actions = torch.tensor([max(int(a) for a in r["next"]) for r in rows])
        nxt = lattice.apply_actions(positions, actions)
        for b in (0, 1, len(rows) - 1):
            assert torch.equal(lattice.valid_action_mask(positions[b]), mask[b])
            assert torch.equal(lattice.valid_move_mask(positions[b]), moves[b])
            assert torch.equal(lattice.cut_modules(positions[b]), cut[b])
            assert torch.equal(lattice.apply_actions(positions[b], actions[b]), nxt[b])
            assert torch.equal(lattice.assignment_distance(positions[b], goals[b], dtype=torch.float64), dist[b])
            # one goal (n, 3) broadcast over a batch
            single_goal = lattice.assignment_distance(positions, goals[b], dtype=torch.float64)
            assert torch.equal(single_goal[b], dist[b])
        # Extra batch dimensions are flattened and restored.
        k = len(rows) // 2 * 2
        shaped = positions[:k].reshape(2, k // 2, n, 3)
        assert torch.equal(lattice.valid_action_mask(shaped), mask[:k].reshape(2, k // 2, -1))
        assert torch.equal(lattice.is_connected(shaped), torch.ones(2, k // 2, dtype=torch.bool))
        assert torch.equal(
            lattice.apply_actions(shaped, actions[:k].reshape(2, -1)), nxt[:k].reshape(2, k // 2, n, 3)
        )
        assert torch.equal(
            lattice.assignment_distance(shaped, goals[:k].reshape(2, k // 2, n, 3), dtype=torch.float64),
            dist[:k].reshape(2, -1),
        )


# --------------------------------------------------------------------------- Hungarian distance


@pytest.mark.parametrize("n", range(2, 9))
def test_assignment_distance_matches_scipy(n):
    gen = torch.Generator().manual_seed(100 + n)
    positions = lattice.random_configurations(n, 24, generator=gen)
    goals = lattice.random_growth_goals(n, 24, generator=gen)
    # Arbitrary (not necessarily connected) integer point sets stress the assignment itself.
    scattered_p = torch.randint(-4, 5, (24, n, 3), generator=gen)
    scattered_g = torch.randint(-4, 5, (24, n, 3), generator=gen)
    for p, g in ((positions, goals), (scattered_p, scattered_g)):
        got = lattice.assignment_distance(p, g, dtype=torch.float64)
        want = torch.tensor([scipy_distance(a, b) for a, b in zip(p.tolist(), g.tolist(), strict=True)], dtype=torch.float64)
        torch.testing.assert_close(got, want, rtol=0, atol=1e-9)
        torch.testing.assert_close(lattice.assignment_distance(p, g).double(), want, rtol=0, atol=1e-4)


@pytest.mark.parametrize("n", [12, 13])
def test_assignment_distance_large_n(n):
    """n = 12 is the largest dynamic programme; n = 13 takes the scipy fallback."""
    gen = torch.Generator().manual_seed(n)
    batch = 3 if n == 12 else 6
    positions = lattice.random_configurations(n, batch, generator=gen)
    goals = lattice.random_configurations(n, batch, generator=gen)
    # Half the goals: the same cell set as the configuration, relabelled (distance 0).
    perm = torch.rand(batch, n, generator=gen).argsort(-1)
    same = positions.gather(1, perm[..., None].expand(-1, -1, 3))
    goals[::2] = same[::2]
    got = lattice.assignment_distance(positions, goals, dtype=torch.float64)
    want = torch.tensor(
        [scipy_distance(a, b) for a, b in zip(positions.tolist(), goals.tolist(), strict=True)], dtype=torch.float64
    )
    torch.testing.assert_close(got, want, rtol=0, atol=1e-9)
    matched = lattice.matches_goal(positions, goals)
    assert matched[::2].all()
    assert torch.equal(matched, got == 0)
    got32 = lattice.assignment_distance(positions, goals)
    assert got32.dtype == torch.float32
    assert torch.equal(matched, got32 == 0)


def test_all_shapes_counts_and_validity():
    shapes = lattice.all_shapes(4)
    assert shapes.shape == (344, 4, 3)
    assert (shapes[:, 0] == 0).all()
    assert lattice.is_connected(shapes).all()
    keys = lattice.cell_keys(shapes).sort(-1).values
    assert torch.unique(keys, dim=0).shape[0] == 344
    assert lattice.all_shapes(3).shape[0] == 45  # 15 fixed tricubes x 3 cells


def test_random_growth_goals_avoid_start_and_are_valid():
    start = lattice.line_configuration(3)
    goals = lattice.random_growth_goals(3, 500, generator=torch.Generator().manual_seed(0), avoid=start)
    assert (goals[:, 0] == 0).all()
    assert lattice.is_connected(goals).all()
    assert not lattice.matches_goal(goals, start).any()


# --------------------------------------------------------------------------- properties

PROPERTY_SETTINGS = settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)


@st.composite
def configuration_batches(draw, min_n=2, max_n=7, batch=6):
    """A batch of connected labelled configurations: a random labelled growth shape or the
    paper's line, followed by a random walk of valid actions."""
    n = draw(st.integers(min_n, max_n))
    seed = draw(st.integers(0, 2**31 - 1))
    steps = draw(st.integers(0, 10))
    from_line = draw(st.booleans())
    gen = torch.Generator().manual_seed(seed)
    if from_line:
        positions = lattice.line_configuration(n).expand(batch, n, 3).clone()
    else:
        positions = lattice.random_configurations(n, batch, generator=gen)
    return random_walk(positions, steps, gen)


def _successors(positions: torch.Tensor):
    """Every valid (configuration index, action, next configuration) of a batch."""
    mask = lattice.valid_action_mask(positions)
    rows, actions = mask.nonzero(as_tuple=True)
    return rows, actions, lattice.apply_actions(positions[rows], actions)


@PROPERTY_SETTINGS
@given(configuration_batches())
def test_valid_actions_keep_configurations_valid(positions):
    n = positions.shape[-2]
    assert lattice.is_connected(positions).all()
    rows, actions, nxt = _successors(positions)
    assert lattice.is_connected(nxt).all()
    assert (nxt[:, 0] == 0).all(), "module 0 must stay at the origin"
    for config in nxt.tolist():
        cells = [tuple(c) for c in config]
        assert len(set(cells)) == n, f"two modules in one cell: {cells}"
        assert py_connected(cells)
    # A move always changes the labelled configuration; the no-op never does.
    moved = actions != lattice.noop_action(n)
    assert (nxt[moved] != positions[rows[moved]]).flatten(-2).any(-1).all()
    assert (nxt[~moved] == positions[rows[~moved]]).all()


@PROPERTY_SETTINGS
@given(configuration_batches())
def test_every_valid_move_has_a_valid_reverse(positions):
    n = positions.shape[-2]
    A = lattice.num_actions(n)
    rows, actions, nxt = _successors(positions)
    keep = actions != lattice.noop_action(n)
    rows, actions, nxt = rows[keep], actions[keep], nxt[keep]
    all_actions = torch.arange(A)
    back = lattice.apply_actions(nxt[:, None].expand(-1, A, n, 3), all_actions.expand(len(nxt), A))
    returns = (back == positions[rows][:, None]).flatten(-2).all(-1) & lattice.valid_action_mask(nxt)
    same_module = (all_actions // 48)[None, :] == (actions // 48)[:, None]
    missing = (~(returns & same_module).any(-1)).nonzero().flatten().tolist()
    assert not missing, [
        (positions[rows[m]].tolist(), int(actions[m])) for m in missing[:3]
    ]


@PROPERTY_SETTINGS
@given(configuration_batches())
def test_mask_equals_brute_force(positions):
    n = positions.shape[-2]
    configs = positions.tolist()
    expected = torch.tensor([py_mask(c) for c in configs])
    got = lattice.valid_action_mask(positions)
    diff = (got != expected).nonzero().tolist()
    assert not diff, f"mask differs at (config, action) {diff[:10]} for {configs[diff[0][0]] if diff else None}"
    assert torch.equal(lattice.cut_modules(positions), torch.tensor([py_cut(c) for c in configs]))
    # Types A and B alone (no cut check) against the table too.
    moves = lattice.valid_move_mask(positions)
    for b, config in enumerate(configs):
        cells = [tuple(c) for c in config]
        for i, m in enumerate(cells):
            others = set(cells[:i] + cells[i + 1 :])
            for k in range(48):
                disp, occupied, free = py_move(k)
                ok = all(_add(m, o) in others for o in occupied) and not any(_add(m, f) in others for f in free)
                assert bool(moves[b, i, k]) == ok, (config, i, k)
    # Displacements follow the table and the re-centring rule.
    rows, actions, nxt = _successors(positions)
    for r, a, q in zip(rows.tolist(), actions.tolist(), nxt.tolist(), strict=True):
        if a == lattice.noop_action(n):
            continue
        i, k = divmod(a, 48)
        cells = [tuple(c) for c in configs[r]]
        cells[i] = _add(cells[i], py_move(k)[0])
        origin = cells[0]
        assert [list(_add(c, _neg(origin))) for c in cells] == q


@st.composite
def cell_sets(draw):
    """Arbitrary distinct cells around the origin (module 0), often disconnected, and
    dense enough (radius 1: up to 12 of 27 cells) to exercise every swept-volume rule."""
    radius = draw(st.sampled_from([1, 2]))
    n = draw(st.integers(2, 12 if radius == 1 else 8))
    cell = st.tuples(*[st.integers(-radius, radius)] * 3).filter(lambda c: c != (0, 0, 0))
    return [(0, 0, 0)] + draw(st.lists(cell, min_size=n - 1, max_size=n - 1, unique=True))


@settings(max_examples=150, deadline=None, derandomize=True)
@given(cell_sets())
def test_rules_on_arbitrary_cell_sets(cells):
    positions = torch.tensor(cells)
    connected = py_connected(cells)
    assert bool(lattice.is_connected(positions)) == connected
    # Types A and B do not need a connected configuration.
    moves = lattice.valid_move_mask(positions)
    for i, m in enumerate(cells):
        others = set(cells[:i] + cells[i + 1 :])
        for k in range(48):
            _, occupied, free = py_move(k)
            ok = all(_add(m, o) in others for o in occupied) and not any(_add(m, f) in others for f in free)
            assert bool(moves[i, k]) == ok, (cells, i, k)
    if connected:
        assert lattice.cut_modules(positions).tolist() == py_cut(cells)
        assert lattice.valid_action_mask(positions).tolist() == py_mask(cells)


def _shape_counts(goals: torch.Tensor, n: int) -> torch.Tensor:
    """How often each of ``all_shapes(n)`` occurs among ``goals`` (every goal must be one)."""
    reference = lattice.cell_keys(lattice.all_shapes(n)).sort(-1).values
    drawn = lattice.cell_keys(goals).sort(-1).values
    unique, inverse = torch.unique(torch.cat([reference, drawn]), dim=0, return_inverse=True)
    assert len(unique) == len(reference)  # nothing outside the enumeration
    return torch.bincount(inverse[len(reference):], minlength=len(unique))


@pytest.mark.parametrize("n, base, per_shape", [(4, 2, 30), (5, 3, 12)])
def test_rejection_sampler_is_uniform_over_all_shapes(n, base, per_shape):
    from scipy.stats import chisquare

    count = per_shape * len(lattice.all_shapes(n))
    goals = lattice.rejection_uniform_shapes(n, count, torch.Generator().manual_seed(0), base=base)
    assert (goals[:, 0] == 0).all() and lattice.is_connected(goals).all()
    counts = _shape_counts(goals, n)
    assert (counts > 0).all()
    assert chisquare(counts.numpy()).pvalue > 1e-3


def test_rejection_sampler_without_its_rejection_step_is_not_uniform(monkeypatch):
    """The chi-square test above can fail: the growth proposal alone is far from uniform."""
    from scipy.stats import chisquare

    from msrs_torchrl.lattice import uniform

    monkeypatch.setattr(uniform, "_log_proposal_weight", lambda keys, m, steps: torch.full((len(keys),), -1e9, dtype=torch.float64))  # accept every proposal
    goals = lattice.rejection_uniform_shapes(4, 30 * 344, torch.Generator().manual_seed(0), base=2)
    assert chisquare(_shape_counts(goals, 4).numpy()).pvalue < 1e-6


def test_uniform_goals_above_the_enumerated_sizes_are_valid_and_avoid_the_start():
    start = lattice.line_configuration(9)
    goals = lattice.uniform_shape_goals(9, 40, torch.Generator().manual_seed(1), avoid=start)
    assert goals.shape == (40, 9, 3) and (goals[:, 0] == 0).all()
    assert lattice.is_connected(goals).all()
    assert not lattice.matches_goal(goals, start.expand_as(goals)).any()
    again = lattice.uniform_shape_goals(9, 40, torch.Generator().manual_seed(1), avoid=start)
    assert torch.equal(goals, again)  # seeded


@pytest.mark.parametrize("n, base", [(5, 3), (6, 4), (6, 5)])
def test_proposal_probabilities_of_all_shapes_sum_to_one(n, base):
    """The rejection sampler's exact proposal probability f(S) / N_m summed over every n-set is 1."""
    from msrs_torchrl.lattice import uniform

    keys = lattice.cell_keys(lattice.all_shapes(n))  # origin first
    steps = lattice.cell_keys(lattice.FACES) - lattice.cell_keys(torch.zeros(3, dtype=torch.int64))
    total = uniform._log_proposal_weight(keys, base, steps).exp().sum()
    assert float(total) == pytest.approx(len(lattice.all_shapes(base)), rel=1e-9)


def test_face_neighbour_counts_wall_in_the_centre_of_a_cube():
    from msrs_torchrl.lattice import face_neighbour_counts
    cube = torch.tensor([[x, y, z] for x in range(3) for y in range(3) for z in range(3)])
    counts = face_neighbour_counts(cube[None])[0]
    by_cell = {tuple(c): int(k) for c, k in zip(cube.tolist(), counts, strict=True)}
    assert by_cell[(1, 1, 1)] == 6 and by_cell[(0, 0, 0)] == 3 and by_cell[(1, 0, 0)] == 4 and by_cell[(1, 1, 0)] == 5
    assert face_neighbour_counts(cube).shape == (27,)  # no batch dimension works too


def _destinations_of_valid_actions(positions):
    """Per configuration, the set of cells some valid action of modules 1 to n - 1 moves a module
    into (module 0's moves shift the frame, which follows it)."""
    mask = lattice.valid_action_mask(positions)
    mask[:, : lattice.MOVES_PER_MODULE] = False
    out = []
    for row, valid in zip(positions, mask, strict=True):
        actions = valid.nonzero().squeeze(-1)
        after = lattice.apply_actions(row.expand(len(actions), -1, -1), actions)
        out.append({tuple(c) for c in after.reshape(-1, 3).tolist()} - {tuple(c) for c in row.tolist()})
    return out


def test_no_move_enters_a_walled_in_cell():
    """walled_in_cells counts the empty cells with six occupied face neighbours: by the move
    rules no valid action ends in one (every valid action tried)."""
    from msrs_torchrl.evaluation import displaced_module_pairs
    cube = [(x, y, z) for x in range(3) for y in range(3) for z in range(3)]
    hollow = torch.tensor([c for c in cube if c != (1, 1, 1)] + [(3, 1, 1)])[None]  # 27 modules
    goal = torch.tensor(cube)[None]
    assert lattice.walled_in_cells(hollow, goal).tolist() == [1]
    assert (1, 1, 1) not in _destinations_of_valid_actions(hollow)[0]
    opened = hollow.clone()
    opened[0, cube.index((1, 1, 2)) - 1] = torch.tensor([1, 1, 3])  # a wall lifted: the centre has a way in
    assert lattice.walled_in_cells(opened, goal).tolist() == [0] and lattice.walled_in_cells(goal, goal).tolist() == [0]
    # Goals with their most enclosed module moved out: where its cell is walled in, no way back.
    starts, goals = displaced_module_pairs(50, 6, torch.Generator().manual_seed(0))
    walled = lattice.walled_in_cells(starts, goals)
    assert (walled > 0).sum() >= 3  # most of them at 50 modules
    faces = lattice.FACES.tolist()
    for start, goal_cells, destinations, count in zip(starts, goals, _destinations_of_valid_actions(starts), walled, strict=True):
        occupied = {tuple(c) for c in start.tolist()}
        empty = [tuple(c) for c in goal_cells.tolist() if tuple(c) not in occupied]
        enclosed = [c for c in empty if all((c[0] + f[0], c[1] + f[1], c[2] + f[2]) in occupied for f in faces)]
        assert len(enclosed) == int(count) and not destinations & set(enclosed)
