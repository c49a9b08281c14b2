"""Tests of the figures (``msrs_torchrl.figures``): files are written, non-empty and valid."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import pytest
import torch
from PIL import Image

from msrs_torchrl import figures, lattice
from msrs_torchrl.evaluation import replay_states
from msrs_torchrl.figures import __main__ as figures_cli
from msrs_torchrl.figures import reconfiguration
from msrs_torchrl.planning import shortest_path

torch.set_num_threads(1)

PNG = b"\x89PNG\r\n\x1a\n"


def fake_run(root: Path, name: str, epochs: int = 12, exp_name: str = "msrs_sac", scale: float = 1.0) -> Path:
    scalars = root / name / exp_name / "scalars"
    scalars.mkdir(parents=True)
    for metric in ("success_rate", "episode_reward", "loss_qvalue", "loss_actor", "alpha", "entropy", "frames"):
        lines = [f"{e},{scale * (1 - 0.9 ** e) if metric == 'success_rate' else scale * e ** 0.5}" for e in range(1, epochs + 1)]
        (scalars / f"{metric}.csv").write_text("\n".join(lines) + "\n")
    (scalars / "eval_success_greedy.csv").write_text(f"{epochs},0.9\n")
    return root / name


def assert_png(path: Path) -> None:
    assert path.is_file() and path.stat().st_size > 5000
    assert path.read_bytes()[:8] == PNG


def test_training_curves_one_and_several_runs(tmp_path):
    a = fake_run(tmp_path, "her")
    b = fake_run(tmp_path, "no_her", epochs=8, scale=0.5)
    assert_png(figures.plot_training_curves(a, out_path=tmp_path / "one.png"))
    out = figures.plot_training_curves([a, b], labels=["HER", "no HER"], out_path=tmp_path / "two.png", smooth=3)
    assert_png(out)
    data = figures.read_scalars(b)
    assert data["success_rate"][0].tolist() == list(range(1, 9))


def test_training_curves_bad_input(tmp_path):
    a = fake_run(tmp_path, "run")
    with pytest.raises(ValueError, match="2 labels for 1 run"):
        figures.plot_training_curves([a], labels=["x", "y"], out_path=tmp_path / "x.png")
    with pytest.raises(FileNotFoundError, match="run directory not found"):
        figures.plot_training_curves([tmp_path / "missing"], out_path=tmp_path / "x.png")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no training logs"):
        figures.plot_training_curves([tmp_path / "empty"], out_path=tmp_path / "x.png")
    with pytest.raises(ValueError, match="none of the metrics"):
        figures.plot_training_curves([a], metrics=["nothing"], out_path=tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


def test_curves_command_line(tmp_path):
    a, b = fake_run(tmp_path, "a"), fake_run(tmp_path, "b", scale=0.7)
    out = tmp_path / "cli.png"
    assert figures_cli.main(["curves", str(a), str(b), "--labels", "A", "B", "--out", str(out), "--smooth", "2"]) == 0
    assert_png(out)
    assert figures_cli.main(["curves", str(tmp_path / "missing"), "--out", str(tmp_path / "no.png")]) == 2


def test_curves_module_entry_point(tmp_path):
    a = fake_run(tmp_path, "a")
    out = tmp_path / "m.png"
    argv = sys.argv
    sys.argv = ["python -m msrs_torchrl.figures", "curves", str(a), "--out", str(out)]
    try:
        with pytest.raises(SystemExit) as exit_:
            runpy.run_module("msrs_torchrl.figures", run_name="__main__")
    finally:
        sys.argv = argv
    assert exit_.value.code == 0
    assert_png(out)


def _example(n: int = 4, seed: int = 1):
    start = lattice.line_configuration(n)
    goal = lattice.random_growth_goals(n, 1, torch.Generator().manual_seed(seed), avoid=start)[0]
    actions = shortest_path(start, goal)
    return replay_states(start, actions), goal, actions


def test_reconfiguration_figure_and_animation(tmp_path):
    states, goal, actions = _example()
    assert_png(figures.plot_reconfiguration(states, goal, tmp_path / "steps.png", actions=actions, title="plan"))
    assert_png(figures.plot_reconfiguration(states.tolist(), goal.tolist(), tmp_path / "inferred.png"))
    gif = figures.animate_reconfiguration(states, goal, tmp_path / "steps.gif", actions=actions)
    with Image.open(gif) as image:
        assert image.format == "GIF" and image.n_frames >= 2


def test_moving_module_inferred_from_states():
    start = torch.tensor([[0, 0, 0], [0, 1, 0], [0, 2, 0]])  # module 0 at an end, free to move
    valid = lattice.valid_action_mask(start).nonzero().flatten().tolist()
    module0 = next(a for a in valid if a < 48)  # module 0 moves: the others shift in its frame
    other = next(a for a in valid if 96 <= a < 144)
    states = [s.tolist() for s in replay_states(start, [module0])]
    assert reconfiguration._moving_modules([[tuple(c) for c in s] for s in states], None) == [None, 0]
    states = [s.tolist() for s in replay_states(start, [other])]
    assert reconfiguration._moving_modules([[tuple(c) for c in s] for s in states], None) == [None, 2]


def test_reconfiguration_bad_input(tmp_path):
    with pytest.raises(ValueError, match="as many modules"):
        figures.plot_reconfiguration([lattice.line_configuration(3)], lattice.line_configuration(4), tmp_path / "x.png")


def test_evaluation_summary(tmp_path):
    rounds = [
        {"optimal_moves": [1, 2], "sampled": {"success": [True, False], "moves": [2, None]},
         "greedy": {"success": [True, True], "moves": [1, 2]}}
        for _ in range(3)
    ]
    summary = {
        mode: {"round_success_rates": [0.5, 1.0, 0.5] if mode == "sampled" else [1.0, 1.0, 1.0],
               "success_rate": {"mean": 0.67 if mode == "sampled" else 1.0, "ci95_t": [0.2, 1.0]}}
        for mode in ("sampled", "greedy")
    }
    assert_png(figures.plot_evaluation_summary({"rounds": rounds, "summary": summary}, tmp_path / "s.png"))
