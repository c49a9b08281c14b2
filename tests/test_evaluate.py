"""Tests of the evaluation API (``msrs_torchrl.evaluation``) and ``evaluate.py``.

Tiny checkpoints are written straight from ``checkpoint.policy_state`` (an untrained 3-module
network), so nothing here trains. One subprocess runs ``evaluate.py`` end to end and one
checks the error exit; everything else runs in-process.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import scipy.stats
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MaskedCategorical

from msrs_torchrl import lattice
from msrs_torchrl.checkpoint import CheckpointError, load_policy, policy_state
from msrs_torchrl.config import (
    ConfigError,
    EvaluateConfig,
    compose_config,
    module_overrides,
    validate_evaluate_config,
)
from msrs_torchrl.evaluation import (
    EVALUATION_FORMAT,
    evaluate_policy,
    format_table,
    load_pairs_file,
    replay_states,
    run_episodes,
    t_interval,
    wilson_interval,
)
from msrs_torchrl.evaluation.run import evaluate
from msrs_torchrl.evaluation.statistics import summarise_mode
from msrs_torchrl.networks import NEG_INF, actor_network, make_actor
from msrs_torchrl.planning import shortest_path

torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"


def tiny_config(n: int = 3, max_steps: int = 6, mask: bool = True):
    return compose_config("config", [
        "modules=3", f"env.num_modules={n}", f"env.max_steps={max_steps}", "buffer.slice_len=6",
        "network.hidden_sizes=[32,32]", f"mask.enabled={str(mask).lower()}",
    ])


def write_checkpoint(path: Path, n: int = 3, seed: int = 0, extra: dict | None = None, **kwargs) -> Path:
    cfg = tiny_config(n, **kwargs)
    torch.manual_seed(seed)
    actor = make_actor(n, lattice.num_actions(n), hidden_sizes=(32, 32), masked=True)
    state = policy_state(cfg, actor_network(actor))
    state.update(extra or {})
    torch.save(state, path)
    return path


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    return write_checkpoint(tmp_path_factory.mktemp("ckpt") / "policy.pt")


def composed(*overrides: str):
    return compose_config("evaluate", overrides)


def run_in_process(checkpoint: Path, out_dir: Path, *overrides: str) -> dict:
    cfg = composed(
        f"checkpoint={checkpoint}", f"out_dir={out_dir}", "progress=false", "threads=1",
        "rounds=2", "goals=5", "latency_goals=1", "figures=false", *overrides,
    )
    return evaluate(cfg)


def run_script(*overrides: str, timeout: int = 120) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, str(ROOT / "evaluate.py"), *overrides],
        cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env,
    )


def random_batch(n: int, size: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    positions = lattice.random_configurations(n, size, g)
    goals = lattice.random_growth_goals(n, size, g)
    return TensorDict(
        {"positions": positions, "desired_goal": goals, "action_mask": lattice.valid_action_mask(positions)},
        batch_size=[size],
    )


# --------------------------------------------------------------------------- load_policy


def test_load_policy_from_the_checkpoint_alone(checkpoint):
    policy = load_policy(checkpoint)
    assert set(policy.in_keys) == {"positions", "desired_goal", "action_mask"}
    assert "action" in policy.out_keys
    assert policy.config["env"]["num_modules"] == 3 and policy.num_modules == 3
    out = policy(random_batch(3, 7))
    assert out["action"].shape == (7,) and out["action"].dtype == torch.int64


def test_greedy_action_is_the_argmax_over_valid_actions(checkpoint):
    policy = load_policy(checkpoint)
    td = random_batch(3, 512, seed=1)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = policy(td.clone())
    mask, logits, action = td["action_mask"], out["logits"], out["action"]
    assert mask.gather(1, action[:, None]).all(), "greedy picked a forbidden action"
    best_valid = logits.masked_fill(~mask, float("-inf")).amax(-1)
    assert torch.equal(logits.gather(1, action[:, None]).squeeze(1), best_valid)
    # The untrained network often prefers a forbidden action: the mask really matters here.
    assert (~mask.gather(1, logits.argmax(-1, keepdim=True))).any()
    # Repeated greedy calls agree.
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert torch.equal(policy(td.clone())["action"], action)


def test_masked_categorical_mode_with_our_neg_inf():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(1000, 49, generator=g) * 5
    mask = torch.rand(1000, 49, generator=g) < 0.2
    mask[:, -1] = True
    logits[~mask] += 100.0  # forbidden actions have the largest logits
    mode = MaskedCategorical(logits=logits, mask=mask, neg_inf=NEG_INF).mode
    assert torch.equal(mode, logits.masked_fill(~mask, float("-inf")).argmax(-1))


def test_sampled_actions_are_valid(checkpoint):
    policy = load_policy(checkpoint)
    td = random_batch(3, 256, seed=2)
    torch.manual_seed(0)
    with set_exploration_type(ExplorationType.RANDOM):
        actions = torch.stack([policy(td.clone())["action"] for _ in range(10)], dim=1)
    assert td["action_mask"].gather(1, actions).all()
    assert len(set(actions.flatten().tolist())) > 10  # really sampled


def test_module_count_mismatch_names_both_counts(checkpoint):
    with pytest.raises(ValueError, match=r"trained for 3 modules, but 4 modules were asked for"):
        load_policy(checkpoint, num_modules=4)


@pytest.mark.parametrize("kind", ["truncated", "random_bytes", "state_dict", "no_format", "empty"])
def test_corrupt_or_foreign_checkpoints(checkpoint, tmp_path, kind):
    path = tmp_path / f"{kind}.pt"
    if kind == "truncated":
        data = checkpoint.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif kind == "random_bytes":
        path.write_bytes(os.urandom(4096))
    elif kind == "state_dict":
        torch.save(torch.nn.Linear(3, 3).state_dict(), path)
    elif kind == "no_format":
        torch.save({"config": {}, "actor": {}}, path)
    else:
        path.write_bytes(b"")
    with pytest.raises(CheckpointError, match=str(path.name)):
        load_policy(path)


def test_missing_checkpoint(tmp_path):
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        load_policy(tmp_path / "nope.pt")


def test_weights_that_do_not_fit_the_config(tmp_path):
    path = write_checkpoint(tmp_path / "bad.pt")
    state = torch.load(path, weights_only=False)
    state["config"]["network"]["hidden_sizes"] = [64]
    torch.save(state, path)
    with pytest.raises(CheckpointError, match="do not fit"):
        load_policy(path)


# --------------------------------------------------------------------------- episodes and replay


def test_run_episodes_moves_and_replay_agree(checkpoint):
    policy = load_policy(checkpoint)
    n, count = 3, 40
    g = torch.Generator().manual_seed(3)
    start = lattice.line_configuration(n)
    goals = lattice.random_growth_goals(n, count, g, avoid=start)
    starts = start.expand(count, -1, -1)
    result = run_episodes(policy, starts, goals, max_steps=6, mode="sampled", seed=1)
    for i in range(count):
        taken = [a for a in result.actions[i].tolist() if a >= 0]
        states = replay_states(starts[i], taken)
        assert bool(lattice.matches_goal(states[-1], goals[i])) == bool(result.success[i])
        moved = sum(a != lattice.noop_action(n) for a in taken)
        assert int(result.moves[i]) == moved
        if result.success[i]:
            assert int(result.steps[i]) == len(taken)
            assert moved >= len(shortest_path(starts[i], goals[i]))


def test_replay_rejects_forbidden_actions():
    start = lattice.line_configuration(3)
    forbidden = int((~lattice.valid_action_mask(start)).nonzero()[0])
    with pytest.raises(ValueError, match="forbidden"):
        replay_states(start, [forbidden])
    states = replay_states(start, [forbidden], invalid_action="noop")
    assert torch.equal(states[0], states[1])


# --------------------------------------------------------------------------- statistics


def test_confidence_intervals():
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson_interval(95, 100)
    assert lo == pytest.approx(0.8882, abs=1e-3) and hi == pytest.approx(0.9785, abs=1e-3)
    lo, hi = t_interval([0.9, 1.0])
    assert (lo + hi) / 2 == pytest.approx(0.95) and hi - lo == pytest.approx(2 * 12.706 * 0.05, rel=1e-3)
    assert t_interval([0.5]) is None


@pytest.mark.parametrize("trials", [1, 7, 100, 2000])
def test_intervals_of_shares_stay_in_the_unit_interval(trials):
    # Wilson at 0, 1, n-1 and n successes: inside [0, 1], exact at the bounds, as scipy's
    for successes in sorted({0, 1, trials - 1, trials}):
        lo, hi = wilson_interval(successes, trials)
        assert 0.0 <= lo <= successes / trials <= hi <= 1.0
        ref = scipy.stats.binomtest(successes, trials).proportion_ci(0.95, method="wilson")
        assert (lo, hi) == pytest.approx((ref.low, ref.high), abs=1e-12)
    assert wilson_interval(0, trials)[0] == 0.0 and wilson_interval(trials, trials)[1] == 1.0
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(trials + 1, trials)


def test_round_success_interval_is_cut_to_the_unit_interval():
    rates = [1.0] * 19 + [0.99]  # the whole t-interval would be about [0.996, 1.001]
    lo, hi = t_interval(rates)
    assert hi > 1.0  # the mean of any values: not cut
    assert t_interval(rates, bounds=(0.0, 1.0)) == (lo, 1.0)
    assert t_interval([0.0] * 19 + [0.01], bounds=(0.0, 1.0))[0] == 0.0
    per_round = [{"success_rate": r, "success": [True] * round(100 * r) + [False] * round(100 * (1 - r)),
                  "steps": [1] * 100, "moves": [1] * 100, "time_s": 0.1} for r in rates]
    summary = summarise_mode(per_round, [{} for _ in rates], max_steps=4)["success_rate"]
    assert summary["ci95_t"] == [lo, 1.0] and summary["mean"] == pytest.approx(0.9995)
    assert 0.0 <= summary["ci95_wilson"][0] <= summary["ci95_wilson"][1] <= 1.0


# --------------------------------------------------------------------------- pairs file


def _pairs(tmp_path: Path, pairs) -> Path:
    path = tmp_path / "pairs.json"
    path.write_text(json.dumps(pairs))
    return path


LINE3 = [[0, 0, 0], [0, 1, 0], [0, -1, 0]]
L3 = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]


def test_pairs_file_round_trip(tmp_path):
    starts, goals = load_pairs_file(_pairs(tmp_path, [{"start": LINE3, "goal": L3}] * 2), num_modules=3)
    assert starts.shape == goals.shape == (2, 3, 3)


@pytest.mark.parametrize(
    "pairs, message",
    [
        ([{"start": LINE3, "goal": L3}, {"start": LINE3, "goal": [[0, 0, 0], [2, 0, 0], [0, 1, 0]]}],
         r"pair 1: goal is not face-connected"),
        ([{"start": [[0, 0, 0], [0, 1, 0]], "goal": L3}], r"pair 0: start must have shape \(\*batch, 3, 3\)"),
        ([{"start": [[1, 0, 0], [0, 0, 0], [0, 1, 0]], "goal": L3}], r"pair 0: start: module 0 must be at the origin"),
        ([{"start": LINE3, "goal": [[0, 0, 0], [0, 0, 0], [0, 1, 0]]}], r"pair 0: goal puts two modules in one cell"),
        ([{"start": LINE3, "goal": [[0, 1, 0], [0, -1, 0], [0, 0, 0]]}], r"pair 0: the goal already matches the start"),
        ([{"start": LINE3}], r'pair 0: must be an object with exactly the keys "start" and "goal"'),
        ([{"start": LINE3, "goal": [[0, 0, 0.5], [1, 0, 0], [0, 1, 0]]}], r"pair 0: goal contains non-integer"),
        ({"start": LINE3, "goal": L3}, r"non-empty JSON list"),
    ],
)
def test_bad_pairs_files(tmp_path, pairs, message):
    with pytest.raises(ValueError, match=message):
        load_pairs_file(_pairs(tmp_path, pairs), num_modules=3)


def test_pairs_file_not_json(tmp_path):
    path = tmp_path / "pairs.json"
    path.write_text("[{")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_pairs_file(path, 3)
    with pytest.raises(FileNotFoundError, match="pairs file not found"):
        load_pairs_file(tmp_path / "missing.json", 3)


# --------------------------------------------------------------------------- the protocol


def test_protocol_numbers_are_consistent(checkpoint):
    policy = load_policy(checkpoint)
    result = evaluate_policy(policy, num_modules=3, max_steps=6, rounds=3, goals=8, seed=5, latency_goals=2)
    assert len(result["rounds"]) == 3
    line = lattice.line_configuration(3)
    distinct = set()
    for info in result["rounds"]:
        goals = torch.tensor(info["goals"])
        assert not lattice.matches_goal(line.expand_as(goals), goals).any()
        for goal, best in zip(goals, info["optimal_moves"]):
            assert best == len(shortest_path(line, goal))
            distinct.add(tuple(sorted(map(tuple, goal.tolist()))))
        for mode in ("sampled", "greedy"):
            entry = info[mode]
            assert entry["success_rate"] == pytest.approx(sum(entry["success"]) / 8)
            for ok, steps, moves, best in zip(entry["success"], entry["steps"], entry["moves"], info["optimal_moves"]):
                assert (steps is None) == (not ok) and (moves is None) == (not ok)
                if ok:
                    assert best <= moves <= steps <= 6
    assert result["planner"]["distinct_plans"] == len(distinct)  # cached per distinct goal
    for mode in ("sampled", "greedy"):
        s = result["summary"][mode]
        rates = [r[mode]["success_rate"] for r in result["rounds"]]
        assert s["round_success_rates"] == rates
        assert s["success_rate"]["mean"] == pytest.approx(sum(rates) / 3)
        assert s["success_rate"]["episodes"] == 24
        assert s["success_rate"]["successes"] == sum(sum(r[mode]["success"]) for r in result["rounds"])
        lo, hi = s["success_rate"]["ci95_wilson"]
        assert lo <= s["success_rate"]["pooled"] <= hi
        assert result["latency"][mode]["goals"] == 2


def test_without_the_planner_a_lower_bound_bounds_the_gap(checkpoint):
    policy = load_policy(checkpoint)
    modes = ("sampled", "loop_free")
    exact = evaluate_policy(policy, 3, 12, rounds=2, goals=8, seed=4, modes=modes, latency_goals=0)
    bounded = evaluate_policy(policy, 3, 12, rounds=2, goals=8, seed=4, modes=modes, planner=False, latency_goals=0)
    for a, b in zip(exact["rounds"], bounded["rounds"]):
        assert a["lower_bound_moves"] is None and b["optimal_moves"] is None
        assert all(1 <= lb <= best for lb, best in zip(b["lower_bound_moves"], a["optimal_moves"]))
    for mode in modes:
        opt, bound = exact["summary"][mode]["optimality"], bounded["summary"][mode]["lower_bound"]
        assert bound["successes_compared"] == opt["successes_compared"] > 0
        assert bound["mean_ratio"] >= opt["mean_ratio"]  # moves / bound >= moves / optimum
    assert "moves / optimum at most" in format_table(bounded)


def test_above_nine_modules_the_default_compares_with_the_lower_bound(tmp_path, caplog):
    """planner=true (the default) at 14 modules: breadth-first search would not finish, so the
    evaluation says so in one log line and compares with the lower bound (and draws no planner
    figure: not drawn here, the GIFs at 14 modules take most of half a minute)."""
    import logging

    shipped = ROOT / "pretrained" / "factorised14_paper.pt"
    with caplog.at_level(logging.INFO, logger="evaluate"):
        result = run_in_process(shipped, tmp_path / "ev", "rounds=1", "goals=2", "latency_goals=0")
    assert any("does not finish above 9 modules (14 here)" in r.getMessage() for r in caplog.records)
    assert result["settings"]["planner"] is False and result["settings"]["num_modules"] == 14
    assert result["rounds"][0]["optimal_moves"] is None and len(result["rounds"][0]["lower_bound_moves"]) == 2


def test_same_seed_same_numbers(checkpoint):
    policy = load_policy(checkpoint)
    a = evaluate_policy(policy, 3, 6, rounds=2, goals=6, seed=9, planner=False, latency_goals=0)
    b = evaluate_policy(policy, 3, 6, rounds=2, goals=6, seed=9, planner=False, latency_goals=0)
    for ra, rb in zip(a["rounds"], b["rounds"]):
        assert ra["goals"] == rb["goals"]
        for mode in ("sampled", "greedy"):
            assert ra[mode]["success"] == rb[mode]["success"] and ra[mode]["actions"] == rb[mode]["actions"]


def test_uniform_goals_from_random_starts(checkpoint, tmp_path):
    result = run_in_process(checkpoint, tmp_path / "out", "goal_sampler=uniform", "start=random", "modes=[greedy]")
    starts = torch.tensor(result["rounds"][0]["starts"])
    lattice.validate_configurations(starts, 3)
    assert not (starts == lattice.line_configuration(3)).all()
    assert set(result["summary"]) == {"greedy"}
    saved = json.loads((tmp_path / "out" / "evaluation.json").read_text())
    assert saved["settings"]["goal_sampler"] == "uniform" and saved["settings"]["start"] == "random"


def test_pairs_file_through_evaluate(checkpoint, tmp_path):
    pairs = _pairs(tmp_path, [{"start": LINE3, "goal": L3}, {"start": L3, "goal": LINE3}])
    result = run_in_process(checkpoint, tmp_path / "out", f"pairs_file={pairs}")
    for info in result["rounds"]:
        assert info["goals"] == [L3, LINE3] and info["starts"] == [LINE3, L3]
        assert info["optimal_moves"] == [len(shortest_path(torch.tensor(LINE3), torch.tensor(L3)))] * 2
    assert result["settings"]["goals_per_round"] == 2


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["num_modules=4"], r"trained for 3 modules, but 4 modules were asked for"),
        (["rounds=0"], r"rounds=0"),
        (["modes=[best]"], r"modes="),
        (["goal_sampler=gaussian"], r"goal_sampler="),
        (["max_steps=0"], r"max_steps=0"),
        (["example=99", "figures=true"], r"example=99 is out of range"),
    ],
)
def test_bad_settings_fail_and_write_nothing(checkpoint, tmp_path, overrides, message):
    out = tmp_path / "out"
    out.mkdir()
    (out / "evaluation.json").write_text("previous")
    with pytest.raises(ValueError, match=message):
        run_in_process(checkpoint, out, *overrides)
    assert sorted(p.name for p in out.iterdir()) == ["evaluation.json"]
    assert (out / "evaluation.json").read_text() == "previous"


def test_bad_checkpoints_through_evaluate(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        run_in_process(tmp_path / "missing.pt", out)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(os.urandom(1000))
    with pytest.raises(CheckpointError, match="corrupt or not a torch file"):
        run_in_process(junk, out)
    assert not out.exists()


def test_no_checkpoint_given():
    with pytest.raises(ConfigError, match="no checkpoint given"):
        validate_evaluate_config(composed())


def test_training_checkpoint_and_unmasked_policy(tmp_path):
    path = write_checkpoint(tmp_path / "last.pt", mask=False, extra={"counters": {"epoch": 7}})
    result = run_in_process(path, tmp_path / "out", "modes=[sampled]")
    assert result["checkpoint"]["kind"] == "training checkpoint"
    assert result["checkpoint"]["counters"] == {"epoch": 7}
    assert result["settings"]["masked"] is False and result["settings"]["invalid_action"] == "noop"
    forced = run_in_process(path, tmp_path / "out2", "modes=[sampled]", "mask=true")
    assert forced["settings"]["masked"] is True


def test_module_alias_on_the_command_line():
    assert module_overrides(["evaluate.py", "modules=4", "env.num_modules=6", "seed=1"], key="num_modules") == [
        "evaluate.py", "num_modules=4", "num_modules=6", "seed=1",
    ]


def test_every_yaml_key_has_a_comment():
    for number, line in enumerate((CONF / "evaluate.yaml").read_text().splitlines(), 1):
        stripped = line.strip()
        if stripped and not stripped.startswith("#") and ":" in stripped and not stripped.endswith(":"):
            assert "#" in stripped, f"evaluate.yaml:{number} has no comment: {line!r}"


def test_schema_matches_yaml():
    cfg = composed("checkpoint=x.pt")
    assert set(cfg.keys()) == set(EvaluateConfig.__dataclass_fields__)


# --------------------------------------------------------------------------- evaluate.py end to end


def test_evaluate_script_end_to_end(checkpoint, tmp_path):
    out = tmp_path / "eval"
    result = run_script(
        f"checkpoint={checkpoint}", "rounds=2", "goals=6", "latency_goals=2", "threads=1",
        "progress=false", f"out_dir={out}", f"hydra.run.dir={tmp_path}/hydra",
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert "success mean +- std" in result.stdout and "greedy" in result.stdout
    data = json.loads((out / "evaluation.json").read_text())
    assert data["format"] == EVALUATION_FORMAT
    for key in ("checkpoint", "settings", "summary", "rounds", "planner", "latency", "figures", "example", "timings"):
        assert key in data, key
    assert data["checkpoint"]["path"] == str(checkpoint)
    assert data["checkpoint"]["config"]["env"]["num_modules"] == 3
    assert data["settings"]["max_steps"] == 6 and data["settings"]["max_steps_source"] == "checkpoint"
    assert data["settings"]["rounds"] == 2 and data["settings"]["goals_per_round"] == 6
    for mode in ("sampled", "greedy"):
        s = data["summary"][mode]
        per_round = [sum(r[mode]["success"]) / len(r[mode]["success"]) for r in data["rounds"]]
        assert s["round_success_rates"] == pytest.approx(per_round)
        for key in ("mean", "std", "ci95_t", "ci95_wilson", "pooled", "successes", "episodes"):
            assert key in s["success_rate"]
        assert s["timing"]["per_goal_s"] > 0
    assert data["planner"]["time_per_plan_s"] > 0
    assert all(len(r["optimal_moves"]) == 6 for r in data["rounds"])
    example = data["example"]
    assert example["policy"]["states"][0] == example["start"]
    assert len(example["planner"]["actions"]) == example["optimal_moves"]
    for name in data["figures"].values():
        path = out / name
        assert path.is_file() and path.stat().st_size > 1000
    assert {"summary", "policy_steps", "policy_animation", "planner_steps"} <= set(data["figures"])
    assert not list(out.glob(".evaluate-*"))  # no staging folder left


def test_evaluate_script_error_exit(checkpoint, tmp_path, run_script_in_process):
    out = tmp_path / "eval"
    out.mkdir()
    (out / "evaluation.json").write_text("previous")
    result = run_script_in_process(
        "evaluate", f"checkpoint={checkpoint}", "modules=5", f"out_dir={out}", f"hydra.run.dir={tmp_path}/hydra",
        "threads=1",
    )
    assert result.returncode == 2
    assert not (tmp_path / "hydra").exists()  # no empty run directory left behind
    assert "error: checkpoint" in result.stderr and "trained for 3 modules, but 5 modules" in result.stderr
    assert "Traceback" not in result.stderr
    assert (out / "evaluation.json").read_text() == "previous"
