"""Configuration, smoke, resume and learning tests for train.py."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

from msrs_torchrl.config import (
    ConfigError,
    quote_numeric_group_choices,
    register_configs,
    validate_config,
)
from msrs_torchrl.training import load_checkpoint

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
PRESETS = sorted(p.stem for p in (CONF / "modules").glob("*.yaml"))

register_configs()


def composed(*overrides: str):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=quote_numeric_group_choices(list(overrides)))


def run_train(*overrides: str, timeout: int = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    return subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *overrides],
        cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env,
    )


@pytest.mark.parametrize("preset", PRESETS)
def test_every_preset_composes_and_validates(preset):
    cfg = composed(f"modules={preset}")
    validate_config(cfg)
    assert cfg.env.num_modules == int(preset)
    assert cfg.buffer.batch_size % cfg.buffer.slice_len == 0


def test_paper_settings_in_presets():
    four, six = composed("modules=4"), composed("modules=6")
    assert (four.epochs, four.collector.episodes_per_epoch, four.env.max_steps) == (500, 200, 16)
    assert (six.epochs, six.collector.episodes_per_epoch, six.env.max_steps) == (1200, 500, 25)
    assert (four.buffer.batch_size, six.buffer.batch_size) == (512, 256)
    assert (four.loss.init_log_alpha, six.loss.init_log_alpha) == (-2.0, -1.0)
    assert (four.loss.target_update_every, six.loss.target_update_every) == (3, 5)
    for cfg in (four, six):
        assert cfg.optim.actor_lr == cfg.optim.critic_lr == 9e-4
        assert cfg.optim.alpha_lr == 3e-4 and cfg.loss.tau == 0.005 and cfg.loss.gamma == 0.98
        assert cfg.her.ratio == 0.8 and cfg.gradient_steps_per_epoch == 40
        assert list(cfg.network.hidden_sizes) == [256, 256, 256] and cfg.network.layer_norm


def test_every_yaml_key_has_a_comment():
    for path in [CONF / "config.yaml", *sorted((CONF / "modules").glob("*.yaml"))]:
        for number, line in enumerate(path.read_text().splitlines(), 1):
            stripped = line.strip()
            if stripped and not stripped.startswith("#") and ":" in stripped and not stripped.endswith(":"):
                assert "#" in stripped, f"{path.name}:{number} has no comment: {line!r}"


def test_unknown_key_fails():
    with pytest.raises(ConfigCompositionException, match="no_such_key"):
        composed("optim.no_such_key=1")


def test_wrong_type_fails():
    with pytest.raises(ConfigCompositionException, match="epochs"):
        composed("epochs=many")


@pytest.mark.parametrize(
    "override, message",
    [
        ("optim.actor_lr=-0.001", "optim.actor_lr"),
        ("her.ratio=1.5", "her.ratio"),
        ("her.strategy=past", "her.strategy"),
        ("env.max_steps=0", "env.max_steps"),
        ("buffer.slice_len=7", "buffer.batch_size"),
        ("network.inputs=pixels", "network.inputs"),
    ],
)
def test_bad_values_fail_with_the_key_named(override, message):
    with pytest.raises(ConfigError, match=message):
        validate_config(composed(override))


def test_numeric_preset_quoting():
    assert quote_numeric_group_choices(["modules=6", "modules=4,6", "seed=1"]) == [
        "modules='6'", "modules='4','6'", "seed=1",
    ]


def test_bad_override_on_the_command_line(tmp_path):
    result = run_train("optim.critic_lr=-1", f"hydra.run.dir={tmp_path}/run")
    assert result.returncode != 0
    assert "optim.critic_lr" in result.stderr + result.stdout
    assert not (tmp_path / "run" / "checkpoints").exists()


TINY = [
    "modules=3",
    "collector.episodes_per_epoch=8",
    "gradient_steps_per_epoch=4",
    "buffer.batch_size=32",
    "buffer.slice_len=8",
    "checkpoint.every=1",
    "eval.goals=8",
    "logger.progress=false",
    "threads=1",  # small networks: one thread is as fast, and immune to a busy second core
]


def test_smoke_run_then_resume(tmp_path):
    run_dir = tmp_path / "run"
    first = run_train(*TINY, "epochs=2", f"hydra.run.dir={run_dir}")
    assert first.returncode == 0, first.stderr[-3000:]
    checkpoint = load_checkpoint(run_dir / "checkpoints" / "last.pt")
    assert checkpoint["counters"]["epoch"] == 2
    frames_per_epoch = 8 * 10
    assert checkpoint["counters"]["frames"] == 2 * frames_per_epoch
    assert checkpoint["config"]["env"]["num_modules"] == 3
    scalars = run_dir / "msrs_sac" / "scalars"
    success_log = (scalars / "success_rate.csv").read_text().splitlines()
    assert len(success_log) == 2
    results = json.loads((run_dir / "results.json").read_text())
    assert results["epochs"] == 2 and 0.0 <= results["eval_success_greedy"] <= 1.0
    assert (run_dir / "policy.pt").exists()

    before = (run_dir / "checkpoints" / "last.pt").read_bytes()
    refused = run_train("resume=" + str(run_dir), "optim.actor_lr=0.1", f"hydra.run.dir={tmp_path}/refused")
    assert refused.returncode != 0
    assert "optim.actor_lr=0.1" in refused.stderr + refused.stdout
    assert (run_dir / "checkpoints" / "last.pt").read_bytes() == before

    resumed = run_train("resume=" + str(run_dir), "epochs=4", f"hydra.run.dir={tmp_path}/second")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    after = load_checkpoint(run_dir / "checkpoints" / "last.pt")
    assert after["counters"]["epoch"] == 4
    assert after["counters"]["frames"] == 4 * frames_per_epoch
    assert after["counters"]["gradient_steps"] == 4 * 4
    # The log continues where it stopped: epochs 1..4, each once.
    steps = [int(line.split(",")[0]) for line in (scalars / "success_rate.csv").read_text().splitlines()]
    assert steps == [1, 2, 3, 4]
    # The resumed weights started from the checkpoint, not from scratch.
    assert not torch.equal(
        checkpoint["loss"]["actor_network_params.module.0.module.net.0.weight"],
        after["loss"]["actor_network_params.module.0.module.net.0.weight"],
    )


def test_resume_of_a_missing_run_fails_clearly(tmp_path):
    result = run_train(f"resume={tmp_path}/nowhere", f"hydra.run.dir={tmp_path}/run")
    assert result.returncode != 0
    assert "checkpoint not found" in result.stderr + result.stdout


def test_ablation_switches_run(tmp_path):
    result = run_train(*TINY, "epochs=1", "her.enabled=false", "mask.enabled=false", f"hydra.run.dir={tmp_path}/a")
    assert result.returncode == 0, result.stderr[-3000:]
    result = run_train(*TINY, "epochs=1", "mask.in_loss=false", f"hydra.run.dir={tmp_path}/b")
    assert result.returncode == 0, result.stderr[-3000:]
    cfg = OmegaConf.create(load_checkpoint(tmp_path / "b" / "checkpoints" / "last.pt")["config"])
    assert cfg.mask.in_loss is False


def test_planner_demonstrations_with_behaviour_cloning_run(tmp_path):
    run_dir = tmp_path / "demos"
    result = run_train(*TINY, "epochs=2", "demos.rows=4", "demos.bc_weight=1.0", f"hydra.run.dir={run_dir}")
    assert result.returncode == 0, result.stderr[-3000:]
    results = json.loads((run_dir / "results.json").read_text())
    assert results["demo_frames"] == 4 * 10 and results["demo_success_rate"] == 1.0
    assert results["train_wall_time_s"] >= results["demo_collection_s"] > 0
    bc_log = (run_dir / "msrs_sac" / "scalars" / "loss_bc.csv").read_text().splitlines()
    assert len(bc_log) == 2 and all(float(line.split(",")[1]) > 0 for line in bc_log)
    cfg = OmegaConf.create(load_checkpoint(run_dir / "policy.pt")["config"])
    assert cfg.demos.rows == 4 and cfg.demos.bc_weight == 1.0


def test_three_modules_learn_to_90_percent_within_three_minutes(tmp_path):
    """A real learning test: the 3-module preset, 30 epochs, evaluated on 200 fresh goals."""
    run_dir = tmp_path / "learn"
    result = run_train(
        "modules=3", "epochs=30", "seed=0", "threads=1", "logger.progress=false", f"hydra.run.dir={run_dir}", timeout=400
    )
    assert result.returncode == 0, result.stderr[-3000:]
    results = json.loads((run_dir / "results.json").read_text())
    assert results["train_wall_time_s"] < 180
    assert results["eval_success_sampled"] >= 0.9, results
    assert results["eval_success_greedy"] >= 0.9, results
