"""``experiments/scaling_summary.py`` fills the trained policy's policy-alone column from the
mode asked for (``--policy-mode``), and a row without that mode is one clear error."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ROW_50 = ROOT / "docs" / "results-data" / "large_n" / "osampled_line_50_100.json"


@pytest.fixture(scope="module")
def summary(load_experiment):
    return load_experiment("scaling_summary")


def test_the_learned_column_takes_the_mode_asked_for(summary):
    recorded = json.loads(ROW_50.read_text())[0]
    for mode in ("loop_free", "opening_sampled"):
        rows = summary.collect([ROW_50], mode)
        (alone,) = [r for r in rows if r.get("trained") and r["method"] == "policy alone"]
        assert alone["n"] == 50 and alone["success"] == recorded[mode]["success"]
        assert alone["moves_over"] == recorded[mode]["moves_over_bound"]
    assert recorded["opening_sampled"]["success"] != recorded["loop_free"]["success"]  # so the check above can tell them apart
    model = Path(recorded["checkpoint"]).name
    assert f"policy alone (opening-sampled), `{model}`" in summary.table(rows, "opening_sampled")


def test_a_row_without_the_mode_is_one_error_line(summary, tmp_path, capsys):
    row = json.loads(ROW_50.read_text())[0]
    del row["opening_sampled"]
    path = tmp_path / "rows.json"
    path.write_text(json.dumps([row]))
    with pytest.raises(SystemExit) as stop:
        summary.main(["--learned", str(path), "--policy-mode", "opening_sampled", "--figure", str(tmp_path / "f.png")])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "the 50-module row has no opening_sampled results" in err and "--opening-sampled" in err
    assert not (tmp_path / "f.png").exists()
