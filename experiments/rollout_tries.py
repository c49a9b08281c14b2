"""Best of K drawn episodes: what more tries of a sampled rollout buy, in success and plan length.

    python experiments/rollout_tries.py --modules 20 50 --pairs 100 --tries 8 \
        --checkpoint pretrained/factorised50_mixed.pt --out docs/results-data/large_n/tries_line.json
    python experiments/rollout_tries.py --from-json a.json b.json --figure tries.png   # table and figure only

For each n, the rows' ``--pairs`` line (or ``--start random``) -> growth pairs of
``large_n_planning.py`` (``--seed`` + n) and its horizon ``default_max_steps(n)``. The policy
plays every pair ``--tries`` times in a sampled ``--mode`` (default ``opening_sampled``,
``plan.py method=rollout``'s), each try one batched ``run_episodes`` call with its own draw
seed: ``--seed`` + try, so try 0 plays ``large_n_planning.py``'s episodes of the same mode. Best
of k (k = 1, 2, 4, ... ``--tries``): a pair is solved if one of its first k tries is, with the
shortest of those plans (and its length after ``shortcut_plan``, ``plan.py``'s default: the
plan shortened through its own configurations); seconds per plan add up the k tries
(``policy_rollout(..., tries=k)`` plays its k episodes in one batch and stops at the first to
arrive, so it takes less).

``--horizon 2`` plays each episode twice the size's horizon and counts the pairs whose plan,
as played and after the shortcut, still fits in the size's horizon.

``--out`` is written after every try; ``--resume`` goes on from it (the tries already played
are kept). Prints a Markdown table and draws (``--figure``, default beside ``--out``) success
and moves over the lower bound against k.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from msrs_torchrl.checkpoint import load_policy
from msrs_torchrl.config.cli import existing_file
from msrs_torchrl.envs import default_max_steps
from msrs_torchrl.evaluation import draw_pairs, measure_rows, run_episodes, wilson_interval
from msrs_torchrl.evaluation.modes import MODES
from msrs_torchrl.figures.style import plt, save_figure
from msrs_torchrl.planning import moves_lower_bound, shortcut_plan

#: The modes whose episodes differ from try to try (the others rank by probability: one try says all).
SAMPLED_MODES = tuple(m for m in MODES if m == "sampled" or m.endswith("_sampled"))


def play_try(policy, starts, goals, max_steps: int, mode: str, seed: int) -> dict:
    """One episode per pair, drawn with ``seed``: per pair solved (0/1), moves and the moves of
    its plan shortened through its own configurations (``shortcut_plan``; None if not solved),
    the seconds of the episodes and of the shortcuts."""
    began = time.perf_counter()
    result = run_episodes(policy, starts, goals, max_steps, mode=mode, seed=seed)
    played = time.perf_counter() - began
    moves = [int(m) if ok else None for m, ok in zip(result.moves.tolist(), result.success.tolist(), strict=True)]
    short = [None if m is None else len(shortcut_plan(start, result.actions[i, :m].tolist(), goal))
             for i, (m, start, goal) in enumerate(zip(moves, starts, goals, strict=True))]
    return {"seed": seed, "solved": result.success.int().tolist(), "moves": moves, "s": played,
            "shortcut_moves": short, "shortcut_s": time.perf_counter() - began - played}


def best_of(row: dict, k: int) -> dict:
    """Over the first ``k`` tries of ``row``: success (any try), moves / bound of the shortest
    solved try per pair, seconds per plan of the k tries together."""
    tries = row["tries"][:k]
    pairs = row["pairs"]
    best = [min((t["moves"][i] for t in tries if t["moves"][i] is not None), default=None) for i in range(pairs)]
    solved = [b is not None for b in best]
    ratios = [b / bound for b, bound in zip(best, row["bounds"], strict=True) if b is not None]
    out = {"k": k, "success": sum(solved) / pairs, "success_ci95": list(wilson_interval(sum(solved), pairs)),
           "moves_over_bound": sum(ratios) / len(ratios) if ratios else None,
           "s_per_plan": sum(t["s"] for t in tries) / pairs, "solved": [int(s) for s in solved],
           "shortcut_over_bound": None}
    if ratios and all("shortcut_moves" in t for t in tries):  # rows written before shortcuts have none
        # Per solved pair, the shortest try's shortcut (of equally long ones, the first): what plan.py shortens.
        short = {i: min((t["moves"][i], j, t["shortcut_moves"][i]) for j, t in enumerate(tries) if t["moves"][i] is not None)[2]
                 for i in range(pairs) if solved[i]}
        out["shortcut_over_bound"] = sum(m / row["bounds"][i] for i, m in short.items()) / len(short)
        out["shortcut_s_per_plan"] = sum(t["shortcut_s"] for t in tries) / pairs
        # Episodes played past the size's horizon (--horizon > 1): the pairs whose plan fits in it.
        within = default_max_steps(row["modules"]) if "modules" in row else None
        if within is not None and row.get("max_steps", within) > within:
            out["within_horizon"] = sum(b is not None and b <= within for b in best) / pairs
            out["shortcut_within_horizon"] = sum(m <= within for m in short.values()) / pairs
    return out


def ks(tries: int) -> list[int]:
    """1, 2, 4, ... up to ``tries``, and ``tries`` itself."""
    out = [1]
    while out[-1] * 2 < tries:
        out.append(out[-1] * 2)
    return out + [tries] if tries > 1 else out


def measure(policy_file: Path, n: int, pairs: int, tries: int, mode: str, start: str, seed: int,
            previous: dict | None = None, on_row=None, horizon: float = 1.0) -> dict:
    """One row: ``tries`` tries of every pair (after ``previous``'s, a stopped run's), each at
    ``horizon`` x ``default_max_steps(n)`` steps, its best-of summaries; ``on_row(row)`` after
    every try."""
    policy = load_policy(policy_file, num_modules=n)
    max_steps = round(horizon * default_max_steps(n))
    starts, goals = draw_pairs(n, pairs, torch.Generator().manual_seed(seed + n), start=start)
    row = {"modules": n, "start": start, "pairs": pairs, "max_steps": max_steps, "checkpoint": str(policy_file),
           "seed": seed, "mode": mode, "bounds": moves_lower_bound(starts, goals).tolist(),
           "tries": list((previous or {}).get("tries", []))[:tries]}
    for t in range(len(row["tries"]), tries):
        row["tries"].append(play_try(policy, starts, goals, max_steps, mode, seed + t))
        row["best_of"] = [best_of(row, k) for k in ks(len(row["tries"]))]
        print(f"{n} modules, try {t + 1} of {tries}: {100 * row['best_of'][-1]['success']:.1f}% solved by one of them", flush=True)
        if on_row is not None:
            on_row(row)
    row["best_of"] = [best_of(row, k) for k in ks(len(row["tries"]))]
    return row


def table(rows: list[dict]) -> str:
    lines = ["| modules | start | mode | pairs | best of k | success (95% interval) | moves / bound | shortcut: moves / bound "
             "| s per plan (k tries) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        for b in r["best_of"]:
            low, high = b["success_ci95"]
            ratio, short = ("–" if b.get(key) is None else f"{b[key]:.3f}" for key in ("moves_over_bound", "shortcut_over_bound"))
            steps = f"{r['pairs']}" if "within_horizon" not in b else (
                f"{r['pairs']} ({r['max_steps']} steps; plans within {default_max_steps(r['modules'])}: "
                f"{100 * b['within_horizon']:.1f}%, shortcut {100 * b['shortcut_within_horizon']:.1f}%)")
            lines.append(f"| {r['modules']} | {r['start']} | {r['mode']} | {steps} | {b['k']} "
                         f"| {100 * b['success']:.1f}% ({100 * low:.1f}-{100 * high:.1f}) | {ratio} | {short} | {b['s_per_plan']:.3g} |")
    return "\n".join(lines)


def figure(rows: list[dict], out: Path) -> Path:
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4.6))
    for i, r in enumerate(rows):
        # each row's points a little apart on the log axis, so that the intervals do not hide each other
        k = [b["k"] * 1.04 ** (i - (len(rows) - 1) / 2) for b in r["best_of"]]
        label = f"{r['modules']} modules, {r['start']} ({r['pairs']} pairs)"
        left.errorbar(k, [100 * b["success"] for b in r["best_of"]],
                      yerr=[[100 * (b["success"] - b["success_ci95"][0]) for b in r["best_of"]],
                            [100 * (b["success_ci95"][1] - b["success"]) for b in r["best_of"]]],
                      fmt="o-", capsize=3, label=label)
        line, = right.plot(k, [b["moves_over_bound"] for b in r["best_of"]], "o-", label=label)
        if all(b.get("shortcut_over_bound") is not None for b in r["best_of"]):  # dashed: after shortcut_plan
            right.plot(k, [b["shortcut_over_bound"] for b in r["best_of"]], "x--", color=line.get_color())
    left.set(xlabel="tries (best of k)", ylabel="pairs solved (%), 95% interval", xscale="log")
    right.set(xlabel="tries (best of k)", ylabel="moves / lower bound (shortest solved try;\ndashed: shortcut)", xscale="log")
    ticks = sorted({b["k"] for r in rows for b in r["best_of"]})
    for ax in (left, right):
        ax.set_xticks(ticks, [str(k) for k in ticks])
        ax.minorticks_off()
        ax.grid(alpha=0.3)
    handles, labels = right.get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc="lower center", ncol=3, frameon=False)  # below: inside, it hid points
    models = ", ".join(dict.fromkeys(Path(r["checkpoint"]).name for r in rows))
    fig.suptitle(f"Best of k drawn episodes ({', '.join(dict.fromkeys(r['mode'] for r in rows))}), {models}")
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    return save_figure(fig, out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--modules", type=int, nargs="+", default=[20, 50])
    parser.add_argument("--pairs", type=int, default=100)
    parser.add_argument("--tries", type=int, default=8, help="episodes per pair, each with its own draw seed")
    parser.add_argument("--mode", choices=SAMPLED_MODES, default="opening_sampled")
    parser.add_argument("--start", choices=("line", "random"), default="line")
    parser.add_argument("--checkpoint", type=existing_file, default=Path("pretrained/factorised50_mixed.pt"))
    parser.add_argument("--seed", type=int, default=2024, help="the pairs (seed + n) and try t's draws (seed + t)")
    parser.add_argument("--horizon", type=float, default=1.0,
                        help="each episode's steps as a multiple of default_max_steps(n); above 1, the table also counts the "
                             "pairs whose plan, and whose shortcut plan, fits in default_max_steps(n)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None, help="the rows as JSON, written after every try")
    parser.add_argument("--resume", action="store_true", help="keep the tries of --out's rows made with the same settings")
    parser.add_argument("--figure", type=Path, default=None, help="default: beside --out, .png")
    parser.add_argument("--from-json", type=existing_file, nargs="+", default=None,
                        help="saved --out files: their rows' table and one figure only")
    args = parser.parse_args()
    if args.from_json:
        rows = []
        for path in args.from_json:
            try:
                rows += json.loads(path.read_text())
                table(rows)
            except (ValueError, KeyError, TypeError) as error:
                parser.exit(2, f"rollout_tries.py: error: {path} is not a rollout_tries.py --out file ({error!r})\n")
        print(table(rows))
        print(f"wrote {figure(rows, args.figure or args.from_json[0].with_suffix('.png'))}")
        return
    if args.tries < 1 or args.pairs < 1 or not args.horizon > 0:
        parser.error(f"--tries and --pairs must be >= 1 and --horizon > 0, got {args.tries}, {args.pairs} and {args.horizon}")
    torch.set_num_threads(args.threads)
    for n in args.modules:  # before any measurement: a policy of another size is one line, not a traceback
        try:
            load_policy(args.checkpoint, num_modules=n)
        except ValueError as error:
            parser.exit(2, f"rollout_tries.py: error: {error}\n")

    def settings(n):  # what a resumed row must share with this run
        return {"start": args.start, "pairs": args.pairs, "max_steps": round(args.horizon * default_max_steps(n)),
                "checkpoint": str(args.checkpoint), "seed": args.seed, "mode": args.mode}

    rows = measure_rows(args.modules, settings, lambda n, previous, on_row: measure(
        args.checkpoint, n, args.pairs, args.tries, args.mode, args.start, args.seed, previous=previous, on_row=on_row,
        horizon=args.horizon),
        out=args.out, resume=args.resume)
    print(table(rows))
    target = args.figure or (args.out.with_suffix(".png") if args.out else None)
    if target:
        print(f"wrote {figure(rows, target)}")


if __name__ == "__main__":
    main()
