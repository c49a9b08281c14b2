"""The published models load from the repository alone and still solve the paper's task."""

from pathlib import Path

import pytest
import torch

import msrs_torchrl
from msrs_torchrl import lattice

PRETRAINED = Path(__file__).resolve().parents[1] / "pretrained"


@pytest.mark.parametrize("modules, greedy, floor", [(4, True, 0.99), (4, False, 0.98), (6, False, 0.90), (6, True, 0.85)])
def test_pretrained_policy_on_fresh_goals(modules, greedy, floor):
    torch.set_num_threads(1)
    policy = msrs_torchrl.load_policy(PRETRAINED / f"modules{modules}.pt", num_modules=modules)
    cfg = policy.config
    start = lattice.line_configuration(modules)
    goals = lattice.random_growth_goals(modules, 300, generator=torch.Generator().manual_seed(123), avoid=start)
    result = msrs_torchrl.run_episodes(
        policy, start.expand(300, -1, -1), goals, cfg["env"]["max_steps"], mode="greedy" if greedy else "sampled", seed=5
    )
    # Measured over 20 x 100 goals (README): 4 modules 99.85% sampled / 100% greedy,
    # 6 modules (gradient_steps_per_epoch=80, seed 2) 95.75% sampled / 92.35% greedy; the
    # floors leave about 3.5 standard deviations for sampling noise on 300 goals.
    assert result.success_rate >= floor
