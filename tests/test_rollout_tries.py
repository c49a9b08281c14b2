"""``experiments/rollout_tries.py``: best of k drawn episodes per pair, try 0 being the
``large_n_planning.py`` row's episodes, and a stopped run resumes with the tries it played."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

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
