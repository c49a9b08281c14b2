"""Loading trained policies, running them on batches of start/goal pairs, and the paper's
test protocol (rounds of goals, success statistics, comparison with the exact planner).

Public API:

* :func:`load_policy` -- a trained policy from a checkpoint alone, as a TensorDict module;
* :func:`run_episodes` -- one episode per (start, goal) pair, all pairs as one batch;
* :func:`replay_states` -- the configurations visited by a list of global actions;
* :func:`load_pairs_file` -- validated start/goal pairs from a JSON file;
* :func:`evaluate_policy` -- the whole protocol, returning a JSON-ready dict;
* :func:`wilson_interval`, :func:`t_interval` -- the confidence intervals it reports;
* :class:`EvaluateConfig` -- the schema of ``conf/evaluate.yaml`` (``evaluate.py``).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from msrs_torchrl import lattice
from msrs_torchrl.env import GOAL_SAMPLERS, MSRSEnv
from msrs_torchrl.models import make_actor

__all__ = [
    "load_policy",
    "policy_from_state",
    "run_episodes",
    "EpisodeResults",
    "replay_states",
    "load_pairs_file",
    "evaluate_policy",
    "wilson_interval",
    "t_interval",
    "EvaluateConfig",
    "validate_evaluate_config",
    "register_evaluate_config",
    "EVALUATION_FORMAT",
    "MODES",
]

#: ``format`` field of the JSON written by ``evaluate.py``.
EVALUATION_FORMAT = "msrs-torchrl/evaluation-v1"
#: Action selection at test time: ``sampled`` from the policy (what the published code does)
#: or ``greedy``, the most probable valid action (``ExplorationType.DETERMINISTIC``).
MODES = ("sampled", "greedy")


# --------------------------------------------------------------------------- loading


def load_policy(
    path, device: str = "cpu", num_modules: int | None = None, masked: bool = True
) -> TensorDictModuleBase:
    """A trained policy from a checkpoint or policy file, as a TensorDict module.

    It reads ``positions``, ``desired_goal`` and ``action_mask`` (batched) and writes
    ``action``: sampled under ``ExplorationType.RANDOM`` and the most probable valid action
    under ``ExplorationType.DETERMINISTIC`` (``torchrl.envs.utils.set_exploration_type``).
    The resolved training config is attached as ``policy.config`` (a dict). Pass
    ``num_modules`` to check that the checkpoint was trained for that many modules.
    ``masked=False`` gives the unmasked actor (reads no ``action_mask``; it may pick
    forbidden moves), for policies trained without the mask.

    Raises ``FileNotFoundError`` for a missing file, :class:`~msrs_torchrl.training.CheckpointError`
    (a ``ValueError``) for a corrupt or foreign file, and ``ValueError`` naming both counts
    for a module-count mismatch.
    """
    from msrs_torchrl.training import load_checkpoint

    return policy_from_state(load_checkpoint(path), path, device, num_modules, masked)


def policy_from_state(
    state: dict, path="<checkpoint>", device: str = "cpu", num_modules: int | None = None, masked: bool = True
) -> TensorDictModuleBase:
    """:func:`load_policy` for a checkpoint dict already read by ``training.load_checkpoint``."""
    from msrs_torchrl.training import CheckpointError

    cfg = state["config"]
    try:
        n = int(cfg["env"]["num_modules"])
        net = cfg["network"]
        hidden_sizes = tuple(int(h) for h in net["hidden_sizes"])
        layer_norm, inputs = bool(net["layer_norm"]), str(net["inputs"])
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"checkpoint {path}: its config lacks or mangles {err}") from err
    if num_modules is not None and n != num_modules:
        raise ValueError(
            f"checkpoint {path} was trained for {n} modules, but {num_modules} modules were asked for"
        )
    policy = make_actor(
        n,
        lattice.num_actions(n),
        hidden_sizes=hidden_sizes,
        layer_norm=layer_norm,
        inputs=inputs,
        masked=masked,
    )
    network = policy.module[0].module
    try:
        network.load_state_dict(state["actor"])
    except (RuntimeError, TypeError, AttributeError) as err:
        raise CheckpointError(f"checkpoint {path}: actor weights do not fit its config: {err}") from err
    policy.config = cfg
    policy.num_modules = n
    return policy.to(device).eval()


# --------------------------------------------------------------------------- episodes


@dataclass
class EpisodeResults:
    """Per pair: success, steps to success (``max_steps + 1`` if none), the actions taken
    (``-1`` after success), and ``moves``: the steps that changed the configuration (a
    no-op, or a forbidden action ignored under ``invalid_action="noop"``, is not a move),
    counted up to success or the step limit."""

    success: torch.Tensor
    steps: torch.Tensor
    actions: torch.Tensor
    moves: torch.Tensor | None = None

    @property
    def success_rate(self) -> float:
        return float(self.success.float().mean())


@torch.no_grad()
def run_episodes(
    policy,
    starts: torch.Tensor,
    goals: torch.Tensor,
    max_steps: int,
    greedy: bool = False,
    seed: int = 0,
    device: str = "cpu",
    invalid_action: str = "raise",
) -> EpisodeResults:
    """Run one episode per (start, goal) pair, all pairs as one batch; ``starts`` and ``goals``
    are ``(N, n, 3)``. A pair counts as a success if it matches its goal within
    ``max_steps`` steps; its later steps are not used. ``invalid_action="noop"`` evaluates a
    policy trained without the mask under the rules it was trained with. ``seed`` seeds
    torch's global generator, which the sampled actions use."""
    num = starts.shape[0]
    n = starts.shape[-2]
    env = MSRSEnv(num_modules=n, batch_size=(num,), max_steps=max_steps, seed=seed, invalid_action=invalid_action)
    td = env.reset(TensorDict({"positions": starts, "desired_goal": goals}, batch_size=[num]))
    torch.manual_seed(seed)
    success = torch.zeros(num, dtype=torch.bool)
    steps = torch.full((num,), max_steps + 1, dtype=torch.int64)
    moves = torch.zeros(num, dtype=torch.int64)
    actions = torch.full((num, max_steps), -1, dtype=torch.int64)
    mode = ExplorationType.DETERMINISTIC if greedy else ExplorationType.RANDOM
    with set_exploration_type(mode):
        for t in range(max_steps):
            active = ~success
            previous = td["positions"]
            td = policy(td.to(device)).to("cpu")
            # Finished pairs take the always-valid no-op so they stay on their goal.
            action = torch.where(active, td["action"], lattice.noop_action(n))
            td["action"] = action
            actions[:, t] = torch.where(active, action, -1)
            td = env.step(td)["next"]
            moves += ((td["positions"] != previous).flatten(1).any(-1) & active).long()
            reached = td["terminated"].squeeze(-1) & active
            steps[reached] = t + 1
            success |= reached
            if success.all():
                break
    return EpisodeResults(success=success, steps=steps, actions=actions, moves=moves)


