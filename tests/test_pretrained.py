"""The published models load from the repository alone and still solve the paper's task."""

from pathlib import Path

import pytest
import torch

import msrs_torchrl
from msrs_torchrl import lattice
from msrs_torchrl.envs import default_max_steps

PRETRAINED = Path(__file__).resolve().parents[1] / "pretrained"


def from_the_line(policy, modules: int, count: int, max_steps: int, mode: str, **options):
    """The paper's protocol on ``count`` fresh goals (seed 123): the goals and the episodes."""
    start = lattice.line_configuration(modules)
    goals = lattice.random_growth_goals(modules, count, generator=torch.Generator().manual_seed(123), avoid=start)
    return goals, msrs_torchrl.run_episodes(policy, start.expand(count, -1, -1), goals, max_steps, mode=mode, **options)


@pytest.mark.parametrize("modules, greedy, floor", [(4, True, 0.99), (4, False, 0.98), (6, False, 0.90), (6, True, 0.85)])
def test_pretrained_policy_on_fresh_goals(modules, greedy, floor):
    torch.set_num_threads(1)
    policy = msrs_torchrl.load_policy(PRETRAINED / f"mlp{modules}_paper.pt", num_modules=modules)
    cfg = policy.config
    _, result = from_the_line(policy, modules, 300, cfg["env"]["max_steps"], "greedy" if greedy else "sampled", seed=5)
    # Measured over 20 x 100 goals (README): 4 modules 99.85% sampled / 100% greedy,
    # 6 modules (gradient_steps_per_epoch=80, seed 2) 95.75% sampled / 92.35% greedy; the
    # floors leave about 3.5 standard deviations for sampling noise on 300 goals.
    assert result.success_rate >= floor


def test_a_sampled_rollout_of_a_pretrained_policy_is_valid_and_follows_its_seed():
    from msrs_torchrl.evaluation import draw_pairs, replay_states
    from msrs_torchrl.planning import policy_rollout

    policy = msrs_torchrl.load_policy(PRETRAINED / "factorised8_paper.pt", num_modules=6)
    starts, goals = draw_pairs(6, 4, torch.Generator().manual_seed(3), start="line")
    differ = 0
    for start, goal in zip(starts, goals):
        first, again, other = (policy_rollout(policy, start, goal, max_steps=64, guarded=True, sampled=True, seed=seed)
                               for seed in (1, 1, 2))
        assert first == again
        differ += first != other
        end = replay_states(start, first)[-1]  # raises on a forbidden move
        assert bool(lattice.matches_goal(end, goal))
    assert differ == 4  # measured: another seed, another plan for each of the four


def test_pretrained_eight_module_policy_guides_search_to_every_goal():
    """pretrained/mlp8_paper.pt (the paper's MLP at 8 modules, a baseline): measured over 20 x 100
    goals 68.75% loop-free greedy, and policy search solved 200 of 200 (README)."""
    from msrs_torchrl.planning import plan

    torch.set_num_threads(1)
    policy = msrs_torchrl.load_policy(PRETRAINED / "mlp8_paper.pt", num_modules=8)
    max_steps = policy.config["env"]["max_steps"]
    start = lattice.line_configuration(8)
    goals, result = from_the_line(policy, 8, 300, max_steps, "loop_free")
    assert result.success_rate >= 0.58  # about 3.5 standard deviations below the measured rate
    for goal in goals[:8]:
        actions = plan(start, goal, method="search", policy=policy, beam_width=512, max_depth=max_steps)
        assert len(actions) <= max_steps
        states = msrs_torchrl.replay_states(start, actions)  # raises on a forbidden move
        assert bool(lattice.matches_goal(states[-1], goal))


@pytest.mark.parametrize("modules, mode, floor", [(4, "sampled", 0.97), (6, "loop_free", 0.95)])
def test_pretrained_factorised_network_at_its_own_and_another_module_count(modules, mode, floor):
    """pretrained/factorised4_paper.pt: the module-factorised network trained at 4 modules only, one
    set of weights at any n. Measured over 20 x 100 goals (README): 99.65% sampled at 4 modules,
    98.70% loop-free greedy at 6 (never trained there); floors about 3.5 standard deviations
    below on 300 goals."""

    torch.set_num_threads(1)
    policy = msrs_torchrl.load_policy(PRETRAINED / "factorised4_paper.pt", num_modules=modules)
    assert policy.trained_num_modules == 4 and policy.num_modules == modules
    _, result = from_the_line(policy, modules, 300, default_max_steps(modules), mode, seed=5)
    assert result.success_rate >= floor


def test_pretrained_factorised_curriculum_network_at_eight_modules():
    """pretrained/factorised6_paper.pt (4 then 6 modules), never trained at 8: measured over 20 x 100
    goals 98.75% loop-free greedy at 8 modules (README); the floor is about 3.5 standard
    deviations below on 200 goals."""
    from msrs_torchrl.envs import default_max_steps

    torch.set_num_threads(1)
    policy = msrs_torchrl.load_policy(PRETRAINED / "factorised6_paper.pt", num_modules=8)
    _, result = from_the_line(policy, 8, 200, default_max_steps(8), "loop_free", seed=5)
    assert result.success_rate >= 0.95


