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
