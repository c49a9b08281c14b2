"""The table-driven lattice equals the reference implementation exactly: mask, moves, cut
modules and distance, on the conformance vectors and on random configurations of every n."""

from __future__ import annotations

import itertools

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from msrs_torchrl import lattice
from msrs_torchrl.lattice import geometry, reference, tables

SETTINGS = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)


def assert_same_lattice(positions: torch.Tensor, goals: torch.Tensor | None = None) -> None:
    """Every public function equals its reference on ``positions`` (and ``goals``), bit for bit."""
    assert torch.equal(lattice.valid_action_mask(positions), reference.reference_valid_action_mask(positions))
    assert torch.equal(lattice.valid_move_mask(positions), reference.reference_valid_move_mask(positions))
    assert torch.equal(lattice.cut_modules(positions), reference.reference_cut_modules(positions))
    if goals is not None:
        for dtype in (torch.float32, torch.float64):
            got = lattice.assignment_distance(positions, goals, dtype=dtype)
            want = reference.reference_assignment_distance(positions, goals, dtype=dtype)
            assert got.dtype == dtype and torch.equal(got, want), dtype


def test_conformance_vectors_through_both_paths(conformance_vectors):
    by_n = {}
    for row in conformance_vectors:
        by_n.setdefault(row["n"], []).append(row)
    for _, rows in sorted(by_n.items()):
        positions = torch.tensor([r["positions"] for r in rows])
        goals = torch.tensor([r["goal"] for r in rows])
        assert torch.equal(lattice.valid_action_mask(positions), torch.tensor([r["mask"] for r in rows], dtype=torch.bool))
        assert_same_lattice(positions, goals)
        # every successor too: a wider sample of configurations and their distances
        starts, actions = zip(*[(r["positions"], int(a)) for r in rows for a in r["next"]], strict=True)
        successors = lattice.apply_actions(torch.tensor(starts), torch.tensor(actions))
        assert_same_lattice(successors, goals[torch.tensor([i for i, r in enumerate(rows) for _ in r["next"]])])


def reference_walk(positions: torch.Tensor, steps: int, generator: torch.Generator) -> torch.Tensor:
    """Random valid actions chosen with the reference mask (the no-op rarely)."""
    for _ in range(steps):
        weights = reference.reference_valid_action_mask(positions).double()
        weights[..., -1] = 1e-3
        positions = lattice.apply_actions(positions, torch.multinomial(weights, 1, generator=generator).squeeze(-1))
    return positions


@st.composite
def configurations_and_goals(draw, min_n=2, max_n=16, batch=8):
    """Connected labelled configurations (random growth or the line, then a random walk) of
    every supported n, with random-growth goals."""
    n = draw(st.integers(min_n, max_n))
    gen = torch.Generator().manual_seed(draw(st.integers(0, 2**31 - 1)))
    if draw(st.booleans()):
        positions = lattice.line_configuration(n).expand(batch, n, 3).clone()
    else:
        positions = lattice.random_configurations(n, batch, generator=gen)
    positions = reference_walk(positions, draw(st.integers(0, 12)), gen)
    return positions, lattice.random_growth_goals(n, batch, generator=gen)


@SETTINGS
@given(configurations_and_goals())
def test_random_configurations_through_both_paths(data):
    positions, goals = data
    n = positions.shape[-2]
    assert_same_lattice(positions, goals if n <= reference.DP_MAX_MODULES else None)


@pytest.mark.parametrize("n", [6, 7, 8, 9])
def test_every_table_kind_on_a_larger_batch(n):
    """n = 6: cut table; 7, 8: connectivity of G - i; 9: the reference's hops."""
    gen = torch.Generator().manual_seed(n)
    positions = reference_walk(lattice.random_configurations(n, 256, generator=gen), 6, gen)
    positions = torch.cat([positions, lattice.line_configuration(n)[None]])
    goals = lattice.random_growth_goals(n, len(positions), generator=gen)
    assert_same_lattice(positions, goals)


