"""Past one process: multi-worker collection, Hydra launchers and their thread split, sweep
tables, and the optional experiment trackers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from scipy import stats

from msrs_torchrl import lattice
from msrs_torchrl.config import (
    ConfigError,
    check_launcher,
    compose_config,
    launcher_threads,
    validate_config,
)
from msrs_torchrl.evaluation.sweep import find_runs, format_sweep, group_runs
from msrs_torchrl.networks import actor_network
from msrs_torchrl.training import train
from msrs_torchrl.training.factories import (
    as_rows,
    make_collector,
    make_env,
    make_models,
    shutdown_collector,
    worker_seed,
)
from msrs_torchrl.training.loggers import flat_config, make_logger

ROOT = Path(__file__).resolve().parents[1]
torch.set_num_threads(1)

SMALL = ["modules=3", "collector.episodes_per_epoch=64", "network.hidden_sizes=[32,32]", "logger.progress=false"]


def collect(cfg, batches: int, policy=None):
    env = make_env(cfg, cfg.collector.episodes_per_epoch, seed=cfg.seed)
    if policy is None:
        torch.manual_seed(0)  # the same untrained policy for every worker count
        policy, _, _ = make_models(cfg, env.action_spec)
    collector = make_collector(cfg, env, policy, epochs=batches)
    out = [as_rows(data).clone() for data in collector]
    shutdown_collector(collector)
    return out


def episode_outcomes(batches):
    """Reward and success of the first episode of every row. Rows start fresh episodes
    (``reset_at_each_iter``) and, with ``env.episodes_per_goal=1``, fresh goals, so these are
    independent draws; later episodes in a row, or a goal kept across batches, are not."""
    rewards, successes = [], []
    for data in batches:
        done = data["next", "done"].squeeze(-1)
        first = done.int().argmax(-1)[:, None]  # the last step (truncation) at the latest
        assert done.gather(-1, first).all()
        rewards.append(data["next", "episode_reward"].squeeze(-1).gather(-1, first).squeeze(-1))
        successes.append(data["next", "terminated"].squeeze(-1).gather(-1, first).squeeze(-1))
    return torch.cat(rewards), torch.cat(successes)


# --------------------------------------------------------------------------- collectors


def test_two_workers_give_rows_like_one_worker_and_the_same_distribution():
    independent = [*SMALL, "env.episodes_per_goal=1"]  # see episode_outcomes
    one = compose_config("config", [*independent, "seed=1"])
    two = compose_config("config", [*independent, "seed=2", "collector.workers=2"])
    validate_config(two)
    a, b = collect(one, 6), collect(two, 6)
    again = collect(two, 2)  # the workers seed their own torch RNG: one seed, one dataset
    for x, y in zip(b, again):
        assert torch.equal(x["action"], y["action"]) and torch.equal(x["desired_goal"], y["desired_goal"])
    T = one.env.max_steps
    for data in b:
        assert data.shape == (64, T)
        rows = data["collector", "traj_ids"][:, 0]
        assert rows.unique().numel() == 64  # one fresh episode per row, ids unique across workers
        assert data["action_mask"].gather(-1, data["action"][..., None]).all()  # masked in the workers too
        lattice.validate_configurations(data["next", "positions"].reshape(-1, 3, 3), 3)  # valid states only
    # Same policy, same environment distribution: episode rewards and success counts must not
    # tell one worker from two (two-sample KS test; Fisher's exact test on success).
    ra, sa = episode_outcomes(a)
    rb, sb = episode_outcomes(b)
    assert stats.ks_2samp(ra.numpy(), rb.numpy()).pvalue > 1e-3
    table = [[int(sa.sum()), int((~sa).sum())], [int(sb.sum()), int((~sb).sum())]]
    assert stats.fisher_exact(table).pvalue > 1e-3


def test_worker_policies_follow_the_weights_of_the_main_process_and_shutdown_keeps_the_thread_count():
    cfg = compose_config("config", [*SMALL, "collector.workers=2"])
    env = make_env(cfg, 64, seed=0)
    policy, _, _ = make_models(cfg, env.action_spec)
    torch.set_num_threads(1)
    collector = make_collector(cfg, env, policy, epochs=2)
    noop = lattice.noop_action(3)
    batches = iter(collector)
    first = as_rows(next(batches))
    assert (first["action"] != noop).any()
    last = [m for m in actor_network(policy).net if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():  # a policy that only ever picks the no-op
        last.weight.zero_()
        last.bias.zero_()
        last.bias[noop] = 100.0
    collector.update_policy_weights_()
    second = as_rows(next(batches))
    shutdown_collector(collector)
    assert (second["action"] == noop).all()
    assert torch.get_num_threads() == 1  # shutting the workers down leaves this process's threads as they were


def test_worker_seeds_differ_by_seed_worker_and_epoch():
    seeds = {worker_seed(s, w, e) for s in range(3) for w in range(3) for e in range(3)}
    assert len(seeds) == 27
    assert worker_seed(0, 1, 0) == worker_seed(0, 1, 0)


def test_workers_must_divide_the_episodes():
    with pytest.raises(ConfigError, match="collector.workers=3: must divide collector.episodes_per_epoch=64"):
        validate_config(compose_config("config", [*SMALL, "collector.workers=3"]))


def test_training_with_two_workers_runs_and_resumes(tmp_path):
    tiny = [*SMALL, "collector.episodes_per_epoch=8", "collector.workers=2", "gradient_steps_per_epoch=4",
            "buffer.batch_size=32", "buffer.slice_len=8", "checkpoint.every=1", "eval.goals=8", "epochs=2"]
    cfg = compose_config("config", tiny)
    results = train(cfg, tmp_path)
    assert results["epochs"] == 2 and results["frames"] == 2 * 8 * cfg.env.max_steps
    state = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=False)
    cfg.epochs = 3
    resumed = train(cfg, tmp_path, state)
    assert resumed["epochs"] == 3 and resumed["frames"] == 3 * 8 * cfg.env.max_steps


# --------------------------------------------------------------------------- launchers


def test_launcher_threads_split_the_cores():
    joblib = OmegaConf.create({"_target_": "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher", "n_jobs": 2})
    assert launcher_threads(joblib, cpu_count=2) == 1
    assert launcher_threads(joblib, cpu_count=16) == 8
    assert launcher_threads(OmegaConf.merge(joblib, {"n_jobs": -1}), cpu_count=4) == 1  # one job a core
    assert launcher_threads(OmegaConf.merge(joblib, {"n_jobs": -2}), cpu_count=4) == 1  # 3 jobs on 4 cores
    local = OmegaConf.create({"_target_": "hydra_plugins.hydra_submitit_launcher.submitit_launcher.LocalLauncher", "cpus_per_task": None})
    assert launcher_threads(local) == 1
    assert launcher_threads(OmegaConf.merge(local, {"cpus_per_task": 4})) == 4
    basic = OmegaConf.create({"_target_": "hydra._internal.core_plugins.basic_launcher.BasicLauncher"})
    assert launcher_threads(basic) is None and launcher_threads(None) is None


def test_a_missing_launcher_plugin_is_one_line_naming_the_extra(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if "launcher" in name else real(name, *a))
    for name, package in (("joblib", "hydra-joblib-launcher"), ("local2", "hydra-joblib-launcher"),
                          ("submitit_slurm", "hydra-submitit-launcher"), ("slurm", "hydra-submitit-launcher")):
        with pytest.raises(ValueError, match=rf"^hydra/launcher={name} needs the {package} plugin: pip install -e '\.\[sweep\]'$"):
            check_launcher(["-m", f"hydra/launcher={name}", "seed=0,1"])
    check_launcher(["-m", "hydra/launcher=basic", "seed=0,1"])  # Hydra's own: nothing to install


def test_train_script_names_the_extra_when_the_plugin_is_absent(tmp_path):
    # A Python whose hydra_plugins namespace lacks the launchers: hide them with a stub package.
    stub = tmp_path / "stub" / "hydra_plugins"
    stub.mkdir(parents=True)
    (stub / "__init__.py").write_text("")
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "stub"), "PYTHONWARNINGS": "ignore"}
    proc = subprocess.run([sys.executable, str(ROOT / "train.py"), "-m", "hydra/launcher=joblib", "seed=0,1"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == ["error: hydra/launcher=joblib needs the hydra-joblib-launcher plugin: pip install -e '.[sweep]'"]
    assert not (tmp_path / "multirun").exists()


def test_submitit_local_sweep_makes_two_runs_and_one_table(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher", reason="needs the [sweep] extra")
    sweep = tmp_path / "sweep"
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), "-m", "hydra/launcher=submitit_local", "seed=0,1", "modules=3",
         "epochs=2", "collector.episodes_per_epoch=8", "gradient_steps_per_epoch=2", "buffer.batch_size=32",
         "buffer.slice_len=8", "eval.goals=4", "logger.progress=false", f"hydra.sweep.dir={sweep}"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300, env=env,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    runs = find_runs(sweep)
    assert [run.run_dir.name for run in runs] == ["0", "1"]
    assert [run.overrides["seed"] for run in runs] == ["0", "1"]
    for run in runs:  # each job ran with one torch thread (submitit: cpus_per_task, unset -> 1)
        assert "1 torch threads" in (run.run_dir / "train.log").read_text()
    table = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / "results_table.py"), "--sweep", str(sweep),
         "--eval", "rounds=2", "goals=10", "threads=1"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300, env=env,
    )
    assert table.returncode == 0, table.stderr[-2000:]
    assert "2 runs in" in table.stdout and "(2 evaluated now)" in table.stdout
    assert "| (all runs) | 2 (0, 1) |" in table.stdout
    assert (sweep / "sweep.png").stat().st_size > 0
    assert all((run.run_dir / "evaluation" / "evaluation.json").is_file() for run in runs)


# --------------------------------------------------------------------------- sweep tables


def fake_run(root: Path, name: str, overrides: list[str], sampled: float, greedy: float, minutes: float = 1.0) -> None:
    run = root / name
    (run / ".hydra").mkdir(parents=True)
    (run / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    (run / "policy.pt").write_bytes(b"x")
    (run / "results.json").write_text(json.dumps({"train_wall_time_s": 60 * minutes}))
    summary = {mode: {"success_rate": {"mean": rate}, "optimality": {"mean_ratio": 1.25}}
               for mode, rate in (("sampled", sampled), ("greedy", greedy))}
    (run / "evaluation").mkdir()
    (run / "evaluation" / "evaluation.json").write_text(json.dumps({"summary": summary}))


def test_sweep_rows_group_by_what_differs_and_average_over_seeds(tmp_path):
    fake_run(tmp_path, "0", ["seed=0", "her.ratio=0.5", "modules=3"], 0.8, 0.7)
    fake_run(tmp_path, "1", ["seed=1", "her.ratio=0.5", "modules=3"], 0.6, 0.5)
    fake_run(tmp_path, "2", ["seed=0", "her.ratio=0.8", "modules=3"], 0.9, 0.9, minutes=3.0)
    fake_run(tmp_path, "3", ["seed=1", "her.ratio=0.8", "modules=3"], 0.9, 0.7, minutes=5.0)
    (tmp_path / "4" / ".hydra").mkdir(parents=True)  # an unfinished run (no policy.pt): not listed
    (tmp_path / "4" / ".hydra" / "overrides.yaml").write_text("- seed=2\n")
    runs = find_runs(tmp_path)
    assert [r.run_dir.name for r in runs] == ["0", "1", "2", "3"]
    keys, rows = group_runs(runs)
    assert keys == ["her.ratio"]  # modules is the same everywhere, seed never groups
    assert [row.setting for row in rows] == [{"her.ratio": "0.5"}, {"her.ratio": "0.8"}]
    assert rows[0].success["sampled"] == pytest.approx((0.7, 0.1414213), rel=1e-5)
    assert rows[1].success["greedy"] == pytest.approx((0.8, 0.1414213), rel=1e-5)
    assert rows[1].train_minutes == pytest.approx(4.0) and rows[0].moves_over_optimal["greedy"] == pytest.approx(1.25)
    text = format_sweep(keys, rows)
    assert "| 0.5 | 2 (0, 1) | 70.00 ± 14.14% | 60.00 ± 14.14% | 1.250 | 1.250 | 1.0 |" in text


def test_sweep_of_an_empty_directory_is_one_clear_error(tmp_path):
    with pytest.raises(ValueError, match="no finished runs in"):
        find_runs(tmp_path)
    with pytest.raises(ValueError, match="does not exist"):
        find_runs(tmp_path / "missing")


# --------------------------------------------------------------------------- trackers


def test_flat_config_is_one_parameter_per_key():
    cfg = compose_config("config", ["modules=3"])
    flat = flat_config(cfg)
    assert flat["env.num_modules"] == 3 and flat["network.hidden_sizes"] == "[256, 256, 256]" and flat["seed"] == 0
    assert {k.split(".")[0] for k in flat} == set(cfg.keys())
    assert all(not isinstance(v, (dict, list)) for v in flat.values())
    assert len(flat) == sum(len(v) if hasattr(v, "keys") else 1 for v in cfg.values())


@pytest.mark.parametrize("backend,module,extra", [("wandb", "wandb", "wandb"), ("mlflow", "mlflow", "mlflow")])
def test_tracker_absent_is_one_line_naming_the_extra(tmp_path, monkeypatch, backend, module, extra):
    cfg = compose_config("config", ["modules=3", f"logger.backend={backend}"])
    monkeypatch.setitem(sys.modules, module, None)  # import fails as if not installed
    import torchrl.record.loggers.mlflow as mlflow_logger
    import torchrl.record.loggers.wandb as wandb_logger

    monkeypatch.setattr(wandb_logger, "_has_wandb", False)
    with pytest.raises(ValueError, match=rf"logger.backend={backend} needs its package .*: pip install -e '\.\[{extra}\]'$"):
        make_logger(cfg, tmp_path)
    del mlflow_logger


def test_mlflow_run_logs_the_config_and_metrics_to_local_files(tmp_path):
    pytest.importorskip("mlflow", reason="needs the [mlflow] extra")
    cfg = compose_config("config", ["modules=3", "logger.backend=mlflow"])
    logger = make_logger(cfg, tmp_path)
    logger.log_scalar("success_rate", 0.5, step=1)
    params = list((tmp_path / "mlruns").glob("*/*/params/env.num_modules"))
    assert len(params) == 1 and params[0].read_text().strip() == "3"
    metric = next((tmp_path / "mlruns").glob("*/*/metrics/success_rate")).read_text().split()
    assert metric[1:] == ["0.5", "1"]


def test_wandb_offline_run_keeps_its_files_in_the_run_directory(tmp_path):
    pytest.importorskip("wandb", reason="needs the [wandb] extra")
    cfg = compose_config("config", ["modules=3", "logger.backend=wandb"])
    logger = make_logger(cfg, tmp_path)
    logger.log_scalar("success_rate", 0.5, step=1)
    logger.experiment.finish()
    runs = list((tmp_path / "wandb").glob("offline-run-*"))
    assert len(runs) == 1 and list(runs[0].glob("*.wandb"))
    assert dict(logger.experiment.config)["env.num_modules"] == 3


# --------------------------------------------------------------------------- the GPU


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_training_on_cuda_runs_the_environment_on_the_device(tmp_path):
    cfg = compose_config("config", [*SMALL, "device=cuda", "collector.episodes_per_epoch=8", "gradient_steps_per_epoch=4",
                                    "buffer.batch_size=32", "buffer.slice_len=8", "eval.goals=8", "epochs=2"])
    env = make_env(cfg, 8, seed=0, device="cuda")
    assert env.reset()["action_mask"].device.type == "cuda"
    assert train(cfg, tmp_path)["epochs"] == 2


def test_asynchronous_collection_overlaps_updates_and_trains(tmp_path):
    cfg = compose_config("config", [*SMALL, "collector.episodes_per_epoch=8", "collector.sync=false",
                                    "gradient_steps_per_epoch=4", "buffer.batch_size=32", "buffer.slice_len=8",
                                    "eval.goals=8", "epochs=3", "collector.workers=3"])
    validate_config(cfg)  # workers need not divide the episodes: each steps a whole epoch's
    results = train(cfg, tmp_path)
    assert results["epochs"] == 3 and results["frames"] == 3 * 8 * cfg.env.max_steps
