"""Hydra launchers for sweeps: which plugin each needs, and each job's share of the CPU.

``python train.py -m hydra/launcher=joblib seed=0,1`` runs the jobs in parallel processes on
this machine, ``hydra/launcher=submitit_local`` / ``submitit_slurm`` through submitit (the
second on a SLURM cluster). The plugins are optional (``pip install -e '.[sweep]'``); asked
for without them, :func:`check_launcher` names the extra in one line instead of Hydra's
list of available options.
"""

from __future__ import annotations

import importlib.util
import os
import re
from collections.abc import Sequence

__all__ = ["LAUNCHER_PLUGINS", "check_launcher", "launcher_threads"]

#: Launcher choice (a prefix of ``hydra/launcher=NAME``) -> the plugin's module and its pip package.
LAUNCHER_PLUGINS = {
    "joblib": ("hydra_plugins.hydra_joblib_launcher", "hydra-joblib-launcher"),
    "submitit": ("hydra_plugins.hydra_submitit_launcher", "hydra-submitit-launcher"),
}
# Our own launcher configs in conf/hydra/launcher/ extend the plugins' (local2 -> joblib).
_OUR_LAUNCHERS = {"local2": "joblib", "slurm": "submitit"}

_LAUNCHER = re.compile(r"^hydra/launcher=(?P<name>\S+)$")


def check_launcher(argv: Sequence[str]) -> None:
    """Raise ``ValueError`` (one line) if ``argv`` asks for a launcher whose plugin is not
    installed; Hydra's own basic launcher needs nothing."""
    for arg in argv:
        match = _LAUNCHER.match(arg)
        if not match:
            continue
        name = match["name"]
        family = _OUR_LAUNCHERS.get(name, name.split("_", 1)[0])
        if family not in LAUNCHER_PLUGINS:
            continue  # basic, or a launcher we do not know of: Hydra reports it
        module, package = LAUNCHER_PLUGINS[family]
        if importlib.util.find_spec("hydra_plugins") is None or importlib.util.find_spec(module) is None:
            raise ValueError(
                f"hydra/launcher={name} needs the {package} plugin: pip install -e '.[sweep]'"
            )


def launcher_threads(launcher, cpu_count: int | None = None) -> int | None:
    """torch threads for one job of a sweep run by ``launcher`` (``HydraConfig.get().launcher``)
    when the config leaves ``threads=0``: joblib's ``n_jobs`` processes share the machine's
    cores evenly (``-1``: one job a core), a submitit job uses its ``cpus_per_task`` (1 when
    unset: submitit_local starts every job at once). ``None`` outside those launchers.

    An even split matters here: torch with 2 threads was measured ~10x slower when another
    process keeps the second core busy.
    """
    if launcher is None:
        return None
    target = str(launcher.get("_target_", ""))
    cpus = cpu_count or os.cpu_count() or 1
    if "joblib" in target:
        jobs = int(launcher.get("n_jobs", -1) or -1)
        jobs = cpus + 1 + jobs if jobs < 0 else jobs  # joblib's -1: one job a core, -2: all but one
        return max(1, cpus // max(1, jobs))
    if "submitit" in target:
        return int(launcher.get("cpus_per_task") or 1)
    return None
