"""TorchRL's loggers for a run, resumable: after a resume every epoch appears once in the logs."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from torchrl.record.loggers import Logger, get_logger

__all__ = ["make_logger", "flat_config", "truncate_csv_scalars", "BACKEND_EXTRAS"]


#: The optional extra that provides each logger backend's package.
BACKEND_EXTRAS = {"tensorboard": "tensorboard", "wandb": "wandb", "mlflow": "mlflow"}


def make_logger(cfg: DictConfig, run_dir: Path, done_epochs: int = 0) -> Logger | None:
    """The run's logger (``logger.backend``) writing under ``run_dir``, with the resolved
    config logged as the run's parameters.

    - ``csv`` and ``tensorboard``: ``run_dir/<logger.exp_name>``. A run resumed at
      ``done_epochs`` may have logged later epochs before it was killed (the checkpoint is
      older than the logs); those entries are dropped first, so the resumed run writes each
      of them exactly once.
    - ``wandb``: offline, in ``run_dir/wandb`` (``wandb sync`` uploads it later); the run id
      comes from the run directory, so a resume logs under the same run id (in a second
      offline directory).
    - ``mlflow``: a local file store ``run_dir/mlruns`` (``mlflow ui --backend-store-uri``);
      a resume opens a new MLflow run in the same experiment, tagged with its first epoch.
    """
    backend = cfg.logger.backend
    if backend == "none":
        return None
    if done_epochs:
        truncate_csv_scalars(Path(run_dir) / cfg.logger.exp_name / "scalars", done_epochs)
    run_dir = Path(run_dir).resolve()
    kwargs: dict = {}
    name = str(run_dir)
    if backend == "wandb":
        run_id = hashlib.sha1(name.encode()).hexdigest()[:16]
        kwargs["wandb_kwargs"] = {"offline": True, "mode": "offline", "project": cfg.logger.exp_name, "id": run_id}
    elif backend == "mlflow":
        name = str(run_dir / "mlruns")
        # MLflow 3 keeps its file store in maintenance mode behind this switch; a local
        # directory needs no database or server, which is what a run directory wants.
        os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
        kwargs["mlflow_kwargs"] = {"tags": {"run_dir": str(run_dir), "first_epoch": str(done_epochs + 1)}}
    try:
        logger = get_logger(backend, logger_name=name, experiment_name=cfg.logger.exp_name, **kwargs)
    except ImportError as err:
        raise ValueError(
            f"logger.backend={backend} needs its package ({err}): pip install -e '.[{BACKEND_EXTRAS[backend]}]'"
        ) from err
    if backend == "tensorboard" and done_epochs:
        from torch.utils.tensorboard import SummaryWriter

        # TensorBoard's own mechanism: events at steps >= purge_step are discarded on load.
        logger.experiment.close()
        logger.experiment = SummaryWriter(log_dir=os.path.join(logger.log_dir, logger.exp_name), purge_step=done_epochs + 1)
    if backend in ("wandb", "mlflow") or not done_epochs:  # CSV / TensorBoard: once per run
        logger.log_hparams(flat_config(cfg))
    return logger


def flat_config(cfg: DictConfig) -> dict[str, object]:
    """The resolved config as ``{"env.num_modules": 4, ...}``: one parameter per key, as
    experiment trackers list them (lists as their string)."""
    out: dict[str, object] = {}

    def walk(node, prefix: str) -> None:
        for key, value in node.items():
            if isinstance(value, dict):
                walk(value, f"{prefix}{key}.")
            else:
                out[f"{prefix}{key}"] = value if isinstance(value, (int, float, str, bool)) or value is None else str(value)

    walk(OmegaConf.to_container(cfg, resolve=True), "")
    return out


def truncate_csv_scalars(scalars_dir: Path, last_step: int) -> None:
    """Keep only the rows ``step,value`` with ``step <= last_step`` in every CSV of a
    TorchRL ``CSVLogger`` (each file rewritten atomically)."""
    scalars_dir = Path(scalars_dir)
    if not scalars_dir.is_dir():
        return
    for path in sorted(scalars_dir.glob("*.csv")):
        lines = path.read_text().splitlines()
        kept = [line for line in lines if line and int(float(line.split(",", 1)[0])) <= last_step]
        if len(kept) == len(lines):
            continue
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text("".join(f"{line}\n" for line in kept))
        os.replace(tmp, path)
