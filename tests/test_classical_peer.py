"""experiments/classical_peer.py without the peer's checkout: reading the peer's record format,
turning its pivots into our actions, checking them under our rules, the alignment's chaining,
and the subprocess plumbing (against a stand-in ``Configuration`` module written here). The
real peer runs only when ``MSRS_SUNG_CHECKOUT`` names a prepared checkout."""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import pytest
import torch

from msrs_torchrl import lattice

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def cp():
    spec = importlib.util.spec_from_file_location("classical_peer", ROOT / "experiments" / "classical_peer.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["classical_peer"] = module  # dataclasses look their module up by name
    spec.loader.exec_module(module)
    return module


# The peer's own output (2015 commit, Python 3 port) for the L tetromino below: every cube
# walks to the line above (2, 1, 0), the last one included.
L4 = [(0, 0, 0), (1, 0, 0), (2, 0, 0), (2, 1, 0)]
L4_RECORD = """3
['Cube[(1, 0, 0)]', 'Cube[(0, 0, 0)]', 'Cube[(2, 1, 0)]', 'Cube[(2, 0, 0)]']
Slice: ['Cube[(1, 0, 0)]', 'Cube[(0, 0, 0)]', 'Cube[(2, 1, 0)]', 'Cube[(2, 0, 0)]']
[Cube[(0, 0, 0)], Cube[(1, 1, 0)], (1, 0, 0), (0, 0, -1)]
[Cube[(1, 1, 0)], Cube[(2, 2, 0)], (2, 1, 0), (0, 0, -1)]
[Cube[(2, 2, 0)], Cube[(3, 1, 0)], (2, 1, 0), (0, 0, -1)]
[Cube[(3, 1, 0)], ]
[Cube[(3, 1, 0)], Cube[(2, 1, 1)], (2, 1, 0), (0, -1, 0)]
[Cube[(2, 1, 1)], ]
[Cube[(1, 0, 0)], Cube[(1, 1, 0)], (2, 1, 0), (0, 0, -1)]
[Cube[(1, 1, 0)], Cube[(2, 2, 0)], (2, 1, 0), (0, 0, -1)]
[Cube[(2, 2, 0)], Cube[(3, 1, 0)], (2, 1, 0), (0, 0, -1)]
[Cube[(3, 1, 0)], ]
[Cube[(3, 1, 0)], Cube[(3, 1, 1)], (2, 1, 1), (0, -1, 0)]
[Cube[(3, 1, 1)], Cube[(2, 1, 2)], (2, 1, 1), (0, -1, 0)]
[Cube[(2, 1, 2)], ]
[Cube[(2, 0, 0)], Cube[(1, 1, 0)], (2, 1, 0), (0, 0, -1)]
[Cube[(1, 1, 0)], Cube[(2, 2, 0)], (2, 1, 0), (0, 0, -1)]
[Cube[(2, 2, 0)], Cube[(3, 1, 0)], (2, 1, 0), (0, 0, -1)]
[Cube[(3, 1, 0)], ]
[Cube[(3, 1, 0)], Cube[(3, 1, 1)], (2, 1, 1), (0, -1, 0)]
[Cube[(3, 1, 1)], Cube[(3, 1, 2)], (2, 1, 2), (0, -1, 0)]
[Cube[(3, 1, 2)], Cube[(2, 1, 3)], (2, 1, 2), (0, -1, 0)]
[Cube[(2, 1, 3)], ]
[Cube[(2, 1, 0)], Cube[(2, 2, 1)], (2, 1, 1), (1, 0, 0)]
[Cube[(2, 2, 1)], Cube[(2, 2, 2)], (2, 1, 2), (1, 0, 0)]
[Cube[(2, 2, 2)], Cube[(2, 2, 3)], (2, 1, 3), (1, 0, 0)]
[Cube[(2, 2, 3)], Cube[(2, 1, 4)], (2, 1, 3), (1, 0, 0)]
[Cube[(2, 1, 4)], ]
"""
L4_LINE = {(2, 1, 1), (2, 1, 2), (2, 1, 3), (2, 1, 4)}


def test_parse_record_reads_every_pivot_and_skips_the_rest(cp):
    pivots = cp.parse_record(L4_RECORD)
    assert len(pivots) == 19  # 4 + 5 + 6 + 4 pivots for the four cubes
    assert pivots[0] == ((0, 0, 0), (1, 1, 0))
    assert pivots[-1] == ((2, 2, 3), (2, 1, 4))
    assert cp.apply_pivots(L4, pivots) == L4_LINE
    assert cp.line_of(L4_LINE) == (2, (2, 1, 1))
    with pytest.raises(ValueError):
        cp.parse_record("3\n[]\n[Cube[(0, 0, 0)], nonsense]\n")


def shifted(pivots, by):
    """``pivots`` translated by ``-by``."""
    return [(tuple(f - b for f, b in zip(frm, by)), tuple(t - b for t, b in zip(to, by))) for frm, to in pivots]


def test_pivots_become_our_legal_actions(cp):
    from msrs_torchrl.evaluation import replay_states

    start = torch.tensor(L4)
    pivots = cp.parse_record(L4_RECORD)
    actions = cp.pivots_to_actions(start, pivots)
    assert len(actions) == len(pivots)
    visited = replay_states(start, actions)  # raises on a forbidden action
    module0_end = torch.tensor(cp.track((0, 0, 0), pivots))
    assert bool(lattice.matches_goal(visited[-1], torch.tensor(sorted(L4_LINE)) - module0_end))
    # each action is the peer's pivot: the module on `from`, displaced by `to - from`
    positions = start.clone()
    for action, (frm, to) in zip(actions, pivots):
        module, move = divmod(action, lattice.MOVES_PER_MODULE)
        assert positions[module].tolist() == list(frm)
        assert (positions[module] + lattice.MOVE_DISPLACEMENTS[move]).tolist() == list(to)
        positions[module] = torch.tensor(to)


def test_forbidden_pivots_are_caught(cp):
    start = torch.tensor(L4)
    with pytest.raises(cp.IllegalMove, match="no module"):
        cp.pivots_to_actions(start, [((5, 5, 5), (5, 5, 6))])
    with pytest.raises(cp.IllegalMove, match="none of our moves"):
        cp.pivots_to_actions(start, [((0, 0, 0), (0, 0, 2))])
    # (1, 0, 0) is a cut module: all its moves are forbidden
    with pytest.raises(cp.IllegalMove, match="forbidden"):
        cp.pivots_to_actions(start, [((1, 0, 0), (1, 1, 0))])
    # a peer "transfer" move: (0,0,0) -> (-1,0,0), away from its pivot (1,0,0), with (-1,1,0)
    # occupied and (0,1,0) free: no pivot of ours makes it
    ring = torch.tensor([(0, 0, 0), (1, 0, 0), (1, 1, 0), (1, 2, 0), (0, 2, 0), (-1, 2, 0), (-1, 1, 0)])
    with pytest.raises(cp.IllegalMove, match="forbidden"):
        cp.pivots_to_actions(ring, [((0, 0, 0), (-1, 0, 0))])


def test_reversed_pivots_undo_a_plan(cp):
    pivots = cp.parse_record(L4_RECORD)
    line = torch.tensor([cp.track(c, pivots) for c in L4])  # labelled: cube i of L4 is module i
    back = shifted(cp.reverse_pivots(pivots), line[0].tolist())
    actions = cp.pivots_to_actions(line - line[0], back)
    assert len(actions) == len(pivots)
    assert cp.check_plan(line - line[0], torch.tensor(L4), actions)


def test_rotations_and_frames_round_trip(cp):
    assert len(cp.ROTATIONS) == 24
    assert len({tuple(r.flatten().tolist()) for r in cp.ROTATIONS}) == 24
    assert torch.equal(cp.ROTATIONS[0], torch.eye(3, dtype=torch.int64))
    cells = torch.tensor(L4) - torch.tensor(L4[2])
    for rotation in cp.ROTATIONS:
        peer_cells, shift = cp.to_peer_frame(cells, rotation)
        assert min(min(c) for c in peer_cells) == 0
        back = cp.from_peer_frame([(tuple(peer_cells[0]), tuple(peer_cells[1]))], rotation, shift)
        assert back == [(tuple(cells[0].tolist()), tuple(cells[1].tolist()))]


def test_compose_chains_start_line_goal_with_module0_on_the_goal_origin(cp):
    start = goal = torch.tensor(L4)  # module 0 on (0, 0, 0), the goal's origin
    pivots = cp.parse_record(L4_RECORD)
    flat = cp.Flattening(0, pivots, cp.line_of(cp.apply_pivots(L4, pivots)), 0.0)
    composed = cp.compose(start, goal, flat, flat)
    assert composed is not None and len(composed) == 2 * len(pivots)
    assert cp.check_plan(start, goal, cp.pivots_to_actions(start, composed))
    # the same shape with its origin on L4[1]: the goal's origin cube is not module 0's
    other = torch.tensor(L4) - torch.tensor(L4[1])
    other_pivots = shifted(pivots, L4[1])
    flat_other = cp.Flattening(0, other_pivots, cp.line_of(cp.apply_pivots(other.tolist(), other_pivots)), 0.0)
    assert cp.compose(start, other, flat, flat_other) is None


FAKE_CONFIGURATION = '''
class Configuration:
    """Stand-in for the peer: rejects configurations holding (5, 5, 5), writes a fixed record."""
    RECORD = None
    def __init__(self, cells, ispar=False, dodraw=False, dosave=False, saveprefix=""):
        import ConfigDraw  # the real one imports pygame at module level: the stub must be found
        self.cells, self.dosave, self.prefix = list(cells), dosave, saveprefix
    def verify_configuration(self):
        return (0, 1) if (5, 5, 5) in self.cells else None
    def flatten(self):
        print("Configuration valid!")
        if self.dosave:
            open(self.prefix + "_steps.record", "w").write(open(RECORD_PATH).read())
        return True
'''


def test_subprocess_plumbing_with_a_stand_in_peer(cp, tmp_path):
    fake = tmp_path / "fake_peer"
    fake.mkdir()
    (fake / "record.txt").write_text(L4_RECORD)
    (fake / "Configuration.py").write_text(f"RECORD_PATH = {str(fake / 'record.txt')!r}\n" + FAKE_CONFIGURATION)
    (fake / "ConfigDraw.py").write_text("import pygame\nfrom pygame.locals import *\nKEYS = [pygame.K_LEFT, pygame.K_UP]\n")
    ok = cp.peer_admissible(fake, torch.tensor([L4, [(5, 5, 5), (0, 0, 0), (1, 0, 0), (2, 0, 0)]]), sys.executable)
    assert ok == [True, False]
    results, records = cp.run_peer(fake, [{"name": "s0", "cells": [list(c) for c in L4], "flatten": True}], sys.executable, 10)
    assert results["s0"]["flattened"] and results["s0"]["seconds"] >= 0
    assert cp.parse_record(records["s0"]) == cp.parse_record(L4_RECORD)


@pytest.mark.skipif(not os.environ.get("MSRS_SUNG_CHECKOUT"), reason="needs a prepared peer checkout (MSRS_SUNG_CHECKOUT)")
def test_real_peer_plan_is_legal(cp):
    checkout = Path(os.environ["MSRS_SUNG_CHECKOUT"])
    start = torch.tensor(L4)
    goal = torch.tensor([(0, 0, 0), (0, 1, 0), (0, 2, 0), (1, 2, 0)])
    plan = cp.peer_plan(checkout, start, goal, sys.executable, 30)
    assert plan.error is None, plan.error
    assert cp.check_plan(start, goal, plan.actions)
