"""Where the policy alone fails at large n: how close each failed episode comes to its goal,
and how far the goal really is from there.

    python experiments/endgame_gap.py --modules 50 --pairs 24 --steps 650 800 1000 \
        --checkpoint pretrained/factorised20_mixed.pt --out docs/results-data/large_n/endgame_gap_50.json
    python experiments/endgame_gap.py --from-json docs/results-data/large_n/endgame_gap_50.json \
        --figure docs/figures/endgame_gap_50.png     # the table and figure of a saved run only
    python experiments/endgame_gap.py --walls-figure docs/results-data/large_n/endgame_displaced_{20,30,50}.json \
        --figure docs/figures/walled_in.png           # goals' walled-in cells and the policy on them, by n

The policy plays ``--pairs`` line (or ``--start random``) -> growth pairs (``--seed`` + n, the
pairs of ``large_n_planning.py``'s rows) alone, ``--mode`` loop-free by default, for the horizon
``default_max_steps(n)`` (or ``--horizon``: how many more succeed given longer, the success within
each horizon in ``success_within``). Each failed episode is replayed in one batch, and

- its lower bound to the goal (``planning.moves_lower_bound``) every ``--every`` steps of its
  second half (where it comes closest; far from the goal the bound costs far more to compute):
  the lowest it reaches, and at which step;
- the goal cells still empty at its end, each with its face neighbours in the goal (6: walled
  in on every side, so no module can pivot into it before a wall moves away; 5: one way in);
- from its configuration at each of ``--steps``, the policy search's plan to the goal (beam
  ``--beam``, then 4x): its length against the bound there. The bound counts each module's own
  distance, so a plan far longer than it means the last modules need long detours, not that the
  policy was a move or two away.

``--control walked-back`` adds ``--control-pairs`` endgames not of the policy's making: growth
goals walked back a few random moves (``evaluation.walked_back_pairs``, ``--walk-moves``);
``--control displaced``: goals with their most enclosed module moved out beside them
(``evaluation.displaced_module_pairs``), a bound of a move or two and a walled-in cell to fill.
The policy plays them alone in the same mode for ``--control-horizon`` steps, and the search
plans from them: its success there, overall and where the search's plan is at least 3 x the
bound (the detours).

Prints a Markdown table; ``--out`` writes it as JSON with every failed pair's record, and
``--figure`` (default: beside ``--out``, .png) draws each failed episode's bound over its second
half, with the search's plan lengths from the searched steps beside it.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

from msrs_torchrl import lattice
from msrs_torchrl.checkpoint import atomic_write_text, load_policy
from msrs_torchrl.config.cli import existing_file
from msrs_torchrl.envs import default_max_steps
from msrs_torchrl.evaluation import (
    displaced_module_pairs,
    draw_pairs,
    replay_valid_batch,
    run_episodes,
    walked_back_pairs,
)
from msrs_torchrl.evaluation.modes import MODES
from msrs_torchrl.figures.style import plt, save_figure
from msrs_torchrl.planning import moves_lower_bound
from msrs_torchrl.training.demonstrations import search_planner


def measure(policy, n: int, pairs: int, start: str, mode: str, steps: list[int], every: int, beam: int,
            seed: int, horizon: int | None = None) -> dict:
    horizon = horizon or default_max_steps(n)
    starts, goals = draw_pairs(n, pairs, torch.Generator().manual_seed(seed + n), start=start)
    result = run_episodes(policy, starts, goals, horizon, mode=mode, seed=seed)
    failed = (~result.success).nonzero().flatten()
    row = {"modules": n, "start": start, "mode": mode, "pairs": pairs, "horizon": horizon, "seed": seed,
           "success": result.success_rate, "failed": len(failed), "beam": beam, "failures": [],
           "steps": steps, "every": every, "bounds_from": horizon // 2,
           "success_within": {str(h): float((result.steps <= h).double().mean())
                              for h in sorted({min(default_max_steps(n), horizon), horizon})}}
    if not len(failed):
        return row
    trajectory = replay_valid_batch(starts[failed], result.actions[failed])
    k = len(failed)
    sampled_at = torch.arange(horizon // 2, horizon + 1, every)
    flat = trajectory[:, sampled_at].flatten(0, 1)
    bounds = moves_lower_bound(flat, goals[failed].repeat_interleave(len(sampled_at), 0)).view(k, -1)
    at_start = moves_lower_bound(starts[failed], goals[failed])
    # The goal cells still empty at the end, and how walled in each is (its face neighbours in the goal).
    final, goal = trajectory[:, -1], goals[failed]
    empty = ~(goal[:, :, None] == final[:, None]).all(-1).any(-1)  # (k, n)
    walls = lattice.face_neighbour_counts(goal)
    records = [{"pair": int(i), "bound_start": int(at_start[j]), "bound_min": int(bounds[j].min()),
                "step_at_min": int(sampled_at[bounds[j].argmin()]), "bounds_every": bounds[j].tolist(),
                "empty_goal_cell_walls": walls[j][empty[j]].tolist(), "at": {}}
               for j, i in enumerate(failed.tolist())]
    planner = search_planner(policy, beam, horizon)
    for step in steps:
        began = time.perf_counter()
        here = trajectory[:, step]
        plans = planner(here, goals[failed])
        seconds = time.perf_counter() - began
        for record, bound, plan in zip(records, moves_lower_bound(here, goals[failed]).tolist(), plans, strict=True):
            record["at"][str(step)] = {"bound": int(bound), "plan": len(plan) if plan else None}
        print(f"step {step}: {k} searches in {seconds:.0f} s", file=sys.stderr, flush=True)
    row["failures"] = records
    return row


def control(policy, kind: str, n: int, count: int, moves: tuple[int, int], horizon: int, mode: str, beam: int,
            seed: int) -> dict:
    """The control: the policy alone on ``count`` endgames of ``kind`` (``walked-back`` or
    ``displaced``; goals ``seed`` + n + 1), and the search's plans from them."""
    generator = torch.Generator().manual_seed(seed + n + 1)
    if kind == "walked-back":
        starts, goals = walked_back_pairs(n, count, generator, moves)
    else:
        starts, goals = displaced_module_pairs(n, count, generator)
    result = run_episodes(policy, starts, goals, horizon, mode=mode, seed=seed)
    bounds = moves_lower_bound(starts, goals).tolist()
    plans = [len(plan) if plan else None for plan in search_planner(policy, beam, horizon)(starts, goals)]
    solved = result.success.tolist()
    detour = [i for i, (b, p) in enumerate(zip(bounds, plans, strict=True)) if p is not None and b and p >= 3 * b]
    row = {"kind": kind, "pairs": count, "horizon": horizon, "success": result.success_rate, "bounds": bounds,
           "plans": plans, "solved": solved, "detours": len(detour),
           "detour_success": statistics.fmean(solved[i] for i in detour) if detour else None}
    if kind == "walked-back":
        row["moves"] = list(moves)
    else:  # how walled in the emptied cell is: its face neighbours in the goal (0: nothing moved)
        moved = (starts != goals).any(-1)  # (count, n): one module per pair, or none
        walls = lattice.face_neighbour_counts(goals)[torch.arange(count), moved.float().argmax(-1)]
        row["enclosure"] = (walls * moved.any(-1)).tolist()
    return row


