"""Training: configs, in-process runs of ``train(cfg)``, resume, and ``train.py`` on the command line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

from msrs_torchrl.checkpoint import load_checkpoint
from msrs_torchrl.config import ConfigError, compose_config, module_overrides, validate_config
from msrs_torchrl.training import train

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
PRESETS = sorted(p.stem for p in (CONF / "modules").glob("*.yaml"))

torch.set_num_threads(1)  # small networks: one thread is as fast, and immune to a busy second core

TINY = [
    "modules=3",
    "collector.episodes_per_epoch=8",
    "gradient_steps_per_epoch=4",
    "buffer.batch_size=32",
    "buffer.slice_len=8",
    "checkpoint.every=1",
    "eval.goals=8",
    "logger.progress=false",
    "threads=1",
]


def composed(*overrides: str):
    return compose_config("config", overrides)


def train_tiny(run_dir: Path, *overrides: str) -> dict:
    cfg = composed(*TINY, *overrides)
    validate_config(cfg)
    return train(cfg, run_dir)


def run_train(*overrides: str, timeout: int = 300, **kwargs) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *overrides],
        cwd=kwargs.get("cwd", ROOT), capture_output=True, text=True, timeout=timeout, env=env,
    )


def logged_steps(run_dir: Path, name: str) -> list[int]:
    lines = (run_dir / "msrs_sac" / "scalars" / f"{name}.csv").read_text().splitlines()
    return [int(line.split(",")[0]) for line in lines]


# --------------------------------------------------------------------------- configs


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


def test_presets_hold_only_what_differs_from_config_yaml():
    base = OmegaConf.load(CONF / "config.yaml")
    for preset in PRESETS:
        values = OmegaConf.load(CONF / "modules" / f"{preset}.yaml")
        for key, value in _leaves(OmegaConf.to_container(values)):
            absent = object()  # a key set to null in config.yaml (network.init_from) is there
            assert OmegaConf.select(base, key, default=absent) is not absent, f"modules/{preset}.yaml: {key} is not in config.yaml"
            assert OmegaConf.select(base, key) != value, f"modules/{preset}.yaml repeats config.yaml's {key}={value}"


def _leaves(tree: dict, prefix: str = ""):
    for key, value in tree.items():
        if isinstance(value, dict):
            yield from _leaves(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


def test_editing_a_yaml_value_changes_the_composed_config(tmp_path):
    conf = tmp_path / "conf"
    import shutil

    shutil.copytree(CONF, conf)
    text = (conf / "config.yaml").read_text()
    assert "\nepochs: 500 " in text and "\ngradient_steps_per_epoch: 40 " in text
    text = text.replace("\nepochs: 500 ", "\nepochs: 123 ").replace("\ngradient_steps_per_epoch: 40 ", "\ngradient_steps_per_epoch: 7 ")
    (conf / "config.yaml").write_text(text)
    four = compose_config("config", ["modules=4"], conf_dir=conf)
    six = compose_config("config", ["modules=6"], conf_dir=conf)
    assert four.epochs == 123 and four.gradient_steps_per_epoch == 7
    assert six.epochs == 1200 and six.gradient_steps_per_epoch == 7  # the preset sets epochs, not the steps


def test_every_yaml_key_has_a_comment():
    for path in [CONF / "config.yaml", *sorted((CONF / "modules").glob("*.yaml"))]:
        for number, line in enumerate(path.read_text().splitlines(), 1):
            stripped = line.strip()
            if stripped and not stripped.startswith("#") and ":" in stripped and not stripped.endswith(":"):
                assert "#" in stripped, f"{path.name}:{number} has no comment: {line!r}"


def test_unknown_key_fails():
    with pytest.raises(ConfigCompositionException, match="no_such_key"):
        composed("optim.no_such_key=1")


def test_added_key_fails():
    with pytest.raises(ConfigError, match="unknown config key foo"):
        validate_config(composed("+foo=1"))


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
        ("epochs=0", "epochs"),
        ("device=tpu", "device"),
    ],
)
def test_bad_values_fail_with_the_key_named(override, message):
    with pytest.raises(ConfigError, match=message):
        validate_config(composed(override))


def test_module_overrides():
    assert module_overrides(["modules=6", "modules=4,6", "seed=1", "env.num_modules=5"]) == [
        "modules='6'", "modules='4','6'", "seed=1", "env.num_modules=5",
    ]


# --------------------------------------------------------------------------- training in-process


def test_tiny_run_writes_checkpoints_logs_and_results(tmp_path):
    results = train_tiny(tmp_path, "epochs=2")
    checkpoint = load_checkpoint(tmp_path / "checkpoints" / "last.pt", training=True)
    assert checkpoint["counters"]["epoch"] == 2 and results["epochs"] == 2
    assert checkpoint["counters"]["frames"] == 2 * 8 * 10 == results["frames"]
    assert checkpoint["counters"]["gradient_steps"] == 2 * 4
    assert checkpoint["config"]["env"]["num_modules"] == 3
    assert logged_steps(tmp_path, "success_rate") == [1, 2]
    assert json.loads((tmp_path / "results.json").read_text()) == results
    assert 0.0 <= results["eval_success_greedy"] <= 1.0
    assert (tmp_path / "policy.pt").exists()


def test_resume_in_process_continues_the_run(tmp_path):
    train_tiny(tmp_path, "epochs=2")
    first = load_checkpoint(tmp_path / "checkpoints" / "last.pt", training=True)
    cfg = OmegaConf.create(first["config"])
    cfg.epochs = 4
    train(cfg, tmp_path, first)
    after = load_checkpoint(tmp_path / "checkpoints" / "last.pt", training=True)
    assert (after["counters"]["epoch"], after["counters"]["gradient_steps"]) == (4, 16)
    assert logged_steps(tmp_path, "success_rate") == [1, 2, 3, 4]
    key = "actor_network_params.module.0.module.net.0.weight"
    assert not torch.equal(first["loss"][key], after["loss"][key])  # it went on from the checkpoint


def test_same_seed_same_weights(tmp_path):
    train_tiny(tmp_path / "a", "epochs=2", "eval.goals=0")
    train_tiny(tmp_path / "b", "epochs=2", "eval.goals=0")
    a = load_checkpoint(tmp_path / "a" / "policy.pt")["actor"]
    b = load_checkpoint(tmp_path / "b" / "policy.pt")["actor"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_ablation_switches_run(tmp_path):
    train_tiny(tmp_path / "a", "epochs=1", "her.enabled=false", "mask.enabled=false")
    train_tiny(tmp_path / "b", "epochs=1", "mask.in_loss=false")
    cfg = OmegaConf.create(load_checkpoint(tmp_path / "b" / "checkpoints" / "last.pt")["config"])
    assert cfg.mask.in_loss is False


def test_planner_demonstrations_with_behaviour_cloning_run(tmp_path):
    results = train_tiny(tmp_path, "epochs=2", "demos.rows=4", "demos.bc_weight=1.0")
    assert results["demo_frames"] == 4 * 10 and results["demo_success_rate"] == 1.0
    assert results["train_wall_time_s"] >= results["demo_collection_s"] > 0
    bc_log = (tmp_path / "msrs_sac" / "scalars" / "loss_bc.csv").read_text().splitlines()
    assert len(bc_log) == 2 and all(float(line.split(",")[1]) > 0 for line in bc_log)
    cfg = OmegaConf.create(load_checkpoint(tmp_path / "policy.pt")["config"])
    assert cfg.demos.rows == 4 and cfg.demos.bc_weight == 1.0


@pytest.mark.slow
def test_three_modules_learn_to_90_percent_in_30_epochs(tmp_path):
    """A real learning test: the 3-module preset, 30 epochs, evaluated on 200 fresh goals.
    (How long it takes is a benchmark's business, not a test's: ``benchmarks/train_speed.py``.)"""
    cfg = composed("modules=3", "epochs=30", "seed=0", "threads=1", "logger.progress=false")
    validate_config(cfg)
    results = train(cfg, tmp_path)
    assert results["eval_success_sampled"] >= 0.9, results
    assert results["eval_success_greedy"] >= 0.9, results


# --------------------------------------------------------------------------- train.py


def test_train_script_prints_its_run_directory_and_files(tmp_path, run_script_in_process):
    run_dir = tmp_path / "run"
    result = run_script_in_process("train", *TINY, "epochs=1", f"hydra.run.dir={run_dir}")
    assert result.returncode == 0, result.stderr[-3000:]
    assert f"run directory: {run_dir}" in result.stdout
    assert f"{run_dir}/policy.pt" in result.stdout and f"{run_dir}/checkpoints/last.pt" in result.stdout


@pytest.mark.parametrize(
    "override, message",
    [
        ("optim.actor_lr=-1", "error: invalid config value optim.actor_lr=-1"),
        ("epochs=0", "error: invalid config value epochs=0"),
        ("her.strategy=bogus", "error: invalid config value her.strategy='bogus'"),
        ("+foo=1", "error: unknown config key foo"),
        ("device=cuda", "error: device=cuda was asked for but CUDA is not available"),
    ],
)
def test_bad_input_prints_one_line_and_leaves_no_run_directory(tmp_path, run_script_in_process, override, message):
    if override == "device=cuda" and torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    run_dir = tmp_path / "run"
    result = run_script_in_process("train", "modules=3", override, f"hydra.run.dir={run_dir}")
    assert result.returncode == 2
    assert result.stderr.strip().splitlines()[-1].startswith(message), result.stderr
    assert "Traceback" not in result.stderr
    assert not run_dir.exists()


def test_resume_errors_are_one_line_and_change_nothing(tmp_path, run_script_in_process):
    run_dir = tmp_path / "run"
    train_tiny(run_dir, "epochs=1")
    before = (run_dir / "checkpoints" / "last.pt").read_bytes()
    listing = sorted(p.relative_to(run_dir) for p in run_dir.rglob("*"))
    refused = run_script_in_process("train", f"resume={run_dir}", "optim.actor_lr=0.1")
    assert refused.returncode == 2 and "optim.actor_lr=0.1" in refused.stderr.strip().splitlines()[-1]
    assert (run_dir / "checkpoints" / "last.pt").read_bytes() == before
    assert sorted(p.relative_to(run_dir) for p in run_dir.rglob("*")) == listing

    missing = run_script_in_process("train", f"resume={tmp_path}/nowhere")
    assert missing.returncode == 2 and "error: checkpoint not found" in missing.stderr
    assert not (tmp_path / "nowhere").exists()

    policy_only = tmp_path / "policy_only"
    (policy_only / "checkpoints").mkdir(parents=True)
    (policy_only / "checkpoints" / "last.pt").write_bytes((run_dir / "policy.pt").read_bytes())
    refused = run_script_in_process("train", f"resume={policy_only}")
    assert refused.returncode == 2 and "is a policy file, not a training checkpoint" in refused.stderr

    truncated = tmp_path / "truncated"
    (truncated / "checkpoints").mkdir(parents=True)
    (truncated / "checkpoints" / "last.pt").write_bytes(before[: len(before) // 2])
    refused = run_script_in_process("train", f"resume={truncated}")
    assert refused.returncode == 2 and "is corrupt or not a torch file" in refused.stderr


def test_sigkill_between_checkpoints_then_resume_logs_each_epoch_once(tmp_path):
    """Kill -9 after epoch 4 is logged while the last checkpoint holds epoch 3; resume; every
    CSV then has each epoch once and the counters equal an uninterrupted run's."""
    run_dir = tmp_path / "killed"
    args = [*TINY, "epochs=8", "checkpoint.every=3", "gradient_steps_per_epoch=24"]
    env = {**os.environ, "PYTHONWARNINGS": "default", "OMP_NUM_THREADS": "1"}
    stderr_path = tmp_path / "killed.stderr"  # a file: the resource tracker outlives the run and writes to it
    with stderr_path.open("w") as stderr_file:
        process = subprocess.Popen(
            [sys.executable, str(ROOT / "train.py"), *args, f"hydra.run.dir={run_dir}"],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=stderr_file, text=True, env=env,
        )
        success_log = run_dir / "msrs_sac" / "scalars" / "success_rate.csv"
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and process.poll() is None:
            if success_log.exists() and len(success_log.read_text().splitlines()) >= 4:
                process.send_signal(signal.SIGKILL)
                break
            time.sleep(0.01)
        process.wait(timeout=60)
    assert process.returncode == -signal.SIGKILL, "the run ended before it could be killed"
    time.sleep(2)  # the resource tracker reports leaks a moment after its parent died
    assert "leaked semaphore" not in stderr_path.read_text()
    checkpointed = load_checkpoint(run_dir / "checkpoints" / "last.pt", training=True)["counters"]["epoch"]
    assert checkpointed < max(logged_steps(run_dir, "success_rate")), "no epoch logged after the checkpoint"

    resumed = run_train(f"resume={run_dir}")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    for csv in sorted((run_dir / "msrs_sac" / "scalars").glob("*.csv")):
        steps = logged_steps(run_dir, csv.stem)
        expected = [8] if csv.stem.startswith("eval_") else list(range(1, 9))
        assert steps == expected, csv.name
    assert "resumed" in (run_dir / "train.log").read_text()
    assert not (run_dir.parent / "outputs").exists()

    reference = tmp_path / "uninterrupted"
    train_tiny(reference, "epochs=8", "checkpoint.every=3", "gradient_steps_per_epoch=24")
    counters = [load_checkpoint(d / "checkpoints" / "last.pt")["counters"] for d in (run_dir, reference)]
    for key in ("epoch", "frames", "gradient_steps", "actor_updates"):
        assert counters[0][key] == counters[1][key], key


