"""``experiments/distill_search.py``: searched plans labelled move by move, behaviour cloning
on them, DAgger-style hand-over states, and a run that resumes after a stop."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from torch.distributions import kl_divergence

from msrs_torchrl import lattice
from msrs_torchrl.checkpoint import load_policy

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINT = ROOT / "pretrained" / "factorised4_paper.pt"
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def ds(load_experiment):
    return load_experiment("distill_search")


def test_labelled_plans_are_the_searched_moves_state_by_state(ds):
    policy = load_policy(CHECKPOINT, num_modules=5)
    starts, goals = ds.draw_mixed(5, 6, torch.Generator().manual_seed(1))
    assert (starts[:3] == lattice.line_configuration(5)).all() and not (starts[3:] == starts[0]).all()
    data, failed = ds.labelled_plans(policy, starts, goals, beam=8, max_depth=40)
    assert failed == 0 and data.shape[0] > 0
    assert (data["action_mask"] == lattice.valid_action_mask(data["positions"])).all()
    assert data["action_mask"].gather(1, data["action"][:, None]).all()  # every labelled move is allowed
    after = lattice.apply_actions(data["positions"], data["action"])
    same_plan = (data["desired_goal"][1:] == data["desired_goal"][:-1]).flatten(1).all(1)
    follows = (after[:-1] == data["positions"][1:]).flatten(1).all(1)
    arrives = lattice.matches_goal(after, data["desired_goal"])
    # within a plan each move leads to the next state; a plan ends at its goal
    assert (follows | arrives[:-1]).all() and arrives[-1]
    assert int(arrives.sum()) == 6 and (follows[same_plan] | arrives[:-1][same_plan]).all()


def test_handover_states_are_valid_configurations_the_policy_reached(ds):
    policy = load_policy(CHECKPOINT, num_modules=6)
    starts, goals = ds.draw_mixed(6, 10, torch.Generator().manual_seed(2))
    states, kept_goals = ds.handover_states(policy, starts, goals, 8, torch.Generator().manual_seed(3))
    assert states.shape[0] == kept_goals.shape[0] <= 10
    lattice.validate_configurations(states, 6, "states", require_module0_at_origin=True)  # raises if not
    assert not lattice.matches_goal(states, kept_goals).any()  # the solved pairs are dropped
    assert not (states == starts[: states.shape[0]]).flatten(1).all(1).all()  # it moved


def test_behaviour_cloning_raises_the_likelihood_of_the_searched_moves(ds):
    actor = load_policy(CHECKPOINT, num_modules=5)
    starts, goals = ds.draw_mixed(5, 8, torch.Generator().manual_seed(4))
    data, _ = ds.labelled_plans(actor, starts, goals, beam=8, max_depth=40)
    optimizer = torch.optim.Adam(ds.actor_network(actor).parameters(), lr=1e-3)
    first = ds.clone_epochs(actor, optimizer, data, 1, 16, torch.Generator().manual_seed(0))
    later = ds.clone_epochs(actor, optimizer, data, 5, 16, torch.Generator().manual_seed(0))
    assert later < 0.8 * first


def test_a_run_writes_a_policy_file_and_resumes(ds, tmp_path, capsys):
    out = tmp_path / "run"
    args = ["--modules", "4", "--checkpoint", str(CHECKPOINT), "--out", str(out), "--pairs", "6",
            "--eval-pairs", "4", "--epochs", "1", "--beam", "8"]
    assert ds.main([*args, "--rounds", "2"]) == 0
    history = json.loads((out / "history.json").read_text())
    assert [r["round"] for r in history["rounds"]] == [0, 1, 2]
    frames = history["rounds"][-1]["frames"]
    assert frames == torch.load(out / "dataset.pt", weights_only=False)[4].shape[0] > 0  # {module count: plans}
    assert (out / "optimizer.pt").is_file()  # a resume goes on with Adam's moments
    for name in ("policy.pt", "best.pt"):
        load_policy(out / name, num_modules=7)  # a policy file, served at any module count
    with pytest.raises(SystemExit) as stop:  # the run is there: not started again over it
        ds.main([*args, "--rounds", "2"])
    assert stop.value.code == 2 and "--resume" in capsys.readouterr().err
    assert ds.main([*args, "--rounds", "3", "--resume", "--lr", "5e-5"]) == 0
    history = json.loads((out / "history.json").read_text())
    assert [r["round"] for r in history["rounds"]] == [0, 1, 2, 3] and history["rounds"][-1]["frames"] > frames
    saved = torch.load(out / "optimizer.pt", weights_only=False)  # the moments go on, the rate is the new --lr
    assert {g["lr"] for g in saved["param_groups"]} == {5e-5} and saved["state"]
    config = load_policy(out / "policy.pt").config  # says what it was trained on, and how
    assert config["env"]["start"] == "mixed" and config["env"]["num_modules"] == 4
    assert config["distill"]["rounds"] == 3 and config["distill"]["from"] == str(CHECKPOINT)
    # the first settings kept, what the resumed command changed from the round it holds
    assert config["distill"]["lr"] == 1e-4 and config["distill"]["resumed"] == [{"from_round": 3, "lr": 5e-5}]
    with pytest.raises(SystemExit) as stop:
        ds.main([*args, "--out", str(tmp_path / "none"), "--resume"])
    assert stop.value.code == 2 and "missing" in capsys.readouterr().err


def test_failure_states_are_configurations_of_the_failed_episodes(ds):
    policy = load_policy(CHECKPOINT, num_modules=8)
    starts, goals = ds.draw_mixed(8, 12, torch.Generator().manual_seed(5))
    horizon = 4  # too short for most pairs: failures in both modes
    states, kept_goals, failures = ds.failure_states(policy, starts, goals, horizon, 3, torch.Generator().manual_seed(6), 0,
                                                     after=0.5)
    assert set(failures) == {"loop_free", "sampled"} and sum(failures.values()) > 0
    assert states.shape[0] == kept_goals.shape[0] == 3 * sum(failures.values())
    lattice.validate_configurations(states, 8, "states", require_module0_at_origin=True)  # raises if not
    assert not lattice.matches_goal(states, kept_goals).any()  # a failed episode never reaches its goal
    # each one lies on the second half of its failed episode, replayed move by move (loop-free
    # failures first, then sampled)
    from msrs_torchrl.evaluation import replay_states, run_episodes
    picked = iter(states)
    for mode in ("loop_free", "sampled"):
        result = run_episodes(policy, starts, goals, horizon, mode=mode, seed=0)
        for i in (~result.success).nonzero().flatten().tolist():
            visited = replay_states(starts[i], result.actions[i])
            for _ in range(3):
                assert (visited[horizon // 2:] == next(picked)).flatten(1).all(1).any()


def test_several_sizes_distil_into_one_network_and_resume(ds, tmp_path, capsys):
    out = tmp_path / "sizes"
    args = ["--modules", "5", "--also-modules", "4", "--checkpoint", str(CHECKPOINT), "--out", str(out), "--pairs", "4",
            "--also-pairs", "4", "--eval-pairs", "4", "--epochs", "1", "--beam", "8", "--handover", "failures",
            "--probe-pairs", "8"]
    assert ds.main([*args, "--rounds", "1"]) == 0
    data = torch.load(out / "dataset.pt", weights_only=False)
    assert set(data) == {4, 5} and all(part["positions"].shape[1] == m for m, part in data.items())
    row = json.loads((out / "history.json").read_text())["rounds"][-1]
    assert {"m4_line_sampled", "m4_line_loop_free", "m4_frames", "probe_sampled_failed"} <= set(row)
    assert row["frames"] == data[5].shape[0] and row["m4_frames"] == data[4].shape[0]
    assert ds.main([*args, "--rounds", "2", "--resume"]) == 0
    assert torch.load(out / "dataset.pt", weights_only=False)[4].shape[0] > data[4].shape[0]
    assert load_policy(out / "policy.pt").config["distill"]["also_modules"] == [4]
    # another run's labelled plans as the starting dataset, at its own or another module count
    again = ["--checkpoint", str(CHECKPOINT), "--pairs", "2", "--eval-pairs", "2", "--epochs", "1", "--beam", "8"]
    assert ds.main(["--modules", "5", "--out", str(tmp_path / "more"), "--dataset", str(out / "dataset.pt"), *again]
                   + ["--rounds", "1"]) == 0
    assert torch.load(tmp_path / "more" / "dataset.pt", weights_only=False)[5].shape[0] > data[5].shape[0]
    # a run from a distilled policy says so, and keeps what that one was trained with
    assert ds.main(["--modules", "5", "--out", str(tmp_path / "again"), *again[2:], "--checkpoint", str(out / "policy.pt"),
                    "--rounds", "1", "--handover", "failures", "--probe-pairs", "4", "--failure-after", "0.5"]) == 0
    distill = load_policy(tmp_path / "again" / "policy.pt").config["distill"]
    assert distill["from"] == str(out / "policy.pt") and distill["failure_after"] == 0.5
    assert distill["previous"]["also_modules"] == [4] and distill["previous"]["rounds"] == 2
    assert ds.main(["--modules", "6", "--out", str(tmp_path / "six"), "--dataset", str(out / "dataset.pt"), *again]
                   + ["--rounds", "1"]) == 0
    six = torch.load(tmp_path / "six" / "dataset.pt", weights_only=False)  # the 4 and 5 plans kept beside the new 6
    assert set(six) == {4, 5, 6} and six[4].shape[0] == torch.load(out / "dataset.pt", weights_only=False)[4].shape[0]
    (tmp_path / "corrupt.pt").write_bytes(b"not a torch file")
    for bad in (out / "history.json", tmp_path / "corrupt.pt"):
        with pytest.raises(SystemExit) as stop:
            ds.main(["--modules", "6", "--out", str(tmp_path / "bad"), "--dataset", str(bad), *again])
        assert stop.value.code == 2 and "not a dataset.pt of distill_search.py" in capsys.readouterr().err
        assert not (tmp_path / "bad").exists()


def test_failures_only_rounds_plan_from_the_failed_episodes_alone(ds, tmp_path, capsys):
    out = tmp_path / "failures"
    args = ["--modules", "8", "--checkpoint", str(CHECKPOINT), "--out", str(out), "--pairs", "0", "--handover",
            "failures", "--probe-pairs", "6", "--per-failure", "1", "--failure-after", "0.6", "--eval-pairs", "2",
            "--epochs", "1", "--beam", "8", "--rounds", "2"]
    assert ds.main(args) == 0
    for row in json.loads((out / "history.json").read_text())["rounds"][1:]:
        # no fresh pairs: one configuration planned from each failed probe episode, nothing else
        assert row["pairs_planned"] == row["probe_loop_free_failed"] + row["probe_sampled_failed"]
    assert ds.draw_mixed(8, 0, torch.Generator())[0].shape == (0, 8, 3)
    data, failed = ds.labelled_plans(load_policy(CHECKPOINT, num_modules=8), *ds.draw_mixed(8, 0, torch.Generator()),
                                     beam=8, max_depth=10)
    assert data.shape[0] == 0 and failed == 0  # a round whose probes all succeeded plans nothing
    with pytest.raises(SystemExit) as stop:  # without the failure hand-over a round would plan nothing
        ds.main([*args[:8], "--out", str(tmp_path / "none")])
    assert stop.value.code == 2 and "--pairs and --also-pairs >= 1" in capsys.readouterr().err


def test_a_policy_of_another_size_is_one_line_and_status_2(ds, tmp_path, capsys):
    mlp = ROOT / "pretrained" / "mlp4_paper.pt"  # an MLP serves its own 4 modules only
    for sizes in (["--modules", "8"], ["--modules", "4", "--also-modules", "6"]):
        with pytest.raises(SystemExit) as stop:
            ds.main([*sizes, "--checkpoint", str(mlp), "--out", str(tmp_path / "run")])
        err = capsys.readouterr().err
        assert stop.value.code == 2 and "trained for 4 modules" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()


def test_displaced_endgames_add_their_plans_each_round_at_every_size(ds, tmp_path):
    out = tmp_path / "displaced"
    assert ds.main(["--modules", "8", "--also-modules", "6", "--also-pairs", "0", "--checkpoint", str(CHECKPOINT),
                    "--out", str(out), "--pairs", "2", "--displaced", "3", "--eval-pairs", "2", "--epochs", "1",
                    "--beam", "8", "--rounds", "1", "--goal-neighbourhood"]) == 0
    row = json.loads((out / "history.json").read_text())["rounds"][1]
    assert ds.actor_network(load_policy(out / "policy.pt")).goal_neighbourhood  # the widened network, saved and loaded
    for prefix in ("", "m6_"):
        # the displaced endgames' states are in the round's new frames, on top of the pairs' plans
        assert 0 < row[f"{prefix}displaced_frames"] <= row[f"{prefix}new_frames"]
        assert row[f"{prefix}displaced_no_plan"] == 0
    data = torch.load(out / "dataset.pt", weights_only=False)
    assert data[8].shape[0] == row["frames"] and data[6].shape[0] == row["m6_frames"]


def test_goal_neighbourhood_widens_the_start_and_asks_for_a_factorised_policy(ds, tmp_path, capsys):
    from msrs_torchrl.checkpoint import load_checkpoint, policy_from_state

    state = load_checkpoint(CHECKPOINT)
    wide = ds.widened_state(state)
    assert wide["config"]["network"]["goal_neighbourhood"] and "goal_neighbourhood" not in state["config"]["network"]
    starts, goals = ds.draw_mixed(6, 4, torch.Generator().manual_seed(2))
    before, after = (ds.actor_network(policy_from_state(s, num_modules=6)) for s in (state, wide))
    torch.testing.assert_close(after(starts, goals), before(starts, goals))  # zero weights: the same policy
    with pytest.raises(SystemExit) as stop:
        ds.main(["--modules", "4", "--checkpoint", str(ROOT / "pretrained" / "mlp4_paper.pt"), "--out", str(tmp_path / "run"),
                 "--goal-neighbourhood"])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "--goal-neighbourhood" in err and "factorised" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()


def test_the_anchor_is_zero_at_the_starting_policy_and_holds_it_near(ds):
    actor = load_policy(CHECKPOINT, num_modules=5)
    anchor = load_policy(CHECKPOINT, num_modules=5)
    data, _ = ds.labelled_plans(actor, *ds.draw_mixed(5, 8, torch.Generator().manual_seed(4)), beam=8, max_depth=40)
    # at the anchor itself the KL term adds nothing to behaviour cloning
    assert torch.isclose(ds.anchored_loss(actor, data, anchor, 1.0), ds.behaviour_cloning_loss(actor, data))
    free, held = load_policy(CHECKPOINT, num_modules=5), load_policy(CHECKPOINT, num_modules=5)
    for policy, weight in ((free, 0.0), (held, 5.0)):
        optimizer = torch.optim.Adam(ds.actor_network(policy).parameters(), lr=1e-3)
        ds.clone_epochs(policy, optimizer, data, 5, 16, torch.Generator().manual_seed(0), anchor, weight)
    with torch.no_grad():
        reference = anchor.get_dist(data)
        drift = [float(kl_divergence(reference, p.get_dist(data)).mean()) for p in (free, held)]
    assert 0 < drift[1] < 0.5 * drift[0]  # the anchored actor stays closer to where it started


def test_probe_and_eval_modes_name_their_rows_and_the_anchor_is_recorded(ds, tmp_path, capsys):
    out = tmp_path / "modes"
    args = ["--modules", "8", "--checkpoint", str(CHECKPOINT), "--out", str(out), "--pairs", "0", "--handover",
            "failures", "--probe-pairs", "6", "--per-failure", "1", "--eval-pairs", "2", "--epochs", "1", "--beam", "8",
            "--rounds", "1", "--probe-modes", "opening_sampled", "--eval-modes", "guarded_sampled", "--anchor", "0.5"]
    assert ds.main(args) == 0
    rows = json.loads((out / "history.json").read_text())["rounds"]
    assert {"line_guarded_sampled", "random_guarded_sampled"} <= set(rows[0]) and "line_sampled" not in rows[0]
    assert "probe_opening_sampled_failed" in rows[1] and "probe_sampled_failed" not in rows[1]
    distill = load_policy(out / "policy.pt").config["distill"]
    assert distill["anchor"] == 0.5 and distill["probe_modes"] == ["opening_sampled"]
    for bad, says in ((["--anchor", "-1"], "--anchor >= 0"), (["--eval-modes", "best"], "invalid choice: 'best'")):
        with pytest.raises(SystemExit) as stop:
            ds.main([*args[:-6], *bad, "--out", str(tmp_path / "bad")])
        error = capsys.readouterr().err.strip().splitlines()[-1]  # argparse: the usage, then one error line
        assert stop.value.code == 2 and ": error: " in error and says in error
        assert not (tmp_path / "bad").exists()
