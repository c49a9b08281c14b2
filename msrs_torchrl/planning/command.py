"""What ``plan.py`` does, callable from Python: read a start and a goal (a file or a named
shape), plan in module 0's frame, and write the plan in the input's coordinates.

Frames. The package plans with module 0 (the start's first cell) at the origin, and a goal is a
cell set containing the origin: the goal is reached when the configuration seen from module 0
equals it, so module 0 ends on the goal cell that corresponds to its own. Here the start and the
goal come in any common frame: both are translated by minus the start's first cell, so the goal
must contain that cell (module 0's). The states written back are translated by plus that cell:
module 0 stays on its cell throughout, the last state is the goal exactly, and a move of module
0 itself shows as the other modules shifting by the opposite of its displacement (each step's
``"displacement"`` says how the moving module moves relative to the others, which is what a
pivot does whatever the frame).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import torch

from msrs_torchrl import lattice
from msrs_torchrl.lattice.geometry import FACES, MOVE_DISPLACEMENTS, MOVES_PER_MODULE
from msrs_torchrl.planning.bounds import moves_lower_bound
from msrs_torchrl.planning.exact import PathNotFoundError
from msrs_torchrl.planning.planner import default_beam_widths, default_max_moves, plan_with_details

__all__ = ["SHAPES", "PLAN_FORMAT", "read_cells", "resolve_pair", "describe_steps", "run_plan", "plan_json", "summary_line"]

#: Named shapes for ``start=`` and ``goal=``: the paper's line along y (module 0 in its middle);
#: a random-growth shape (the paper's goals); a shape uniform over every cell set containing
#: the origin; a random labelled configuration (a growth shape, modules in random order).
SHAPES = ("line", "growth", "uniform", "random")
PLAN_FORMAT = "msrs-torchrl/plan-v1"

_BATCH_NOTE = re.compile(r" \(batch indices \[0\]\)")


# --------------------------------------------------------------------------- reading


def read_cells(path: str | Path, name: str) -> list[list[int]]:
    """The cells of a configuration file: JSON (a list of ``[x, y, z]``) or CSV (``x,y,z`` per
    line; blank lines, ``#`` comments and an ``x,y,z`` header are skipped). ``ValueError``
    naming the file and the problem."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ValueError(f"{name}: cannot read {path}: {err.strerror or err}") from err
    except UnicodeDecodeError as err:
        raise ValueError(f"{name}: {path} is not a text file ({err.reason})") from err
    stripped = text.lstrip()
    if path.suffix.lower() == ".json" or stripped.startswith(("[", "{")):
        return _cells_from_json(text, path, name)
    return _cells_from_csv(text, path, name)


def _cells_from_json(text: str, path: Path, name: str) -> list[list[int]]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"{name}: {path} is not valid JSON ({err.msg} at line {err.lineno} column {err.colno})") from err
    if isinstance(data, dict):  # a plan written by plan.py: its last state
        if isinstance(data.get("states"), list) and data["states"]:
            data = data["states"][-1]
        else:
            raise ValueError(f'{name}: {path} holds a JSON object; expected a list of [x, y, z] cells')
    if not isinstance(data, list) or not data:
        raise ValueError(f"{name}: {path} must hold a non-empty JSON list of [x, y, z] cells")
    cells = []
    for i, cell in enumerate(data):
        if not isinstance(cell, list) or len(cell) != 3:
            raise ValueError(f"{name}: {path} entry {i} is {json.dumps(cell)}, not an [x, y, z] cell")
        cells.append([_integer(v, f"{name}: {path} entry {i}") for v in cell])
    return cells


def _cells_from_csv(text: str, path: Path, name: str) -> list[list[int]]:
    cells = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        fields = [f for f in re.split(r"[,;\s]+", line) if f]
        if not cells and [f.lower() for f in fields] == ["x", "y", "z"]:
            continue  # a header
        if len(fields) != 3:
            raise ValueError(f"{name}: {path} line {number}: expected three integers x,y,z, got {raw.strip()!r}")
        cells.append([_integer(f, f"{name}: {path} line {number}") for f in fields])
    if not cells:
        raise ValueError(f"{name}: {path} holds no cells (expected x,y,z per line, or a JSON list)")
    return cells


def _integer(value, where: str) -> int:
    if isinstance(value, bool):
        raise ValueError(f"{where}: {value!r} is not an integer coordinate")
    if isinstance(value, int):
        return value
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: {value!r} is not an integer coordinate") from None
    if not number.is_integer():
        raise ValueError(f"{where}: {value!r} is not an integer coordinate")
    return int(number)