def summary(row: dict) -> list[str]:
    """Table lines: one per searched step (medians over the failed episodes)."""
    failures = row["failures"]
    head = (f"{row['modules']} modules, {row['start']} starts, {row['mode']}: {row['success']:.0%} of {row['pairs']} "
            f"solved; the {row['failed']} failed episodes come within a median "
            f"{statistics.median(f['bound_min'] for f in failures) if failures else '-'} moves (bound) of the goal "
            f"in their second half, at step {statistics.median(f['step_at_min'] for f in failures) if failures else '-'} of {row['horizon']}")
    walled = [max(f["empty_goal_cell_walls"]) for f in failures if f.get("empty_goal_cell_walls")]
    if walled:  # runs before this record have none
        head += (f"; {sum(w >= 5 for w in walled)} of {len(walled)} end with a goal cell empty that has 5 or 6 "
                 f"face neighbours in the goal (walled in, or all but one side)")
    within = row.get("success_within", {})  # runs before --horizon have none
    if len(within) > 1:
        head += "; " + ", ".join(f"{rate:.0%} within {h} steps" for h, rate in within.items())
    lines = [head, "", "| step | bound (median) | search plan (median) | plan / bound (mean) | no plan |",
             "|---|---|---|---|---|"]
    for step in row.get("steps", []) if failures else []:  # nothing failed: nothing was searched
        at = [f["at"][str(step)] for f in failures]
        found = [a for a in at if a["plan"] is not None]
        ratio = statistics.fmean(a["plan"] / max(a["bound"], 1) for a in found) if found else float("nan")
        lines.append(f"| {step} | {statistics.median(a['bound'] for a in at)} | "
                     f"{statistics.median(a['plan'] for a in found) if found else '-'} | {ratio:.1f} | "
                     f"{len(at) - len(found)} |")
    control = row.get("control")
    if control:
        found = [(b, p) for b, p in zip(control["bounds"], control["plans"], strict=True) if p is not None and b]
        what = (f"goals walked back {control['moves'][0]}-{control['moves'][1]} random moves" if control["kind"] == "walked-back"
                else "goals with their most enclosed module moved out beside them")
        lines += ["", f"Control, {control['pairs']} {what}: the policy alone solves {control['success']:.0%} within {control['horizon']} steps; "
                      f"bound median {statistics.median(control['bounds'])}, search plan median "
                      f"{statistics.median(p for _, p in found) if found else '-'}, plan / bound (mean) "
                      f"{statistics.fmean(p / b for b, p in found) if found else float('nan'):.1f}; "
                      f"{control['detours']} with a plan >= 3 x the bound, "
                      + (f"{control['detour_success']:.0%} of them solved" if control["detours"] else "none to count")]
        if "enclosure" in control:
            by = {}
            for walls, solved in zip(control["enclosure"], control["solved"], strict=True):
                by.setdefault(walls, []).append(solved)
            lines.append("By the emptied cell's face neighbours in the goal: " + ", ".join(
                f"{walls}: {sum(v)} of {len(v)} solved" for walls, v in sorted(by.items())))
    return lines


