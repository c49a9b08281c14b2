"""Plan one reconfiguration from a start to a goal.

    python plan.py start=line goal=goal.json                       # writes plan.json
    python plan.py start=start.csv goal=goal.csv out=plan.json html=plan.html figure=plan.gif
    python plan.py start=line goal=growth num_modules=8 seed=3 method=exact
    python plan.py start=line goal=goal.json checkpoint=outputs/.../policy.pt method=search

START and GOAL are a JSON file (``[[x, y, z], ...]``), a CSV file (``x,y,z`` per line) or a
named shape (``line``, ``growth``, ``uniform``, ``random``; ``num_modules=N`` when both
are shapes). Module i is the start's i-th cell; the goal is placed relative to module 0, so it
must contain the start's first cell. Without ``checkpoint`` the policy methods use the shipped
model that ``msrs_torchrl.pretrained`` names for that many modules.

Prints one line (moves, the optimum or a lower bound, the method, the time) and writes the
plan (``out``: the actions and the states in the input's coordinates), a figure (``figure``:
GIF or PNG) and a self-contained interactive viewer (``html``). Configuration:
``conf/plan.yaml``. Bad input (an unreadable file, a disconnected or overlapping
configuration, a wrong count, no model for that size, no plan within the budget) prints
``error: ...`` and exits with status 2.
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig, OmegaConf

from msrs_torchrl.config import exit_on_error, module_overrides, register_configs
from msrs_torchrl.config.schema import PlanConfig
from msrs_torchrl.config.validation import _check_schema
from msrs_torchrl.planning.command import run_plan, summary_line

register_configs()


def run(cfg: DictConfig) -> dict:
    _check_schema(cfg, PlanConfig)
    plan = run_plan(OmegaConf.to_container(cfg, resolve=True))
    written = f"; wrote {', '.join(plan['written'])}" if plan["written"] else ""
    print(summary_line(plan) + written)
    return plan


@hydra.main(config_path="conf", config_name="plan", version_base="1.3")
def main(cfg: DictConfig) -> None:
    exit_on_error(lambda: run(cfg))


if __name__ == "__main__":
    from msrs_torchrl.config.cli import check_overrides

    typed = sys.argv[1:]
    sys.argv = module_overrides(sys.argv, key="num_modules")  # modules=N as in the other scripts
    exit_on_error(lambda: check_overrides("plan", typed))  # a wrong type: one line, before Hydra starts
    main()