def _shape(kind: str, n: int, generator: torch.Generator, avoid: torch.Tensor | None) -> torch.Tensor:
    """A named shape in module 0's frame (module 0 / the origin first)."""
    if kind == "line":
        return lattice.line_configuration(n)
    if kind == "growth":
        return lattice.random_growth_goals(n, 1, generator=generator, avoid=avoid)[0]
    if kind == "uniform":
        return lattice.uniform_shape_goals(n, 1, generator=generator, avoid=avoid)[0]
    for _ in range(100):
        cells = lattice.random_configurations(n, 1, generator=generator)[0]
        if avoid is None or not bool(lattice.matches_goal(avoid, cells)):
            return cells
    raise ValueError(f"could not draw a random {n}-module configuration other than the start")


def _clean(message: str) -> str:
    return _BATCH_NOTE.sub("", message)


def resolve_pair(start: str, goal: str, modules: int | None = None, seed: int = 0):
    """``(start, goal, offset)``: the start and the goal in module 0's frame (int64 ``(n, 3)``,
    checked: connected, no overlaps, the same count, the goal containing module 0's cell) and
    the input frame's position of module 0 (``(3,)``), from two specs (a file or a
    :data:`SHAPES` name). ``ValueError`` naming the problem."""
    for name, spec in (("start", start), ("goal", goal)):
        if spec in (None, ""):
            raise ValueError(
                f"no {name} given: run `python plan.py start=START goal=GOAL` with a JSON or CSV file "
                f"or a shape ({', '.join(SHAPES)})"
            )
    start, goal = str(start), str(goal)
    files = {}
    for name, spec in (("start", start), ("goal", goal)):
        if spec not in SHAPES:
            files[name] = torch.tensor(read_cells(spec, name), dtype=torch.int64)
    counts = {name: cells.shape[0] for name, cells in files.items()}
    specs = {"start": start, "goal": goal}
    if modules is not None:
        for name, count in counts.items():
            if count != modules:
                raise ValueError(f"the {name} ({specs[name]}) has {count} cells but num_modules={modules}")
        n = modules
    elif counts:
        n = counts.get("start", counts.get("goal"))
    else:
        raise ValueError(f"start={start} and goal={goal} are both shapes: say how many modules with num_modules=N")
    if "start" in counts and "goal" in counts and counts["start"] != counts["goal"]:
        raise ValueError(f"the goal ({goal}) has {counts['goal']} cells but the start ({start}) has {counts['start']} modules")
    if n < 2 or n > lattice.MAX_MODULES:
        raise ValueError(f"the start has {n} modules; plans need 2 to {lattice.MAX_MODULES}")
    generator = torch.Generator().manual_seed(int(seed))
    if "start" in files:
        offset = files["start"][0].clone()
        start_cells = files["start"] - offset
    else:
        offset = torch.zeros(3, dtype=torch.int64)
        start_cells = _shape(start, n, generator, None)
    try:
        start_cells = lattice.validate_configurations(start_cells, n, "start")
    except (TypeError, ValueError) as err:
        raise ValueError(_clean(str(err))) from None
    if "goal" in files:
        goal_cells = files["goal"] - offset
        if not bool((goal_cells == 0).all(-1).any()):
            raise ValueError(
                f"the goal must contain the start's first cell {tuple(offset.tolist())}, module 0's: a "
                "goal is placed relative to module 0, which ends on that cell (translate the goal so it does)"
            )
    else:
        goal_cells = _shape(goal, n, generator, start_cells)
    try:
        goal_cells = lattice.validate_configurations(goal_cells, n, "goal", require_module0_at_origin=False)
    except (TypeError, ValueError) as err:
        raise ValueError(_clean(str(err))) from None
    return start_cells, goal_cells, offset


# --------------------------------------------------------------------------- the plan


def _replay(start: torch.Tensor, actions: list[int]) -> list[torch.Tensor]:
    """Module 0's-frame states from ``start`` through ``actions``, each move checked valid."""
    states = [start]
    for t, action in enumerate(actions):
        if not bool(lattice.valid_action_mask(states[-1])[action]):  # pragma: no cover - planner bug
            raise RuntimeError(f"internal error: move {t + 1} (action {action}) is not valid")
        states.append(lattice.apply_actions(states[-1], torch.tensor(action)))
    return states


