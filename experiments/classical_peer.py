"""The classical planner of Sung, Bern, Romanishin and Rus ("Reconfiguration planning for
pivoting cube modular robots", ICRA 2015) side by side with this project's policy search, on
the same start/goal pairs, every move of both checked under this project's rules.

    python experiments/classical_peer.py --peer /work/peers/sung --modules 8 10 --pairs 20 \\
        --out classical_peer.json

``--peer`` is a prepared checkout of the peer (``docs/classical-peer.md`` says how: the 2015
commit, a syntax-only Python 3 port). Nothing of it is copied here; it runs unmodified in a
subprocess (``--peer-python``, default this interpreter) whose working directory is a fresh
temporary directory, with a two-file stand-in for ``pygame`` (imported by its drawing module,
unused with drawing off) on ``PYTHONPATH`` ahead of the checkout.

Per module count ``n``:

1. Pairs: random starts (``random_configurations``: random-growth shapes, relabelled) and
   goals (``random_growth_goals``, none equal to its start), drawn in order from
   ``--seed + n``; a pair is kept when the peer accepts both start and goal (its own
   ``verify_configuration``: connected and none of its three forbidden patterns), until
   ``--pairs`` are kept. ``accepted / tried`` counts the pairs looked at up to the last kept.
2. Peer: its ``flatten`` (start -> its line along +z) on each of the 24 proper rotations of
   the start and of the goal (48 runs, each under ``--peer-timeout``). The plan is start ->
   line -> goal: the start's flattening, then the goal's flattening reversed (every pivot is
   reversible under the model's rules). Alignment: each run's pivots are mapped back into our
   frame (undo the peer's shift to a zero minimum and the rotation); a (start rotation, goal
   rotation) pair chains when both runs end on a straight line of the same axis and, after
   translating the start's line onto the goal's, module 0 is the cube that the reversed goal
   plan carries to the goal's origin cell (our goals are cell sets relative to module 0). Of
   the pairs that chain, the one with the fewest moves is taken; if one of its moves fails our
   check the next cheapest is tried (counted as ``illegal_plans``).
3. Check: every peer pivot becomes one of our global actions (the moving module is the one on
   the pivot's ``from`` cell; the move is one of that module's 48 whose displacement is
   ``to - from`` and which :func:`msrs_torchrl.lattice.valid_action_mask` allows), then the
   whole plan is replayed by :func:`msrs_torchrl.evaluation.replay_states` (raises on a
   forbidden action) and must end matching the goal.
4. Ours: :func:`msrs_torchrl.planning.policy_search` with the registry's model
   (``load_pretrained(n, protocol="general")`` where it serves n, else
   ``pretrained/factorised10_paper.pt`` loaded at n; ``--checkpoint`` overrides), beam
   ``--beam`` (256), depth ``--max-depth`` (default 3 n); its plan replayed the same way.
5. Both against :func:`msrs_torchrl.planning.moves_lower_bound`.

Prints one Markdown table (a row per n) and writes ``--out`` (JSON: the rows and every pair).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

from msrs_torchrl import lattice
from msrs_torchrl.evaluation import replay_states
from msrs_torchrl.lattice import (
    MOVE_DISPLACEMENTS,
    MOVES_PER_MODULE,
    random_configurations,
    random_growth_goals,
)
from msrs_torchrl.planning import PathNotFoundError, moves_lower_bound, policy_search

ROOT = Path(__file__).resolve().parents[1]

# --------------------------------------------------------------------------- the peer's side

#: The stand-in for pygame: ConfigDraw reads four key codes at class level; nothing else of it
#: runs with drawing off.
PYGAME_STUB = {"__init__.py": "K_LEFT, K_RIGHT, K_DOWN, K_UP = 276, 275, 274, 273\n", "locals.py": ""}

#: What the subprocess runs (this project's code, not the peer's): for each job, the peer's own
#: admissibility check and, if asked, its flatten(), which writes ``<name>_steps.record`` into
#: the working directory. One JSON line per job, written as each finishes.
DRIVER = r'''
import contextlib, io, json, signal, sys, time
from Configuration import Configuration

class JobTimeout(Exception):
    pass

def _alarm(signum, frame):
    raise JobTimeout()

signal.signal(signal.SIGALRM, _alarm)
jobs = json.load(open(sys.argv[1]))
per_job = float(sys.argv[2])
with open(sys.argv[3], "a") as out:
    for job in jobs:
        cells = [tuple(c) for c in job["cells"]]
        result = {"name": job["name"]}
        try:
            signal.setitimer(signal.ITIMER_REAL, per_job)
            with contextlib.redirect_stdout(io.StringIO()):
                result["admissible"] = Configuration(cells, False, False, False, "").verify_configuration() is None
                if job.get("flatten") and result["admissible"]:
                    began = time.perf_counter()
                    done = Configuration(cells, False, False, True, job["name"]).flatten()
                    result["seconds"] = time.perf_counter() - began
                    result["flattened"] = bool(done)
        except JobTimeout:
            result["error"] = "timeout"
        except Exception as err:
            result["error"] = type(err).__name__ + ": " + str(err)
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
        out.write(json.dumps(result) + "\n")
        out.flush()
'''

_PIVOT = re.compile(r"^\[Cube\[\(([^)]*)\)\], Cube\[\(([^)]*)\)\], \(([^)]*)\), \(([^)]*)\)\]\s*$")
_END = re.compile(r"^\[Cube\[\(([^)]*)\)\], \]\s*$")


def _triple(text: str) -> tuple[int, int, int]:
    return tuple(int(v) for v in text.split(","))


def parse_record(text: str) -> list[tuple[tuple[int, ...], tuple[int, ...]]]:
    """The pivots ``[(from, to), ...]`` of a ``<prefix>_steps.record``: line 1 the dimension,
    line 2 the start, ``Slice:`` lines, one pivot a line ``[Cube[from], Cube[to], (pivot
    neighbour), (signed axis)]``, ``[Cube[x], ]`` ending a cube's path (skipped)."""
    lines = text.splitlines()
    if not lines or lines[0].strip() != "3":
        raise ValueError(f"not a 3-D record (first line {lines[:1]!r})")
    pivots = []
    for line in lines[2:]:
        if not line.strip() or line.startswith("Slice:") or _END.match(line):
            continue
        match = _PIVOT.match(line)
        if match is None:
            raise ValueError(f"unreadable record line {line!r}")
        pivots.append((_triple(match[1]), _triple(match[2])))
    return pivots


