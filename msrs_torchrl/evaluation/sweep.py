"""A Hydra multirun sweep as one table: every run evaluated once, grouped by what the sweep varied.

    from msrs_torchrl.evaluation.sweep import summarise_sweep
    table = summarise_sweep("multirun/2026-12-13/12-00-00", rounds=5, goals=100)

A run is a sub-directory with ``.hydra/overrides.yaml`` and a finished ``policy.pt``. Runs
without ``evaluation/evaluation.json`` are evaluated (``evaluate.py``'s code, written there
atomically), so calling it again evaluates only what is new. Runs are grouped by the
overrides whose values differ between runs, ``seed`` excepted: each group is one row, with
the mean and standard deviation over its seeds of each mode's success rate.
"""

from __future__ import annotations

import json
import logging
import statistics
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import yaml

__all__ = ["SweepRun", "SweepRow", "find_runs", "evaluate_runs", "group_runs", "summarise_sweep", "format_sweep"]

log = logging.getLogger("sweep")

#: Override keys that never define a group (they vary between seeds of one setting).
SEED_KEYS = ("seed",)
EVALUATION_DIR = "evaluation"


@dataclass
class SweepRun:
    run_dir: Path
    overrides: dict[str, str]
    evaluation: dict | None = None

    @property
    def evaluation_file(self) -> Path:
        return self.run_dir / EVALUATION_DIR / "evaluation.json"


@dataclass
class SweepRow:
    setting: dict[str, str]  # the swept overrides that define this group
    seeds: list[str]
    success: dict[str, tuple[float, float]] = field(default_factory=dict)  # mode -> (mean, std) over seeds
    moves_over_optimal: dict[str, float] = field(default_factory=dict)  # mode -> mean over seeds
    train_minutes: float | None = None  # mean training wall time


def _overrides(run_dir: Path) -> dict[str, str]:
    items = yaml.safe_load((run_dir / ".hydra" / "overrides.yaml").read_text()) or []
    out = {}
    for item in items:
        key, _, value = str(item).partition("=")
        if key.startswith("hydra"):
            continue
        out[key.lstrip("+~")] = value.strip("'\"")
    return out


def find_runs(sweep_dir: Path | str) -> list[SweepRun]:
    """The finished runs of a multirun directory (job folders in Hydra's numeric order)."""
    sweep_dir = Path(sweep_dir)
    if not sweep_dir.is_dir():
        raise ValueError(f"sweep directory {sweep_dir} does not exist")
    runs = []
    for child in sorted(sweep_dir.iterdir(), key=lambda p: (not p.name.isdigit(), int(p.name) if p.name.isdigit() else 0, p.name)):
        if (child / ".hydra" / "overrides.yaml").is_file() and (child / "policy.pt").is_file():
            run = SweepRun(child, _overrides(child))
            if run.evaluation_file.is_file():
                run.evaluation = json.loads(run.evaluation_file.read_text())
            runs.append(run)
    if not runs:
        raise ValueError(f"no finished runs in {sweep_dir} (sub-directories with .hydra/overrides.yaml and policy.pt)")
    return runs


def evaluate_runs(runs: Sequence[SweepRun], overrides: Sequence[str] = (), progress: Callable | None = None) -> int:
    """Evaluate every run that has no evaluation yet, with ``evaluate.py``'s config and
    ``overrides`` (e.g. ``["rounds=5", "protocol=general"]``); returns how many ran."""
    from msrs_torchrl.config import compose_config
    from msrs_torchrl.evaluation.run import evaluate

    todo = [run for run in runs if run.evaluation is None]
    for run in progress(todo) if progress else todo:
        cfg = compose_config("evaluate", [
            f"checkpoint={run.run_dir / 'policy.pt'}", f"out_dir={run.run_dir / EVALUATION_DIR}",
            "figures=false", "latency_goals=0", "progress=false", *overrides,
        ])
        evaluate(cfg)
        run.evaluation = json.loads(run.evaluation_file.read_text())
    return len(todo)


def _swept_keys(runs: Sequence[SweepRun]) -> list[str]:
    keys = sorted({key for run in runs for key in run.overrides})
    return [
        key for key in keys
        if key not in SEED_KEYS and len({run.overrides.get(key) for run in runs}) > 1
    ]


def group_runs(runs: Sequence[SweepRun]) -> tuple[list[str], list[SweepRow]]:
    """The swept keys and one row per setting of them (runs must be evaluated)."""
    keys = _swept_keys(runs)
    groups: dict[tuple, list[SweepRun]] = {}
    for run in runs:
        groups.setdefault(tuple(run.overrides.get(key, "") for key in keys), []).append(run)
    rows = []
    for values, members in groups.items():
        row = SweepRow(dict(zip(keys, values)), [m.overrides.get("seed", "") for m in members])
        modes = [mode for mode in members[0].evaluation["summary"] if all(mode in m.evaluation["summary"] for m in members)]
        for mode in modes:
            rates = [m.evaluation["summary"][mode]["success_rate"]["mean"] for m in members]
            row.success[mode] = (statistics.fmean(rates), statistics.stdev(rates) if len(rates) > 1 else 0.0)
            ratios = [_moves_over_optimal(m.evaluation["summary"][mode]) for m in members]
            ratios = [r for r in ratios if r is not None]
            if ratios:
                row.moves_over_optimal[mode] = statistics.fmean(ratios)
        minutes = [_train_minutes(m.run_dir) for m in members]
        minutes = [t for t in minutes if t is not None]
        row.train_minutes = statistics.fmean(minutes) if minutes else None
        rows.append(row)
    return keys, rows


def _moves_over_optimal(summary: dict) -> float | None:
    """The evaluation's own mean of moves / optimum over successes (None without the planner)."""
    return (summary.get("optimality") or {}).get("mean_ratio")


def _train_minutes(run_dir: Path) -> float | None:
    results = run_dir / "results.json"
    if not results.is_file():
        return None
    seconds = json.loads(results.read_text()).get("train_wall_time_s")
    return seconds / 60 if seconds is not None else None


def summarise_sweep(sweep_dir: Path | str, overrides: Sequence[str] = (), progress: Callable | None = None):
    """:func:`find_runs`, :func:`evaluate_runs` and :func:`group_runs` in one call."""
    runs = find_runs(sweep_dir)
    evaluated = evaluate_runs(runs, overrides, progress)
    keys, rows = group_runs(runs)
    return runs, evaluated, keys, rows


def format_sweep(keys: Sequence[str], rows: Sequence[SweepRow]) -> str:
    """The rows as a Markdown table: the swept settings, seeds, success per mode (mean ± std
    over seeds), moves over the optimum and training time."""
    modes = list(rows[0].success) if rows else []
    header = [*(keys or ["setting"]), "seeds", *(f"success, {m}" for m in modes),
              *(f"moves / optimal, {m}" for m in modes), "training (min)"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        cells = [*(row.setting[k] for k in keys)] if keys else ["(all runs)"]
        cells.append(f"{len(row.seeds)} ({', '.join(row.seeds)})")
        cells += [f"{100 * mean:.2f} ± {100 * std:.2f}%" for mean, std in (row.success[m] for m in modes)]
        cells += [f"{row.moves_over_optimal[m]:.3f}" if m in row.moves_over_optimal else "–" for m in modes]
        cells.append(f"{row.train_minutes:.1f}" if row.train_minutes is not None else "–")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
