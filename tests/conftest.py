"""Shared test fixtures: the conformance vectors (kept in ``tests/data/``, see its README) and
the scripts run in-process."""

from __future__ import annotations

import contextlib
import io
import json
import os
import runpy
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parent / "data"


# torch.compile's precompiled C++ header (150 MB) goes to the system temp folder whatever
# TORCHINDUCTOR_CACHE_DIR says, and stays there: the tests do without it. Measured on the two
# compile tests: the same time with their kernels cached (below), about 40% longer cold.
# A value set in the environment is kept.
os.environ.setdefault("TORCHINDUCTOR_CPP_CACHE_PRECOMPILE_HEADERS", "0")


def pytest_configure(config):
    """torch.compile's kernel cache (~10 MB for the compile tests) goes to pytest's cache,
    ``.pytest_cache/d/torchinductor``, instead of the system temp folder: kept between
    sessions (a cold compile is slow) and removed by ``pytest --cache-clear``. A
    ``TORCHINDUCTOR_CACHE_DIR`` of your own is kept."""
    cache = getattr(config, "cache", None)  # None under -p no:cacheprovider: torch's default
    if cache is not None and "TORCHINDUCTOR_CACHE_DIR" not in os.environ:
        os.environ["TORCHINDUCTOR_CACHE_DIR"] = str(cache.mkdir("torchinductor"))


@pytest.fixture(scope="session")
def conformance_vectors() -> list[dict]:
    """Every line of ``tests/data/pcm_vectors.jsonl``."""
    with (DATA / "pcm_vectors.jsonl").open() as handle:
        return [json.loads(line) for line in handle if line.strip()]


ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def load_experiment():
    """``load(name)``: ``experiments/{name}.py`` imported as a module, for its functions."""
    import importlib.util

    def load(name: str):
        spec = importlib.util.spec_from_file_location(name, ROOT / "experiments" / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module  # dataclasses look their module up by name
        spec.loader.exec_module(module)
        return module

    return load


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