def test_pretrained_factorised_general_network_from_random_starts_to_uniform_goals():
    """pretrained/factorised6_general.pt: measured over 20 x 100 random-start / uniform-goal
    pairs 99.65% loop-free greedy at 6 modules (README); the floor leaves room for sampling
    noise on 200 pairs (about 7 standard deviations)."""
    from msrs_torchrl.evaluation import draw_pairs

    torch.set_num_threads(1)
    policy = msrs_torchrl.load_policy(PRETRAINED / "factorised6_general.pt", num_modules=6)
    starts, goals = draw_pairs(6, 200, torch.Generator().manual_seed(321), goal_sampler="uniform", start="random")
    result = msrs_torchrl.run_episodes(policy, starts, goals, policy.config["env"]["max_steps"], mode="loop_free", seed=5)
    assert result.success_rate >= 0.97


def test_pretrained_factorised_eight_module_network_at_ten_modules():
    """pretrained/factorised8_paper.pt (4, 6, then 8 modules), never trained at 10: measured over
    20 x 100 goals 98.10% loop-free greedy at 10 modules (README); the floor leaves room for
    sampling noise on 100 goals."""
    from msrs_torchrl.envs import default_max_steps

    torch.set_num_threads(1)
    policy = msrs_torchrl.load_policy(PRETRAINED / "factorised8_paper.pt", num_modules=10)
    _, result = from_the_line(policy, 10, 100, default_max_steps(10), "loop_free", seed=5)
    assert result.success_rate >= 0.92


def test_pretrained_ten_module_policy():
    """pretrained/factorised10_paper.pt (the 10-module preset, continued from the 8-module factorised
    run): measured over 20 x 100 goals 99.05% loop-free greedy at 10 modules (README); the
    floor leaves about 4 standard deviations for sampling noise on 100 goals."""
    torch.set_num_threads(1)
    policy = msrs_torchrl.load_policy(PRETRAINED / "factorised10_paper.pt")
    assert policy.num_modules == 10
    _, result = from_the_line(policy, 10, 100, policy.config["env"]["max_steps"], "loop_free", seed=5)
    assert result.success_rate >= 0.95


def test_pretrained_fourteen_module_policy():
    """pretrained/factorised14_paper.pt (the 14-module stage, continued from factorised10_paper.pt):
    measured 88.0% sampled on the 200 goals of its run's final check and 96% on the 100 pairs
    of the zero-shot table (docs/large-n.md); these 60 seeded goals give 90.0%, and the floor
    leaves about 3 standard deviations of sampling noise on 60 goals below the 88% measured."""
    torch.set_num_threads(1)
    policy = msrs_torchrl.load_policy(PRETRAINED / "factorised14_paper.pt")
    assert policy.num_modules == 14 and policy.config["env"]["max_steps"] == 80
    _, result = from_the_line(policy, 14, 60, 80, "sampled", seed=5)
    assert result.success_rate >= 0.75


def test_pretrained_twenty_module_policy():
    """pretrained/factorised20_paper.pt (the 20-module stage, continued from factorised14_paper.pt):
    measured 81.5% sampled on the 200 goals of its run's final check and 79% on the 100 pairs of
    docs/large-n.md; these 30 seeded goals give 83.3%, and the floor leaves about 3 standard
    deviations of sampling noise on 30 goals below the 81.5% measured."""
    torch.set_num_threads(1)
    policy = msrs_torchrl.load_policy(PRETRAINED / "factorised20_paper.pt")
    assert policy.num_modules == 20 and policy.config["env"]["max_steps"] == 160
    _, result = from_the_line(policy, 20, 30, 160, "sampled", seed=5)
    assert result.success_rate >= 0.60


def test_pretrained_twenty_module_distilled_policy():
    """pretrained/factorised20_mixed.pt (factorised20_paper.pt distilled from its own policy
    search, line and random starts, then from its own failures at 20 modules and at 4 to 10 in
    the same network; experiments/distill_search.py): measured 95.8% loop-free on 500 line ->
    growth goals (docs/large-n.md); these 40 seeded goals give 97.5%, and 97.5% from 40 random
    starts (the round-6 file shipped before: 90.0% and 97.5%; the first distilled file: 95.0% and
    95.0%). Loop-free greedy is deterministic, so the floors guard against a regression, not
    against noise."""
    from msrs_torchrl.evaluation import draw_pairs

    torch.set_num_threads(1)
    policy = msrs_torchrl.load_policy(PRETRAINED / "factorised20_mixed.pt")
    assert policy.num_modules == 20 and policy.config["env"]["start"] == "mixed"
    assert policy.config["distill"]["also_modules"] == [4, 6, 8, 10]
    _, result = from_the_line(policy, 20, 40, 160, "loop_free", seed=5)
    assert result.success_rate >= 0.85
    starts, goals = draw_pairs(20, 40, torch.Generator().manual_seed(123), start="random")
    assert msrs_torchrl.run_episodes(policy, starts, goals, 160, mode="loop_free", seed=5).success_rate >= 0.85


