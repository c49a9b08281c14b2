"""The README's results table, from training run directories and their evaluations; or a
whole Hydra multirun sweep as one table.

    python experiments/results_table.py RUN_DIR:EVAL_DIR [RUN_DIR:EVAL_DIR ...]
    python experiments/results_table.py --sweep multirun/2026-12-13/12-00-00 [--eval rounds=5 ...]

``--sweep DIR``: evaluates every finished run of the sweep that has no
``evaluation/evaluation.json`` yet (``evaluate.py``'s code; ``--eval`` passes its overrides,
e.g. ``rounds=5 goals=100 protocol=general``), prints one row per setting of the swept
overrides (mean ± std over seeds) and draws ``DIR/sweep.png`` (success against the swept value).

``RUN_DIR`` is a train.py run directory (its ``results.json`` and CSV log give the training
wall time, env steps and gradient steps); ``EVAL_DIR`` holds the ``evaluation.json`` that
``python evaluate.py checkpoint=RUN_DIR/policy.pt out_dir=EVAL_DIR`` wrote. Prints one
Markdown row per run.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

PAPER = {4: "95.05%", 6: "73.1%"}
# Options beyond the paper and their paper values: a run that changes any is labelled by it.
PAPER_SETTING = {
    "gradient_steps_per_epoch": 40,
    "network.inputs": "absolute",
    "demos.rows": 0,
    "demos.bc_weight": 0.0,
}


def lookup(cfg: dict, dotted: str):
    for part in dotted.split("."):
        cfg = cfg.get(part, {}) if isinstance(cfg, dict) else {}
    return cfg


def setting_of(cfg: dict) -> str:
    changes = [
        f"`{key}={lookup(cfg, key)}`"
        for key, paper in PAPER_SETTING.items()
        if lookup(cfg, key) not in ({}, paper)  # {}: a key older checkpoints do not hold
    ]
    return ", ".join(changes) or "paper"


def row(run_dir: Path, eval_dir: Path) -> str:
    results = json.loads((run_dir / "results.json").read_text())
    evaluation = json.loads((eval_dir / "evaluation.json").read_text())
    cfg = evaluation["checkpoint"]["config"]
    n = cfg["env"]["num_modules"]
    setting = setting_of(cfg)

    def rate(mode: str) -> str:
        s = evaluation["summary"][mode]["success_rate"]
        return f"{100 * s['mean']:.2f} ± {100 * s['std']:.2f}%"

    opt = evaluation["summary"]["greedy"]["optimality"]
    opt_s = evaluation["summary"]["sampled"]["optimality"]

    def moves(o, key: str) -> str:  # None: no success in that mode (or no exact planner)
        return "–" if o is None else f"{o[key]:.2f}"

    return (
        f"| {n} | {setting} | {cfg['seed']} | {rate('sampled')} | {rate('greedy')} | "
        f"{moves(opt_s, 'mean_moves')} / {moves(opt, 'mean_moves')} vs {moves(opt, 'mean_optimal')} | "
        f"{results['train_wall_time_s'] / 60:.1f} min | {results['frames'] / 1e6:.2f} M | "
        f"{results['gradient_steps']:,} | {PAPER.get(n, '–')} |"
    )


def sweep_table(sweep_dir: Path, eval_overrides: list[str]) -> None:
    import tqdm

    from msrs_torchrl.evaluation.sweep import format_sweep, summarise_sweep
    from msrs_torchrl.figures import plot_sweep

    runs, evaluated, keys, rows = summarise_sweep(
        sweep_dir, eval_overrides, progress=lambda todo: tqdm.tqdm(todo, desc="evaluating runs")
    )
    print(f"{len(runs)} runs in {sweep_dir} ({evaluated} evaluated now); swept: {', '.join(keys) or 'nothing but seeds'}")
    print(format_sweep(keys, rows))
    print(f"figure: {plot_sweep(keys, rows, sweep_dir / 'sweep.png')}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("pairs", nargs="*", help="RUN_DIR:EVAL_DIR")
    parser.add_argument("--sweep", type=Path, help="a Hydra multirun directory: evaluate its runs, one row per setting")
    parser.add_argument("--eval", nargs="*", default=[], metavar="KEY=VALUE", help="evaluate.py overrides for --sweep")
    args = parser.parse_args()
    if args.sweep is not None:
        try:
            sweep_table(args.sweep, args.eval)
        except ValueError as err:
            parser.exit(2, f"error: {err}\n")
        return
    if not args.pairs:
        parser.error("give RUN_DIR:EVAL_DIR pairs or --sweep DIR")
    pairs = []
    for pair in args.pairs:  # every pair checked before the table starts: bad input is one line
        run_dir, sep, eval_dir = pair.partition(":")
        if not sep or not run_dir or not eval_dir or ":" in eval_dir:
            parser.exit(2, f"error: {pair}: give RUN_DIR:EVAL_DIR, a train.py run directory and the "
                           "out_dir of its evaluation, joined by ':'\n")
        for folder, name, what in ((run_dir, "results.json", "a finished train.py run"),
                                   (eval_dir, "evaluation.json", "an evaluate.py out_dir")):
            if not (Path(folder) / name).is_file():
                parser.exit(2, f"error: {pair}: {folder} has no {name} (not {what})\n")
        pairs.append((Path(run_dir), Path(eval_dir)))
    print("| modules | setting | seed | success, sampled | success, greedy | mean moves sampled / greedy vs optimal | training wall time | env steps | gradient steps | paper (sampled) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for run_dir, eval_dir in pairs:
        print(row(run_dir, eval_dir))


if __name__ == "__main__":
    main()
