"""The shipped models' registry: one row per file in ``pretrained/``, true to the files'
own configs, one best model per (size, protocol), found from any directory, and used by
``plan(start, goal)`` without a policy."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

import msrs_torchrl
from msrs_torchrl import lattice
from msrs_torchrl.checkpoint import load_checkpoint
from msrs_torchrl.pretrained import (
    MODELS,
    PRETRAINED_DIR,
    PROTOCOLS,
    best_model,
    load_pretrained,
    pretrained_path,
    protocol_for_start,
    served_sizes,
)

ROOT = Path(__file__).resolve().parents[1]
torch.set_num_threads(1)

# What the model card (pretrained/README.md) says each size and protocol is served by.
EXPECTED = {
    ("paper", 4): "mlp4_paper.pt",
    ("paper", 6): "factorised8_paper.pt",
    ("paper", 8): "factorised8_paper.pt",
    ("paper", 9): "factorised8_paper.pt",
    ("paper", 10): "factorised10_paper.pt",
    ("paper", 14): "factorised14_paper.pt",
    ("paper", 20): "factorised50_mixed_walls.pt",
    ("general", 4): "mlp4_general.pt",
    ("general", 6): "factorised6_general.pt",
    ("general", 8): "factorised6_general.pt",
    ("general", 10): "factorised6_general.pt",
}


def test_every_shipped_file_has_one_row_and_every_row_a_file():
    files = sorted(p.name for p in PRETRAINED_DIR.glob("*.pt"))
    assert files == sorted(m.file for m in MODELS)
    assert PRETRAINED_DIR == ROOT / "pretrained" and (PRETRAINED_DIR / "README.md").is_file()


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.file)
def test_each_row_is_true_to_its_file(model):
    cfg = load_checkpoint(model.path)["config"]
    assert int(cfg["env"]["num_modules"]) == model.trained_n == model.stages[-1]
    assert cfg["network"].get("kind", "mlp") == model.kind
    assert int(cfg["seed"]) == model.seed
    trained_on = {("line", "growth"): "paper", ("mixed", "growth"): "mixed"}.get(
        (cfg["env"]["start"], cfg["env"]["goal_sampler"]), "general")
    assert trained_on == model.training
    # The name says what the file is: kind, the module count of its last stage, its training,
    # and a variant where two files share those (factorised50_mixed_walls.pt).
    assert re.fullmatch(rf"{model.kind}{model.trained_n}_{model.training}(_[a-z]+)?\.pt", model.file)
    # "walls": goal tokens that see their neighbouring cells (network.goal_neighbourhood)
    assert cfg["network"].get("goal_neighbourhood", False) == model.file.endswith("_walls.pt")
    for protocol, sizes in model.best.items():
        assert protocol in PROTOCOLS and set(sizes) <= set(model.validated[protocol])
    if model.kind == "mlp":  # an MLP runs at its own size only
        assert all(set(sizes) == {model.trained_n} for sizes in model.validated.values())


def test_one_best_model_per_size_and_protocol():
    pairs = [(p, n) for m in MODELS for p, sizes in m.best.items() for n in sizes]
    assert len(pairs) == len(set(pairs))
    assert {pair: best_model(pair[1], pair[0]).file for pair in pairs} == EXPECTED
    assert served_sizes("paper") == (4, 6, 8, 9, 10, 14, 20) and served_sizes("general") == (4, 6, 8, 10)


@pytest.mark.parametrize("n, protocol", [(5, "paper"), (7, "general"), (9, "general"), (12, "paper")])
def test_a_size_without_a_model_is_one_value_error_naming_the_sizes_served(n, protocol):
    served = ", ".join(map(str, served_sizes(protocol)))
    with pytest.raises(ValueError, match=re.escape(f"no shipped model for {n} modules under the {protocol} protocol: it serves {served} modules")):
        load_pretrained(n, protocol)


def test_bad_arguments():
    with pytest.raises(ValueError, match="protocol must be one of"):
        best_model(6, "lunar")
    with pytest.raises(ValueError, match="no shipped model is called"):
        pretrained_path("modules6.pt")  # an old name


def test_load_pretrained_from_another_directory(tmp_path, monkeypatch):
    """Found next to the package, whatever the working directory; a factorised model is loaded
    for the size asked for."""
    monkeypatch.chdir(tmp_path)
    policy = msrs_torchrl.load_pretrained(10, protocol="general")
    assert policy.pretrained.file == "factorised6_general.pt"
    assert policy.num_modules == 10 and policy.trained_num_modules == 6
    assert load_pretrained(4).pretrained.file == "mlp4_paper.pt"


def test_the_directory_can_be_moved(tmp_path, monkeypatch):
    monkeypatch.setenv("MSRS_PRETRAINED_DIR", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="MSRS_PRETRAINED_DIR"):
        load_pretrained(4)
    (tmp_path / "mlp4_paper.pt").write_bytes((PRETRAINED_DIR / "mlp4_paper.pt").read_bytes())
    assert load_pretrained(4).num_modules == 4


def test_protocol_for_start():
    assert protocol_for_start(lattice.line_configuration(6)) == "paper"
    assert protocol_for_start(lattice.line_configuration(6).flip(0)) == "general"


def test_plan_at_twenty_modules_with_the_defaults_searches_as_plan_py_does():
    """plan(start, goal) above 13 modules: auto's beams (64, then 256) and depth (the training
    horizon, 160 at 20 modules) are plan.py's, not the small sizes' 512 / 4,096 up to 64 moves,
    which no 20-module plan from the line fits in."""
    from msrs_torchrl.planning import plan_with_details
    from msrs_torchrl.planning.planner import default_beam_widths, default_max_moves

    assert (default_beam_widths(20), default_max_moves(20)) == ((64, 256), 160)
    assert (default_beam_widths(10), default_max_moves(10)) == ((512, 4096), 64)
    start = lattice.line_configuration(20)
    goal = lattice.random_growth_goals(20, 1, generator=torch.Generator().manual_seed(7), avoid=start)[0]
    result = plan_with_details(start, goal)
    assert result.model == best_model(20, "paper").file and result.used == "search (beam 64)"
    assert 64 < len(result.actions) <= 160
    states = msrs_torchrl.replay_states(start, result.actions)  # raises on a forbidden move
    assert bool(lattice.matches_goal(states[-1], goal))


def test_plan_without_a_policy_uses_the_registry():
    from msrs_torchrl.planning import plan_with_details

    start = lattice.line_configuration(4)
    goal = torch.tensor([[0, 0, 0], [0, 1, 0], [1, 1, 0], [1, 0, 0]])
    result = plan_with_details(start, goal)  # method="auto", no policy
    assert result.method == "auto" and result.model == "mlp4_paper.pt" and result.used.startswith("search")
    assert msrs_torchrl.plan(start, goal) == result.actions
    states = msrs_torchrl.replay_states(start, result.actions)  # raises on a forbidden move
    assert bool(lattice.matches_goal(states[-1], goal))
    general = plan_with_details(start, goal, method="rollout", protocol="general")
    assert general.model == "mlp4_general.pt"
    random_start = lattice.random_configurations(4, 1, generator=torch.Generator().manual_seed(0))[0]
    assert plan_with_details(random_start, goal, method="search", beam_width=64).model == "mlp4_general.pt"