def rotations() -> list[torch.Tensor]:
    """The 24 proper rotations of the cube, as signed permutation matrices (identity first)."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            m = torch.zeros(3, 3, dtype=torch.int64)
            for row, (col, s) in enumerate(zip(perm, signs)):
                m[row, col] = s
            if round(torch.linalg.det(m.double()).item()) == 1:
                out.append(m)
    out.sort(key=lambda m: not torch.equal(m, torch.eye(3, dtype=torch.int64)))
    return out


ROTATIONS = rotations()


def to_peer_frame(cells: torch.Tensor, rotation: torch.Tensor) -> tuple[list[list[int]], torch.Tensor]:
    """``rotation @ cell`` shifted so every coordinate's minimum is 0 (what the peer does to its
    input), and the shift that was taken off."""
    rotated = cells @ rotation.T
    shift = rotated.min(0).values
    return (rotated - shift).tolist(), shift


def from_peer_frame(pivots, rotation: torch.Tensor, shift: torch.Tensor):
    """Pivots of the peer frame back in ours: ``cell = rotation^T (cell' + shift)``."""
    if not pivots:
        return []
    flat = torch.tensor([c for pivot in pivots for c in pivot], dtype=torch.int64)
    back = ((flat + shift) @ rotation).tolist()  # row-vector form of rotation^T (c' + shift)
    return [(tuple(back[2 * i]), tuple(back[2 * i + 1])) for i in range(len(pivots))]


def run_peer(checkout: Path, jobs: list[dict], python: str, per_job_timeout: float) -> tuple[dict, dict]:
    """Run ``jobs`` (``{"name", "cells", "flatten"}``) through the peer in a fresh temporary
    directory: ``({name: result}, {name: record text})``. A job that exceeds the timeout, or
    raises, has ``error`` set; jobs a hung process never reached are absent."""
    with tempfile.TemporaryDirectory(prefix="sung_") as tmp:
        tmp = Path(tmp)
        (tmp / "stub" / "pygame").mkdir(parents=True)
        for name, text in PYGAME_STUB.items():
            (tmp / "stub" / "pygame" / name).write_text(text)
        work = tmp / "work"
        work.mkdir()
        (tmp / "driver.py").write_text(DRIVER)
        (tmp / "jobs.json").write_text(json.dumps(jobs))
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp / "stub"), str(Path(checkout).resolve())])}
        try:
            subprocess.run(
                [python, str(tmp / "driver.py"), str(tmp / "jobs.json"), str(per_job_timeout), str(tmp / "results.jsonl")],
                cwd=work, env=env, capture_output=True, text=True, timeout=per_job_timeout * len(jobs) + 60, check=True,
            )
        except subprocess.CalledProcessError as err:
            if not (tmp / "results.jsonl").exists():
                raise RuntimeError(f"the peer's driver failed:\n{err.stderr}") from err
        except subprocess.TimeoutExpired:
            pass
        results = {}
        if (tmp / "results.jsonl").exists():
            for line in (tmp / "results.jsonl").read_text().splitlines():
                result = json.loads(line)
                results[result["name"]] = result
        records = {}
        for name, result in results.items():
            path = work / f"{name}_steps.record"
            if result.get("flattened") and path.exists():
                records[name] = path.read_text()
        return results, records


