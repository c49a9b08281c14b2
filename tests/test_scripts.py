"""Smoke test of every script in ``benchmarks/`` and ``experiments/`` (``benchmarks/timing.py`` is a
helper module, not a script): each one runs at a tiny size and must exit 0 and, where it prints
one, print its table header. The page that lists the scripts is ``docs/scripts.md``.

The runs start together in a module-scoped fixture, two at a time, each in a child forked from
the test process (``tests/forked.py``: the script as ``__main__``, without paying the imports
again), so the file costs about as long as its two slowest halves; each one has its own
timeout. Outputs go to pytest's ``tmp_path_factory``, never into the repository; one torch
thread, and ``--threads 1`` wherever a script takes it.

Not run at a tiny size, ``--help`` only:

- ``experiments/peers.py`` when stable-baselines3 / sb3-contrib are absent (the ``[peers]`` extra);
- ``experiments/classical_peer.py`` when the prepared peer checkout (``docs/classical-peer.md``) is
  absent: ``MSRS_SUNG_PEER``, default ``/work/peers/sung``;
- ``experiments/pathfinder.py`` when no built Pathfinder binary (``docs/scaling.md``) is at
  ``MSRS_PATHFINDER``, default ``/work/peers/pathfinder/build/Pathfinder``.

``parallel.py`` runs ``--only collection``: its ``overlap`` and ``sweep`` parts train full presets
(tens of seconds or more each), too slow for a smoke test.
``results_table.py`` and ``epoch_times.py`` read a run directory that the fixture makes with a tiny
``train.py modules=3 epochs=2`` run and a tiny ``evaluate.py`` on its policy.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest
from forked import Job, run_jobs

# Every script at a tiny size (about a minute for the file on an idle machine): skipped by -m "not slow".
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p for d in ("benchmarks", "experiments") for p in (ROOT / d).glob("*.py") if p.name != "timing.py")
PEER = Path(os.environ.get("MSRS_SUNG_PEER", "/work/peers/sung"))
PATHFINDER = Path(os.environ.get("MSRS_PATHFINDER", "/work/peers/pathfinder/build/Pathfinder"))
HAVE_SB3 = all(importlib.util.find_spec(m) is not None for m in ("stable_baselines3", "sb3_contrib"))
# Scripts that start processes of their own run in a new interpreter, not forked (tests/forked.py).
STARTS_PROCESSES = {"astar_scaling.py", "parallel.py", "scaling.py"}
TINY_TRAIN = ["modules=3", "epochs=2", "collector.episodes_per_epoch=8", "gradient_steps_per_epoch=4",
              "buffer.batch_size=32", "buffer.slice_len=8", "eval.goals=0", "logger.progress=false", "threads=1"]


def cases(tmp: Path) -> dict[str, tuple[list[str], str | None, int]]:
    """Script name -> (arguments, a header substring expected on stdout or None, timeout in s)."""
    run, ev = tmp / "run", tmp / "eval"
    out = {
        "allocator.py": (["--cases", "4", "--repeats", "1"], "glibc default", 120),
        "astar_scaling.py": (["--modules", "4", "--goals", "1", "--time-limit", "10", "--out", str(tmp / "astar.json")],
                             "### n = 4", 60),
        "distill_search.py": (["--modules", "4", "--checkpoint", "pretrained/factorised4_paper.pt", "--out",
                               str(tmp / "distill"), "--rounds", "1", "--pairs", "4", "--eval-pairs", "2",
                               "--epochs", "1", "--beam", "4"], '"round": 1', 60),
        "endgame_gap.py": (["--modules", "6", "--pairs", "4", "--mode", "sampled", "--checkpoint",
                            "pretrained/factorised4_paper.pt", "--out", str(tmp / "endgame_gap.json")],
                           "| step | bound (median) |", 120),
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
        "update_speed.py": (["--modules", "4", "--repeats", "1", "--threads", "1", "--no-compile"], "previous", 180),
        "classical_peer.py": (["--peer", str(PEER), "--modules", "4", "--pairs", "1", "--threads", "1",
                               "--out", str(tmp / "classical_peer.json")], None, 120),
        "large_n_planning.py": (["--modules", "4", "--goals", "2", "--search-goals", "1", "--beam", "2",
                                 "--checkpoint", "pretrained/factorised4_paper.pt", "--out", str(tmp / "large_n_planning.json")],
                                "| modules | start |", 60),
        "lower_bound.py": (["--modules", "3", "--pairs", "2"], "| modules | protocol |", 60),
        "optimality_labels.py": (["--modules", "4", "--rounds", "1", "--goals", "2", "--time-limit", "10",
                                  "--out", str(tmp / "optimality.json")], None, 60),
        "pathfinder.py": (["check", "--pathfinder", str(PATHFINDER), "--modules", "4", "--pairs", "1",
                           "--variants", "colour_tstar", "--out", str(tmp / "pathfinder.json")],
                          "| modules | pairs | variant |", 60),
        "peers.py": (["--modules", "3", "--budget-min", "0.05", "--points", "1", "--goals", "2", "--out", str(tmp)],
                     None, 120),
        "results_table.py": ([f"{run}:{ev}"], "| modules |", 60),
        "rollout_tries.py": (["--modules", "4", "--pairs", "2", "--tries", "2", "--checkpoint", "pretrained/factorised4_paper.pt",
                              "--out", str(tmp / "rollout_tries.json")], "| modules | start | mode |", 60),
        "scaling.py": (["--modules", "4", "--goals", "1", "--time-limit", "5", "--out", str(tmp)], None, 60),
        "scaling_summary.py": (["--figure", str(tmp / "scaling_summary.png")], "| modules | exact (A*) |", 60),
        "search_beam.py": (["--checkpoint", "pretrained/mlp4_paper.pt", "--pairs", "2", "--widths", "1", "2",
                            "--max-depth", "6", "--threads", "1", "--out", str(tmp / "search_beam.png")],
                           "ms/plan", 60),
    }
    if not PEER.is_dir():
        out["classical_peer.py"] = (["--help"], "usage", 30)
    if not PATHFINDER.is_file():
        out["pathfinder.py"] = (["--help"], "usage", 30)
    if not HAVE_SB3:
        out["peers.py"] = (["--help"], "usage", 30)
    for script in SCRIPTS:  # a script added since this table was written: --help until it gets a row
        out.setdefault(script.name, (["--help"], "usage", 30))
    return out


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("scripts")
    table = cases(tmp)
    needs_run = {"epoch_times.py", "results_table.py"}
    # The run directory first (a tiny training, then its evaluation), the scripts that read it
    # after it, the others meanwhile: forked from this process, two at a time.
    jobs = [
        Job("train.py", ROOT / "train.py", [*TINY_TRAIN, f"hydra.run.dir={tmp / 'run'}"], 180, ROOT),
        Job("evaluate.py", ROOT / "evaluate.py", [f"checkpoint={tmp / 'run' / 'policy.pt'}", f"out_dir={tmp / 'eval'}",
                                                  "progress=false", "threads=1", "rounds=1", "goals=2",
                                                  "latency_goals=1", "figures=false"], 120, ROOT, after="train.py"),
    ]
    for script in SCRIPTS:
        args, _, timeout = table[script.name]
        jobs.append(Job(script.name, script, args, timeout, ROOT, after="evaluate.py" if script.name in needs_run else None,
                        fresh=script.name in STARTS_PROCESSES))
    ran = run_jobs(jobs, parallel=2)
    train_rc, train_text, _, _ = ran.pop("train.py")
    eval_rc, eval_text, _, _ = ran.pop("evaluate.py")
    # A failed training: the evaluation and the scripts that read the run ran --help only.
    prepared = (train_rc, train_text) if train_rc != 0 else (eval_rc, eval_text)
    done = {name: (rc, text, seconds) for name, (rc, text, seconds, _) in ran.items()}
    used = {name: args for name, (_, _, _, args) in ran.items()}
    return table, done, used, prepared


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_script_runs_at_a_tiny_size(script, results):
    table, done, used, (prep_rc, prep_text) = results
    _, header, _ = table[script.name]
    args = used[script.name]
    if script.name in ("epoch_times.py", "results_table.py"):
        assert prep_rc == 0, f"the tiny train.py / evaluate.py run failed:\n{prep_text[-3000:]}"
    rc, text, seconds = done[script.name]
    print(f"{script.name} {' '.join(args)}: {seconds:.1f} s")
    assert rc == 0, f"{script.name} {' '.join(args)} exited {rc}:\n{text[-3000:]}"
    if header is not None:
        assert header in text, f"{script.name} printed no {header!r}:\n{text[-3000:]}"
    if args == ["--help"]:
        reason = {"classical_peer.py": "no peer checkout at MSRS_SUNG_PEER",
                  "pathfinder.py": "no Pathfinder binary at MSRS_PATHFINDER"}.get(script.name, "stable-baselines3 absent")
        pytest.skip(f"--help only ({reason}); --help exited 0")


def test_script_names_are_unique_across_folders():
    """The table above is keyed by file name: two scripts of one name would share a row."""
    names = [p.name for p in SCRIPTS]
    assert len(set(names)) == len(names), sorted(n for n in names if names.count(n) > 1)
