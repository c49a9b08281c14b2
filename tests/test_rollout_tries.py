"""``experiments/rollout_tries.py``: best of k drawn episodes per pair, try 0 being the
``large_n_planning.py`` row's episodes, and a stopped run resumes with the tries it played."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from msrs_torchrl.envs import default_max_steps

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINT = ROOT / "pretrained" / "factorised4_paper.pt"
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def tries(load_experiment):
    return load_experiment("rollout_tries")


def test_best_of_k_takes_any_solved_try_and_its_shortest_plan(tries):
    row = {"pairs": 3, "bounds": [2, 2, 4], "tries": [
        {"solved": [1, 0, 0], "moves": [4, None, None], "s": 0.3},
        {"solved": [1, 1, 0], "moves": [2, 3, None], "s": 0.6},
    ]}
    one, two = tries.best_of(row, 1), tries.best_of(row, 2)
    assert one["success"] == pytest.approx(1 / 3) and one["moves_over_bound"] == 2.0 and one["solved"] == [1, 0, 0]
    assert two["success"] == pytest.approx(2 / 3) and two["solved"] == [1, 1, 0]
    assert two["moves_over_bound"] == pytest.approx((2 / 2 + 3 / 2) / 2)  # the shorter of pair 0's plans
    assert two["s_per_plan"] == pytest.approx(0.3) and one["s_per_plan"] == pytest.approx(0.1)
    assert tries.ks(8) == [1, 2, 4, 8] and tries.ks(5) == [1, 2, 4, 5] and tries.ks(1) == [1]
    assert two["shortcut_over_bound"] is None  # rows written before shortcuts: none to report
    row["tries"][0] |= {"shortcut_moves": [3, None, None], "shortcut_s": 0.1}
    row["tries"][1] |= {"shortcut_moves": [2, 2, None], "shortcut_s": 0.2}
    assert tries.best_of(row, 1)["shortcut_over_bound"] == 1.5
    assert tries.best_of(row, 2)["shortcut_over_bound"] == pytest.approx((2 / 2 + 2 / 2) / 2)
    row["tries"][0]["shortcut_moves"][0] = 1  # shorter after its shortcut, but the longer episode:
    assert tries.best_of(row, 2)["shortcut_over_bound"] == pytest.approx((2 / 2 + 2 / 2) / 2)  # not the one plan.py keeps
    row["tries"][0]["shortcut_moves"][0] = 3
    assert "within_horizon" not in tries.best_of(row, 2)
    # Played past the size's horizon: which plans fit in it, as played and after the shortcut.
    within = default_max_steps(4)
    row |= {"modules": 4, "max_steps": 2 * within}
    row["tries"][1] |= {"moves": [within + 1, within, None], "shortcut_moves": [within - 1, within, None]}
    longer = tries.best_of(row, 2)
    assert longer["within_horizon"] == pytest.approx(2 / 3)  # pair 0's try 0 (4 moves) and pair 1
    row["tries"] = row["tries"][1:]
    alone = tries.best_of(row, 1)
    assert alone["within_horizon"] == pytest.approx(1 / 3) and alone["shortcut_within_horizon"] == pytest.approx(2 / 3)


def test_every_try_records_its_shortcut_plans_no_longer_than_its_episodes(tries):
    from msrs_torchrl.checkpoint import load_policy
    from msrs_torchrl.evaluation import draw_pairs

    starts, goals = draw_pairs(8, 6, torch.Generator().manual_seed(3))
    played = tries.play_try(load_policy(CHECKPOINT, num_modules=8), starts, goals, 60, "opening_sampled", seed=1)
    assert any(played["solved"]) and len(played["shortcut_moves"]) == 6
    for moves, short in zip(played["moves"], played["shortcut_moves"], strict=True):
        assert (moves is None) == (short is None) and (moves is None or short <= moves)


def test_try_zero_is_the_rows_episode_and_a_resumed_run_plays_only_the_rest(tries, load_experiment, monkeypatch):
    lnp = load_experiment("large_n_planning")
    row = lnp.measure(CHECKPOINT, 6, goals=6, search_goals=0, beam=2, start="line", seed=5, rules=("opening_sampled",))
    first = tries.measure(CHECKPOINT, 6, pairs=6, tries=2, mode="opening_sampled", start="line", seed=5)
    assert first["tries"][0]["solved"] == row["opening_sampled"]["solved"]
    moves = [m for m in first["tries"][0]["moves"] if m is not None]
    assert sum(moves) / len(moves) == pytest.approx(row["opening_sampled"]["moves_mean"])  # the same episodes
    assert first["tries"][1]["moves"] != first["tries"][0]["moves"]  # drawn anew
    assert [b["k"] for b in first["best_of"]] == [1, 2]
    played = []
    play = tries.play_try
    monkeypatch.setattr(tries, "play_try", lambda *a: played.append(a[-1]) or play(*a))
    resumed = tries.measure(CHECKPOINT, 6, pairs=6, tries=3, mode="opening_sampled", start="line", seed=5, previous=first)
    assert played == [5 + 2]  # only the third try, with its own draw seed
    assert resumed["tries"][:2] == first["tries"] and [b["k"] for b in resumed["best_of"]] == [1, 2, 3]
    assert resumed["tries"][2]["seed"] == 7


def test_the_committed_shortcut_rows_summarise_their_own_tries(tries):
    """The best-of summaries in docs/results-data are what ``best_of`` makes of the tries they hold."""
    import json

    folder = ROOT / "docs" / "results-data" / "large_n"
    files = sorted([*folder.glob("shortcut_tries_*.json"), *folder.glob("anchor50_*_fresh.json"), *folder.glob("disp50_*_fresh.json")])
    assert len(files) >= 9
    for path in files:
        for row in json.loads(path.read_text()):
            assert row["best_of"] == [tries.best_of(row, k) for k in tries.ks(len(row["tries"]))], path.name
