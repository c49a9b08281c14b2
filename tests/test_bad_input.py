"""Bad input on the command line: each case below prints one line, ``error: ...``, exits with
status 2 and writes nothing. ``docs/bad-input.md``'s table is these cases as they print now;
a test fails when the two differ. After changing a case or a message:

    python tests/test_bad_input.py      # rewrites the table of docs/bad-input.md

The cases run in this process (``runpy``, as ``__main__``: the scripts' own argument handling,
without an interpreter start-up each), a few of them again as real processes.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import runpy
import shlex
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from unittest import mock

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "bad-input.md"
BEGIN = "<!-- begin: the table tests/test_bad_input.py checks and writes -->"
END = "<!-- end of the table -->"

#: (command, the start of the one line it prints). The command runs from the repository root.
CASES = [
    ("train.py modules=1", "error: modules: no preset '1'"),
    ("train.py modules=50", "error: modules: no preset '50'"),
    ("train.py modules=abc", "error: modules: no preset 'abc'"),
    ("train.py modules=4,6", "error: modules: '4,6' is several values: add -m"),
    ("train.py epochs=many", "error: epochs: 'many' is not an int"),
    ("train.py epochs=-3", "error: invalid config value epochs=-3"),
    ("train.py epoch=3", "error: epoch: unknown config key (did you mean epochs?)"),
    ("train.py env.goal_sampler=nope", "error: invalid config value env.goal_sampler='nope'"),
    ("train.py mask.enabled=maybe", "error: mask.enabled: 'maybe' is not a bool"),
    ("train.py env.num_modules=999", "error: invalid config value env.num_modules=999"),
    ("train.py seed=0,1", "error: seed: '0,1' is several values: add -m"),
    ("train.py -m seed=0,1 epochs=10,x", "error: epochs: 'x' is not an int"),
    ("train.py resume=/nonexistent", "error: checkpoint not found: resume=/nonexistent does not exist"),
    ("train.py network.init_from=/nonexistent", "error: network.init_from: no such file /nonexistent"),
    ("evaluate.py", "error: no checkpoint given"),
    ("evaluate.py checkpoint=/nonexistent", "error: checkpoint: no such file /nonexistent"),
    ("evaluate.py modules=abc", "error: modules: 'abc' is not a module count"),
    ("evaluate.py checkpoint=/nonexistent rounds=many", "error: rounds: 'many' is not an int"),
    ("plan.py start=line goal=growth modules=6 beam_width=wide", "error: beam_width: 'wide' is not an int"),
    ("plan.py start=line goal=growth modules=6 method=rollout rollout_mode=careful", "error: invalid config value rollout_mode='careful'"),
    ("plan.py start=line goal=growth modules=6 method=rollout rollout_mode=guarded rollout_tries=3", "error: rollout_tries=3 needs a sampled rollout_mode"),
    ("plan.py start=line goal=growth modules=6 shortcut=maybe", "error: shortcut: 'maybe' is not a bool"),
    ("experiments/results_table.py RUN", "error: RUN: give RUN_DIR:EVAL_DIR"),
    ("experiments/results_table.py /nonexistent:/nonexistent", "error: /nonexistent:/nonexistent: /nonexistent has no results.json"),
    ("benchmarks/epoch_times.py /nonexistent", "error: /nonexistent: no results.json"),
]

#: Run as real processes too: the interpreter's exit status and streams, one case per script.
IN_PROCESSES = ["train.py modules=1", "evaluate.py checkpoint=/nonexistent", "experiments/results_table.py RUN"]


class _Ran(Exception):
    """A case got past its checks: the training or evaluation it would start is not run."""


def _refuse_to_run(*args, **kwargs):
    raise _Ran


def run_in_process(command: str) -> tuple[int, str]:
    """``python {command}`` in this process: exit status and stdout + stderr. A command that
    is not refused does not train or evaluate: it fails (Hydra's status 1 and traceback)."""
    script, *args = shlex.split(command)
    out = io.StringIO()
    saved = sys.argv
    sys.argv = [str(ROOT / script), *args]
    code = 0
    try:
        with contextlib.ExitStack() as stack:
            stack.enter_context(mock.patch("msrs_torchrl.training.train", _refuse_to_run))
            stack.enter_context(mock.patch("msrs_torchrl.evaluation.run.evaluate", _refuse_to_run))
            stack.enter_context(contextlib.redirect_stdout(out))
            stack.enter_context(contextlib.redirect_stderr(out))
            runpy.run_path(str(ROOT / script), run_name="__main__")
    except SystemExit as exit_:
        code = exit_.code if isinstance(exit_.code, int) else 1
    except _Ran:
        code = -1
    finally:
        sys.argv = saved
    return code, out.getvalue()


def run_as_process(command: str, cwd: Path) -> tuple[int, str]:
    script, *args = shlex.split(command)
    done = subprocess.run([sys.executable, str(ROOT / script), *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)
    return done.returncode, done.stdout + done.stderr


def table(printed: dict[str, str]) -> str:
    """The Markdown table of the cases: command, the line it prints, exit status."""
    rows = ["| command | prints (stderr) | exit status |", "|---|---|---|"]
    for command, _ in CASES:
        rows.append(f"| `python {command}` | {_code(printed[command])} | 2 |")
    return "\n".join(rows)


def _code(text: str) -> str:
    text = text.replace("|", "\\|")
    return f"`` {text} ``" if "`" in text else f"`{text}`"


def doc_table() -> str:
    text = DOC.read_text()
    return text[text.index(BEGIN) + len(BEGIN):text.index(END)].strip()


@pytest.fixture(scope="module")
def printed(tmp_path_factory) -> dict[str, str]:
    """What every case printed, checked: one line, ``error: ...``, status 2, nothing written."""
    cwd = tmp_path_factory.mktemp("cwd")
    saved = Path.cwd()
    os.chdir(cwd)  # where Hydra would create outputs/ and multirun/
    try:
        results = {command: run_in_process(command) for command, _ in CASES}
    finally:
        os.chdir(saved)
    assert not list(cwd.iterdir()), "a bad command wrote files"
    return {command: _one_error_line(command, *results[command]) for command, _ in CASES}


def _one_error_line(command: str, code: int, output: str) -> str:
    lines = [line for line in output.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1 and lines[0].startswith("error: "), (command, code, output)
    return lines[0]


@pytest.mark.parametrize("command, start", CASES, ids=[c for c, _ in CASES])
def test_bad_input_prints_one_error_line(printed, command, start):
    assert printed[command].startswith(start)


def test_the_docs_table_is_what_the_scripts_print(printed):
    assert doc_table() == table(printed), "docs/bad-input.md is stale: run python tests/test_bad_input.py"


def test_the_docs_name_every_case():
    commands = re.findall(r"^\| `python (.+?)` \|", doc_table(), flags=re.M)
    assert commands == [command for command, _ in CASES]


def test_real_processes_print_the_same_line(printed, tmp_path):
    with ThreadPoolExecutor(len(IN_PROCESSES)) as pool:
        results = list(pool.map(lambda command: run_as_process(command, tmp_path), IN_PROCESSES))
    for command, (code, output) in zip(IN_PROCESSES, results):
        assert _one_error_line(command, code, output) == printed[command]
    assert not list(tmp_path.iterdir())


def main() -> None:
    """Rewrite the table of docs/bad-input.md from what the cases print now."""
    printed = {}
    with tempfile.TemporaryDirectory() as cwd:
        os.chdir(cwd)
        for command, start in CASES:
            code, output = run_in_process(command)
            printed[command] = _one_error_line(command, code, output)
            assert printed[command].startswith(start), (command, printed[command])
        os.chdir(ROOT)
    text = DOC.read_text()
    head, tail = text[:text.index(BEGIN) + len(BEGIN)], text[text.index(END):]
    DOC.write_text(f"{head}\n{table(printed)}\n{tail}")
    print(f"wrote {DOC.relative_to(ROOT)}: {len(CASES)} cases")


if __name__ == "__main__":
    main()
