"""The learned planner at 14 to 50 modules, where exact search cannot run: policy alone and
policy search against the lower bound, per module count.

    python experiments/large_n_planning.py --modules 14 20 30 50 --goals 100 --search-goals 20 \
        --checkpoint pretrained/factorised10_paper.pt --out docs/results-data/large_n_planning.json
    python experiments/large_n_planning.py --modules 20 --start random --goals 50 --search-goals 10
    python experiments/large_n_planning.py --from-json a.json b.json --figure both.png   # table and figure only

For each n, ``--goals`` fresh (start, goal) pairs (``--start`` line: the paper's line; random:
grown shapes, relabelled; goals grown at random, seeded) and the horizon
``msrs_torchrl.envs.default_max_steps(n)``:

- *policy alone*: one batched episode per pair in ``MSRSEnv``, sampled and loop-free greedy
  (``msrs_torchrl.evaluation.run_episodes``; ``--guarded``: also the guarded mode, loop-free
  that walls in no empty goal cell where it need not; ``--opening``: also the opening mode,
  guarded that first moves a wall away from a walled-in goal cell; ``--guarded-sampled``: also
  guarded with actions drawn from the policy, seeded by ``--seed``; ``--opening-sampled``: the
  same for the opening mode), each success rate with its 95% Wilson
  interval (``success_ci95``); time per plan is the batch's time over the pairs;
- *policy search*: :func:`msrs_torchrl.planning.policy_search` on the first ``--search-goals``
  pairs, one at a time (latency), at ``--beam`` (once more at 4x the width where that finds
  nothing), at most the horizon of moves: success, time per plan (median, max);
- moves are compared with ``planning.moves_lower_bound`` (a lower bound on the optimum, so
  moves / bound is an upper bound on moves / optimum).

A factorised policy serves any n (``--checkpoint``), so sizes it was not trained at are
zero-shot. Prints a Markdown table; ``--out`` writes the rows as JSON (after every searched plan,
with each plan's moves, bound and time) and ``--figure`` (default: beside ``--out``) a log-scale
figure of plan length and time per plan against n. A long measurement (100 searches at 50
modules take about two hours) goes on after a stop with the same command and ``--resume``: the
rows of ``--out`` made with the same settings keep their results, and only the pairs not yet
searched are searched (a larger ``--search-goals`` adds pairs to a finished row).
``--retry-depth D`` then searches the pairs that found no plan within the horizon once more, up
to ``D`` moves (their records get ``max_depth``; the summary counts them as ``found_deeper``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch
from matplotlib.ticker import NullLocator
from tqdm import tqdm

from msrs_torchrl.checkpoint import load_policy
from msrs_torchrl.config.cli import existing_file
from msrs_torchrl.envs import default_max_steps
from msrs_torchrl.evaluation import draw_pairs, measure_rows, run_episodes, wilson_interval
from msrs_torchrl.figures.style import plt, save_figure
from msrs_torchrl.planning import PathNotFoundError, moves_lower_bound, policy_search


def _mean(values):
    return statistics.fmean(values) if values else None


def policy_alone(policy, starts, goals, bounds, max_steps: int, mode: str, seed: int) -> dict:
    began = time.perf_counter()
    result = run_episodes(policy, starts, goals, max_steps, mode=mode, seed=seed)
    seconds = time.perf_counter() - began
    ok = result.success
    ratios = (result.moves[ok].double() / bounds[ok].double()).tolist()
    return {"success": float(ok.double().mean()), "success_ci95": list(wilson_interval(int(ok.sum()), len(ok))),
            "moves_mean": _mean(result.moves[ok].double().tolist()),
            "moves_over_bound": _mean(ratios), "s_per_plan": seconds / len(starts),
            "solved": ok.int().tolist()}  # per pair, for paired comparisons of modes and policies


def search_summary(plans: list[dict], pairs: int) -> dict:
    """Success, moves / bound and time per plan over the searched ``plans`` (one record each:
    ``moves`` or None, ``bound``, ``s``) of the ``pairs`` pairs to search."""
    moves = [p["moves"] for p in plans if p["moves"] is not None]
    ratios = [p["moves"] / p["bound"] for p in plans if p["moves"] is not None]
    times = [p["s"] for p in plans]
    done = len(plans)
    return {"success": len(moves) / done, "pairs": done, "pairs_to_search": pairs, "moves_mean": _mean(moves),
            "moves_over_bound": _mean(ratios), "s_median": statistics.median(times), "s_max": max(times),
            "s_mean": statistics.fmean(times), "s_p90": statistics.quantiles(times, n=10)[-1] if done > 1 else times[0],
            "within_1_1_of_bound": sum(r <= 1.1 for r in ratios) / done,
            "found_deeper": sum(p.get("max_depth") is not None and p["moves"] is not None for p in plans)}


def search(policy, starts, goals, bounds, max_steps: int, beam: int, plans: list[dict] | None = None,
           on_plan=None) -> list[dict]:
    """Search the pairs one at a time, after the ``plans`` already made (a resumed run: those
    pairs are skipped); ``on_plan(plans)`` after each, so a stopped run keeps them."""
    plans = [] if plans is None else list(plans)
    todo = list(zip(starts, goals, bounds.tolist(), strict=True))[len(plans):]
    pairs = tqdm(todo, total=len(starts), initial=len(plans), desc="policy search", unit="plan", leave=False,
                 disable=len(starts) < 10)
    for start, goal, bound in pairs:
        began = time.perf_counter()
        plan = search_pair(policy, start, goal, beam, max_steps)
        plans.append({"moves": None if plan is None else len(plan), "bound": int(bound),
                      "s": time.perf_counter() - began})
        if on_plan is not None:
            on_plan(plans)
    return plans


def search_pair(policy, start, goal, beam: int, max_depth: int) -> list[int] | None:
    """A plan at ``beam``, else at 4 x ``beam``, else None."""
    for width in (beam, 4 * beam):
        try:
            return policy_search(policy, start, goal, beam_width=width, max_depth=max_depth)
        except PathNotFoundError:
            continue
    return None


def retry_deeper(policy, starts, goals, plans: list[dict], beam: int, depth: int, on_plan=None) -> list[dict]:
    """Search again, up to ``depth`` moves, the pairs of ``plans`` that found none within a
    shorter depth; a plan found so is marked with its ``max_depth`` and its time includes the
    failed search's."""
    for i, record in enumerate(plans):
        if record["moves"] is not None or record.get("max_depth", 0) >= depth:
            continue
        began = time.perf_counter()
        plan = search_pair(policy, starts[i], goals[i], beam, depth)
        record.update(moves=None if plan is None else len(plan), max_depth=depth,
                      s=record["s"] + time.perf_counter() - began)
        print(f"pair {i + 1}: {'no plan' if plan is None else f'{len(plan)} moves'} within {depth} moves, "
              f"{record['s']:.0f} s in all", flush=True)
        if on_plan is not None:
            on_plan(plans)
    return plans