def peer_admissible(checkout: Path, configurations: torch.Tensor, python: str, per_job_timeout: float = 30.0) -> list[bool]:
    """Whether the peer accepts each configuration ``(B, n, 3)`` (its verify_configuration)."""
    jobs = [{"name": f"c{i}", "cells": to_peer_frame(c, ROTATIONS[0])[0]} for i, c in enumerate(configurations)]
    results, _ = run_peer(checkout, jobs, python, per_job_timeout)
    return [bool(results.get(f"c{i}", {}).get("admissible")) for i in range(len(jobs))]


# --------------------------------------------------------------------------- conversion and checks


class IllegalMove(ValueError):
    """A peer pivot that is not one of our legal moves (or moves no module)."""


def _moves_by_displacement() -> dict[tuple[int, ...], list[int]]:
    table: dict[tuple[int, ...], list[int]] = {}
    for k, d in enumerate(MOVE_DISPLACEMENTS.tolist()):
        table.setdefault(tuple(d), []).append(k)
    return table


MOVES_BY_DISPLACEMENT = _moves_by_displacement()


def pivots_to_actions(start: torch.Tensor, pivots) -> list[int]:
    """Our global actions for ``pivots`` (``[(from, to), ...]`` in ``start``'s frame) from
    ``start (n, 3)`` (module 0 at the origin), each checked against the full action mask of
    the configuration it is taken in; :class:`IllegalMove` names the first that fails."""
    positions = torch.as_tensor(start, dtype=torch.int64).clone()  # absolute: not re-centred
    cell_of = {tuple(c): i for i, c in enumerate(positions.tolist())}
    actions = []
    for step, (frm, to) in enumerate(pivots):
        frm, to = tuple(frm), tuple(to)
        module = cell_of.get(frm)
        if module is None:
            raise IllegalMove(f"step {step}: no module on {frm}")
        displacement = tuple(t - f for t, f in zip(to, frm))
        candidates = MOVES_BY_DISPLACEMENT.get(displacement, [])
        if not candidates:
            raise IllegalMove(f"step {step}: displacement {displacement} ({frm} -> {to}) is none of our moves")
        mask = lattice.valid_action_mask(positions - positions[0])
        legal = [k for k in candidates if bool(mask[module * MOVES_PER_MODULE + k])]
        if not legal:
            raise IllegalMove(f"step {step}: module {module} {frm} -> {to} is forbidden by our rules")
        actions.append(module * MOVES_PER_MODULE + legal[0])
        del cell_of[frm]
        cell_of[to] = module
        positions[module] = torch.tensor(to)
    return actions


