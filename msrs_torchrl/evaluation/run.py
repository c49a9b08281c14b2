"""What ``evaluate.py`` runs: a checkpoint through the protocol, into ``evaluation.json`` and figures."""

from __future__ import annotations

import json
import logging
import os
import platform
import shutil
import time
from pathlib import Path

import torch
from hydra.utils import to_absolute_path
from omegaconf import DictConfig

from msrs_torchrl import figures as figures_lib
from msrs_torchrl import lattice
from msrs_torchrl.checkpoint import load_checkpoint, policy_from_state
from msrs_torchrl.config import apply_runtime, validate_evaluate_config
from msrs_torchrl.envs import default_max_steps, invalid_action_mode
from msrs_torchrl.evaluation.pairs import load_pairs_file
from msrs_torchrl.evaluation.protocol import EVALUATION_FORMAT, evaluate_policy
from msrs_torchrl.evaluation.rollout import replay_states
from msrs_torchrl.planning import shortest_path

__all__ = ["evaluate"]

log = logging.getLogger("evaluate")

#: ``planner=true`` compares with the exact optimum (breadth-first search) up to this many modules:
#: about 8 s a goal at 9 (docs/scaling.md); at 10 and more it does not finish.
EXACT_COMPARISON_MAX_MODULES = 9


def _pick_example(result: dict, requested: int | None, mode: str) -> int:
    first = result["rounds"][0]
    count = len(first["goals"])
    if requested is not None:
        if requested >= count:
            raise ValueError(f"example={requested} is out of range: round 0 has {count} goals")
        return requested
    solved = [i for i, ok in enumerate(first[mode]["success"]) if ok]
    if not solved:
        return 0
    optimal = first.get("optimal_moves")
    key = (lambda i: (optimal[i], -i)) if optimal is not None else (lambda i: (first[mode]["moves"][i], -i))
    return max(solved, key=key)


def _draw_figures(result: dict, c: dict, stage: Path, invalid_action: str) -> tuple[dict, dict]:
    figures = {}
    figures["summary"] = figures_lib.plot_evaluation_summary(result, stage / "evaluation_summary.png").name
    mode = "greedy" if "greedy" in result["summary"] else next(iter(result["summary"]))
    index = _pick_example(result, c["example"], mode)
    first = result["rounds"][0]
    start = torch.tensor(first["starts"][index])
    goal = torch.tensor(first["goals"][index])
    actions = [a for a in first[mode]["actions"][index] if a >= 0]
    states = replay_states(start, actions, invalid_action=invalid_action)
    reached = bool(first[mode]["success"][index])
    n = start.shape[0]
    example = {
        "round": 0,
        "index": index,
        "start": start.tolist(),
        "goal": goal.tolist(),
        "optimal_moves": first["optimal_moves"][index] if first.get("optimal_moves") is not None else None,
        "policy": {"mode": mode, "success": reached, "actions": actions, "states": states.tolist()},
    }
    outcome = f"goal reached in {len(actions)} steps" if reached else f"goal not reached in {len(actions)} steps"
    title = f"{n} modules, {mode} policy: {outcome}"
    figures["policy_steps"] = figures_lib.plot_reconfiguration(
        states, goal, stage / f"reconfiguration_policy_{mode}.png", actions=actions, title=title
    ).name
    figures["policy_animation"] = figures_lib.animate_reconfiguration(
        states, goal, stage / f"reconfiguration_policy_{mode}.gif", actions=actions, title=title
    ).name
    if c["planner_figure"]:
        plan = shortest_path(start, goal)
        plan_states = replay_states(start, plan)
        example["planner"] = {"actions": plan, "states": plan_states.tolist()}
        figures["planner_steps"] = figures_lib.plot_reconfiguration(
            plan_states, goal, stage / "reconfiguration_planner.png", actions=plan,
            title=f"{n} modules, exact planner: {len(plan)} moves (optimal)",
        ).name
    return figures, example


