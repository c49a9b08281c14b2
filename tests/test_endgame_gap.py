"""``experiments/endgame_gap.py``: the failed episodes replayed in one batch, their bounds
and the search's plans from the configurations they reached."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from msrs_torchrl.checkpoint import load_policy
from msrs_torchrl.evaluation import draw_pairs, replay_states, replay_valid_batch, run_episodes
from msrs_torchrl.planning import moves_lower_bound

CHECKPOINT = Path(__file__).resolve().parents[1] / "pretrained" / "factorised4_paper.pt"
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def eg(load_experiment):
    return load_experiment("endgame_gap")


def test_failed_episodes_replay_as_one_at_a_time(eg):
    policy = load_policy(CHECKPOINT, num_modules=7)
    starts, goals = draw_pairs(7, 6, torch.Generator().manual_seed(3))
    result = run_episodes(policy, starts, goals, 5, mode="sampled", seed=0)  # too short: all fail
    assert not result.success.any()
    together = replay_valid_batch(starts, result.actions)
    for i in range(6):
        assert (together[i] == replay_states(starts[i], result.actions[i])).all()


def test_records_hold_the_bounds_and_valid_plans_of_the_failures(eg):
    policy = load_policy(CHECKPOINT, num_modules=8)
    row = eg.measure(policy, 8, 6, "line", "sampled", steps=[0, 20, 36], every=4, beam=8, seed=2024)
    assert row["failed"] == len(row["failures"]) == round(6 * (1 - row["success"])) > 0
    starts, goals = draw_pairs(8, 6, torch.Generator().manual_seed(2024 + 8))
    for record in row["failures"]:
        i = record["pair"]
        assert record["bound_start"] == int(moves_lower_bound(starts[i:i + 1], goals[i:i + 1])[0])
        assert record["bound_min"] == min(record["bounds_every"]) > 0  # a failed episode never reaches its goal
        walls = record["empty_goal_cell_walls"]  # a failed episode ends with some goal cell empty
        assert walls and all(0 <= w <= 6 for w in walls) and len(walls) <= 8
        assert record["bounds_every"][(record["step_at_min"] - row["bounds_from"]) // 4] == record["bound_min"]
        # a plan is never shorter than the bound from where it starts
        assert all(a["plan"] is None or a["plan"] >= a["bound"] for a in record["at"].values())
    assert "| step |" in "\n".join(eg.summary(row))


def test_a_saved_run_redraws_its_table_and_figure_and_a_foreign_file_is_refused(eg, tmp_path, capsys):
    out = tmp_path / "gap.json"
    assert eg.main(["--modules", "6", "--pairs", "4", "--mode", "sampled", "--checkpoint", str(CHECKPOINT),
                    "--horizon", "12", "--steps", "6", "12", "--out", str(out)]) == 0
    assert out.with_suffix(".png").is_file()  # the figure beside --out
    row = json.loads(out.read_text())
    assert set(row["success_within"]) == {"12"} and row["horizon"] == 12 and row["steps"] == [6, 12]
    capsys.readouterr()
    assert eg.main(["--from-json", str(out), "--figure", str(tmp_path / "again.png")]) == 0
    assert "| 12 |" in capsys.readouterr().out and (tmp_path / "again.png").is_file()
    (tmp_path / "other.json").write_text("{}")
    with pytest.raises(SystemExit) as stop:
        eg.main(["--from-json", str(tmp_path / "other.json")])
    assert stop.value.code == 2 and "not an --out of this script" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:  # steps past the horizon
        eg.main(["--modules", "6", "--horizon", "12", "--steps", "20", "--checkpoint", str(CHECKPOINT)])
    assert stop.value.code == 2


@pytest.mark.parametrize("n", [6, 20, 50])
def test_walked_back_starts_are_valid_and_within_the_walk_of_their_goals(n):
    from msrs_torchrl import lattice
    from msrs_torchrl.evaluation import walked_back_pairs
    starts, goals = walked_back_pairs(n, 12, torch.Generator().manual_seed(n), moves=(3, 9))
    assert starts.shape == goals.shape == (12, n, 3)
    assert (starts[:, 0] == 0).all() and lattice.is_connected(starts).all()
    assert all(len({tuple(c) for c in s.tolist()}) == n for s in starts)  # no two modules in one cell
    bounds = moves_lower_bound(starts, goals)
    assert (bounds <= 9).all() and (bounds > 0).any()  # the walk back is a plan of at most 9 moves
    same, _ = walked_back_pairs(n, 4, torch.Generator().manual_seed(0), moves=(0, 0))
    assert lattice.matches_goal(same, walked_back_pairs(n, 4, torch.Generator().manual_seed(0), moves=(0, 0))[1]).all()
    with pytest.raises(ValueError, match="moves"):
        walked_back_pairs(n, 2, torch.Generator(), moves=(5, 2))


@pytest.mark.parametrize("n", [6, 20, 50])
def test_a_displaced_module_leaves_a_connected_start_one_module_from_its_goal(n):
    from msrs_torchrl import lattice
    from msrs_torchrl.evaluation import displaced_module_pairs
    starts, goals = displaced_module_pairs(n, 16, torch.Generator().manual_seed(n))
    assert (starts[:, 0] == 0).all() and lattice.is_connected(starts).all()
    assert ((starts != goals).any(-1).sum(-1) == 1).all()  # one module moved, module 0 not
    assert not lattice.matches_goal(starts, goals).any()
    apart = (goals[:, :, None] - goals[:, None]).abs().sum(-1)
    degree = (apart == 1).sum(-1)
    moved = (starts != goals).any(-1)
    movable = ~lattice.cut_modules(goals)
    movable[:, 0] = False
    # the moved one is among the most enclosed of the movable modules, and lands within reach
    assert (degree[moved] == torch.where(movable, degree, -1).amax(-1)).all()
    assert ((starts[moved] - goals[moved]).abs().sum(-1) <= 3).all()
    with pytest.raises(ValueError, match="reach"):
        displaced_module_pairs(n, 2, torch.Generator(), reach=1)


@pytest.mark.parametrize("kind", ["walked-back", "displaced"])
def test_the_control_is_recorded_and_summarised(eg, tmp_path, capsys, kind):
    out = tmp_path / "gap.json"
    assert eg.main(["--modules", "6", "--pairs", "2", "--mode", "sampled", "--checkpoint", str(CHECKPOINT),
                    "--horizon", "12", "--steps", "--control", kind, "--control-pairs", "8", "--walk-moves", "2", "6",
                    "--control-horizon", "30", "--out", str(out)]) == 0
    control = json.loads(out.read_text())["control"]
    assert control["kind"] == kind
    assert control["pairs"] == len(control["bounds"]) == len(control["plans"]) == len(control["solved"]) == 8
    assert control["success"] == sum(control["solved"]) / 8
    assert all(p is None or p >= b for b, p in zip(control["bounds"], control["plans"], strict=True))
    assert ("Control, 8 goals walked back 2-6" if kind == "walked-back" else "Control, 8 goals with their most enclosed")\
        in capsys.readouterr().out
    if kind == "displaced":  # the emptied cell has 1 to 6 face neighbours in its goal
        assert len(control["enclosure"]) == 8 and all(1 <= walls <= 6 for walls in control["enclosure"])
        assert eg.main(["--walls-figure", str(out), "--figure", str(tmp_path / "walls.png")]) == 0
        assert (tmp_path / "walls.png").is_file()
    else:  # the walled-in figure needs displaced-module runs
        with pytest.raises(SystemExit) as stop:
            eg.main(["--walls-figure", str(out), "--figure", str(tmp_path / "walls.png")])
        assert stop.value.code == 2 and "not --control displaced runs" in capsys.readouterr().err


def test_a_run_with_no_failure_says_so_in_its_figure(eg, tmp_path, monkeypatch):
    drawn = []
    monkeypatch.setattr(eg, "save_figure", lambda fig, out: drawn.append(fig) or out)
    row = {"modules": 20, "pairs": 5, "failed": 0, "failures": [], "horizon": 160, "every": 10, "mode": "guarded", "steps": []}
    eg.figure(row, tmp_path / "gap.png")
    assert [t.get_text() for t in drawn[0].axes[0].texts] == ["every episode reached the goal"]
