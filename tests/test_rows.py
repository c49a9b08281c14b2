"""``msrs_torchrl.evaluation.rows``: the resumable row files of the long measurements."""

from __future__ import annotations

import json

from msrs_torchrl.evaluation.rows import measure_rows, previous_row


def test_rows_are_written_as_they_grow_and_resumed_only_with_the_same_settings(tmp_path):
    out = tmp_path / "rows.json"
    seen = []

    def measure(n, previous, on_row):
        seen.append((n, previous))
        row = {"modules": n, "seed": 1, "steps": list((previous or {}).get("steps", []))}
        for step in range(len(row["steps"]), 2):
            row["steps"].append(step)
            on_row(row)
            # on disk after every step: the rows before and this one, as far as it got
            assert json.loads(out.read_text())[-1] == {**row, "steps": row["steps"]}
        return row

    first = measure_rows([4, 6], lambda n: {"seed": 1}, measure, out=out)
    assert json.loads(out.read_text()) == first and [r["modules"] for r in first] == [4, 6]
    assert seen == [(4, None), (6, None)]
    seen.clear()
    again = measure_rows([4, 6], lambda n: {"seed": 1}, measure, out=out, resume=True)
    assert again == first and [p == r for (_, p), r in zip(seen, first)] == [True, True]
    seen.clear()
    measure_rows([4], lambda n: {"seed": 2}, measure, out=out, resume=True)  # other settings: start again
    assert seen == [(4, None)]
    out.write_text("[{\"modules\": 4, \"seed")  # a damaged file is no row to go on from
    assert previous_row(out, 4, {"seed": 1}) is None and previous_row(None, 4, {}) is None
