"""What ``train.py`` and ``evaluate.py`` share on the command line: the ``modules=N``
spelling, composing configs without a script, the runtime settings, and one-line errors."""

from __future__ import annotations

import re
import shutil
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from msrs_torchrl.allocator import keep_freed_memory
from msrs_torchrl.config.schema import register_configs

__all__ = [
    "CONF_DIR",
    "module_overrides",
    "compose_config",
    "apply_runtime",
    "exit_on_error",
    "remove_if_only_hydra",
]

#: The repository's ``conf/`` (next to the package in a checkout or an editable install).
CONF_DIR = Path(__file__).resolve().parents[2] / "conf"

_MODULES = re.compile(r"^(?P<prefix>\+{0,2}|~)(?P<key>modules|env\.num_modules)=(?P<values>\d+(?:,\d+)*)$")


def module_overrides(overrides: Sequence[str], key: str | None = None) -> list[str]:
    """Let users write ``modules=6`` (and ``-m modules=4,6``) in every script.

    ``key=None`` (``train.py``): ``modules`` is the preset group ``conf/modules``, but Hydra
    reads ``6`` as an int and refuses ints as group choices ("Config group override must be
    a string or a list"), so the choices are quoted: ``modules=6`` -> ``modules='6'``.
    ``key="num_modules"`` (``evaluate.py``, which has no presets): ``modules=N`` and
    ``env.num_modules=N`` set that key. Other overrides pass unchanged.
    """
    out = []
    for arg in overrides:
        match = _MODULES.match(arg)
        if match and key is not None:
            arg = f"{key}={match['values']}"
        elif match and match["key"] == "modules":
            arg = f"{match['prefix']}modules=" + ",".join(f"'{v}'" for v in match["values"].split(","))
        out.append(arg)
    return out


def compose_config(config_name: str = "config", overrides: Sequence[str] = (), conf_dir: Path | str | None = None) -> DictConfig:
    """The config a script would run with, from Python (tests, notebooks, benchmarks):
    ``compose_config("config", ["modules=6", "epochs=10"])``. ``modules=N`` is spelled as
    on the command line; the result has no ``hydra`` node."""
    from hydra import compose, initialize_config_dir

    register_configs()
    register_resolvers()
    key = "num_modules" if config_name == "evaluate" else None
    with initialize_config_dir(config_dir=str(Path(conf_dir or CONF_DIR).resolve()), version_base="1.3"):
        return compose(config_name=config_name, overrides=module_overrides(list(overrides), key))


def apply_runtime(device: str, threads: int) -> None:
    """Set torch's threads (0 keeps torch's default), keep freed memory in the process
    (:func:`msrs_torchrl.allocator.keep_freed_memory`) and check the device exists."""
    keep_freed_memory()
    if threads:
        torch.set_num_threads(threads)
    if str(device).startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device={device} was asked for but CUDA is not available")
    if str(device).startswith("mps") and not torch.backends.mps.is_available():
        raise ValueError(f"device={device} was asked for but MPS is not available")


def exit_on_error(task: Callable[[], object], run_dir: Path | None = None, output_subdir: str | None = None):
    """Run ``task``; bad input (``ValueError``, ``OSError``: our config, checkpoint and file
    errors) prints one ``error: ...`` line and exits with status 2. A Hydra run directory that
    then holds nothing but Hydra's own files is removed, so failed runs leave no empty runs;
    so is the record a failed resume added to a run's ``.hydra`` (``output_subdir``)."""
    try:
        return task()
    except (ValueError, OSError) as err:
        if run_dir is not None:
            _clean_failed_run(Path(run_dir), output_subdir)
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


def _clean_failed_run(run_dir: Path, output_subdir: str | None) -> None:
    if output_subdir and Path(output_subdir).name.startswith("resumed-"):
        shutil.rmtree(run_dir / output_subdir, ignore_errors=True)
        if (run_dir / ".hydra").is_dir() and not any((run_dir / ".hydra").iterdir()):
            (run_dir / ".hydra").rmdir()
        for log in run_dir.glob("*.log"):  # Hydra's job log, opened for this attempt only
            if log.stat().st_size == 0:
                log.unlink()
    remove_if_only_hydra(run_dir)


def remove_if_only_hydra(run_dir: Path) -> bool:
    """Delete ``run_dir`` if all it holds is Hydra's ``.hydra/`` folder and its job log."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return False
    for item in run_dir.iterdir():
        if item.name == ".hydra" and item.is_dir():
            continue
        if item.suffix == ".log" and item.is_file():
            continue
        return False
    shutil.rmtree(run_dir, ignore_errors=True)
    return True


def _run_dir(resume, fresh: str) -> str:
    """``hydra.run.dir``: a resumed run writes into its own directory, a new one into ``fresh``."""
    return str(resume) if resume not in (None, "", "None", "null") else fresh


def _output_subdir(resume, stamp: str) -> str:
    """``hydra.output_subdir``: a resume keeps the run's original ``.hydra`` record."""
    return ".hydra" if resume in (None, "", "None", "null") else f".hydra/resumed-{stamp}"


def register_resolvers() -> None:
    """The resolvers ``conf/config.yaml``'s ``hydra:`` node uses."""
    if not OmegaConf.has_resolver("msrs_run_dir"):
        OmegaConf.register_new_resolver("msrs_run_dir", _run_dir)
        OmegaConf.register_new_resolver("msrs_output_subdir", _output_subdir)