def figure(row: dict, out: Path) -> Path:
    """The failed episodes' bounds against the step (one grey line each, log scale), and at
    each searched step the search's plans from there (dots)."""
    fig, ax = plt.subplots(figsize=(7, 4))
    steps = list(range(row.get("bounds_from", 0), row["horizon"] + 1, row.get("every", 1)))
    for i, record in enumerate(row["failures"]):
        ax.plot(steps, [max(b, 0.8) for b in record["bounds_every"]], color="0.6", lw=0.8,
                label="lower bound along a failed episode" if i == 0 else None)
    for j, step in enumerate(row.get("steps", [])):
        plans = [f["at"][str(step)]["plan"] for f in row["failures"] if f["at"][str(step)]["plan"] is not None]
        ax.plot([step] * len(plans), plans, "o", color="C3", alpha=0.6, ms=4,
                label="the search's plan from there" if j == 0 else None)
    ax.set(yscale="log", xlabel="step", ylabel="moves to the goal",
           title=f"{row['modules']} modules: the {row['failed']} of {row['pairs']} episodes the policy "
                 f"({row['mode']}) does not finish")
    if row["failures"]:
        ax.legend(fontsize=8)
    else:  # nothing to draw: say so rather than leave an empty frame
        ax.text(0.5, 0.5, "every episode reached the goal", transform=ax.transAxes, ha="center", va="center")
        ax.set(yscale="linear", yticks=[], xlim=(0, row["horizon"]))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, out)


def walled_in_share(n: int, count: int = 1000, seed: int = 1) -> float:
    """The share of ``count`` growth goals of ``n`` modules with a cell walled in on all six sides."""
    goals = lattice.sample_goals("growth", n, count, torch.Generator().manual_seed(seed))
    return float((lattice.face_neighbour_counts(goals) == 6).any(-1).double().mean())


