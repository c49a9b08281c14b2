"""Shared test fixtures: the conformance vectors (kept in ``tests/data/``, see its README) and
the scripts run in-process."""

from __future__ import annotations

import contextlib
import io
import json
import runpy
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="session")
def conformance_vectors() -> list[dict]:
    """Every line of ``tests/data/pcm_vectors.jsonl``."""
    with (DATA / "pcm_vectors.jsonl").open() as handle:
        return [json.loads(line) for line in handle if line.strip()]


ROOT = Path(__file__).resolve().parents[1]


@dataclass
class ScriptResult:
    returncode: int
    stdout: str
    stderr: str


@pytest.fixture(scope="session")
def run_script_in_process():
    """``run(script, *args)``: ``python {script}.py args`` in this process (``runpy`` as
    ``__main__``: the script's own argument handling and Hydra included, without an
    interpreter start-up), returning its exit status and what it printed."""

    def run(script: str, *args: str) -> ScriptResult:
        out, err = io.StringIO(), io.StringIO()
        saved = sys.argv
        sys.argv = [str(ROOT / f"{script}.py"), *args]
        code = 0
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                runpy.run_path(str(ROOT / f"{script}.py"), run_name="__main__")
        except SystemExit as exit_:
            code = exit_.code if isinstance(exit_.code, int) else 1
        finally:
            sys.argv = saved
        return ScriptResult(code, out.getvalue(), err.getvalue())

    return run
