"""Goal-conditioned discrete SAC + HER + action masking on the pivoting-cube lattice.

    python train.py                      # 4 modules, the paper's settings
    python train.py modules=6            # 6 modules
    python train.py -m seed=0,1,2 modules=4,6
    python train.py -m hydra/launcher=joblib seed=0,1     # jobs in parallel (pip install -e '.[sweep]')
    python train.py resume=outputs/2026-12-12/10-00-00   # continue a stopped run, in its directory

The run itself is :func:`msrs_torchrl.training.train`; this script is Hydra, the choice
between a new run and a resumed one, and one-line errors (``error: ...``, exit status 2).
Ctrl-C or SIGTERM stops a run after the epoch under way, checkpointed, with one line
(``stopped at epoch k; resume with: ...``) and exit status 130 or 143 (docs/stops.md).
"""

from __future__ import annotations

import logging
import shutil
import sys
import time
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from msrs_torchrl.checkpoint import find_resume_checkpoint
from msrs_torchrl.config import (
    TrainConfig,
    apply_runtime,
    check_launcher,
    exit_on_error,
    launcher_threads,
    module_overrides,
    register_configs,
    register_resolvers,
    validate_config,
)
from msrs_torchrl.training import train
from msrs_torchrl.training.loop import TrainingStopped

register_configs()
register_resolvers()

# Settings a resumed run may change; everything else comes from the checkpoint's config.
RESUME_OVERRIDABLE = ("epochs", "time_limit_min", "threads", "device", "logger.progress", "resume")


def resolve_resume(cfg: DictConfig, overrides: list[str]) -> tuple[DictConfig, dict | None, str | None]:
    """The config to run: ``cfg``, or with ``resume=DIR`` the checkpoint's own config with
    only the overridable settings of the command line applied, the checkpoint, and a note
    when it is ``previous.pt`` (``last.pt`` unusable). ``epochs`` below the epochs the run
    has done is an error."""
    if cfg.resume is None:
        return cfg, None, None
    refused = [o for o in overrides if o.split("=", 1)[0].lstrip("+~") not in RESUME_OVERRIDABLE]
    if refused:
        raise ValueError(
            f"resume continues a run with the config stored in its checkpoint; only "
            f"{', '.join(RESUME_OVERRIDABLE)} may be given with it, got: {' '.join(refused)}"
        )
    state, path, note = find_resume_checkpoint(Path(str(cfg.resume)).expanduser())
    state["_path"] = str(path)
    # Keys the checkpoint's config predates take this version's defaults (cfg, composed from conf/).
    resumed = OmegaConf.merge(OmegaConf.structured(TrainConfig), cfg, state["config"])
    for override in overrides:
        key = override.split("=", 1)[0].lstrip("+~")
        OmegaConf.update(resumed, key, OmegaConf.select(cfg, key))
    validate_config(resumed)
    done = int(state["counters"]["epoch"])
    if resumed.epochs < done:
        raise ValueError(f"epochs={resumed.epochs} is below the {done} epochs {cfg.resume} has done: "
                         f"give epochs={done} or more")
    used = float(state["counters"].get("wall_time", 0.0)) / 60
    if resumed.time_limit_min and used >= resumed.time_limit_min and done < resumed.epochs:
        # The limit counts the run's whole training time, so resuming under the same limit
        # would train one epoch and stop again.
        raise ValueError(f"{cfg.resume} has used {used:.1f} min of its time_limit_min={resumed.time_limit_min:g} "
                         f"(the limit counts the whole run): give time_limit_min=M with M > {used:.1f}, "
                         f"or time_limit_min=0 for none")
    return resumed, state, note


def is_finished(run_dir: Path, cfg: DictConfig, state: dict | None) -> bool:
    """A resumed run with all its epochs done and its results written: nothing to run."""
    return state is not None and state["counters"]["epoch"] >= cfg.epochs and (run_dir / "results.json").exists()


def drop_resume_record(run_dir: Path, output_subdir: str | None) -> None:
    """Remove the ``.hydra/resumed-*`` record Hydra wrote for a resume that ran nothing."""
    if output_subdir and Path(output_subdir).name.startswith("resumed-"):
        shutil.rmtree(run_dir / output_subdir, ignore_errors=True)


def written_since(path: Path, began: float) -> bool:
    """``path`` (a file, or a folder with a file in it) was written at or after ``began``."""
    files = [path] if path.is_file() else [p for p in path.rglob("*") if p.is_file()] if path.is_dir() else []
    return any(p.stat().st_mtime >= began for p in files)


def run(cfg: DictConfig, run_dir: Path) -> dict:
    began = time.time() - 1  # file times may be rounded down to the second
    validate_config(cfg)
    overrides = [o for o in HydraConfig.get().overrides.task if not o.startswith("hydra.")]
    cfg, state, note = resolve_resume(cfg, overrides)
    if is_finished(run_dir, cfg, state):
        drop_resume_record(run_dir, HydraConfig.get().output_subdir)
        done = state["counters"]["epoch"]
        print(f"nothing to do: {run_dir} is finished ({done} of {cfg.epochs} epochs); "
              f"add epochs=N with N > {done} to train it further")
        return {"epochs": done, "finished": True}
    if note is not None:
        logging.getLogger("train").warning(note)
    if cfg.threads == 0 and (split := launcher_threads(HydraConfig.get().launcher)) is not None:
        cfg.threads = split  # parallel sweep jobs share the cores instead of each taking all
    apply_runtime(cfg.device, cfg.threads)
    print(f"run directory: {run_dir}" + (" (resumed)" if state is not None else ""), flush=True)
    results = train(cfg, run_dir, state)
    names = ["checkpoints/last.pt", "checkpoints/previous.pt", "policy.pt", "results.json", f"{cfg.logger.exp_name}/"]
    print("wrote: " + ", ".join(str(run_dir / name) for name in names if written_since(run_dir / name, began)))
    return results


@hydra.main(config_path="conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        return exit_on_error(lambda: run(cfg, run_dir), run_dir=run_dir, output_subdir=HydraConfig.get().output_subdir)
    except TrainingStopped as stop:  # SIGINT / SIGTERM: checkpointed (see msrs_torchrl.training.loop)
        print(stop.message(), file=sys.stderr, flush=True)
        sys.exit(stop.exit_code)
    except KeyboardInterrupt:  # Ctrl-C before training began (while the run was being built)
        print("stopped (SIGINT) before training began: nothing to resume", file=sys.stderr, flush=True)
        sys.exit(130)


if __name__ == "__main__":
    from msrs_torchrl.config.cli import check_overrides

    typed = sys.argv[1:]
    sys.argv = module_overrides(sys.argv)
    exit_on_error(lambda: check_launcher(sys.argv[1:]))
    exit_on_error(lambda: check_overrides("config", typed))  # bad input: one line, before Hydra starts
    main()