def replay_states(start, actions, invalid_action: str = "raise") -> torch.Tensor:
    """The configurations ``(T + 1, n, 3)`` visited from ``start (n, 3)`` by global
    ``actions`` (a list or 1-D tensor; entries ``< 0`` -- the padding of
    :attr:`EpisodeResults.actions` -- end the replay). A forbidden action raises
    ``ValueError`` (``invalid_action="raise"``) or leaves the configuration unchanged
    (``"noop"``, as ``MSRSEnv`` does)."""
    current = lattice.validate_configurations(start, torch.as_tensor(start).shape[-2], "start")
    if current.dim() != 2:
        raise ValueError(f"start must be one configuration (n, 3), got shape {tuple(current.shape)}")
    n = current.shape[0]
    states = [current]
    for t, action in enumerate(torch.as_tensor(actions, dtype=torch.int64).reshape(-1).tolist()):
        if action < 0:
            break
        if action >= lattice.num_actions(n):
            raise ValueError(f"action {action} at step {t} is out of range [0, {lattice.num_actions(n)})")
        if not bool(lattice.valid_action_mask(current)[action]):
            if invalid_action == "raise":
                raise ValueError(f"action {action} at step {t} is forbidden in the configuration {current.tolist()}")
            states.append(current)
            continue
        current = lattice.apply_actions(current, torch.tensor(action))
        states.append(current)
    return torch.stack(states)