def check_plan(start: torch.Tensor, goal: torch.Tensor, actions) -> bool:
    """Replay ``actions`` from ``start`` under our rules (``ValueError`` on a forbidden one) and
    say whether the plan ends on ``goal``."""
    states = replay_states(start, list(actions))
    return bool(lattice.matches_goal(states[-1], torch.as_tensor(goal)))


def apply_pivots(cells, pivots) -> set:
    """The cell set after ``pivots`` (no rule checked: for the alignment's bookkeeping)."""
    occupied = {tuple(c) for c in cells}
    for frm, to in pivots:
        occupied.remove(tuple(frm))
        occupied.add(tuple(to))
    return occupied


def track(cell, pivots):
    """Where the cube that starts on ``cell`` ends after ``pivots``."""
    cell = tuple(cell)
    for frm, to in pivots:
        if tuple(frm) == cell:
            cell = tuple(to)
    return cell


def line_of(cells: set) -> tuple[int, tuple[int, ...]] | None:
    """``(axis, lowest cell)`` when ``cells`` is one straight line of consecutive cells, else None."""
    cells = sorted(cells)
    n = len(cells)
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        if all(c[a] == cells[0][a] for c in cells for a in others):
            values = sorted(c[axis] for c in cells)
            if values == list(range(values[0], values[0] + n)):
                return axis, min(cells)
    return None


def reverse_pivots(pivots):
    """The pivots that undo ``pivots``: each reversed (``to -> from``), in reverse order."""
    return [(to, frm) for frm, to in reversed(pivots)]


@dataclass
class Flattening:
    """One peer run mapped into our frame: its pivots, the line it ends on, its time."""

    rotation: int
    pivots: list
    line: tuple[int, tuple[int, ...]]
    seconds: float


@dataclass
class PeerPlan:
    pivots: list = field(default_factory=list)
    actions: list = field(default_factory=list)
    start_rotation: int = -1
    goal_rotation: int = -1
    seconds: float = 0.0  # the peer's flatten() time of the two runs used
    chained_pairs: int = 0  # rotation pairs that chain
    illegal_plans: int = 0
    error: str | None = None
    to_line_identity: int | None = None  # moves of the start's flattening, unrotated
    unchained_best: int | None = None  # fewest start + goal moves over same-axis runs, module 0 ignored
    failed_runs: int = 0  # of the 48: raised, timed out, returned False or ended off a line


def compose(start: torch.Tensor, goal: torch.Tensor, flat_start: Flattening, flat_goal: Flattening):
    """The pivots start -> line -> goal in ``start``'s frame, or None when the two runs do not
    chain: the lines differ in axis, or module 0 would not end on the goal's origin cell."""
    (axis_a, low_a), (axis_b, low_b) = flat_start.line, flat_goal.line
    if axis_a != axis_b:
        return None
    shift = tuple(b - a for a, b in zip(low_a, low_b))  # start's line + shift = goal's line
    module0_end = track(start[0].tolist(), flat_start.pivots)
    origin_from = track((0, 0, 0), flat_goal.pivots)  # the goal line's cube that ends on the origin
    if tuple(m + s for m, s in zip(module0_end, shift)) != origin_from:
        return None
    back = [(tuple(f - s for f, s in zip(frm, shift)), tuple(t - s for t, s in zip(to, shift)))
            for frm, to in reverse_pivots(flat_goal.pivots)]
    return flat_start.pivots + back


