"""The documentation cannot drift from the code: the site builds strictly, the README's links
land on pages and headings that exist, every Python block of the README and the docs pages
runs (its stated output checked), and every ``train.py`` / ``evaluate.py`` / ``plan.py``
command they show composes a valid config.

Conventions for writers: a Python block followed by a block fenced as ``output`` must print
exactly that; a block preceded by ``<!-- docs-test: skip (reason) -->`` is not run (the
reason is printed in the test's skip list, so it stays visible).
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", ROOT / "pretrained" / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
PAGES = [p for p in PAGES if p.exists()]
FENCE = re.compile(r"^```(?P<info>[^\n]*)\n(?P<body>.*?)^```\s*$", re.M | re.S)
SKIP = re.compile(r"<!--\s*docs-test:\s*skip\s*\((?P<reason>[^)]*)\)\s*-->\s*$")
SCRIPTS = ("train.py", "evaluate.py", "plan.py")


def _blocks(page: Path):
    """``(info, body, start offset, end offset, skip reason or None)`` of every fenced block."""
    text = page.read_text()
    for match in FENCE.finditer(text):
        before = text[: match.start()].rstrip("\n").rsplit("\n", 1)[-1]
        skip = SKIP.search(before)
        yield match["info"].strip(), match["body"], match.start(), match.end(), skip and skip["reason"]


def _python_cases():
    for page in PAGES:
        blocks = list(_blocks(page))
        for i, (info, body, _, end, skip) in enumerate(blocks):
            if info != "python":
                continue
            expected = None
            if i + 1 < len(blocks) and blocks[i + 1][0] == "output":
                between = page.read_text()[end: blocks[i + 1][2]]
                if not between.strip():
                    expected = blocks[i + 1][1]
            line = page.read_text()[: blocks[i][2]].count("\n") + 1
            yield pytest.param(body, expected, skip, id=f"{page.relative_to(ROOT)}:{line}")


@pytest.mark.parametrize(("code", "expected", "skip"), list(_python_cases()))
def test_python_blocks_run_and_print_what_they_say(code, expected, skip, tmp_path, monkeypatch):
    if skip:
        pytest.skip(skip)
    # Run where the repository's relative paths (pretrained/, conf/) resolve, writing nothing
    # into the checkout: links to them in a scratch directory.
    for name in ("pretrained", "conf", "docs"):
        (tmp_path / name).symlink_to(ROOT / name)
    monkeypatch.chdir(tmp_path)
    out = io.StringIO()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the suite's other tests: a block's own setting is restored after it
    try:
        with contextlib.redirect_stdout(out):
            exec(compile(code, "<docs block>", "exec"), {"__name__": "__docs__"})
    finally:
        torch.set_num_threads(threads)
    if expected is not None:
        assert out.getvalue().rstrip() == expected.rstrip()


def _commands():
    """Every ``python train.py|evaluate.py|plan.py ...`` line of a bash block, joined over
    backslash continuations, with its trailing comment removed."""
    for page in PAGES:
        for info, body, _start, _, skip in _blocks(page):
            if info not in ("bash", "sh", "console") or skip:
                continue
            for raw in body.replace("\\\n", " ").splitlines():
                words = raw.split("&&")[-1].strip()
                if " #" in words:
                    words = words[: words.index(" #")]
                if any(words.startswith(f"python {s}") for s in SCRIPTS):
                    yield pytest.param(words, id=f"{page.relative_to(ROOT)}: {words[:60]}")


def _placeholder(arg: str) -> bool:
    return "<" in arg or "..." in arg or "RUN" in arg


@pytest.mark.parametrize("command", list(_commands()))
def test_documented_commands_compose_a_valid_config(command):
    """The command's overrides make a config that the script's own checks accept (sweeps:
    each value's first choice; placeholders such as ``<run dir>`` are left out)."""
    from msrs_torchrl.config import compose_config, validate_config

    words = shlex.split(command)[1:]
    script, args = words[0], [w for w in words[1:] if w != "-m"]
    # Hydra's own settings (launchers, hydra.*) are Hydra's to check; placeholders cannot be.
    args = [a for a in args if not _placeholder(a) and not a.startswith(("hydra/", "hydra.", "resume="))]
    args = [re.sub(r"^([\w.+~/]+)=([^\[\]]*?),.*$", r"\1=\2", a) for a in args]  # a sweep's first value
    args = [re.sub(r"=\{(\w+),.*\}$", r"=\1", a) for a in args]  # brace lists of the prose: first value
    name = script.removesuffix(".py")
    if name == "train":
        validate_config(compose_config("config", args))
    elif name == "evaluate":
        cfg = compose_config("evaluate", args)
        if cfg.get("checkpoint") and not _placeholder(str(cfg.checkpoint)):
            assert Path(ROOT / str(cfg.checkpoint)).exists(), f"{cfg.checkpoint} is not in the repository"
    else:
        compose_config(name, args)


def _slug(heading: str) -> str:
    from markdown.extensions.toc import slugify

    return slugify(re.sub(r"[`*]", "", heading), "-")


def _anchors(page: Path) -> set[str]:
    text = FENCE.sub("", page.read_text())
    return {_slug(m[1].strip()) for m in re.finditer(r"^#{1,6} (.+)$", text, re.M)}


def _readme_links():
    text = FENCE.sub("", (ROOT / "README.md").read_text())
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if not target.startswith(("http://", "https://", "mailto:")):
            yield target


@pytest.mark.parametrize("target", sorted(set(_readme_links())))
def test_readme_links_land_on_files_and_headings_that_exist(target):
    path, _, anchor = target.partition("#")
    page = ROOT / path
    assert page.exists(), f"README links to {path}, which does not exist"
    if anchor:
        assert anchor in _anchors(page), f"README links to #{anchor}, not a heading of {path}"


def test_readme_is_a_front_door():
    assert len((ROOT / "README.md").read_text().splitlines()) <= 200


def test_readme_install_line_is_what_ci_runs():
    """CI installs exactly as the README says: the README's install command's pip steps
    appear in ``.ci/run`` verbatim."""
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    install = next(b for i, b, *_ in _blocks(ROOT / "README.md") if i == "bash")
    for step in re.findall(r"pip install [^&\n]+", install):
        assert step.strip() in ci, f"{step!r} is in the README's install line but not in .ci/run"
    assert "python -m pytest -q" in readme and "python -m pytest -q" in ci


def test_docs_site_builds_strictly(tmp_path):
    pytest.importorskip("mkdocs")
    pytest.importorskip("material")
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT, capture_output=True, text=True, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert result.returncode == 0, result.stdout + result.stderr


def _default_rows(page: Path):
    """``(keys, defaults)`` of a page's ``| `key` | `default` | ... |`` table rows."""
    for line in page.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 3 and cells[0].startswith("`") and cells[1].startswith("`"):
            keys = re.findall(r"`([^`]+)`", cells[0])
            defaults = re.findall(r"`([^`]+)`", cells[1])
            if len(keys) == len(defaults):
                yield from zip(keys, defaults, strict=True)


def test_defaults_quoted_in_the_planning_page_are_the_config_files():
    """The option table of ``docs/planning.md`` quotes ``conf/plan.yaml``'s values."""
    import yaml

    values = yaml.safe_load((ROOT / "conf" / "plan.yaml").read_text())
    rows = list(_default_rows(ROOT / "docs" / "planning.md"))
    assert len(rows) >= 10
    for key, default in rows:
        assert key in values, f"docs/planning.md documents {key}, which conf/plan.yaml lacks"
        assert yaml.safe_load(default) == values[key], f"{key}: the page says {default}, conf/plan.yaml {values[key]!r}"


def test_search_defaults_quoted_in_the_docs_are_the_code():
    """Beam widths and depths the planning page quotes are the functions' own defaults."""
    import inspect

    from msrs_torchrl.planning import policy_search

    text = (ROOT / "docs" / "planning.md").read_text()
    defaults = inspect.signature(policy_search).parameters
    assert f"`beam_width={defaults['beam_width'].default}`" in text
    assert f"`max_depth={defaults['max_depth'].default}`" in text
