"""TorchRL's loggers for a run, resumable: after a resume every epoch appears once in the logs."""

from __future__ import annotations

import os
from pathlib import Path

from omegaconf import DictConfig
from torchrl.record.loggers import Logger, get_logger

__all__ = ["make_logger", "truncate_csv_scalars"]


def make_logger(cfg: DictConfig, run_dir: Path, done_epochs: int = 0) -> Logger | None:
    """The run's logger (``logger.backend``) writing under ``run_dir/<logger.exp_name>``.

    A run resumed at ``done_epochs`` may have logged later epochs before it was killed (the
    checkpoint is older than the logs); those entries are dropped first, so the resumed run
    writes each of them exactly once.
    """
    backend = cfg.logger.backend
    if backend == "none":
        return None
    if done_epochs:
        truncate_csv_scalars(Path(run_dir) / cfg.logger.exp_name / "scalars", done_epochs)
    try:
        logger = get_logger(backend, logger_name=str(run_dir), experiment_name=cfg.logger.exp_name)
    except ImportError as err:
        raise ValueError(
            f"logger.backend={backend} needs its package ({err}); install it with: pip install -e '.[tensorboard]'"
        ) from err
    if backend == "tensorboard" and done_epochs:
        from torch.utils.tensorboard import SummaryWriter

        # TensorBoard's own mechanism: events at steps >= purge_step are discarded on load.
        logger.experiment.close()
        logger.experiment = SummaryWriter(log_dir=os.path.join(logger.log_dir, logger.exp_name), purge_step=done_epochs + 1)
    return logger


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