def flattenings(results: dict, records: dict, cells: torch.Tensor, prefix: str, shifts: dict) -> dict[int, Flattening]:
    """The runs ``<prefix><r>`` that flattened onto a line, mapped into our frame."""
    out = {}
    for r, rotation in enumerate(ROTATIONS):
        name = f"{prefix}{r}"
        if name not in records:
            continue
        pivots = from_peer_frame(parse_record(records[name]), rotation, shifts[name])
        line = line_of(apply_pivots(cells.tolist(), pivots))
        if line is not None:
            out[r] = Flattening(r, pivots, line, results[name]["seconds"])
    return out


def peer_plan(checkout: Path, start: torch.Tensor, goal: torch.Tensor, python: str, per_job_timeout: float) -> PeerPlan:
    """The peer's cheapest chained plan from ``start`` to ``goal`` over the 24 x 24 rotation
    pairs, converted to our actions and checked (see the module docstring)."""
    jobs, shifts = [], {}
    for prefix, cells in (("s", start), ("g", goal)):
        for r, rotation in enumerate(ROTATIONS):
            peer_cells, shift = to_peer_frame(cells, rotation)
            jobs.append({"name": f"{prefix}{r}", "cells": peer_cells, "flatten": True})
            shifts[f"{prefix}{r}"] = shift
    results, records = run_peer(checkout, jobs, python, per_job_timeout)
    starts = flattenings(results, records, start, "s", shifts)
    goals = flattenings(results, records, goal, "g", shifts)
    chained = []
    for (r1, a), (r2, b) in itertools.product(starts.items(), goals.items()):
        pivots = compose(start, goal, a, b)
        if pivots is not None:
            chained.append((len(pivots), r1, r2, pivots))
    chained.sort(key=lambda c: c[:3])
    plan = PeerPlan(chained_pairs=len(chained), failed_runs=2 * len(ROTATIONS) - len(starts) - len(goals))
    plan.to_line_identity = len(starts[0].pivots) if 0 in starts else None
    same_axis = [len(a.pivots) + len(b.pivots) for a in starts.values() for b in goals.values() if a.line[0] == b.line[0]]
    plan.unchained_best = min(same_axis) if same_axis else None
    for _, r1, r2, pivots in chained:
        try:
            actions = pivots_to_actions(start, pivots)
            if not check_plan(start, goal, actions):
                raise IllegalMove("the plan does not end on the goal")
        except (IllegalMove, ValueError):
            plan.illegal_plans += 1
            continue
        plan.pivots, plan.actions = pivots, actions
        plan.start_rotation, plan.goal_rotation = r1, r2
        plan.seconds = starts[r1].seconds + goals[r2].seconds
        return plan
    errors = sorted({res.get("error", "") for res in results.values() if res.get("error")})
    plan.error = ("no rotation pair chains" if not chained else "every chained plan has an illegal move") + (
        f" (peer errors: {errors})" if errors else ""
    )
    return plan


# --------------------------------------------------------------------------- our side


def our_policy(n: int, checkpoint: str | None):
    """The registry's model for n (general protocol) where it serves n, else factorised10."""
    from msrs_torchrl import load_policy, load_pretrained
    from msrs_torchrl.pretrained import pretrained_path, served_sizes

    if checkpoint:
        return load_policy(checkpoint, num_modules=n), checkpoint
    if n in served_sizes("general"):
        policy = load_pretrained(n, protocol="general")
        return policy, policy.pretrained.file
    return load_policy(pretrained_path("factorised10_paper.pt"), num_modules=n), "factorised10_paper.pt"


def our_plan(policy, start, goal, beam: int, max_depth: int) -> tuple[list[int] | None, float]:
    began = time.perf_counter()
    try:
        actions = policy_search(policy, start, goal, beam_width=beam, max_depth=max_depth)
    except PathNotFoundError:
        return None, time.perf_counter() - began
    seconds = time.perf_counter() - began
    return (actions if check_plan(start, goal, actions) else None), seconds