def describe_steps(actions: list[int], n: int) -> list[dict]:
    """Per action: the module, the move ``k`` (``a = 48 i + k``), its angle, pivot face and
    direction (``docs/spec/pivoting-cube-model.md``) and the moving module's displacement."""
    steps = []
    for action in actions:
        module, k = divmod(int(action), MOVES_PER_MODULE)
        pivot = k % 6
        perpendicular = [f for f in range(6) if f not in (pivot, 5 - pivot)]
        direction = perpendicular[(k // 6) % 4]
        steps.append({
            "action": int(action),
            "module": module,
            "move": k,
            "angle": 90 if k < 24 else 180,
            "pivot_face": FACES[pivot].tolist(),
            "direction": FACES[direction].tolist(),
            "displacement": MOVE_DISPLACEMENTS[k].tolist(),
        })
    return steps


def _policy_for(checkpoint, n: int):
    if checkpoint in (None, ""):
        return None, None
    from msrs_torchrl.checkpoint import load_policy

    return load_policy(str(checkpoint), num_modules=n), str(checkpoint)


#: ``plan.py``'s drawn episodes per sampled rollout when ``rollout_tries`` is null: at 50
#: modules the best of 4 solved 99 of 100 line pairs at 1.12 x the lower bound, one episode 91
#: at 1.21 x, for about twice one episode's time (``experiments/rollout_tries.py``, docs/large-n.md).
DEFAULT_ROLLOUT_TRIES = 4


#: ``plan.py``'s rollout steps when ``max_moves`` is null, in training horizons: an episode that
#: has not arrived within the horizon mostly arrives later, and the shortcut takes most of its
#: wandering out again (50 modules, 150 line pairs, one episode: 87.3% within 1,000 steps, 96.7%
#: within 2,000; docs/large-n.md, "Shortcuts"). Drawn tries stop at the first arrival, so the
#: longer budget costs time only where every try is still on its way.
ROLLOUT_HORIZONS = 2


def _options(cfg: dict, n: int) -> dict:
    moves = cfg.get("max_moves")
    method, depth = cfg["method"], default_max_moves(n) if moves is None else int(moves)
    if method == "exact":
        return {"max_depth": depth}
    if method == "bounded":
        return {"weight": float(cfg.get("weight", 1.1))}
    if method == "search":
        return {"beam_width": int(cfg["beam_width"]), "max_depth": depth}
    if method == "rollout":
        depth = ROLLOUT_HORIZONS * default_max_moves(n) if moves is None else depth
        mode, tries = cfg.get("rollout_mode", "opening_sampled"), cfg.get("rollout_tries")
        sampled = mode.endswith("_sampled")
        tries = (DEFAULT_ROLLOUT_TRIES if sampled else 1) if tries is None else int(tries)
        if tries > 1 and not sampled:
            raise ValueError(f"rollout_tries={tries} needs a sampled rollout_mode (guarded_sampled or opening_sampled): "
                             f"rollout_mode={mode} plays the same episode every try")
        return {"max_steps": depth, "loop_free": mode != "greedy", "guarded": mode.startswith("guarded"),
                "opening": mode.startswith("opening"), "sampled": sampled, "seed": int(cfg.get("seed", 0)),
                "tries": tries}
    widths = cfg.get("beam_widths")
    widths = default_beam_widths(n) if widths is None else tuple(int(w) for w in widths)
    return {"beam_widths": widths, "max_depth": depth, "exact": bool(cfg["exact_fallback"]),
            "weight": float(cfg.get("weight", 1.1))}


def run_plan(cfg: dict) -> dict:
    """Plan as ``plan.py`` does for ``cfg`` (the keys of ``conf/plan.yaml``) and write its
    outputs; returns the plan (what the JSON holds) with ``"written"``, the paths written.
    Bad input is a ``ValueError`` (one line)."""
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg["threads"]))
    modules = cfg.get("num_modules")
    modules = None if modules is None else int(str(modules))
    start, goal, offset = resolve_pair(cfg.get("start"), cfg.get("goal"), modules, cfg.get("seed", 0))
    n = start.shape[0]
    policy, model = (None, None) if cfg["method"] in ("exact", "bounded") else _policy_for(cfg.get("checkpoint"), n)
    try:
        result = plan_with_details(start, goal, cfg["method"], policy=policy, protocol=cfg.get("protocol"),
                                   shortcut=bool(cfg.get("shortcut", True)), **_options(cfg, n))
    except PathNotFoundError as err:
        raise ValueError(f"no plan found: {err}") from None
    states = _replay(start, result.actions)
    if not bool(lattice.matches_goal(states[-1], goal)):  # pragma: no cover - planner bug
        raise RuntimeError("internal error: the plan does not end on the goal")
    bound = int(moves_lower_bound(start, lattice.origin_first(goal)))
    if result.certificate is not None:  # certified search proves a tighter bound than the formula
        bound = max(bound, int(result.certificate.lower_bound))
    moves = len(result.actions)
    plan = {
        "format": PLAN_FORMAT,
        "modules": n,
        "frame": (
            "the input's coordinates: every state is module 0's frame translated by the start's first cell, "
            "so module 0 keeps that cell, the last state is the goal, and a move of module 0 shifts the "
            "others by the opposite of its displacement"
        ),
        "start": (start + offset).tolist(),
        "goal": (goal + offset).tolist(),
        "method": cfg["method"],
        "used": result.used,
        "model": result.model or model,
        "moves": moves,
        "optimal": result.optimal or moves == bound,  # the exact planner's, or as short as the bound
        "optimum": moves if result.optimal or moves == bound else None,
        "lower_bound": bound,
        "ratio_to_lower_bound": round(moves / bound, 4) if bound else 1.0,  # moves / optimum is at most this
        "seconds": round(result.seconds, 4),
        "shortcut_cut": result.shortcut_cut,  # moves the shortcut cut out (null: shortcut=false, or the exact plan)
        "actions": [int(a) for a in result.actions],
        "states_include_start": True,
        "states": [(s + offset).tolist() for s in states],
        "steps": describe_steps(result.actions, n),
    }
    plan["written"] = _write_outputs(plan, cfg)
    return plan


