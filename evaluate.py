"""Evaluate a trained policy with the paper's test protocol.

    python evaluate.py checkpoint=outputs/2026-12-12/10-00-00/policy.pt
    python evaluate.py checkpoint=run/policy.pt rounds=5 goals=50 seed=1 out_dir=eval/
    python evaluate.py checkpoint=run/policy.pt goal_sampler=uniform start=random
    python evaluate.py checkpoint=run/policy.pt pairs_file=pairs.json modes=[greedy]
    python evaluate.py checkpoint=run/policy.pt modules=6      # fails unless trained for 6 (or num_modules=6)

R rounds (``rounds``, default 20) of N goals (``goals``, default 100) from the paper's goal
generator, from the paper's line start, with the checkpoint's step limit; each round is run
with sampled actions (the published test protocol) and with greedy actions (the most probable
valid action) on the same goals, next to the exact planner's optimal number of moves. Prints a
table, writes ``evaluation.json`` (every number) and figures into ``out_dir`` (default: Hydra's
run directory). Configuration: ``conf/evaluate.yaml``. Bad input (a missing or corrupt
checkpoint, a module-count mismatch, a bad pairs file or config value) prints ``error: ...``
and exits with status 2; nothing already in ``out_dir`` is overwritten then.
"""

from __future__ import annotations

import json
import logging
import os
import platform
import re
import shutil
import sys
import time
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import to_absolute_path
from omegaconf import DictConfig

from msrs_torchrl import lattice
from msrs_torchrl.evaluation import (
    EVALUATION_FORMAT,
    evaluate_policy,
    format_table,
    load_pairs_file,
    policy_from_state,
    register_evaluate_config,
    replay_states,
    validate_evaluate_config,
)
from msrs_torchrl.training import load_checkpoint

log = logging.getLogger("evaluate")
logging.getLogger("matplotlib").setLevel(logging.WARNING)
register_evaluate_config()

_MODULE_ALIAS = re.compile(r"^(?:modules|env\.num_modules)=")


def alias_module_overrides(argv: list[str]) -> list[str]:
    """Accept ``modules=N`` (as train.py spells it) and ``env.num_modules=N`` for the
    ``num_modules`` key. Without this, Hydra would read ``modules=N`` as a choice of
    train.py's ``conf/modules`` preset group, which the evaluation schema does not have."""
    return [_MODULE_ALIAS.sub("num_modules=", arg) for arg in argv]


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
    from msrs_torchrl import plots
    from msrs_torchrl.planner import shortest_path

    figures = {}
    figures["summary"] = plots.plot_evaluation_summary(result, stage / "evaluation_summary.png").name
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
    figures["policy_steps"] = plots.plot_reconfiguration(
        states, goal, stage / f"reconfiguration_policy_{mode}.png", actions=actions, title=title
    ).name
    figures["policy_animation"] = plots.animate_reconfiguration(
        states, goal, stage / f"reconfiguration_policy_{mode}.gif", actions=actions, title=title
    ).name
    if c["planner_figure"]:
        plan = shortest_path(start, goal)
        plan_states = replay_states(start, plan)
        example["planner"] = {"actions": plan, "states": plan_states.tolist()}
        figures["planner_steps"] = plots.plot_reconfiguration(
            plan_states, goal, stage / "reconfiguration_planner.png", actions=plan,
            title=f"{n} modules, exact planner: {len(plan)} moves (optimal)",
        ).name
    return figures, example


def run(cfg: DictConfig) -> dict:
    """The whole evaluation; raises ``ValueError`` / ``OSError`` for bad input."""
    began = time.perf_counter()
    c = validate_evaluate_config(cfg)
    if c["threads"]:
        torch.set_num_threads(c["threads"])
    device = c["device"]
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device={device} was asked for but CUDA is not available")

    checkpoint = Path(to_absolute_path(c["checkpoint"]))
    state = load_checkpoint(checkpoint)
    train_cfg = state["config"]
    trained_masked = bool(train_cfg.get("mask", {}).get("enabled", True)) if isinstance(train_cfg, dict) else True
    masked = trained_masked if c["mask"] is None else c["mask"]
    policy = policy_from_state(state, checkpoint, device, num_modules=c["num_modules"], masked=masked)
    n = policy.num_modules
    invalid_action = "raise" if masked else "noop"
    max_steps = c["max_steps"] if c["max_steps"] is not None else int(train_cfg["env"]["max_steps"])

    pairs = None
    if c["pairs_file"]:
        pairs_path = Path(to_absolute_path(str(c["pairs_file"])))
        pairs = load_pairs_file(pairs_path, num_modules=n)
        goal_source = f"pairs file {pairs_path} ({pairs[0].shape[0]} pairs)"
        goals_per_round = pairs[0].shape[0]
    else:
        pairs_path = None
        goal_source = f"{c['goal_sampler']} goals from {'the line' if c['start'] == 'line' else 'random starts'}"
        goals_per_round = c["goals"]

    out_dir = Path(to_absolute_path(str(c["out_dir"]))) if c["out_dir"] else Path(HydraConfig.get().runtime.output_dir)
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
            "counters": {k: v for k, v in state.get("counters", {}).items() if k != "history"} or None,
            "config": train_cfg,
        },
        "settings": {
            "num_modules": n,
            "max_steps": max_steps,
            "max_steps_source": "override" if c["max_steps"] is not None else "checkpoint",
            "rounds": c["rounds"],
            "goals_per_round": goals_per_round,
            "goal_source": goal_source,
            "goal_sampler": None if pairs is not None else c["goal_sampler"],
            "start": None if pairs is not None else c["start"],
            "start_configuration": lattice.line_configuration(n).tolist() if pairs is None and c["start"] == "line" else None,
            "pairs_file": str(pairs_path) if pairs_path else None,
            "seed": c["seed"],
            "modes": list(c["modes"]),
            "masked": masked,
            "invalid_action": invalid_action,
            "planner": c["planner"],
            "device": device,
            "threads": torch.get_num_threads(),
            "confidence_intervals": "ci95_t: Student-t over the per-round success rates; "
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


@hydra.main(config_path="conf", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    try:
        result = run(cfg)
    except (ValueError, OSError) as err:  # ours: CheckpointError, ConfigError, bad pairs, missing files
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    print(format_table(result))
    print(f"results: {result['out_dir']}/evaluation.json")
    for name in result["figures"].values():
        print(f"figure:  {result['out_dir']}/{name}")
    return result["summary"]


if __name__ == "__main__":
    sys.argv = alias_module_overrides(sys.argv)
    main()
