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

import logging
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from msrs_torchrl.config import check_launcher, exit_on_error, module_overrides, register_configs
from msrs_torchrl.evaluation import format_table
from msrs_torchrl.evaluation.run import evaluate

logging.getLogger("matplotlib").setLevel(logging.WARNING)
register_configs()


@hydra.main(config_path="conf", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    hydra_dir = Path(HydraConfig.get().runtime.output_dir)
    result = exit_on_error(lambda: evaluate(cfg, default_out_dir=hydra_dir), run_dir=hydra_dir)
    print(format_table(result))
    print(f"results: {result['out_dir']}/evaluation.json")
    for name in result["figures"].values():
        print(f"figure:  {result['out_dir']}/{name}")
    return result["summary"]


if __name__ == "__main__":
    from msrs_torchrl.config.cli import check_overrides

    typed = sys.argv[1:]
    sys.argv = module_overrides(sys.argv, key="num_modules")
    exit_on_error(lambda: check_launcher(sys.argv[1:]))
    exit_on_error(lambda: check_overrides("evaluate", typed))  # bad input: one line, before Hydra starts
    main()
