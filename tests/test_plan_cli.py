"""``plan.py``: the plan it writes is legal move by move under the pivoting cube rules
(checked here by a direct transcription of ``docs/spec/pivoting-cube-model.md`` and by the
lattice's reference implementation), ends on the goal in the input's coordinates, and every
kind of bad input gets one ``error: ...`` line and exit status 2. The viewer it writes runs in
headless Chromium where one is installed."""

from __future__ import annotations

import json
import os
import re
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import pytest
import torch

from msrs_torchrl import lattice
from msrs_torchrl.lattice.reference import reference_apply_actions, reference_valid_action_mask

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = Path("/usr/bin/chromium")

# The spec's faces, in its order: +x, +y, +z, -z, -y, -x.
FACES = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, -1), (0, -1, 0), (-1, 0, 0)]

# A 2 x 2 x 2 block missing two cells: 7 moves from the 6-module line.
GOAL6 = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1], [1, 0, 1]]
# The 10-module line with both ends folded over by a 180-degree pivot: 2 moves from the line.
GOAL10 = [[0, 0, 0], [0, 1, 0], [0, 2, 0], [0, 3, 0], [0, 4, 0], [1, 4, 0],
          [0, -1, 0], [0, -2, 0], [0, -3, 0], [1, -3, 0]]


# --------------------------------------------------------------------------- an independent checker


def _add(a, b, scale=1):
    return tuple(x + scale * y for x, y in zip(a, b))


def _connected(cells) -> bool:
    cells = set(cells)
    if not cells:
        return True
    todo, seen = [next(iter(cells))], set()
    while todo:
        c = todo.pop()
        if c in seen:
            continue
        seen.add(c)
        todo.extend(_add(c, f) for f in FACES if _add(c, f) in cells)
    return seen == cells


