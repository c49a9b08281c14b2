"""Row files of the long measurements (``experiments/large_n_planning.py``,
``experiments/rollout_tries.py``): a JSON list of rows, one per module count, written whole
after every step, so that a stopped run goes on from the rows it made with the same settings."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from pathlib import Path

from msrs_torchrl.checkpoint import atomic_write_text

__all__ = ["measure_rows", "previous_row", "write_rows"]


def previous_row(path: Path | None, n: int, settings: dict) -> dict | None:
    """The row for ``n`` modules in an earlier rows file made with the same ``settings`` (every
    key equal), else None: a missing, unreadable or damaged file is no row to go on from."""
    if path is None or not Path(path).is_file():
        return None
    try:
        rows = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    for row in rows if isinstance(rows, list) else []:
        if isinstance(row, dict) and row.get("modules") == n and all(row.get(k) == v for k, v in settings.items()):
            return row
    return None


def write_rows(path: Path, rows: list[dict]) -> None:
    """Whole or not at all: a stop while writing leaves the previous file."""
    atomic_write_text(path, json.dumps(rows, indent=1) + "\n")


def measure_rows(sizes: Iterable[int], settings: Callable[[int], dict], measure: Callable[..., dict],
                 out: Path | None = None, resume: bool = False) -> list[dict]:
    """One row per module count of ``sizes``: ``measure(n, previous, on_row)``, where
    ``previous`` is ``out``'s row for ``n`` made with ``settings(n)`` (with ``resume``; else
    None) and ``on_row(row)`` writes ``out`` (the rows before and this one) whenever ``measure``
    calls it, so a stop keeps what was measured. ``out`` is written once more after each row.
    Every ``previous`` row is read before the first write (which leaves only this run's rows)."""
    sizes = list(sizes)
    # every row to go on from, before the first write replaces the file
    previous = {n: previous_row(out, n, settings(n)) if resume else None for n in sizes}
    rows: list[dict] = []
    for n in sizes:

        def on_row(row, done=tuple(rows)):
            if out is not None:
                write_rows(out, [*done, row])

        rows.append(measure(n, previous[n], on_row))
        on_row(rows[-1])
    return rows
