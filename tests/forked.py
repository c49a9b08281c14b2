"""Run scripts in forked copies of the test process, a few at a time.

A fresh ``python script.py`` pays about 5 s of imports (torch, torchrl, tensordict, Hydra,
matplotlib) before it does anything; twenty tiny script runs spent most of their time there.
A child forked from the test process, which has imported all of that already, starts at once:
it redirects its stdout and stderr to a file, runs the script with ``runpy`` as ``__main__``
(its own argument parsing and Hydra included) and exits with the script's status. Each child
has one torch thread, its own timeout (then SIGKILL) and starts only from the main thread, so
no lock of another thread is copied held. A script that starts processes of its own
(multiprocessing workers, TorchRL's multi-process collectors) runs as ``Job(fresh=True)``: a new
interpreter, as from a shell; forked from a test process that has run other tests, their
workers have hung or failed to start.
"""

from __future__ import annotations

import importlib
import os
import runpy
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class Job:
    """One script run: ``python script *args`` in ``cwd`` within ``timeout`` seconds; ``after``
    names a job that must exit 0 first (else this one runs with ``fallback`` arguments)."""

    name: str
    script: Path
    args: list[str]
    timeout: float
    cwd: Path
    after: str | None = None
    fallback: list[str] = field(default_factory=lambda: ["--help"])
    fresh: bool = False  # a new interpreter instead of a fork (scripts that start processes of their own)


def _child(job: Job, args: list[str], out_path: str) -> None:  # pragma: no cover - runs in the child
    code = 1
    try:
        fd = os.open(out_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        sys.stdout = open(1, "w", buffering=1, closefd=False)  # noqa: SIM115
        sys.stderr = open(2, "w", buffering=1, closefd=False)  # noqa: SIM115
        sys.stdin = open(os.devnull)  # noqa: SIM115
        os.chdir(job.cwd)
        os.environ.update({"OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg", "PYTHONWARNINGS": "ignore"})
        import torch

        torch.set_num_threads(1)
        sys.argv = [str(job.script), *args]
        sys.path.insert(0, str(job.script.parent))  # as `python script.py` puts the script's folder first
        try:
            runpy.run_path(str(job.script), run_name="__main__")
            code = 0
        except SystemExit as exit_:
            code = exit_.code if isinstance(exit_.code, int) else (0 if exit_.code is None else 1)
        except BaseException:
            traceback.print_exc()
            code = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


#: Imported once here, before the first fork, so that no child imports them again.
PRELOAD = ("torch", "torchrl", "tensordict", "scipy.optimize", "matplotlib.pyplot", "hydra", "omegaconf",
           "torchrl.collectors", "torchrl.objectives", "msrs_torchrl", "msrs_torchrl.training",
           "msrs_torchrl.planning", "msrs_torchrl.evaluation", "msrs_torchrl.figures")


def run_jobs(jobs: list[Job], parallel: int = 2) -> dict[str, tuple[int, str, float, list[str]]]:
    """Run ``jobs`` (in order, dependencies respected), ``parallel`` at a time. Returns, per
    name: exit status (-1: timed out), what it printed, its seconds and the arguments used."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    for module in PRELOAD:
        importlib.import_module(module)
    pending = list(jobs)
    running: dict[int, tuple[Job, list[str], str, float]] = {}
    procs: dict[int, subprocess.Popen] = {}  # the fresh interpreters among them
    done: dict[str, tuple[int, str, float, list[str]]] = {}
    tmp = tempfile.mkdtemp(prefix="forked-scripts-")
    try:
        while pending or running:
            for job in list(pending):
                if len(running) >= parallel:
                    break
                if job.after is not None and job.after not in done:
                    continue
                pending.remove(job)
                args = job.args if job.after is None or done[job.after][0] == 0 else job.fallback
                out_path = os.path.join(tmp, f"{len(done) + len(running)}.out")
                sys.stdout.flush()
                sys.stderr.flush()
                if job.fresh:
                    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg", "PYTHONWARNINGS": "ignore"}
                    with open(out_path, "w") as out:
                        proc = subprocess.Popen([sys.executable, str(job.script), *args], cwd=job.cwd, env=env,
                                                stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
                    pid = proc.pid
                    procs[pid] = proc
                else:
                    pid = os.fork()
                    if pid == 0:  # pragma: no cover - the child
                        _child(job, args, out_path)
                running[pid] = (job, args, out_path, time.perf_counter())
            now = time.perf_counter()
            finished = {}
            for other, (job, _, _, began) in running.items():  # our children only
                if other in procs:
                    code = procs[other].poll()
                else:
                    pid, status = os.waitpid(other, os.WNOHANG)
                    code = os.waitstatus_to_exitcode(status) if pid else None
                if code is not None:
                    finished[other] = code
                elif now - began > job.timeout:
                    os.kill(other, signal.SIGKILL)
                    if other in procs:
                        procs.pop(other).wait()
                    else:
                        os.waitpid(other, 0)
                    finished[other] = None  # timed out
            for other, code in finished.items():
                job, args, out_path, began = running.pop(other)
                text = Path(out_path).read_text(errors="replace") if os.path.exists(out_path) else ""
                if code is None:
                    code, text = -1, f"timed out after {job.timeout} s\n{text}"
                done[job.name] = (code, text, now - began, args)
            if not finished:
                time.sleep(0.02)
    finally:
        for pid in running:
            os.kill(pid, signal.SIGKILL)
        for path in Path(tmp).iterdir():
            path.unlink()
        os.rmdir(tmp)
    return done