def evaluate(cfg: DictConfig, default_out_dir: Path | None = None) -> dict:
    """The whole evaluation of ``evaluate.py`` (an :class:`~msrs_torchrl.config.EvaluateConfig`):
    the protocol, ``evaluation.json`` and the figures in ``out_dir`` (else ``default_out_dir``).
    Raises ``ValueError`` / ``OSError`` for bad input; then nothing in ``out_dir`` is changed."""
    began = time.perf_counter()
    c = validate_evaluate_config(cfg)
    device = c["device"]
    apply_runtime(device, c["threads"])

    checkpoint = Path(to_absolute_path(c["checkpoint"]))
    state = load_checkpoint(checkpoint)
    train_cfg = state["config"]
    trained_masked = bool(train_cfg.get("mask", {}).get("enabled", True)) if isinstance(train_cfg, dict) else True
    masked = trained_masked if c["mask"] is None else c["mask"]
    policy = policy_from_state(state, checkpoint, device, num_modules=c["num_modules"], masked=masked)
    n = policy.num_modules
    invalid_action = invalid_action_mode(masked)
    if c["max_steps"] is not None:
        max_steps = c["max_steps"]
    elif n == int(train_cfg["env"]["num_modules"]):
        max_steps = int(train_cfg["env"]["max_steps"])
    else:  # a factorised network at another module count: that count's preset horizon
        max_steps = default_max_steps(n)

    if c["planner"] and n > EXACT_COMPARISON_MAX_MODULES:
        log.info("planner=true: the exact planner does not finish above %d modules (%d here), so moves are "
                 "compared with the lower bound (planning.moves_lower_bound) and no planner figure is drawn",
                 EXACT_COMPARISON_MAX_MODULES, n)
        c = {**c, "planner": False, "planner_figure": False}

    pairs = None
    if c["pairs_file"]:
        pairs_path = Path(to_absolute_path(str(c["pairs_file"])))
        pairs = load_pairs_file(pairs_path, num_modules=n)
        goal_source = f"pairs file {pairs_path} ({pairs[0].shape[0]} pairs)"
        goals_per_round = pairs[0].shape[0]
    else:
        pairs_path = None
        goal_source = f"{c['goal_sampler']} goals from {'the line' if c['start'] == 'line' else c['start'] + ' starts'}"
        goals_per_round = c["goals"]

    out_dir = Path(to_absolute_path(str(c["out_dir"]))) if c["out_dir"] else default_out_dir
    if out_dir is None:
        raise ValueError("out_dir must be given when evaluating outside evaluate.py")
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"out_dir {out_dir} exists and is not a directory")

    log.info("evaluating %s (%d modules, max_steps=%d) on %s", checkpoint, n, max_steps, goal_source)
    eval_began = time.perf_counter()
    result = evaluate_policy(
        policy,
        num_modules=n,
        max_steps=max_steps,
        rounds=c["rounds"],
        goals=c["goals"],
        seed=c["seed"],
        goal_sampler=c["goal_sampler"],
        start=c["start"],
        pairs=pairs,
        modes=c["modes"],
        beam_width=c["beam_width"],
        planner=c["planner"],
        latency_goals=c["latency_goals"],
        invalid_action=invalid_action,
        device=device,
        progress=c["progress"],
    )
    eval_time = time.perf_counter() - eval_began
    result = {
        "format": EVALUATION_FORMAT,
        "checkpoint": {
            "path": str(checkpoint),
            "kind": "training checkpoint" if "counters" in state else "policy",
            "counters": state.get("counters") or None,
            "config": train_cfg,
        },
        "settings": {
            "num_modules": n,
            "max_steps": max_steps,
            "max_steps_source": "override" if c["max_steps"] is not None else ("checkpoint" if n == int(train_cfg["env"]["num_modules"]) else "preset of this module count"),
            "rounds": c["rounds"],
            "goals_per_round": goals_per_round,
            "goal_source": goal_source,
            "protocol": None if pairs is not None else c["protocol"],
            "goal_sampler": None if pairs is not None else c["goal_sampler"],
            "start": None if pairs is not None else c["start"],
            "start_configuration": lattice.line_configuration(n).tolist() if pairs is None and c["start"] == "line" else None,
            "pairs_file": str(pairs_path) if pairs_path else None,
            "seed": c["seed"],
            "modes": list(c["modes"]),
            "beam_width": c["beam_width"] if "search" in c["modes"] else None,
            "masked": masked,
            "invalid_action": invalid_action,
            "planner": c["planner"],
            "device": device,
            "threads": torch.get_num_threads(),
            "confidence_intervals": "ci95_t: Student-t over the per-round success rates, cut to [0, 1]; "
                                    "ci95_wilson: Wilson score over all rounds x goals episodes",
        },
        **result,
        "figures": {},
        "example": None,
        "timings": {},
        "versions": {"python": platform.python_version(), "torch": torch.__version__},
    }

    # Everything goes to a staging folder first and is moved into out_dir at the end, so a
    # failure leaves what out_dir already held untouched.
    out_dir.mkdir(parents=True, exist_ok=True)
    stage = out_dir / f".evaluate-{os.getpid()}.tmp"
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir()
    try:
        figures_time = 0.0
        if c["figures"]:
            figures_began = time.perf_counter()
            result["figures"], result["example"] = _draw_figures(result, c, stage, invalid_action)
            figures_time = time.perf_counter() - figures_began
        result["timings"] = {
            "evaluation_s": eval_time,
            "figures_s": figures_time,
            "total_s": time.perf_counter() - began,
        }
        (stage / "evaluation.json").write_text(json.dumps(result, indent=1))
        for item in sorted(stage.iterdir()):
            os.replace(item, out_dir / item.name)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    result["out_dir"] = str(out_dir)
    return result
