"""One scaling table and figure from 4 to 50 modules: exact search, the policy alone, policy
search and the classical planner, from the measured rows the other experiments wrote.

    python experiments/scaling_summary.py                      # the table (Markdown) and the figure
    python experiments/scaling_summary.py --learned docs/results-data/large_n/m20_stage.json

Sources (all measured on this project's 2-core CPU with one torch thread; see each page):

- ``docs/figures/scaling_astar.json`` (``experiments/scaling.py``, 4-11 modules, 20 line ->
  growth goals each): A* (exact), the policy alone (loop-free greedy) and policy search with
  ``factorised10_paper.pt``;
- ``docs/results-data/large_n/zero_shot_*.json`` (``experiments/large_n_planning.py``, 14-50
  modules, line -> growth goals): the same policy file, zero-shot there;
- ``--learned`` files: rows of the same script with a policy trained further (its own columns;
  ``--policy-mode`` names which of their policy-alone modes fills its policy-alone column, such as
  ``opening_sampled``, ``plan.py method=rollout``'s default; loop-free by default);
- ``docs/results-data/classical_peer*.json`` (``experiments/classical_peer.py``): Sung et
  al.'s planner (2015 version) against our policy search on the random start -> growth goal
  pairs it accepts (8, 10, 14 and 20 modules).

Moves are over the lower bound ``planning.moves_lower_bound`` (or the exact optimum where the
source has it); times are seconds per plan (median where the source has it, else mean).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from msrs_torchrl.evaluation.modes import MODES

ROOT = Path(__file__).resolve().parents[1]
ASTAR = ROOT / "docs" / "figures" / "scaling_astar.json"
LARGE_N = sorted((ROOT / "docs" / "results-data" / "large_n").glob("zero_shot_[0-9]*.json"))
#: The policy-alone modes one may ask of a row (a row holds sampled, loop-free and those it measured).
POLICY_MODES = tuple(m for m in MODES if m not in ("greedy", "search"))
PEER = [ROOT / "docs" / "results-data" / f for f in ("classical_peer_8_10.json", "classical_peer_14.json", "classical_peer_20.json")]


def _rows_small(path: Path) -> list[dict]:
    """Exact, policy alone and policy search at 4-11 modules (line -> growth goals)."""
    out = []
    for r in json.loads(path.read_text())["rows"]:
        method = r["method"]
        kind = ("exact" if method == "A*" else "policy alone" if method.startswith("loop-free")
                else "policy search" if method.startswith("policy search") else None)
        if kind is None or not r["tried"]:
            continue
        ratio = r["moves_over_reference"] if r["reference"] == "exact" else r.get("moves_over_lower_bound")
        out.append({"n": r["n"], "method": kind, "pairs": r["goals"], "success": r["solved"] / r["goals"],
                    "moves_over": ratio, "over": "optimum" if r["reference"] == "exact" else "bound",
                    "seconds": r.get("median_s", r["mean_s"]), "model": "factorised10_paper.pt", "start": "line"})
    return out


def _rows_large(path: Path, mode: str = "loop_free") -> list[dict]:
    """Policy alone (``mode``: loop-free unless said) and policy search at 14-50 modules (line
    -> growth goals)."""
    out = []
    for r in json.loads(path.read_text()):
        if r.get("start", "line") != "line":
            continue
        if mode not in r:
            raise ValueError(f"{path}: the {r['modules']}-module row has no {mode} results (measure them with "
                             f"large_n_planning.py's --{mode.replace('_', '-')} and --resume)")
        model = Path(r["checkpoint"]).name
        lf, s = r[mode], r.get("search")
        out.append({"n": r["modules"], "method": "policy alone", "pairs": r["pairs"], "success": lf["success"],
                    "moves_over": lf["moves_over_bound"], "over": "bound", "seconds": lf["s_per_plan"], "model": model, "start": "line"})
        if s:
            out.append({"n": r["modules"], "method": "policy search", "pairs": s["pairs"], "success": s["success"],
                        "moves_over": s["moves_over_bound"], "over": "bound", "seconds": s["s_median"], "model": model, "start": "line"})
    return out


def _rows_peer(paths: list[Path]) -> list[dict]:
    """The classical planner and our search on the pairs it accepts (random starts)."""
    out = []
    for path in paths:
        if not path.is_file():
            continue
        for res in json.loads(path.read_text())["results"]:
            r = res["row"]
            out.append({"n": r["n"], "method": "classical peer", "pairs": r["accepted"], "success": r["peer_success"] / r["accepted"],
                        "moves_over": r["peer_over_bound"], "over": "bound", "seconds": r["peer_seconds_mean"],
                        "ours_over": r["our_over_bound"], "ratio": r["ratio_peer_ours"], "ours_seconds": r["our_seconds_mean"],
                        "model": r["model"], "start": "random"})
    return out


def collect(learned: list[Path], mode: str = "loop_free") -> list[dict]:
    """Every source's rows; the ``learned`` files' policy alone in ``mode``."""
    rows = _rows_small(ASTAR)
    for path in LARGE_N:
        rows += _rows_large(path)
    for path in learned:
        rows += [dict(r, trained=True) for r in _rows_large(path, mode)]
    return rows + _rows_peer(PEER)


def _mode_label(mode: str) -> str:
    return mode.replace("_", "-")


def table(rows: list[dict], mode: str = "loop_free") -> str:
    ns = sorted({r["n"] for r in rows})

    def cell(n, method, trained=False):
        hits = [r for r in rows if r["n"] == n and r["method"] == method and bool(r.get("trained")) == trained]
        if not hits:
            return "–"
        r = hits[-1]
        ratio = "" if r["moves_over"] is None else f", {r['moves_over']:.3f}x {r['over']}"
        return f"{r['success']:.0%} of {r['pairs']}{ratio}, {r['seconds']:.2g} s"

    def peer(n):
        hits = [r for r in rows if r["n"] == n and r["method"] == "classical peer"]
        if not hits:
            return "–"
        r = hits[-1]
        return f"{r['moves_over']:.1f}x bound ({r['ratio']:.1f}x ours, {r['ours_over']:.2f}x), {r['seconds']:.2g} s, {r['pairs']} pairs"

    trained = any(r.get("trained") for r in rows)
    head = "| modules | exact (A*) | policy alone (loop-free), `factorised10_paper.pt` | policy search, `factorised10_paper.pt` |"
    rule = "|---|---|---|---|"
    if trained:
        names = ", ".join(sorted({f"`{r['model']}`" for r in rows if r.get("trained")}))
        head += f" policy alone ({_mode_label(mode)}), {names} | policy search, {names} |"
        rule += "---|---|"
    head += " classical peer, random starts (peer / ours) |"
    rule += "---|"
    lines = [head, rule]
    for n in ns:
        line = f"| {n} | {cell(n, 'exact')} | {cell(n, 'policy alone')} | {cell(n, 'policy search')} |"
        if trained:
            line += f" {cell(n, 'policy alone', True)} | {cell(n, 'policy search', True)} |"
        lines.append(line + f" {peer(n)} |")
    return "\n".join(lines)


def figure(rows: list[dict], out: Path, mode: str = "loop_free") -> Path:
    from msrs_torchrl.figures.style import plt, save_figure

    fig, (ax_moves, ax_time) = plt.subplots(1, 2, figsize=(10, 4.8))
    series = [("exact", "exact (A*)", "o-"), ("policy alone", "policy alone (loop-free), factorised10_paper.pt", "s-"),
              ("policy search", "policy search, factorised10_paper.pt", "^-"), ("classical peer", "classical peer (random starts)", "x--")]
    for method, label, style in series:
        pts = sorted((r["n"], r["moves_over"], r["seconds"]) for r in rows
                     if r["method"] == method and not r.get("trained") and r["success"] > 0 and r["moves_over"])
        if pts:
            ax_moves.plot([p[0] for p in pts], [p[1] for p in pts], style, label=label)
            ax_time.plot([p[0] for p in pts], [p[2] for p in pts], style, label=label)
    ours = sorted((r["n"], r["ours_over"], r["ours_seconds"]) for r in rows if r["method"] == "classical peer")
    if ours:
        ax_moves.plot([p[0] for p in ours], [p[1] for p in ours], "v:", label="policy search on the peer's pairs")
        ax_time.plot([p[0] for p in ours], [p[2] for p in ours], "v:", label="policy search on the peer's pairs")
    names = ", ".join(sorted({r["model"] for r in rows if r.get("trained")}))
    for method, label, style in (("policy alone", f"policy alone ({_mode_label(mode)}), {names}", "s-."), ("policy search", f"policy search, {names}", "^-.")):
        pts = sorted((r["n"], r["moves_over"], r["seconds"]) for r in rows if r["method"] == method and r.get("trained"))
        if pts:
            ax_moves.plot([p[0] for p in pts], [p[1] for p in pts], style, label=label)
            ax_time.plot([p[0] for p in pts], [p[2] for p in pts], style, label=label)
    for ax in (ax_moves, ax_time):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("modules")
        ns = sorted({r["n"] for r in rows})
        # 9 and 11 sit too close to 10 on a log axis to label: ticked, not named
        ax.set_xticks(ns, ["" if n in (9, 11) else str(n) for n in ns], minor=False)
        ax.minorticks_off()
        ax.grid(alpha=0.3)
    ax_moves.set_ylabel("moves / lower bound (or optimum)")
    ax_moves.set_title("plan length")
    ax_time.set_ylabel("seconds per plan")
    ax_time.set_title("time per plan")
    handles, labels = ax_time.get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=8, loc="lower center", ncol=3, frameon=False)  # below: it hid the lines
    fig.tight_layout(rect=(0, 0.16, 1, 1))
    return save_figure(fig, out)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--learned", type=Path, nargs="*", default=[], help="large_n_planning.py rows of a policy trained at those sizes")
    p.add_argument("--policy-mode", default="loop_free", choices=POLICY_MODES,
                   help="the --learned files' policy-alone mode in their column (default: loop_free)")
    p.add_argument("--figure", type=Path, default=ROOT / "docs" / "figures" / "scaling_summary.png")
    args = p.parse_args(argv)
    for path in args.learned:
        if not path.is_file():
            p.error(f"--learned: no file {path}")
    try:
        rows = collect(args.learned, args.policy_mode)
    except (ValueError, KeyError, TypeError) as err:  # a file of another script, or a row without the mode
        p.error(f"--learned: {err}")
    print(table(rows, args.policy_mode))
    print(f"figure: {figure(rows, args.figure, args.policy_mode)}")


if __name__ == "__main__":
    main()