# --------------------------------------------------------------------------- the experiment


def draw_pairs(checkout: Path, n: int, pairs: int, seed: int, python: str, max_tries: int):
    """``(starts, goals, tried)``: the first ``pairs`` drawn pairs whose start and goal the peer
    accepts, and how many pairs were looked at up to the last one kept."""
    generator = torch.Generator().manual_seed(seed)
    kept_s, kept_g, tried = [], [], 0
    while len(kept_s) < pairs and tried < max_tries:
        batch = max(8, 3 * (pairs - len(kept_s)))
        starts = random_configurations(n, batch, generator=generator)
        goals = random_growth_goals(n, batch, generator=generator, avoid=starts)
        ok = peer_admissible(checkout, torch.cat([starts, goals]), python)
        for i in range(batch):
            tried += 1
            if ok[i] and ok[batch + i]:
                kept_s.append(starts[i])
                kept_g.append(goals[i])
                if len(kept_s) == pairs:
                    break
    return torch.stack(kept_s), torch.stack(kept_g), tried


def _mean(values):
    return statistics.fmean(values) if values else float("nan")


def run_size(args, n: int) -> dict:
    starts, goals, tried = draw_pairs(args.peer, n, args.pairs, args.seed + n, args.peer_python, args.max_tries)
    bounds = moves_lower_bound(starts, goals).tolist()
    policy, model = our_policy(n, args.checkpoint)
    max_depth = args.max_depth or 3 * n
    records = []
    for i, (start, goal) in enumerate(zip(starts, goals)):
        began = time.perf_counter()
        peer = peer_plan(args.peer, start, goal, args.peer_python, args.peer_timeout)
        peer_wall = time.perf_counter() - began
        ours, our_seconds = our_plan(policy, start, goal, args.beam, max_depth)
        record = {
            "start": start.tolist(), "goal": goal.tolist(), "lower_bound": bounds[i],
            "peer_moves": len(peer.actions) if peer.error is None else None,
            "peer_actions": peer.actions, "peer_rotations": [peer.start_rotation, peer.goal_rotation],
            "peer_seconds": peer.seconds, "peer_seconds_all_rotations": peer_wall,
            "peer_chained_pairs": peer.chained_pairs, "peer_illegal_plans": peer.illegal_plans,
            "peer_error": peer.error, "peer_to_line_identity": peer.to_line_identity,
            "peer_unchained_best": peer.unchained_best, "peer_failed_runs": peer.failed_runs,
            "our_moves": None if ours is None else len(ours), "our_actions": ours, "our_seconds": our_seconds,
        }
        records.append(record)
        print(f"  n={n} pair {i + 1}/{len(starts)}: LB {bounds[i]}, peer {record['peer_moves']} "
              f"({peer.seconds:.2f} s; 48 runs {peer_wall:.1f} s), ours {record['our_moves']} ({our_seconds:.2f} s)",
              flush=True)
    peer_ok = [r for r in records if r["peer_moves"] is not None]
    ours_ok = [r for r in records if r["our_moves"] is not None]
    both = [r for r in records if r["peer_moves"] is not None and r["our_moves"] is not None]
    row = {
        "n": n, "accepted": len(records), "tried": tried, "model": model, "beam": args.beam, "max_depth": max_depth,
        "peer_success": len(peer_ok),
        "peer_moves_mean": _mean([r["peer_moves"] for r in peer_ok]),
        "peer_moves_median": statistics.median([r["peer_moves"] for r in peer_ok]) if peer_ok else float("nan"),
        "our_success": len(ours_ok),
        "our_moves_mean": _mean([r["our_moves"] for r in ours_ok]),
        "ratio_peer_ours": _mean([r["peer_moves"] / r["our_moves"] for r in both]),
        "pairs_both": len(both),
        "peer_seconds_mean": _mean([r["peer_seconds"] for r in peer_ok]),
        "peer_seconds_all_rotations_mean": _mean([r["peer_seconds_all_rotations"] for r in records]),
        "our_seconds_mean": _mean([r["our_seconds"] for r in records]),
        "peer_over_bound": _mean([r["peer_moves"] / r["lower_bound"] for r in peer_ok]),
        "our_over_bound": _mean([r["our_moves"] / r["lower_bound"] for r in ours_ok]),
        "illegal_plans": sum(r["peer_illegal_plans"] for r in records),
        "peer_failed_runs": sum(r["peer_failed_runs"] for r in records),
        "peer_to_line_identity_mean": _mean([r["peer_to_line_identity"] for r in records if r["peer_to_line_identity"] is not None]),
        "peer_unchained_best_mean": _mean([r["peer_unchained_best"] for r in records if r["peer_unchained_best"] is not None]),
    }
    return {"row": row, "pairs": records}


