"""Smoke test of every script in ``benchmarks/`` and ``experiments/`` (``benchmarks/timing.py`` is a
helper module, not a script): each one runs in a subprocess at a tiny size and must exit 0 and,
where it prints one, print its table header. The page that lists the scripts is ``docs/scripts.md``.

All the subprocesses start together in a module-scoped fixture, two at a time
(``ThreadPoolExecutor(2)``), so the file costs about as long as its two slowest halves; each one
has its own timeout. Outputs go to pytest's ``tmp_path_factory``, never into the repository;
``OMP_NUM_THREADS=1`` and ``--threads 1`` wherever a script takes it.

Not run at a tiny size, ``--help`` only:

- ``experiments/peers.py`` when stable-baselines3 / sb3-contrib are absent (the ``[peers]`` extra);
- ``experiments/classical_peer.py`` when the prepared peer checkout (``docs/classical-peer.md``) is
  absent: ``MSRS_SUNG_PEER``, default ``/work/peers/sung``.

``parallel.py`` runs ``--only collection``: its ``overlap`` and ``sweep`` parts train full presets
(tens of seconds or more each), too slow for a smoke test.
``results_table.py`` and ``epoch_times.py`` read a run directory that the fixture makes with a tiny
``train.py modules=3 epochs=2`` run and a tiny ``evaluate.py`` on its policy.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

# Each script runs in a process of its own (about 2.5 minutes for the file): skipped by -m "not slow".
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p for d in ("benchmarks", "experiments") for p in (ROOT / d).glob("*.py") if p.name != "timing.py")
PEER = Path(os.environ.get("MSRS_SUNG_PEER", "/work/peers/sung"))
HAVE_SB3 = all(importlib.util.find_spec(m) is not None for m in ("stable_baselines3", "sb3_contrib"))
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore", "MPLBACKEND": "Agg"}
TINY_TRAIN = ["modules=3", "epochs=2", "collector.episodes_per_epoch=8", "gradient_steps_per_epoch=4",
              "buffer.batch_size=32", "buffer.slice_len=8", "eval.goals=0", "logger.progress=false", "threads=1"]


def cases(tmp: Path) -> dict[str, tuple[list[str], str | None, int]]:
    """Script name -> (arguments, a header substring expected on stdout or None, timeout in s)."""
    run, ev = tmp / "run", tmp / "eval"
    out = {
        "allocator.py": (["--cases", "4", "--repeats", "1"], "glibc default", 120),
        "astar_scaling.py": (["--modules", "4", "--goals", "1", "--time-limit", "10", "--out", str(tmp / "astar.json")],
                             "### n = 4", 60),
        "env_throughput.py": (["--modules", "3", "--batch", "1", "--steps", "5", "--repeats", "1", "--threads", "1"],
                              "modules  batch", 60),
        "epoch_times.py": ([str(run)], None, 60),
        "her_cost.py": (["--modules", "3", "--batch", "32", "--envs", "2", "--collector-batches", "1", "--repeats", "1",
                         "--threads", "1"], "median of 1", 60),
        "large_n.py": (["--modules", "4", "--batch", "2", "--steps", "2", "--train-batch", "2", "--search-goals", "1",
                        "--beam", "2", "--max-depth", "6", "--out", str(tmp / "large_n.json")],
                       "env steps/s", 60),
        "network_speed.py": (["--modules", "3", "--widths", "8", "--layers", "1", "--repeats", "1"], "gradient step (ms)", 90),
        "parallel.py": (["--only", "collection", "--modules", "3", "--batches", "1"], "| workers |", 90),
        "planner_speed.py": (["--modules", "3", "--goals", "2", "--threads", "1"], "mean len", 60),
        "sample_vs_fill.py": (["--modules", "3", "--threads", "1", "--points", "1"], "stored", 90),
        "train_speed.py": (["--modules", "3", "--epochs", "2", "--threads", "1"], "env steps/s", 120),
        "update_speed.py": (["--modules", "4", "--repeats", "1", "--threads", "1"], "previous", 90),
        "classical_peer.py": (["--peer", str(PEER), "--modules", "4", "--pairs", "1", "--threads", "1",
                               "--out", str(tmp / "classical_peer.json")], None, 120),
        "lower_bound.py": (["--modules", "3", "--pairs", "2"], "| modules | protocol |", 60),
        "optimality_labels.py": (["--modules", "4", "--rounds", "1", "--goals", "2", "--time-limit", "10",
                                  "--out", str(tmp / "optimality.json")], None, 60),
        "peers.py": (["--modules", "3", "--budget-min", "0.05", "--points", "1", "--goals", "2", "--out", str(tmp)],
                     None, 120),
        "results_table.py": ([f"{run}:{ev}"], "| modules |", 60),
        "scaling.py": (["--modules", "4", "--goals", "1", "--time-limit", "5", "--out", str(tmp)], None, 60),
        "search_beam.py": (["--checkpoint", "pretrained/mlp4_paper.pt", "--pairs", "2", "--widths", "1", "2",
                            "--max-depth", "6", "--threads", "1", "--out", str(tmp / "search_beam.png")],
                           "ms/plan", 60),
    }
    if not PEER.is_dir():
        out["classical_peer.py"] = (["--help"], "usage", 30)
    if not HAVE_SB3:
        out["peers.py"] = (["--help"], "usage", 30)
    for script in SCRIPTS:  # a script added since this table was written: --help until it gets a row
        out.setdefault(script.name, (["--help"], "usage", 30))
    return out


def _run(cmd: list[str], timeout: int) -> tuple[int, str, float]:
    began = time.perf_counter()
    try:
        done = subprocess.run(cmd, cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=timeout)
        return done.returncode, done.stdout + done.stderr, time.perf_counter() - began
    except subprocess.TimeoutExpired as err:
        return -1, f"timed out after {timeout} s\n{err.stdout or ''}{err.stderr or ''}", time.perf_counter() - began


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("scripts")
    table = cases(tmp)
    needs_run = {"epoch_times.py", "results_table.py"}
    with ThreadPoolExecutor(2) as pool:
        # The run directory first, the scripts that read it after it; the others meanwhile.
        def prepare():
            rc, text, _ = _run([sys.executable, "train.py", *TINY_TRAIN, f"hydra.run.dir={tmp / 'run'}"], 180)
            if rc == 0:
                rc, text, _ = _run([sys.executable, "evaluate.py", f"checkpoint={tmp / 'run' / 'policy.pt'}",
                                    f"out_dir={tmp / 'eval'}", "progress=false", "threads=1", "rounds=1", "goals=2",
                                    "latency_goals=1", "figures=false"], 120)
            return rc, text

        prepared = pool.submit(prepare)
        futures = {}
        for script in SCRIPTS:
            if script.name not in needs_run:
                args, _, timeout = table[script.name]
                futures[script.name] = pool.submit(_run, [sys.executable, str(script), *args], timeout)
        rc, text = prepared.result()
        for script in SCRIPTS:
            if script.name in needs_run:
                args, _, timeout = table[script.name]
                if rc != 0:
                    args = ["--help"]
                futures[script.name] = pool.submit(_run, [sys.executable, str(script), *args], timeout)
        done = {name: f.result() for name, f in futures.items()}
    return table, done, (rc, text)


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_script_runs_at_a_tiny_size(script, results):
    table, done, (prep_rc, prep_text) = results
    args, header, _ = table[script.name]
    if script.name in ("epoch_times.py", "results_table.py"):
        assert prep_rc == 0, f"the tiny train.py / evaluate.py run failed:\n{prep_text[-3000:]}"
    rc, text, seconds = done[script.name]
    print(f"{script.name} {' '.join(args)}: {seconds:.1f} s")
    assert rc == 0, f"{script.name} {' '.join(args)} exited {rc}:\n{text[-3000:]}"
    if header is not None:
        assert header in text, f"{script.name} printed no {header!r}:\n{text[-3000:]}"
    if args == ["--help"]:
        reason = "no peer checkout at MSRS_SUNG_PEER" if script.name == "classical_peer.py" else "stable-baselines3 absent"
        pytest.skip(f"--help only ({reason}); --help exited 0")