def spec_move(state, action):
    """The configuration after global ``action`` from ``state`` (a list of cells, module 0
    first), translated so module 0 keeps its cell; AssertionError if the spec forbids it."""
    state = [tuple(c) for c in state]
    i, k = divmod(action, 48)
    assert 0 <= i < len(state), f"action {action} names module {i} of {len(state)}"
    p = k % 6
    P = FACES[p]
    D = [FACES[f] for f in range(6) if f not in (p, 5 - p)][(k // 6) % 4]
    m, others = state[i], set(state) - {state[i]}
    if k < 24:
        occupied = [_add(m, P), _add(_add(m, P), D)]
        free = [_add(m, P, -1), _add(_add(m, P, -1), D), _add(m, D)]
        displacement = D
    else:
        occupied = [_add(m, P)]
        free = [_add(m, P, -1), _add(_add(m, P, -1), D), _add(m, D), _add(m, D, 2),
                _add(_add(m, P), D, 2), _add(_add(m, P), D)]
        displacement = _add(P, D)
    assert all(c in others for c in occupied), f"action {action}: no pivot or support (type A)"
    assert not any(c in others for c in free), f"action {action}: swept volume blocked (type B)"
    assert _connected(others), f"action {action}: module {i} is a cut module (type C)"
    moved = list(state)
    moved[i] = _add(m, displacement)
    shift = _add(moved[0], state[0], -1)  # module 0 keeps its cell in the written frame
    return [list(_add(c, shift, -1)) for c in moved]


def check_plan(plan: dict, start, goal) -> None:
    """Every written state follows from the previous one by its action, under the spec and under
    the lattice's reference implementation; the first is the start, the last the goal."""
    states, actions = plan["states"], plan["actions"]
    assert plan["states_include_start"] is True
    assert len(states) == len(actions) + 1 == plan["moves"] + 1
    assert states[0] == [list(c) for c in start]
    offset = torch.tensor(states[0][0])
    for t, action in enumerate(actions):
        assert states[t + 1] == spec_move(states[t], action), f"move {t + 1}"
        here = torch.tensor(states[t]) - offset  # module 0's frame, as the lattice works
        assert bool(reference_valid_action_mask(here[None])[0, action]), f"move {t + 1}"
        after = reference_apply_actions(here[None], torch.tensor([action]))[0]
        assert (after + offset).tolist() == states[t + 1]
        assert plan["steps"][t]["action"] == action and plan["steps"][t]["module"] == action // 48
    assert sorted(map(tuple, states[-1])) == sorted(map(tuple, goal))
    assert sorted(map(tuple, plan["goal"])) == sorted(map(tuple, goal))
    assert plan["lower_bound"] <= plan["moves"]


def run_plan_script(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, str(ROOT / "plan.py"), *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


SUMMARY = re.compile(
    r"^(?P<n>\d+) modules: (?P<moves>\d+) moves \((optimum \d+|lower bound \d+(: optimal)?)\), "
    r"method (?P<method>\w+)(: [^,]+)?, \d+\.\d\d s(, \d+ moves? cut by the shortcut)?; wrote (?P<written>.+)$"
)


# --------------------------------------------------------------------------- the script


def test_plan_script_at_six_modules_writes_a_legal_plan_and_a_viewer(tmp_path):
    goal = tmp_path / "goal6.json"
    goal.write_text(json.dumps(GOAL6))
    result = run_plan_script("start=line", f"goal={goal}", "out=p.json", "html=p.html", "threads=1", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert len(lines) == 1, result.stdout
    match = SUMMARY.match(lines[0])
    assert match and match["n"] == "6" and match["method"] == "auto", lines[0]
    assert match["written"] == "p.json, p.html"
    plan = json.loads((tmp_path / "p.json").read_text())
    check_plan(plan, lattice.line_configuration(6).tolist(), GOAL6)
    assert plan["model"] == "factorised8_paper.pt" and int(match["moves"]) == plan["moves"]
    page = (tmp_path / "p.html").read_text()
    assert "<script" in page and "http://" not in page and "https://" not in page
    assert sorted(p.name for p in tmp_path.iterdir()) == ["goal6.json", "p.html", "p.json"]  # nothing else


def test_plan_script_at_ten_modules_from_csv_in_another_frame(tmp_path):
    """A CSV start and goal away from the origin: planned in module 0's frame, written back in
    the input's coordinates (module 0 keeps its cell, the last state is the goal exactly)."""
    shift = (5, -3, 2)
    start = [[c[0] + shift[0], c[1] + shift[1], c[2] + shift[2]] for c in lattice.line_configuration(10).tolist()]
    goal = [[c[0] + shift[0], c[1] + shift[1], c[2] + shift[2]] for c in GOAL10]
    (tmp_path / "start.csv").write_text("x,y,z\n" + "\n".join(",".join(map(str, c)) for c in start) + "\n")
    (tmp_path / "goal.csv").write_text("# ten modules\n" + "\n".join(" , ".join(map(str, c)) for c in goal[::-1]) + "\n")
    result = run_plan_script("start=start.csv", "goal=goal.csv", "out=out/p10.json", "threads=1", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert SUMMARY.match(result.stdout.strip()), result.stdout
    plan = json.loads((tmp_path / "out" / "p10.json").read_text())
    check_plan(plan, start, goal)
    assert plan["model"] == "factorised10_paper.pt"
    assert plan["moves"] == 2 and all(s[0] == list(shift) for s in plan["states"])


# --------------------------------------------------------------------------- bad input


def _write(tmp_path: Path, name: str, cells) -> str:
    path = tmp_path / name
    path.write_text(cells if isinstance(cells, str) else json.dumps(cells))
    return str(path)


BAD = {
    "disconnected goal": (["start=line", ("goal", [[0, 0, 0], [1, 0, 0], [3, 0, 0], [4, 0, 0]])], "goal is not face-connected"),
    "overlapping start": ([("start", [[0, 0, 0], [0, 1, 0], [0, 1, 0], [0, 2, 0]]), ("goal", GOAL6[:4])], "start puts two modules in one cell"),
    "wrong count": ([("start", lattice.line_configuration(6).tolist()), ("goal", GOAL6[:5])], "the goal .* has 5 cells but the start .* has 6 modules"),
    "count against modules=": (["start=line", ("goal", GOAL6), "modules=8"], r"has 6 cells but num_modules=8"),
    "missing file": (["start=line", "goal=/nonexistent/goal.json"], "goal: cannot read /nonexistent/goal.json"),
    "unreadable CSV": (["start=line", ("goal.csv", "0,0,0\n1,0\n")], r"line 2: expected three integers x,y,z"),
    "not JSON": (["start=line", ("goal.json", "[[0, 0, 0], [1, 0")], "is not valid JSON"),
    "non-integer": (["start=line", ("goal", [[0, 0, 0], [0.5, 0, 0], [0, 1, 0], [0, 2, 0]])], "is not an integer coordinate"),
    "goal away from module 0": (["start=line", ("goal", [[5, 0, 0], [6, 0, 0], [7, 0, 0], [8, 0, 0]])], r"must contain the start's first cell \(0, 0, 0\)"),
    "no model for n": (["start=line", ("goal", [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [4, 0, 0]])], "no shipped model for 5 modules under the paper protocol: it serves 4, 6, 8, 9, 10"),
    "no plan within budget": (["start=line", ("goal", GOAL6), "method=exact", "max_moves=2"], "no plan found: the goal is more than max_depth=2 moves"),
    "both shapes": (["start=line", "goal=growth"], "both shapes: say how many modules with num_modules=N"),
    "no start": (["goal=growth", "num_modules=6"], "no start given"),
    "bad protocol": (["start=line", "goal=growth", "num_modules=6", "protocol=mars"], "invalid config value protocol='mars'"),
    "not an int": (["start=line", "goal=growth", "modules=6", "beam_width=wide"], "^error: beam_width: 'wide' is not an int$"),
    "not a bool": (["start=line", "goal=growth", "modules=6", "exact_fallback=maybe"], "^error: exact_fallback: 'maybe' is not a bool"),
    "bad rollout mode": (["start=line", "goal=growth", "modules=6", "method=rollout", "rollout_mode=careful"],
                         r"^error: invalid config value rollout_mode='careful': must be one of \('greedy', 'loop_free', 'guarded', 'opening', 'guarded_sampled', 'opening_sampled'\)$"),
    "tries of a ranked rollout": (["start=line", "goal=growth", "modules=6", "method=rollout", "rollout_mode=guarded", "rollout_tries=3"],
                                  r"^error: rollout_tries=3 needs a sampled rollout_mode \(guarded_sampled or opening_sampled\): rollout_mode=guarded plays the same episode every try$"),
    "no tries": (["start=line", "goal=growth", "modules=6", "method=rollout", "rollout_tries=0"],
                 r"^error: invalid config value rollout_tries=0: must be null or an integer >= 1$"),
    "MLP of another size": (["start=line", ("goal", GOAL6), f"checkpoint={ROOT / 'pretrained' / 'mlp4_paper.pt'}"], "trained for 4 modules, but 6 modules were asked for"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_one_error_line_and_exit_status_2(case, tmp_path, monkeypatch, run_script_in_process):
    monkeypatch.chdir(tmp_path)
    spec, message = BAD[case]
    args = []
    for item in spec:
        if isinstance(item, tuple):
            name, cells = item
            key = name.split(".")[0]
            filename = name if "." in name else f"{name}.json"
            args.append(f"{key}={_write(tmp_path, filename, cells)}")
        else:
            args.append(item)
    result = run_script_in_process("plan", *args, "threads=1", "out=p.json")
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, (result.stdout, result.stderr)
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert re.search(message, lines[0]), lines[0]
    assert "batch indices" not in lines[0]
    assert not (tmp_path / "p.json").exists()


def test_shapes_and_the_exact_method_in_process(tmp_path, monkeypatch, run_script_in_process):
    monkeypatch.chdir(tmp_path)
    result = run_script_in_process("plan", "start=line", "goal=growth", "modules=6", "seed=3", "method=exact",
                                   "threads=1", "out=p.json")
    assert result.returncode == 0, result.stderr
    assert re.match(r"^6 modules: \d+ moves \(optimum \d+\), method exact, ", result.stdout)
    plan = json.loads((tmp_path / "p.json").read_text())
    check_plan(plan, lattice.line_configuration(6).tolist(), plan["goal"])
    assert plan["optimal"] and plan["model"] is None


def test_the_rollout_method_plays_four_opening_sampled_episodes_unless_told_otherwise(tmp_path, monkeypatch, run_script_in_process):
    monkeypatch.chdir(tmp_path)
    plans = {}
    for extra, used in (((), "rollout (opening, sampled, best of 4)"), (("rollout_mode=guarded_sampled",), "rollout (guarded, sampled, best of 4)"),
                        (("rollout_tries=1",), "rollout (opening, sampled)"), (("rollout_tries=2",), "rollout (opening, sampled, best of 2)"),
                        (("rollout_mode=opening",), "rollout (opening)"),
                        (("rollout_mode=guarded",), "rollout (guarded)"), (("rollout_mode=loop_free",), "rollout")):
        result = run_script_in_process("plan", "start=line", "goal=growth", "modules=6", "seed=3", "method=rollout",
                                       "threads=1", "out=p.json", *extra)
        assert result.returncode == 0, result.stderr
        plan = json.loads((tmp_path / "p.json").read_text())
        assert plan["used"] == used, plan["used"]
        assert isinstance(plan["shortcut_cut"], int)  # plan.py shortens learned plans by default
        check_plan(plan, lattice.line_configuration(6).tolist(), plan["goal"])
        plans[used] = plan["actions"]
    again = run_script_in_process("plan", "start=line", "goal=growth", "modules=6", "seed=3", "method=rollout",
                                  "threads=1", "out=p.json")
    assert again.returncode == 0 and json.loads((tmp_path / "p.json").read_text())["actions"] == plans["rollout (opening, sampled, best of 4)"]


def test_fourteen_modules_from_the_line_with_the_defaults_in_process(tmp_path, monkeypatch, run_script_in_process):
    """Past the certified range the defaults follow n: the shipped 14-module model, beam 64
    first, a depth of the 14-module horizon (80 moves; plans from the line need 40 or more)."""
    from msrs_torchrl.planning.command import default_beam_widths, default_max_moves

    assert [default_max_moves(n) for n in (4, 10, 14, 20, 30)] == [64, 64, 80, 160, 360]
    assert default_beam_widths(13) == (512, 4096) and default_beam_widths(14) == (64, 256)
    monkeypatch.chdir(tmp_path)
    result = run_script_in_process("plan", "start=line", "goal=growth", "modules=14", "seed=3", "threads=1", "out=p.json")
    assert result.returncode == 0, result.stderr
    assert re.match(r"^14 modules: \d+ moves \(lower bound \d+\), method auto: search \(beam 64\) with factorised14_paper.pt, ",
                    result.stdout), result.stdout
    plan = json.loads((tmp_path / "p.json").read_text())
    check_plan(plan, lattice.line_configuration(14).tolist(), plan["goal"])


def test_plan_methods_are_the_libraries():
    from msrs_torchrl.config.schema import PLAN_METHODS
    from msrs_torchrl.planning import METHODS

    assert sorted(PLAN_METHODS) == sorted(METHODS)


# --------------------------------------------------------------------------- the viewer in a browser


def _png_pixels(path: Path):
    """(width, height, rows of RGB(A) bytes) of a non-interlaced 8-bit PNG (what Chromium writes)."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, chunks, header = 8, [], None
    while pos < len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + length]
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            chunks.append(body)
        pos += 12 + length
    width, height, depth, colour, _, _, interlace = header
    assert depth == 8 and interlace == 0 and colour in (2, 6)
    channels = 3 if colour == 2 else 4
    raw = zlib.decompress(b"".join(chunks))
    stride, rows, previous = width * channels, [], bytearray(width * channels)
    for y in range(height):
        kind, line = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for x in range(stride):
            a = line[x - channels] if x >= channels else 0
            b, c = previous[x], previous[x - channels] if x >= channels else 0
            if kind == 1:
                line[x] = (line[x] + a) & 255
            elif kind == 2:
                line[x] = (line[x] + b) & 255
            elif kind == 3:
                line[x] = (line[x] + (a + b) // 2) & 255
            elif kind == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[x] = (line[x] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        rows.append(bytes(line))
        previous = line
    return width, height, channels, rows


def _chromium(*args: str, profile: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run", "--hide-scrollbars",
         f"--user-data-dir={profile}", "--virtual-time-budget=3000", *args],
        capture_output=True, text=True, timeout=180,
    )


@pytest.mark.skipif(not CHROMIUM.exists(), reason="no /usr/bin/chromium (apt-get install chromium)")
def test_viewer_runs_in_headless_chromium(tmp_path):
    from msrs_torchrl.figures.viewer import write_viewer
    from msrs_torchrl.planning import shortest_path

    start = lattice.line_configuration(6)
    actions = shortest_path(start, torch.tensor(GOAL6))
    states = [start]
    for a in actions:
        states.append(lattice.apply_actions(states[-1], torch.tensor(a)))
    page = write_viewer(tmp_path / "v.html", torch.stack(states), GOAL6, actions, title="test", summary="a summary")
    dom = _chromium("--dump-dom", page.as_uri() + "#step=3", profile=tmp_path / "profile-dom")
    assert dom.returncode == 0, dom.stderr[-2000:]
    body = re.search(r"<body[^>]*>", dom.stdout)[0]
    assert 'data-viewer="ready"' in body and f'data-moves="{len(actions)}"' in body and 'data-step="3"' in body
    assert f"step 3 / {len(actions)}" in dom.stdout and "move 3: module" in dom.stdout
    shot = tmp_path / "v.png"
    result = _chromium(f"--screenshot={shot}", "--window-size=900,700", page.as_uri(), profile=tmp_path / "profile-png")
    assert result.returncode == 0 and shot.exists(), result.stderr[-2000:]
    width, height, channels, rows = _png_pixels(shot)
    assert (width, height) == (900, 700)
    colours = {}
    for row in rows[::4]:
        for x in range(0, width * channels, channels * 4):
            pixel = tuple(row[x:x + 3])
            colours[pixel] = colours.get(pixel, 0) + 1
    assert len(colours) > 50, "the screenshot is (nearly) blank"
    shaded = [p for p in colours if p[2] > p[0] + 60 and p[2] > 100]  # the blue modules' shades
    assert len(shaded) >= 3, "no shaded cubes in the screenshot"



def test_plan_py_shortens_a_wandering_rollout_and_shortcut_false_keeps_the_episode(tmp_path, monkeypatch, run_script_in_process):
    """A drawn rollout of the 4-module policy on a 10-module pair wanders; the shortcut cuts
    moves out of it, the plan and the printed line say how many, and the shorter plan is valid
    move by move."""
    monkeypatch.chdir(tmp_path)
    args = ("start=line", "goal=growth", "modules=10", "seed=5", "method=rollout", "rollout_mode=opening_sampled",
            "rollout_tries=1", "max_moves=400", "checkpoint=" + str(ROOT / "pretrained/factorised4_paper.pt"), "threads=1")
    kept_run = run_script_in_process("plan", *args, "shortcut=false", "out=kept.json")
    short_run = run_script_in_process("plan", *args, "out=short.json")
    assert kept_run.returncode == 0 and short_run.returncode == 0, kept_run.stderr + short_run.stderr
    kept, short = (json.loads((tmp_path / f).read_text()) for f in ("kept.json", "short.json"))
    cut = kept["moves"] - short["moves"]
    assert kept["shortcut_cut"] is None and short["used"] == kept["used"]
    assert cut > 0 and short["shortcut_cut"] == cut
    assert "cut by the shortcut" not in kept_run.stdout
    assert short_run.stdout.strip().endswith(f" s, {cut} moves cut by the shortcut; wrote short.json"), short_run.stdout
    check_plan(short, lattice.line_configuration(10).tolist(), short["goal"])


def test_rollout_plays_twice_the_horizon_unless_max_moves_says_otherwise():
    from msrs_torchrl.planning.command import ROLLOUT_HORIZONS, _options, default_max_moves

    cfg = {"method": "rollout", "max_moves": None, "rollout_mode": "opening_sampled", "rollout_tries": None, "seed": 0}
    assert _options(cfg, 50)["max_steps"] == ROLLOUT_HORIZONS * default_max_moves(50) == 2000
    assert _options({**cfg, "max_moves": 300}, 50)["max_steps"] == 300
    assert _options({**cfg, "method": "search", "beam_width": 64}, 50)["max_depth"] == default_max_moves(50)
