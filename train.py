"""Goal-conditioned discrete SAC + HER + action masking on the pivoting-cube lattice.

    python train.py                      # 4 modules, the paper's settings
    python train.py modules=6            # 6 modules
    python train.py -m seed=0,1,2 modules=4,6
    python train.py -m hydra/launcher=joblib seed=0,1     # jobs in parallel (pip install -e '.[sweep]')
    python train.py resume=outputs/2026-12-12/10-00-00   # continue a killed run, in its directory

The run itself is :func:`msrs_torchrl.training.train`; this script is Hydra, the choice
between a new run and a resumed one, and one-line errors (``error: ...``, exit status 2).
"""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from msrs_torchrl.checkpoint import load_checkpoint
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

register_configs()
register_resolvers()

# Settings a resumed run may change; everything else comes from the checkpoint's config.
RESUME_OVERRIDABLE = ("epochs", "time_limit_min", "threads", "device", "logger.progress", "resume")


def resolve_resume(cfg: DictConfig, overrides: list[str]) -> tuple[DictConfig, dict | None]:
    """The config to run: ``cfg``, or with ``resume=DIR`` the checkpoint's own config with
    only the overridable settings of the command line applied, and the checkpoint."""
    if cfg.resume is None:
        return cfg, None
    refused = [o for o in overrides if o.split("=", 1)[0].lstrip("+~") not in RESUME_OVERRIDABLE]
    if refused:
        raise ValueError(
            f"resume continues a run with the config stored in its checkpoint; only "
            f"{', '.join(RESUME_OVERRIDABLE)} may be given with it, got: {' '.join(refused)}"
        )
    state = load_checkpoint(Path(str(cfg.resume)).expanduser() / "checkpoints" / "last.pt", training=True)
    resumed = OmegaConf.merge(OmegaConf.structured(TrainConfig), state["config"])
    for override in overrides:
        key = override.split("=", 1)[0].lstrip("+~")
        OmegaConf.update(resumed, key, OmegaConf.select(cfg, key))
    validate_config(resumed)
    return resumed, state


def run(cfg: DictConfig, run_dir: Path) -> dict:
    validate_config(cfg)
    overrides = [o for o in HydraConfig.get().overrides.task if not o.startswith("hydra.")]
    cfg, state = resolve_resume(cfg, overrides)
    if cfg.threads == 0 and (split := launcher_threads(HydraConfig.get().launcher)) is not None:
        cfg.threads = split  # parallel sweep jobs share the cores instead of each taking all
    apply_runtime(cfg.device, cfg.threads)
    print(f"run directory: {run_dir}" + (" (resumed)" if state is not None else ""), flush=True)
    results = train(cfg, run_dir, state)
    written = ["checkpoints/last.pt", "policy.pt", "results.json", f"{cfg.logger.exp_name}/"]
    print("wrote: " + ", ".join(str(run_dir / name) for name in written if (run_dir / name).exists()))
    return results


@hydra.main(config_path="conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    return exit_on_error(lambda: run(cfg, run_dir), run_dir=run_dir, output_subdir=HydraConfig.get().output_subdir)


if __name__ == "__main__":
    sys.argv = module_overrides(sys.argv)
    exit_on_error(lambda: check_launcher(sys.argv[1:]))
    main()