@SETTINGS
@given(configurations_and_goals(max_n=12, batch=4))
def test_apply_actions_equal_the_reference(data):
    """Every action of every configuration, the no-op and beyond-range no-ops included."""
    positions, _ = data
    B, n, _ = positions.shape
    actions = torch.arange(lattice.num_actions(n) + 3)
    every = positions[:, None].expand(B, len(actions), n, 3)
    want = reference.reference_apply_actions(every, actions.expand(B, -1))
    assert torch.equal(lattice.apply_actions(every, actions.expand(B, -1)), want)
    assert torch.equal(lattice.apply_actions(positions[0], actions[5]), want[0, 5])  # unbatched


@pytest.mark.parametrize("n", [2, 3, 4, 6, 8, 16])
def test_goal_growth_draws_like_the_reference(n):
    """Same goals and the generator left in the same state, with and without goals to avoid."""
    avoids = [None, lattice.line_configuration(n), lattice.random_growth_goals(n, 300, generator=torch.Generator().manual_seed(n))]
    for seed, avoid in enumerate(avoids):
        for batch in (1, 300):
            a, b = torch.Generator().manual_seed(seed), torch.Generator().manual_seed(seed)
            goals = lattice.random_growth_goals(n, batch, generator=a, avoid=None if avoid is None else avoid[:batch] if avoid.dim() == 3 else avoid)
            want = reference.reference_random_growth_goals(n, batch, generator=b, avoid=None if avoid is None else avoid[:batch] if avoid.dim() == 3 else avoid)
            assert torch.equal(goals, want)
            assert torch.equal(a.get_state(), b.get_state())


@st.composite
def scattered_cells(draw):
    """Distinct cells around the origin, often disconnected, dense (radius 1) or spread out
    (coordinates beyond n - 1, so the tables take a wider span)."""
    radius = draw(st.sampled_from([1, 2, 5]))
    n = draw(st.integers(2, 12 if radius == 1 else 9))
    cell = st.tuples(*[st.integers(-radius, radius)] * 3).filter(lambda c: c != (0, 0, 0))
    return torch.tensor([(0, 0, 0)] + draw(st.lists(cell, min_size=n - 1, max_size=n - 1, unique=True)))


@settings(max_examples=80, deadline=None, derandomize=True)
@given(scattered_cells(), st.randoms(use_true_random=False))
def test_arbitrary_cell_sets_through_both_paths(cells, rnd):
    """Types A and B and the distance do not need a connected configuration."""
    assert torch.equal(lattice.valid_move_mask(cells), reference.reference_valid_move_mask(cells))
    goal = cells[torch.tensor(rnd.sample(range(len(cells)), len(cells)))] + torch.tensor([rnd.randint(-2, 2), 0, 1])
    for dtype in (torch.float32, torch.float64):
        assert torch.equal(
            lattice.assignment_distance(cells, goal, dtype), reference.reference_assignment_distance(cells, goal, dtype)
        )
    if bool(lattice.is_connected(cells)):
        assert_same_lattice(cells)


def test_coordinates_beyond_the_tables_fall_back_to_the_reference():
    far = tables.MAX_TABLE_SPAN + 3
    cells = torch.tensor([[0, 0, 0], [0, far, 0], [0, far + 1, 0], [1, far + 1, 0]])
    assert tables.coordinate_span(4, cells) > tables.MAX_TABLE_SPAN
    assert torch.equal(lattice.valid_move_mask(cells), reference.reference_valid_move_mask(cells))
    goal = torch.tensor([[0, 0, 0], [far, 0, 0], [0, 1, 0], [0, 0, 1]])
    assert torch.equal(lattice.assignment_distance(cells, goal), reference.reference_assignment_distance(cells, goal))