HEADER = (
    "| n | pairs accepted / tried | peer plans | peer moves mean / median | our success | our moves mean "
    "| peer / ours | peer s / plan (chosen runs; all 48 runs) | our s / plan | peer moves / LB | our moves / LB |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|"
)


def table_row(r: dict) -> str:
    return (
        f"| {r['n']} | {r['accepted']} / {r['tried']} | {r['peer_success']} / {r['accepted']} "
        f"| {r['peer_moves_mean']:.1f} / {r['peer_moves_median']:.1f} | {r['our_success']} / {r['accepted']} "
        f"| {r['our_moves_mean']:.1f} | {r['ratio_peer_ours']:.2f} ({r['pairs_both']} pairs) "
        f"| {r['peer_seconds_mean']:.2f}; {r['peer_seconds_all_rotations_mean']:.1f} | {r['our_seconds_mean']:.2f} "
        f"| {r['peer_over_bound']:.2f} | {r['our_over_bound']:.2f} |"
    )


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--peer", type=Path, required=True, help="the prepared checkout (docs/classical-peer.md)")
    parser.add_argument("--modules", type=int, nargs="+", default=[8, 10])
    parser.add_argument("--pairs", type=int, default=20, help="accepted pairs per module count")
    parser.add_argument("--seed", type=int, default=0, help="pairs are drawn from seed + n")
    parser.add_argument("--beam", type=int, default=256)
    parser.add_argument("--max-depth", type=int, default=None, help="our search's depth cap (default 3 n)")
    parser.add_argument("--checkpoint", default=None, help="our model (default: the registry's, see above)")
    parser.add_argument("--peer-python", default=sys.executable, help="the interpreter that runs the peer")
    parser.add_argument("--peer-timeout", type=float, default=60.0, help="seconds per peer flatten")
    parser.add_argument("--max-tries", type=int, default=2000, help="pairs looked at per n, at most")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None, help="JSON of the rows and every pair")
    args = parser.parse_args(argv)
    if not (args.peer / "Configuration.py").is_file():
        parser.error(f"{args.peer} has no Configuration.py: prepare the checkout (docs/classical-peer.md)")
    torch.set_num_threads(args.threads)
    began = time.perf_counter()
    results = []
    for n in args.modules:
        results.append(run_size(args, n))
        if args.out:  # after every size: a long run keeps what it has
            args.out.write_text(json.dumps({"argv": sys.argv[1:], "results": results}, indent=1))
    print(HEADER)
    for result in results:
        print(table_row(result["row"]))
    for result in results:
        r = result["row"]
        print(f"n={r['n']}: the peer's flattening of the start (unrotated) {r['peer_to_line_identity_mean']:.1f} moves "
              f"mean; cheapest same-axis start + goal runs with module 0 ignored {r['peer_unchained_best_mean']:.1f}; "
              f"chained peer plans failing our check {r['illegal_plans']}; peer runs failed "
              f"{r['peer_failed_runs']} of {48 * r['accepted']}; ours: {r['model']}, beam {r['beam']}, "
              f"depth {r['max_depth']}")
    print(f"total wall time {time.perf_counter() - began:.0f} s")


if __name__ == "__main__":
    main()
