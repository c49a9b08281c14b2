"""``experiments/pathfinder.py``: the translation of our pairs into Pathfinder's files, and (where a
built Pathfinder binary is at ``MSRS_PATHFINDER``, default
``/work/peers/pathfinder/build/Pathfinder``; skipped otherwise) its optimal lengths against ours."""

from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path

import pytest
import torch

from msrs_torchrl import lattice
from msrs_torchrl.planning import shortest_path

ROOT = Path(__file__).resolve().parents[1]
PATHFINDER = Path(os.environ.get("MSRS_PATHFINDER", "/work/peers/pathfinder/build/Pathfinder"))
_spec = importlib.util.spec_from_file_location("pathfinder_experiment", ROOT / "experiments" / "pathfinder.py")
pf = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(pf)

START = lattice.line_configuration(4)  # module 0 at the origin
SQUARE = torch.tensor([[0, 0, 0], [0, 1, 0], [1, 1, 0], [1, 0, 0]])


def test_world_goal_is_the_goal_shifted_by_module_0s_displacement():
    gen = torch.Generator().manual_seed(3)
    goals = lattice.sample_goals("uniform", 5, 6, gen)
    start = lattice.line_configuration(5)
    for goal in goals:
        actions = shortest_path(start, goal)
        t = torch.tensor(pf.module0_displacement(start, actions))
        world = pf.world_goal(start, actions)
        assert world[0].tolist() == t.tolist()
        assert sorted(map(tuple, world.tolist())) == sorted(map(tuple, (goal + t).tolist()))


@pytest.mark.parametrize("variant", pf.VARIANTS)
def test_pathfinder_files(variant):
    t = [1, -2, 0]
    init, fin = pf.pathfinder_files(START, SQUARE, t, variant)
    cells_s = [m["position"] for m in init["modules"]]
    cells_g = [m["position"] for m in fin["modules"]]
    # one translation for both: the union's minimum corner is 0, and the shift between them is kept
    union = torch.tensor(cells_s + cells_g)
    assert union.min(0).values.tolist() == [0, 0, 0]
    offset = torch.tensor(cells_s[0]) - START[0]
    assert sorted(map(tuple, (torch.tensor(cells_g) - offset).tolist())) == sorted(
        map(tuple, (SQUARE + torch.tensor(t)).tolist()))
    colours = [m.get("properties", {}).get("colorProperty", {}).get("color") for m in init["modules"]]
    home = (torch.tensor(t) + offset).tolist()
    goal_colours = {tuple(m["position"]): m.get("properties", {}).get("colorProperty", {}).get("color")
                    for m in fin["modules"]}
    if variant.startswith("colour"):
        assert colours == ["red", "black", "black", "black"]
        assert [c for c, col in goal_colours.items() if col == "red"] == [tuple(home)]
    else:
        assert set(colours) == {None}
    statics = [m["static"] for m in init["modules"]], [tuple(m["position"]) for m in fin["modules"] if m["static"]]
    if variant == "static0":
        assert statics == ([True, False, False, False], [tuple(home)])
    else:
        assert statics == ([False] * 4, [])


def test_pivot_moves_are_pathfinders_own_file():
    shipped = Path("/work/peers/pathfinder/Moves/Pivot.json")
    if not shipped.is_file():
        pytest.skip("no Pathfinder checkout at /work/peers/pathfinder")
    assert json.loads(shipped.read_text()) == pf.PIVOT_MOVES


@pytest.mark.skipif(not PATHFINDER.is_file(), reason="no Pathfinder binary at MSRS_PATHFINDER")
def test_pathfinder_lengths_equal_ours_with_module_0_coloured_and_the_goal_at_t_star(tmp_path):
    (tmp_path / "moves").mkdir()
    (tmp_path / "moves" / "Pivot.json").write_text(json.dumps(pf.PIVOT_MOVES))
    gen = torch.Generator().manual_seed(0)
    starts = lattice.sample_starts("random", 4, 4, gen)
    goals = lattice.sample_goals("uniform", 4, 4, gen, avoid=starts)
    for start, goal in zip(starts, goals):
        ours = pf.ours_bfs(start, goal)
        theirs = pf.run_pathfinder(PATHFINDER, start, goal, ours["t_star"], "colour_tstar", "A*", 60, 4, tmp_path)
        assert theirs["solved"] and theirs["length"] == ours["length"], (ours, theirs)