def test_pretrained_fifty_module_distilled_policy():
    """pretrained/factorised50_mixed.pt (factorised20_mixed.pt distilled on displaced-module
    endgames at 20, 30 and 50 modules): measured 64% loop-free and 74% guarded on the 100 line ->
    growth goals of the 50-module row, against 54% and 58% (docs/large-n.md). Sixteen seeded
    displaced-module endgames at 50 modules, 60 steps, guarded: 7 solved (factorised20_mixed.pt:
    6); guarded-sampled (seeded): 11. Deterministic: a floor against regression, not against noise."""
    from msrs_torchrl.evaluation import displaced_module_pairs
    from msrs_torchrl.planning import PathNotFoundError, plan, policy_rollout

    torch.set_num_threads(1)
    policy = msrs_torchrl.load_policy(PRETRAINED / "factorised50_mixed.pt")
    assert policy.num_modules == 50 and policy.config["distill"]["also_modules"] == [20, 30]
    assert policy.config["distill"]["resumed"] == [{"from_round": 3, "displaced": 80}]
    starts, goals = displaced_module_pairs(50, 16, torch.Generator().manual_seed(123))
    guarded = msrs_torchrl.run_episodes(policy, starts, goals, 60, mode="guarded", seed=5)
    assert guarded.success_rate >= 6 / 16
    # the same endgames with each move drawn from the policy (seeded): measured 11 of 16, and 11
    # with the opening rule as well (opening alone: 12)
    for mode in ("guarded_sampled", "opening_sampled"):
        drawn = msrs_torchrl.run_episodes(policy, starts, goals, 60, mode=mode, seed=5)
        assert drawn.success_rate >= 9 / 16, mode
    # plan(method="rollout", guarded=True), one pair at a time, plays the same moves as the
    # batched mode; on some of these pairs the guard changes the plan (measured: 6 moves, not 8)
    changed = 0
    for i in guarded.success.nonzero().squeeze(-1).tolist():
        actions = plan(starts[i], goals[i], "rollout", policy=policy, max_steps=60, guarded=True)
        assert actions == guarded.actions[i, : guarded.moves[i]].tolist()
        try:
            changed += actions != policy_rollout(policy, starts[i], goals[i], max_steps=60)
        except PathNotFoundError:
            changed += 1
    assert changed >= 1


def test_pretrained_fifty_module_walls_policy():
    """pretrained/factorised50_mixed_walls.pt (factorised50_mixed.pt distilled three more rounds
    on displaced-module endgames, anchored to it, goal tokens that see their 26 neighbouring
    cells): measured 91.0% of 300 fresh 50-module line -> growth pairs in one opening-sampled
    episode, against 87.7% (docs/large-n.md). On the sixteen seeded displaced-module endgames of
    the test above, 60 steps: guarded 12 solved (factorised50_mixed.pt: 7), opening-sampled 13
    (11). Deterministic: a floor against regression, not against noise."""
    from msrs_torchrl.evaluation import displaced_module_pairs

    torch.set_num_threads(1)
    policy = msrs_torchrl.load_policy(PRETRAINED / "factorised50_mixed_walls.pt")
    cfg = policy.config
    assert policy.num_modules == 50 and cfg["network"]["goal_neighbourhood"] is True
    assert cfg["distill"]["from"] == "pretrained/factorised50_mixed.pt"
    assert (cfg["distill"]["anchor"], cfg["distill"]["displaced"], cfg["distill"]["epochs"]) == (0.5, 80, 8)
    starts, goals = displaced_module_pairs(50, 16, torch.Generator().manual_seed(123))
    assert msrs_torchrl.run_episodes(policy, starts, goals, 60, mode="guarded", seed=5).success_rate >= 11 / 16
    assert msrs_torchrl.run_episodes(policy, starts, goals, 60, mode="opening_sampled", seed=5).success_rate >= 12 / 16


@pytest.mark.parametrize("modules", [4, 6, 8, 10])
def test_pretrained_twenty_module_distilled_policy_at_smaller_sizes(modules):
    """The same file at 4 to 10 modules, sampled, 60 seeded line -> growth goals: measured 100,
    100, 100 and 96.7% (the round-6 file shipped before: 100, 100, 98.3, 98.3%; the first
    distilled file, before those sizes were in its distillation: 91.7, 96.7, 98.3, 96.7%); on 200 pairs each it is within 1 point of the best per-n files
    (docs/large-n.md). The seed fixes the draws: a floor against regression."""
    torch.set_num_threads(1)
    policy = msrs_torchrl.load_policy(PRETRAINED / "factorised20_mixed.pt", num_modules=modules)
    _, result = from_the_line(policy, modules, 60, default_max_steps(modules), "sampled", seed=5)
    assert result.success_rate >= 0.95
