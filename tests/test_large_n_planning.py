"""``experiments/large_n_planning.py`` keeps every searched plan as it goes and a stopped
measurement resumes where it stopped (``--out`` + ``--resume``): the policy-alone results and
the plans already made are kept, only the rest are searched."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from msrs_torchrl.evaluation.rows import previous_row, write_rows

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINT = ROOT / "pretrained" / "factorised4_paper.pt"
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def lnp(load_experiment):
    return load_experiment("large_n_planning")


def test_a_stopped_measurement_resumes_with_the_plans_it_made(lnp, tmp_path, monkeypatch):
    written = []
    first = lnp.measure(CHECKPOINT, 4, goals=3, search_goals=2, beam=2, start="line", seed=5,
                        on_row=lambda row: written.append(json.loads(json.dumps(row))))
    assert len(first["search_plans"]) == 2 and first["search"]["pairs"] == 2
    # the policy-alone results before any search, then after every plan, then the row
    assert [len(row.get("search_plans", [])) for row in written] == [0, 1, 2, 2]
    assert written[0]["search"] is None and written[0]["sampled"] == first["sampled"]
    table = lnp.table([first])
    for mode in ("sampled", "loop_free"):  # each rate with its interval, in the table too
        low, high = first[mode]["success_ci95"]
        assert 0 <= low <= first[mode]["success"] <= high <= 1 and high - low > 0.3  # 3 pairs: wide
        assert f"{100 * first[mode]['success']:.1f}% ({100 * low:.1f}-{100 * high:.1f})" in table
    out = tmp_path / "rows.json"
    write_rows(out, [first])
    settings = {key: first[key] for key in lnp.SAME_RUN}
    previous = previous_row(out, 4, settings)
    assert previous == json.loads(json.dumps(first))
    assert previous_row(out, 4, {**settings, "seed": 6}) is None  # other pairs: start again
    assert previous_row(out, 5, settings) is None

    calls = []
    search = lnp.policy_search
    monkeypatch.setattr(lnp, "policy_search", lambda *a, **k: calls.append(1) or search(*a, **k))
    resumed = lnp.measure(CHECKPOINT, 4, goals=3, search_goals=3, beam=2, start="line", seed=5, previous=previous)
    assert len(calls) == 1  # only the third pair is searched
    assert resumed["search_plans"][:2] == previous["search_plans"] and len(resumed["search_plans"]) == 3
    assert resumed["sampled"] == previous["sampled"] and resumed["search"]["pairs"] == 3
    fresh = lnp.measure(CHECKPOINT, 4, goals=3, search_goals=3, beam=2, start="line", seed=5)
    assert [p["moves"] for p in fresh["search_plans"]] == [p["moves"] for p in resumed["search_plans"]]



def test_the_rule_modes_are_columns_of_their_rows_only(lnp):
    guarded = lnp.measure(CHECKPOINT, 4, goals=3, search_goals=0, beam=2, start="line", seed=5, rules=("guarded", "opening", "guarded_sampled", "opening_sampled"))
    plain = lnp.measure(CHECKPOINT, 4, goals=3, search_goals=0, beam=2, start="line", seed=5)
    assert "guarded" not in plain
    # at 4 modules no goal cell can be walled in: the guard changes nothing
    assert guarded["guarded"]["success"] == guarded["loop_free"]["success"]
    assert guarded["guarded"]["moves_mean"] == guarded["loop_free"]["moves_mean"] == guarded["opening"]["moves_mean"]
    header, _, with_guard, without = lnp.table([guarded, plain]).splitlines()
    assert "| guarded (95% interval) | opening (95% interval) | guarded_sampled (95% interval) | opening_sampled (95% interval) |" in header
    assert len(guarded["guarded_sampled"]["solved"]) == 3
    # at 4 modules opening never applies: with the same draws, the guarded-sampled episodes
    assert guarded["opening_sampled"]["solved"] == guarded["guarded_sampled"]["solved"]
    assert len(with_guard.split("|")) == len(without.split("|")) == len(header.split("|"))
    assert "guarded" not in lnp.table([plain])
    resumed = lnp.measure(CHECKPOINT, 4, goals=3, search_goals=0, beam=2, start="line", seed=5, previous=plain, rules=("guarded",))
    assert resumed["sampled"] == plain["sampled"] and "guarded" in resumed  # a resumed row gets the mode it lacked


def test_the_figure_title_names_every_rows_start_and_checkpoint(lnp, tmp_path, monkeypatch):
    row = lnp.measure(CHECKPOINT, 4, goals=2, search_goals=0, beam=2, start="line", seed=5)
    other = {**row, "modules": 5, "start": "random", "checkpoint": "runs/other.pt"}  # as --from-json joins two files
    titles = []
    monkeypatch.setattr(lnp, "save_figure", lambda fig, out: titles.append(fig._suptitle.get_text()) or out)
    lnp.figure([row, other], tmp_path / "f.png")
    lnp.figure([row], tmp_path / "g.png")
    assert titles == ["Learned planning from the line and random starts, factorised4_paper.pt, other.pt",
                      "Learned planning from the line start, factorised4_paper.pt"]


def test_a_damaged_out_file_is_not_resumed_from(lnp, tmp_path):
    out = tmp_path / "rows.json"
    out.write_text("[{\"modules\": 4, ")  # cut off mid-write by an older version
    assert previous_row(out, 4, {key: None for key in lnp.SAME_RUN}) is None
    assert previous_row(tmp_path / "missing.json", 4, {}) is None


def test_retry_deeper_searches_only_the_pairs_without_a_plan_and_marks_them(lnp, monkeypatch):
    starts, goals = lnp.draw_pairs(4, 3, torch.Generator().manual_seed(5), start="line")
    # as if the last two had found nothing within a shorter horizon
    plans = [{"moves": 3, "bound": 3, "s": 1.0}, {"moves": None, "bound": 4, "s": 2.0},
             {"moves": None, "bound": 4, "s": 3.0}]
    depths = []
    search = lnp.policy_search
    monkeypatch.setattr(lnp, "policy_search", lambda *a, **k: depths.append(k["max_depth"]) or search(*a, **k))
    policy = lnp.load_policy(CHECKPOINT, num_modules=4)
    seen = []
    out = lnp.retry_deeper(policy, starts, goals, plans, beam=4, depth=16, on_plan=lambda p: seen.append(len(p)))
    assert depths == [16, 16]  # the two pairs without a plan, once each (beam 4 finds them)
    assert out[0] == {"moves": 3, "bound": 3, "s": 1.0}  # a found plan is kept as it was
    for record, before in zip(out[1:], (2.0, 3.0), strict=True):
        assert record["moves"] is not None and record["max_depth"] == 16 and record["s"] > before
    assert seen == [3, 3]
    assert lnp.search_summary(out, 3)["found_deeper"] == 2
    depths.clear()
    lnp.retry_deeper(policy, starts, goals, out, beam=4, depth=16)
    assert depths == []  # nothing left to retry at that depth


def test_a_policy_of_another_size_is_one_line_and_status_2_before_anything_is_written(lnp, tmp_path, monkeypatch, capsys):
    out = tmp_path / "rows.json"
    monkeypatch.setattr("sys.argv", ["large_n_planning.py", "--modules", "8", "--goals", "1", "--search-goals", "0",
                                     "--checkpoint", str(ROOT / "pretrained" / "mlp4_paper.pt"), "--out", str(out)])
    with pytest.raises(SystemExit) as stop:
        lnp.main()
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "trained for 4 modules, but 8 modules" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