def measure(policy_file: Path, n: int, goals: int, search_goals: int, beam: int, start: str, seed: int,
            previous: dict | None = None, on_row=None, retry_depth: int = 0, rules: tuple[str, ...] = ()) -> dict:
    """One row: the policy alone on ``goals`` pairs (``rules``: in those of :data:`RULES` too), then
    search on the first ``search_goals``.
    ``previous``: this row from a stopped run of the same settings: its results are kept and
    its searched pairs are not searched again. ``on_row(row)`` after every plan."""
    policy = load_policy(policy_file, num_modules=n)
    max_steps = default_max_steps(n)
    starts, targets = draw_pairs(n, goals, torch.Generator().manual_seed(seed + n), start=start)
    bounds = moves_lower_bound(starts, targets)
    row = {"modules": n, "start": start, "pairs": goals, "max_steps": max_steps,
           "bound_mean": float(bounds.double().mean()), "checkpoint": str(policy_file), "seed": seed,
           "search_beam": beam, "search": None}
    for mode in ("sampled", "loop_free", *rules):
        row[mode] = previous[mode] if previous and mode in previous else \
            policy_alone(policy, starts, targets, bounds, max_steps, mode, seed)
    k = min(search_goals, goals)
    if on_row is not None:  # the policy-alone results, before the (long) search
        on_row(row)

    def keep(plans):
        row["search"], row["search_plans"] = search_summary(plans, k), plans
        if on_row is not None:
            on_row(row)

    if k:
        done = (previous or {}).get("search_plans", [])[:k]
        plans = search(policy, starts[:k], targets[:k], bounds[:k], max_steps, beam, plans=done, on_plan=keep)
        if retry_depth > max_steps:
            plans = retry_deeper(policy, starts[:k], targets[:k], plans, beam, retry_depth, on_plan=keep)
        keep(plans)
    return row