def load_pairs_file(path, num_modules: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Start/goal pairs from a JSON file: a list of ``{"start": [[x, y, z], ...], "goal": [...]}``.

    Each start must be a valid configuration with module 0 (its first cell) at the origin,
    each goal ``n`` face-connected cells containing the origin, of ``num_modules`` modules
    when given (else the first pair's count). Returns ``starts, goals`` as int64
    ``(P, n, 3)``. Raises ``FileNotFoundError`` or ``ValueError`` naming the pair index and
    the problem (a goal that already matches its start is an error too).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pairs file not found: {path}")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"pairs file {path} is not valid JSON: {err}") from err
    if not isinstance(data, list) or not data:
        raise ValueError(f'pairs file {path} must hold a non-empty JSON list of {{"start": ..., "goal": ...}} objects')
    starts, goals = [], []
    for index, pair in enumerate(data):
        where = f"pairs file {path}, pair {index}"
        if not isinstance(pair, dict) or set(pair) != {"start", "goal"}:
            got = sorted(pair) if isinstance(pair, dict) else type(pair).__name__
            raise ValueError(f'{where}: must be an object with exactly the keys "start" and "goal", got {got}')
        for key in ("start", "goal"):
            value = pair[key]
            if not isinstance(value, list) or not value:
                raise ValueError(f"{where}: {key} must be a non-empty list of [x, y, z] cells")
        if num_modules is None:
            num_modules = len(pair["start"])
        try:
            start = lattice.validate_configurations(pair["start"], num_modules, "start")
            goal = lattice.validate_configurations(pair["goal"], num_modules, "goal", require_module0_at_origin=False)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{where}: {err}") from err
        if start.dim() != 2 or goal.dim() != 2:
            raise ValueError(f"{where}: start and goal must each be one list of {num_modules} cells")
        if bool(lattice.matches_goal(start, goal)):
            raise ValueError(f"{where}: the goal already matches the start")
        starts.append(start)
        goals.append(goal)
    return torch.stack(starts), torch.stack(goals)


# --------------------------------------------------------------------------- statistics


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (all episodes pooled)."""
    if trials <= 0:
        return (float("nan"), float("nan"))
    from scipy.stats import norm

    z = float(norm.ppf(0.5 + confidence / 2))
    p = successes / trials
    denominator = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return (max(0.0, centre - half), min(1.0, centre + half))


def t_interval(values, confidence: float = 0.95) -> tuple[float, float] | None:
    """Student-t interval for the mean of per-round values (None for fewer than 2 rounds)."""
    values = [float(v) for v in values]
    if len(values) < 2:
        return None
    from scipy.stats import t

    mean = sum(values) / len(values)
    std = math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1))
    half = float(t.ppf(0.5 + confidence / 2, len(values) - 1)) * std / math.sqrt(len(values))
    return (mean - half, mean + half)


def _mean(values) -> float | None:
    values = list(values)
    return float(sum(values) / len(values)) if values else None


def _std(values) -> float | None:
    values = [float(v) for v in values]
    if len(values) < 2:
        return 0.0 if values else None
    mean = sum(values) / len(values)
    return math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1))


# --------------------------------------------------------------------------- configuration


@dataclass
class EvaluateConfig:
    """Schema of ``conf/evaluate.yaml``; see the comments there."""

    checkpoint: str = "???"
    num_modules: Any = None  # Optional[int]; Any so that a quoted "3" is accepted and checked below
    rounds: int = 20
    goals: int = 100
    max_steps: Any = None
    seed: int = 0
    goal_sampler: str = "growth"
    start: str = "line"
    pairs_file: Any = None
    modes: list[str] = field(default_factory=lambda: list(MODES))
    mask: Any = None
    planner: bool = True
    latency_goals: int = 10
    figures: bool = True
    planner_figure: bool = True
    example: Any = None
    out_dir: Any = None
    device: str = "cpu"
    threads: int = 0
    progress: bool = True


def register_evaluate_config() -> None:
    """Register :class:`EvaluateConfig` as ``evaluate_schema`` for ``conf/evaluate.yaml``."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="evaluate_schema", node=EvaluateConfig)


def _optional_int(value, key: str, minimum: int) -> int | None:
    from msrs_torchrl.config import ConfigError

    if value is None:
        return None
    try:
        number = int(str(value))
    except ValueError:
        raise ConfigError(f"invalid config value {key}={value!r}: must be null or an integer >= {minimum}") from None
    if number < minimum:
        raise ConfigError(f"invalid config value {key}={value!r}: must be null or an integer >= {minimum}")
    return number


def validate_evaluate_config(cfg) -> dict:
    """Check an :class:`EvaluateConfig` (or its DictConfig); return it as a plain dict with
    ``num_modules``, ``max_steps`` and ``example`` as ints or None. Raises ``ConfigError``."""
    from omegaconf import DictConfig, OmegaConf

    from msrs_torchrl.config import ConfigError

    c = OmegaConf.to_container(cfg if isinstance(cfg, DictConfig) else OmegaConf.structured(cfg), resolve=True)

    def check(ok: bool, key: str, rule: str) -> None:
        if not ok:
            raise ConfigError(f"invalid config value {key}={c[key]!r}: {rule}")

    if c["checkpoint"] in ("???", None, ""):
        raise ConfigError("no checkpoint given: run `python evaluate.py checkpoint=<policy.pt or checkpoints/last.pt>`")
    c["num_modules"] = _optional_int(c["num_modules"], "num_modules", 2)
    c["max_steps"] = _optional_int(c["max_steps"], "max_steps", 1)
    c["example"] = _optional_int(c["example"], "example", 0)
    check(c["rounds"] >= 1, "rounds", "must be >= 1")
    check(c["goals"] >= 1, "goals", "must be >= 1")
    check(c["goal_sampler"] in GOAL_SAMPLERS, "goal_sampler", f"must be one of {GOAL_SAMPLERS}")
    check(c["start"] in ("line", "random"), "start", "must be one of ('line', 'random')")
    check(len(c["modes"]) >= 1 and all(m in MODES for m in c["modes"]) and len(set(c["modes"])) == len(c["modes"]),
          "modes", f"must be a non-empty list of distinct values from {MODES}")
    check(c["mask"] in (None, True, False), "mask", "must be null (as trained), true or false")
    check(c["latency_goals"] >= 0, "latency_goals", "must be >= 0")
    check(c["threads"] >= 0, "threads", "must be >= 0 (0: torch's default)")
    check(c["device"] == "cpu" or str(c["device"]).startswith(("cuda", "mps")), "device", "must be cpu, cuda[:i] or mps")
    return c


# --------------------------------------------------------------------------- the protocol


def _cell_set_key(cells: torch.Tensor) -> tuple[int, ...]:
    return tuple(lattice.cell_keys(cells).sort().values.tolist())


class OptimalLengths:
    """Shortest plan lengths from the exact planner (``planner.shortest_path``), cached per
    distinct (start cell set, goal cell set): with module 0 at the origin, the length
    depends on the cell sets only, not on the labels of modules 1..n-1. ``plan_times``:
    the wall time of every plan actually computed."""

    def __init__(self):
        self.cache: dict[tuple, int] = {}
        self.plan_times: list[float] = []

    def length(self, start: torch.Tensor, goal: torch.Tensor) -> int:
        from msrs_torchrl.planner import shortest_path

        key = (_cell_set_key(start), _cell_set_key(goal))
        if key not in self.cache:
            began = time.perf_counter()
            self.cache[key] = len(shortest_path(start, goal))
            self.plan_times.append(time.perf_counter() - began)
        return self.cache[key]

    def lengths(self, starts: torch.Tensor, goals: torch.Tensor) -> list[int]:
        return [self.length(s, g) for s, g in zip(starts, goals)]


def _draw_round(n: int, count: int, generator: torch.Generator, goal_sampler: str, start: str):
    if start == "random":
        starts = lattice.random_configurations(n, count, generator=generator)
    else:
        starts = lattice.line_configuration(n).expand(count, -1, -1).clone()
    sampler = lattice.random_growth_goals if goal_sampler == "growth" else lattice.uniform_shape_goals
    goals = sampler(n, count, generator=generator, avoid=starts)
    return starts, goals


def _summarise(per_round: list[dict], rounds: list[dict], max_steps: int) -> dict:
    rates = [r["success_rate"] for r in per_round]
    successes = sum(sum(r["success"]) for r in per_round)
    episodes = sum(len(r["success"]) for r in per_round)
    steps, moves, optimal, ratios, optimal_hits = [], [], [], [], []
    for result, info in zip(per_round, rounds):
        for i, ok in enumerate(result["success"]):
            if not ok:
                continue
            steps.append(result["steps"][i])
            moves.append(result["moves"][i])
            if info.get("optimal_moves") is not None:
                best = info["optimal_moves"][i]
                optimal.append(best)
                ratios.append(result["moves"][i] / best)
                optimal_hits.append(result["moves"][i] == best)
    t_ci = t_interval(rates)
    summary = {
        "round_success_rates": rates,
        "success_rate": {
            "mean": _mean(rates),
            "std": _std(rates),
            "ci95_t": list(t_ci) if t_ci is not None else None,
            "pooled": successes / episodes,
            "ci95_wilson": list(wilson_interval(successes, episodes)),
            "successes": successes,
            "episodes": episodes,
        },
        "steps_on_success": {"mean": _mean(steps), "max": max(steps) if steps else None},
        "moves_on_success": {"mean": _mean(moves), "max": max(moves) if moves else None},
        "timing": {
            "batch_time_s": [r["time_s"] for r in per_round],
            "per_goal_s": sum(r["time_s"] for r in per_round) / episodes,
        },
    }
    if optimal:
        summary["optimality"] = {
            "successes_compared": len(optimal),
            "mean_ratio": _mean(ratios),
            "max_ratio": max(ratios),
            "mean_moves": _mean(moves),
            "mean_optimal": _mean(optimal),
            "optimal_fraction": _mean(optimal_hits),
        }
    else:
        summary["optimality"] = None
    return summary


def evaluate_policy(
    policy,
    num_modules: int,
    max_steps: int,
    rounds: int = 20,
    goals: int = 100,
    seed: int = 0,
    goal_sampler: str = "growth",
    start: str = "line",
    pairs: tuple[torch.Tensor, torch.Tensor] | None = None,
    modes=MODES,
    planner: bool = True,
    latency_goals: int = 10,
    invalid_action: str = "raise",
    device: str = "cpu",
    progress: bool = False,
) -> dict:
    """The paper's test protocol: ``rounds`` rounds of ``goals`` goals, each run with every
    action-selection mode in ``modes`` on the same goals, optionally next to the exact
    planner. Returns a JSON-ready dict (``evaluate.py`` adds the checkpoint and figures):

    * ``rounds``: per round its ``seed`` (of the sampled actions), ``starts``, ``goals``,
      ``optimal_moves`` (or None), and per mode ``success``, ``steps`` and ``moves`` per goal
      (steps/moves are None for failures), ``success_rate`` and ``time_s`` (batched run);
    * ``summary``: per mode the per-round rates, their mean, std (ddof 1) and 95 %
      t-interval over rounds, the pooled rate with its 95 % Wilson interval over all
      episodes, steps and moves on successes, the optimality gap against the planner, and
      time per goal;
    * ``planner``: distinct plans computed, time per plan;
    * ``latency``: single-goal plan time of the policy (one goal per batch) per mode.

    ``pairs`` (``starts, goals`` of ``(P, n, 3)``) replaces the generated goals: every round
    runs all pairs (rounds then differ only in the sampled actions).
    """
    import tqdm

    generator = torch.Generator().manual_seed(int(seed))
    cache = OptimalLengths() if planner else None
    round_info: list[dict] = []
    per_mode: dict[str, list[dict]] = {m: [] for m in modes}
    bar = tqdm.tqdm(range(rounds), desc="rounds", disable=not progress)
    for r in bar:
        if pairs is not None:
            starts, round_goals = pairs
        else:
            starts, round_goals = _draw_round(num_modules, goals, generator, goal_sampler, start)
        round_seed = int(seed) * 1000 + r + 1
        info = {
            "round": r,
            "seed": round_seed,
            "starts": starts.tolist(),
            "goals": round_goals.tolist(),
            "optimal_moves": cache.lengths(starts, round_goals) if cache is not None else None,
        }
        for mode in modes:
            began = time.perf_counter()
            result = run_episodes(
                policy, starts, round_goals, max_steps, greedy=mode == "greedy", seed=round_seed,
                device=device, invalid_action=invalid_action,
            )
            elapsed = time.perf_counter() - began
            ok = result.success.tolist()
            entry = {
                "success": ok,
                "steps": [int(s) if o else None for s, o in zip(result.steps.tolist(), ok)],
                "moves": [int(m) if o else None for m, o in zip(result.moves.tolist(), ok)],
                "actions": result.actions.tolist(),
                "success_rate": result.success_rate,
                "time_s": elapsed,
            }
            per_mode[mode].append(entry)
            info[mode] = entry
        round_info.append(info)
        bar.set_postfix({m: f"{per_mode[m][-1]['success_rate']:.3f}" for m in modes})
    bar.close()

    summary = {m: _summarise(per_mode[m], round_info, max_steps) for m in modes}
    latency = {}
    if latency_goals:
        first = round_info[0]
        count = min(latency_goals, len(first["goals"]))
        for mode in modes:
            times = []
            for i in range(count):
                s = torch.tensor(first["starts"][i])[None]
                g = torch.tensor(first["goals"][i])[None]
                began = time.perf_counter()
                run_episodes(policy, s, g, max_steps, greedy=mode == "greedy", seed=i,
                             device=device, invalid_action=invalid_action)
                times.append(time.perf_counter() - began)
            times.sort()
            latency[mode] = {"goals": count, "mean_s": _mean(times), "median_s": times[len(times) // 2]}
    planner_info = None
    if cache is not None:
        optimal_all = [m for info in round_info for m in info["optimal_moves"]]
        planner_info = {
            "distinct_plans": len(cache.plan_times),
            "time_per_plan_s": _mean(cache.plan_times),
            "total_time_s": sum(cache.plan_times),
            "mean_optimal_moves": _mean(optimal_all),
            "max_optimal_moves": max(optimal_all),
            "optimal_exceeds_max_steps": sum(m > max_steps for m in optimal_all),
        }
    return {
        "rounds": round_info,
        "summary": summary,
        "planner": planner_info,
        "latency": latency,
    }


def format_table(result: dict) -> str:
    """The terminal table of an evaluation result (``evaluate_policy``'s dict, or the JSON)."""
    settings = result.get("settings", {})
    lines = []
    if settings:
        lines.append(
            f"{settings.get('num_modules')} modules, {settings.get('rounds')} rounds x "
            f"{settings.get('goals_per_round')} goals, max_steps={settings.get('max_steps')}, "
            f"goals={settings.get('goal_source')}, seed={settings.get('seed')}"
        )
    header = (
        f"{'mode':<8} {'success mean +- std':>20} {'95% CI (t, rounds)':>20} {'95% CI (Wilson)':>17} "
        f"{'steps':>6} {'moves/opt':>10} {'=opt':>6} {'ms/goal':>8} {'ms/1 goal':>10}"
    )
    lines += [header, "-" * len(header)]
    for mode, s in result["summary"].items():
        rate = s["success_rate"]
        t_ci = rate["ci95_t"]
        t_text = f"[{t_ci[0]:.3f}, {t_ci[1]:.3f}]" if t_ci else "n/a"
        w = rate["ci95_wilson"]
        opt = s.get("optimality")
        ratio = f"{opt['mean_ratio']:.3f}" if opt else "n/a"
        hits = f"{opt['optimal_fraction']:.2f}" if opt else "n/a"
        steps = s["steps_on_success"]["mean"]
        latency = result.get("latency", {}).get(mode)
        latency_text = f"{1000 * latency['median_s']:.2f}" if latency else "n/a"
        steps_text = "n/a" if steps is None else f"{steps:.2f}"
        wilson_text = f"[{w[0]:.3f}, {w[1]:.3f}]"
        lines.append(
            f"{mode:<8} {rate['mean']:>11.4f} +- {rate['std']:<6.4f} {t_text:>20} "
            f"{wilson_text:>17} {steps_text:>6} "
            f"{ratio:>10} {hits:>6} {1000 * s['timing']['per_goal_s']:>8.3f} {latency_text:>10}"
        )
    for mode, s in result["summary"].items():
        opt = s.get("optimality")
        if opt:
            lines.append(
                f"{mode}: mean moves {opt['mean_moves']:.3f} vs mean optimal {opt['mean_optimal']:.3f} "
                f"over {opt['successes_compared']} successes (ratio max {opt['max_ratio']:.2f})"
            )
        lines.append(f"{mode} per-round success: " + " ".join(f"{r:.2f}" for r in s["round_success_rates"]))
    planner = result.get("planner")
    if planner:
        lines.append(
            f"planner: {planner['distinct_plans']} distinct plans, {1000 * planner['time_per_plan_s']:.2f} ms/plan, "
            f"mean optimal {planner['mean_optimal_moves']:.3f} moves (max {planner['max_optimal_moves']})"
        )
    return "\n".join(lines)