def test_compile_option_trains_and_its_policy_loads(tmp_path):
    from msrs_torchrl.checkpoint import load_policy

    results = train_tiny(tmp_path, "epochs=1", "compile=true")
    assert results["epochs"] == 1
    policy = load_policy(tmp_path / "policy.pt")  # same state-dict keys as without compile
    assert policy.num_modules == 3


def test_time_limit_stops_after_the_epoch_that_crosses_it_and_checkpoints_there(tmp_path):
    results = train_tiny(tmp_path, "epochs=50", "time_limit_min=0.0001", "checkpoint.every=10")
    assert results["epochs"] == 1 and results["stopped_by_time_limit"] is True
    state = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=False)
    assert state["counters"]["epoch"] == 1 and (tmp_path / "policy.pt").is_file()


def test_resume_after_a_time_limit_stop_asks_for_a_larger_limit(tmp_path, run_script_in_process):
    train_tiny(tmp_path, "epochs=3", "time_limit_min=0.0001")
    before = (tmp_path / "checkpoints" / "last.pt").read_bytes()
    again = run_script_in_process("train", f"resume={tmp_path}")  # same limit: it would stop after one epoch
    assert again.returncode == 2
    line = again.stderr.strip().splitlines()[-1]
    assert line.startswith(f"error: {tmp_path} has used ") and "of its time_limit_min=0.0001" in line, again.stderr
    assert (tmp_path / "checkpoints" / "last.pt").read_bytes() == before
    more = run_script_in_process("train", f"resume={tmp_path}", "time_limit_min=0")
    assert more.returncode == 0, more.stderr[-3000:]
    assert json.loads((tmp_path / "results.json").read_text())["epochs"] == 3


def test_on_epoch_hook_sees_every_epoch_and_its_time_is_not_training_time(tmp_path):
    import time

    seen = []

    def hook(counters, policy):
        seen.append((counters.epoch, counters.frames))
        assert policy is not None
        time.sleep(1.5)

    cfg = composed(*TINY, "epochs=2")
    results = train(cfg, tmp_path, on_epoch=hook)
    frames = cfg.collector.episodes_per_epoch * cfg.env.max_steps
    assert seen == [(1, frames), (2, 2 * frames)]
    assert results["stopped_by_time_limit"] is False
    assert results["train_wall_time_s"] < 3.0  # the hook slept 3 s in all


def test_bf16_autocast_update_trains_with_float32_weights(tmp_path):
    results = train_tiny(tmp_path, "epochs=2", "optim.bf16=true")
    assert results["epochs"] == 2
    state = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=False)
    assert all(v.dtype == torch.float32 for v in state["actor"].values() if v.is_floating_point())
    assert all(torch.isfinite(v).all() for v in state["loss"].values() if v.is_floating_point())