#: What a resumed row must share with the run that goes on from it.
SAME_RUN = ("start", "pairs", "max_steps", "checkpoint", "seed", "search_beam")
#: The policy-alone modes beyond sampled and loop-free that a row may hold (one rule each, no
#: search), and how the figure draws each.
RULES = {"guarded": "^:", "opening": "v:", "guarded_sampled": "d:", "opening_sampled": "P:"}


def _rules_in(rows: list[dict]) -> list[str]:
    """The rule modes some row measured: a column and a line only for those."""
    return [m for m in RULES if any(m in r for r in rows)]


def _pct(value) -> str:
    return "–" if value is None else f"{100 * value:.0f}%"


def _rate(mode: dict, pairs: int) -> str:
    """A policy-alone success rate with its 95% Wilson interval (from the count for rows written
    before they kept it)."""
    low, high = mode.get("success_ci95") or wilson_interval(round(mode["success"] * pairs), pairs)
    return f"{100 * mode['success']:.1f}% ({100 * low:.1f}-{100 * high:.1f})"


def _ratio(value) -> str:
    return "–" if value is None else f"{value:.3f}"


def table(rows: list[dict]) -> str:
    rules = _rules_in(rows)
    lines = ["| modules | start | bound (mean) | sampled (95% interval) | loop-free (95% interval) "
             + "".join(f"| {m} (95% interval) " for m in rules) + "| moves / bound (loop-free) | policy s/plan "
             "| search | search moves / bound | search s/plan (median, max) |",
             "|---|---|---|---|---|---|---|---|---|---|" + "---|" * len(rules)]
    for r in rows:
        s = r["search"]
        search_cols = ("–", "–", "–") if s is None else (
            f"{_pct(s['success'])} of {s['pairs']}", _ratio(s["moves_over_bound"]), f"{s['s_median']:.2f}, {s['s_max']:.2f}")
        lines.append(
            f"| {r['modules']} | {r['start']} | {r['bound_mean']:.1f} | {_rate(r['sampled'], r['pairs'])} "
            f"| {_rate(r['loop_free'], r['pairs'])} "
            + "".join(f"| {_rate(r[m], r['pairs'])} " if m in r else "| – " for m in rules)
            + f"| {_ratio(r['loop_free']['moves_over_bound'])} "
            f"| {r['loop_free']['s_per_plan']:.3f} | {' | '.join(search_cols)} |"
        )
    return "\n".join(lines)