def walls_figure(rows: list[dict], out: Path) -> Path:
    """Left: the share of growth goals with a cell walled in on all sides, against n. Right: the
    policy alone on displaced-module endgames (saved ``--control displaced`` runs), by the
    emptied cell's walls, against n."""
    fig, (share, solved) = plt.subplots(1, 2, figsize=(9, 3.6))
    sizes = [10, 14, 20, 30, 50]
    share.plot(sizes, [100 * walled_in_share(n) for n in sizes], "o-", color="C0")
    share.set(xlabel="modules", ylabel="% of growth goals", title="goals with a cell walled in on all sides", ylim=(0, 100))
    rows = sorted(rows, key=lambda r: r["modules"])
    for walls, colour in ((6, "C3"), (5, "C1")):
        points = [(r["modules"], [ok for w, ok in zip(r["control"]["enclosure"], r["control"]["solved"], strict=True) if w == walls])
                  for r in rows]
        points = [(n, 100 * sum(v) / len(v), len(v)) for n, v in points if v]
        solved.plot([n for n, _, _ in points], [rate for _, rate, _ in points], "o-", color=colour,
                    label=f"emptied cell with {walls} walls")
        for n, rate, k in points:
            solved.annotate(f"{k}", (n, rate), textcoords="offset points", xytext=(4, 4), fontsize=7, color=colour)
    solved.plot([r["modules"] for r in rows], [100 * r["control"]["success"] for r in rows], "s--", color="0.4",
                label="all displaced-module endgames")
    solved.set(xlabel="modules", ylabel="% solved by the policy alone", ylim=(0, 105),
               title="a module moved out (endgames per point)")
    solved.legend(fontsize=7)
    for ax in (share, solved):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--modules", type=int, default=50)
    parser.add_argument("--checkpoint", type=existing_file, default=Path("pretrained/factorised20_mixed.pt"))
    parser.add_argument("--pairs", type=int, default=24)
    parser.add_argument("--start", choices=("line", "random"), default="line")
    parser.add_argument("--mode", choices=tuple(m for m in MODES if m != "search"), default="loop_free")
    parser.add_argument("--steps", type=int, nargs="*", default=None,
                        help="steps of the failed episodes to search from (default: 65%%, 80%% and 100%% of the "
                             "horizon; none: no searches)")
    parser.add_argument("--horizon", type=int, default=0, help="steps per episode (0: default_max_steps(n))")
    parser.add_argument("--every", type=int, default=10, help="steps between the bounds recorded along an episode")
    parser.add_argument("--beam", type=int, default=64)
    parser.add_argument("--seed", type=int, default=2024, help="the pairs: seed + n, as large_n_planning.py")
    parser.add_argument("--control", choices=("walked-back", "displaced"), default=None,
                        help="endgames not of the policy's making, played and searched beside its failures")
    parser.add_argument("--control-pairs", type=int, default=100)
    parser.add_argument("--walk-moves", type=int, nargs=2, default=(4, 40), metavar=("LOW", "HIGH"),
                        help="--control walked-back: random moves back from the goal")
    parser.add_argument("--control-horizon", type=int, default=200, help="steps per control episode")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None, help="a JSON file of the row and every failed pair")
    parser.add_argument("--figure", type=Path, default=None, help="default: beside --out, .png")
    parser.add_argument("--from-json", type=existing_file, default=None, help="a saved --out: its table and figure only")
    parser.add_argument("--walls-figure", type=existing_file, nargs="+", default=None, metavar="JSON",
                        help="saved --control displaced runs (one per size): the walled-in cells figure to --figure only")
    args = parser.parse_args(argv)
    horizon = args.horizon or (default_max_steps(args.modules) if args.modules >= 2 else 0)
    steps = args.steps if args.steps is not None else [round(f * horizon) for f in (0.65, 0.8, 1.0)]
    if args.modules < 2 or args.pairs < 1 or args.every < 1 or args.beam < 1 or args.horizon < 0 \
            or not all(0 <= s <= horizon for s in steps) or args.control_pairs < 1 or args.control_horizon < 1 \
            or not 0 <= args.walk_moves[0] <= args.walk_moves[1]:
        parser.error(f"need --modules >= 2, --pairs, --every, --beam, --control-pairs, --control-horizon >= 1, --horizon >= 0, "
                     f"--steps within 0..{horizon} (the horizon) and 0 <= --walk-moves LOW <= HIGH")
    if args.walls_figure is not None:
        try:
            rows = [json.loads(path.read_text()) for path in args.walls_figure]
            if not all(row.get("control", {}).get("kind") == "displaced" for row in rows):
                raise ValueError("no --control displaced in it")
            print(f"wrote {walls_figure(rows, args.figure or Path('walled_in.png'))}")
        except (ValueError, KeyError, TypeError) as error:
            parser.exit(2, f"endgame_gap.py: error: --walls-figure: not --control displaced runs of this script ({error})\n")
        return 0
    if args.from_json is not None:
        try:
            row = json.loads(args.from_json.read_text())
            print("\n".join(summary(row)))
        except (ValueError, KeyError, TypeError) as error:
            parser.exit(2, f"endgame_gap.py: error: --from-json {args.from_json}: not an --out of this script ({error!r})\n")
        if args.figure is not None:
            print(f"wrote {figure(row, args.figure)}")
        return 0
    torch.set_num_threads(args.threads)
    try:
        policy = load_policy(args.checkpoint, num_modules=args.modules)
    except ValueError as error:  # a policy file of another size, or not a policy file
        parser.exit(2, f"endgame_gap.py: error: {error}\n")
    row = measure(policy, args.modules, args.pairs, args.start, args.mode, steps, args.every, args.beam, args.seed,
                  horizon)
    if args.control is not None:
        row["control"] = control(policy, args.control, args.modules, args.control_pairs, tuple(args.walk_moves),
                                 args.control_horizon, args.mode, args.beam, args.seed)
    row["checkpoint"] = str(args.checkpoint)
    print("\n".join(summary(row)))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.out, json.dumps(row, indent=1) + "\n")
    target = args.figure or (args.out.with_suffix(".png") if args.out else None)
    if target is not None:
        print(f"wrote {figure(row, target)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