def test_shapes_broadcast_goals_and_empty_batches():
    gen = torch.Generator().manual_seed(0)
    positions = lattice.random_configurations(5, 12, generator=gen).reshape(3, 4, 5, 3)
    goal = lattice.random_growth_goals(5, 1, generator=gen)[0]
    assert torch.equal(lattice.valid_action_mask(positions), reference.reference_valid_action_mask(positions))
    assert lattice.valid_action_mask(positions).shape == (3, 4, 241)
    assert torch.equal(lattice.assignment_distance(positions, goal), reference.reference_assignment_distance(positions, goal))
    assert lattice.assignment_distance(positions, goal).shape == (3, 4)
    empty = torch.zeros(0, 5, 3, dtype=torch.int64)
    assert lattice.valid_action_mask(empty).shape == (0, 241)
    assert lattice.cut_modules(empty).shape == (0, 5)
    assert lattice.assignment_distance(empty, empty).shape == (0,)


# --------------------------------------------------------------------------- the tables themselves


def _python_connected(n: int, edges: set[tuple[int, int]], removed: int | None = None) -> bool:
    kept = [v for v in range(n) if v != removed]
    seen, frontier = {kept[0]}, [kept[0]]
    while frontier:
        v = frontier.pop()
        for a, b in edges:
            for x, y in ((a, b), (b, a)):
                if x == v and y != removed and y not in seen:
                    seen.add(y)
                    frontier.append(y)
    return len(seen) == len(kept)


@pytest.mark.parametrize("n", [3, 4, 5])
def test_cut_and_connected_tables_on_every_graph(n):
    """All graphs, not only contact graphs (which are bipartite): the tables hold for any."""
    pairs = tables.module_pairs(n)
    cut, connected = tables.cut_table(n), tables.connected_table(n)
    for word in range(1 << len(pairs)):
        edges = {pair for p, pair in enumerate(pairs) if word >> p & 1}
        assert bool(connected[word]) == _python_connected(n, edges)
        assert cut[word].tolist() == [not _python_connected(n, edges, i) for i in range(n)]


def test_minus_one_weights_renumber_the_rest():
    n = 5
    pairs = tables.module_pairs(n)
    weights = tables.minus_one_pair_weights(n)
    for word in range(0, 1 << len(pairs), 37):
        contacts = torch.tensor([float(word >> p & 1) for p in range(len(pairs))])
        rest = (weights @ contacts).long().tolist()
        for i in range(n):
            kept = [v for v in range(n) if v != i]
            want = sum(
                1 << q
                for q, (a, b) in enumerate(itertools.combinations(range(n - 1), 2))
                if (kept[a], kept[b]) in {pair for p, pair in enumerate(pairs) if word >> p & 1}
            )
            assert rest[i] == want


def test_move_chunk_tables_decide_every_single_move():
    """Each move alone: its word is valid exactly with its occupied cells set and free cells clear."""
    low = (1 << tables.CHUNK_BITS) - 1
    chunk_tables = tables.move_chunk_tables().tolist()  # (chunks, 2^CHUNK_BITS)

    def valid(word: int) -> int:
        out = -1
        for c, table in enumerate(chunk_tables):
            out &= table[word >> (c * tables.CHUNK_BITS) & low]
        return out & ((1 << 48) - 1)

    bit = {offset: b for b, offset in enumerate(tables.PAIR_OFFSETS)}
    for k in range(48):
        weights = geometry.SWEPT_WEIGHTS[:, k]
        occupied = sum(1 << bit[tuple(o)] for o, w in zip(geometry.SWEPT_OFFSETS.tolist(), weights, strict=True) if w < 0)
        free = [bit[tuple(o)] for o, w in zip(geometry.SWEPT_OFFSETS.tolist(), weights, strict=True) if w > 0]
        assert valid(occupied) >> k & 1
        for f in free:
            assert not valid(occupied | 1 << f) >> k & 1
        assert not valid(occupied & (occupied - 1)) >> k & 1  # one required cell missing