def figure(rows: list[dict], out: Path) -> Path:
    ns = [r["modules"] for r in rows]
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    left.plot(ns, [r["bound_mean"] for r in rows], "k_--", markersize=12, label="lower bound (mean)")  # a mark: one size shows too
    left.plot(ns, [r["loop_free"]["moves_mean"] for r in rows], "o-", label="policy alone, loop-free")
    rules = _rules_in(rows)
    for m in rules:  # their own solved pairs (more at 50 modules): not loop-free's mean
        left.plot(ns, [r[m]["moves_mean"] if m in r else None for r in rows], RULES[m], label=f"policy alone, {m}")
    searched = any(r["search"] for r in rows)  # no empty legend entry for a measurement without searches
    if searched:
        left.plot(ns, [r["search"]["moves_mean"] if r["search"] else None for r in rows], "s-", label="policy search")
    left.set(xscale="log", yscale="log", xlabel="modules", ylabel="moves per plan (mean, solved)")
    right.plot(ns, [r["loop_free"]["s_per_plan"] for r in rows], "o-", label="policy alone (batched)")
    for m in rules:
        right.plot(ns, [r[m]["s_per_plan"] if m in r else None for r in rows], RULES[m], label=f"{m} (batched)")
    if searched:
        right.plot(ns, [r["search"]["s_median"] if r["search"] else None for r in rows], "s-", label="policy search (median)")
    right.set(xscale="log", yscale="log", xlabel="modules", ylabel="seconds per plan")
    for ax in (left, right):
        ax.set_xticks(ns, [str(n) for n in ns])
        ax.xaxis.set_minor_locator(NullLocator())  # the y axis keeps its minor labels: a range within a decade has no major one
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    starts = " and ".join(dict.fromkeys(r["start"] for r in rows))  # every row's, in order, once (--from-json joins files)
    models = ", ".join(dict.fromkeys(Path(r["checkpoint"]).name for r in rows))
    fig.suptitle(f"Learned planning from the {starts} start{'s' if ' and ' in starts else ''}, {models}")
    fig.tight_layout()
    return save_figure(fig, out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--modules", type=int, nargs="+", default=[14, 20, 30, 50])
    parser.add_argument("--goals", type=int, default=100, help="pairs per module count for the policy alone")
    parser.add_argument("--search-goals", type=int, default=20, help="of those, how many policy search plans (0: none)")
    parser.add_argument("--beam", type=int, default=64)
    parser.add_argument("--start", choices=("line", "random"), default="line")
    parser.add_argument("--checkpoint", type=existing_file, default=Path("pretrained/factorised10_paper.pt"))
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None, help="write the rows as JSON (after every plan)")
    parser.add_argument("--resume", action="store_true",
                        help="keep --out's rows of the same settings and search only the pairs not yet searched")
    parser.add_argument("--retry-depth", type=int, default=0,
                        help="search the pairs that found no plan within the horizon again, up to this many moves")
    parser.add_argument("--guarded", action="store_true",
                        help="the policy alone in the guarded mode too (loop-free, walling in no empty goal cell)")
    parser.add_argument("--opening", action="store_true",
                        help="the policy alone in the opening mode too (guarded, moving a wall away from a walled-in goal cell first)")
    parser.add_argument("--guarded-sampled", action="store_true",
                        help="the policy alone in the guarded-sampled mode too (guarded, actions drawn from the policy)")
    parser.add_argument("--opening-sampled", action="store_true",
                        help="the policy alone in the opening-sampled mode too (opening, actions drawn from the policy)")
    parser.add_argument("--figure", type=Path, default=None, help="default: beside --out, .png")
    parser.add_argument("--from-json", type=existing_file, nargs="+", default=None,
                        help="measure nothing: the table and the figure of the rows in these files (earlier --out)")
    args = parser.parse_args()
    if min(args.modules) < 2 or args.goals < 1 or args.search_goals < 0 or args.beam < 1 or args.retry_depth < 0:
        parser.error("need --modules >= 2, --goals >= 1, --search-goals >= 0, --beam >= 1 and --retry-depth >= 0")
    if args.resume and args.out is None:
        parser.error("--resume needs --out (the file to go on from)")
    torch.set_num_threads(args.threads)
    if args.from_json:
        rows = sorted((row for path in args.from_json for row in json.loads(Path(path).read_text())),
                      key=lambda row: row["modules"])
        print(table(rows))
        if args.figure:
            print(f"wrote {figure(rows, args.figure)}")
        return
    for n in args.modules:  # before any measurement: a policy of another size is one line, not a traceback
        try:
            load_policy(args.checkpoint, num_modules=n)
        except ValueError as error:
            parser.exit(2, f"large_n_planning.py: error: {error}\n")

    def settings(n):  # what a resumed row must share with this run (SAME_RUN)
        return {"start": args.start, "pairs": args.goals, "max_steps": default_max_steps(n),
                "checkpoint": str(args.checkpoint), "seed": args.seed, "search_beam": args.beam}

    def one(n, previous, on_row):
        if previous is not None:
            print(f"{n} modules: resuming, {len(previous.get('search_plans', []))} plans already searched", flush=True)
        # measure() writes the row after the policy alone and after every plan
        row = measure(args.checkpoint, n, args.goals, args.search_goals, args.beam, args.start, args.seed,
                      previous=previous, on_row=on_row, retry_depth=args.retry_depth,
                      rules=tuple(m for m in RULES if getattr(args, m)))
        print(f"{n} modules done: {json.dumps({k: v for k, v in row.items() if k != 'search_plans'})}", flush=True)
        return row

    rows = measure_rows(args.modules, settings, one, out=args.out, resume=args.resume)
    print(table(rows))
    target = args.figure or (args.out.with_suffix(".png") if args.out else None)
    if target:
        print(f"wrote {figure(rows, target)}")


if __name__ == "__main__":
    main()