def _write_outputs(plan: dict, cfg: dict) -> list[str]:
    written = []
    if cfg.get("out"):
        path = Path(str(cfg["out"]))
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(plan_json({k: v for k, v in plan.items() if k != "written"}))
        written.append(str(path))
    title = f"Reconfiguration plan: {plan['modules']} modules, {plan['moves']} moves"
    if cfg.get("figure"):
        from msrs_torchrl.figures.reconfiguration import (
            animate_reconfiguration,
            plot_reconfiguration,
        )

        path = Path(str(cfg["figure"]))
        if path.suffix.lower() == ".gif":
            animate_reconfiguration(plan["states"], plan["goal"], path, actions=plan["actions"], title=title)
        elif path.suffix.lower() in (".png", ".pdf", ".svg"):
            plot_reconfiguration(plan["states"], plan["goal"], path, actions=plan["actions"], title=title)
        else:
            raise ValueError(f"figure={path}: the figure must be a .gif (animated) or a .png, .pdf or .svg")
        written.append(str(path))
    if cfg.get("html"):
        from msrs_torchrl.figures.viewer import write_viewer

        path = write_viewer(cfg["html"], plan["states"], plan["goal"], plan["actions"], title=title,
                            summary=summary_line(plan))
        written.append(str(path))
    return written


def plan_json(plan: dict) -> str:
    """The plan as JSON text, one key a line and one state (or step) a line."""
    lines = []
    for key, value in plan.items():
        if key in ("states", "steps") and value:
            body = "[\n  " + ",\n  ".join(json.dumps(v, separators=(", ", ": ")) for v in value) + "\n ]"
        else:
            body = json.dumps(value, separators=(", ", ": "))
        lines.append(f" {json.dumps(key)}: {body}")
    return "{\n" + ",\n".join(lines) + "\n}\n"


def summary_line(plan: dict) -> str:
    """``6 modules: 8 moves (lower bound 7), method auto: search (beam 512) with
    factorised8_paper.pt, 0.41 s`` (and ``, 15 moves cut by the shortcut`` where it cut any)."""
    if plan["moves"] == 0:
        length = "0 moves (the start already matches the goal)"
    elif plan["used"] == "exact":
        length = f"{plan['moves']} moves (optimum {plan['moves']})"
    elif plan["optimal"]:
        length = f"{plan['moves']} moves (lower bound {plan['lower_bound']}: optimal)"
    elif plan["used"].startswith("bounded"):
        length = f"{plan['moves']} moves (lower bound {plan['lower_bound']} proven: at most {plan['ratio_to_lower_bound']:.3f} x the optimum)"
    else:
        length = f"{plan['moves']} moves (lower bound {plan['lower_bound']})"
    how = f"method {plan['method']}"
    if plan["used"] != plan["method"]:
        how += f": {plan['used']}"
    if plan["model"] and plan["used"] != "exact":
        how += f" with {Path(plan['model']).name}"
    cut = plan.get("shortcut_cut")
    shortened = f", {cut} move{'s' if cut > 1 else ''} cut by the shortcut" if cut else ""
    return f"{plan['modules']} modules: {length}, {how}, {plan['seconds']:.2f} s{shortened}"
