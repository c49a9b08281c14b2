"""Peers side by side: sb3-contrib's MaskablePPO and SB3's DQN + HER through the Gymnasium
views, against this project's pipeline, for the same wall-clock budget on the same task,
judged by the same evaluation code on the same fresh goals.

    pip install -e ".[peers]"
    python experiments/peers.py --modules 4 --budget-min 10
    python experiments/peers.py --modules 6 --budget-min 10 --methods ours maskable_ppo
    python experiments/peers.py --modules 4 --budget-min 2 --points 2 --goals 200   # a quick look

Every method trains on 1 torch thread from scratch, on the paper's task (from the line to
random-growth goals; ``--protocol general``: random starts to uniform goals), with the
preset's horizon. Its clock counts training only: at ``--points`` evenly spaced moments of the
budget, training pauses and the policy is evaluated on the same ``--goals`` fresh start/goal
pairs by :func:`msrs_torchrl.evaluation.run_episodes` (sampled: the policy's own sampling,
DQN's epsilon-greedy; deterministic: the most probable / highest-value action), then resumes.

* ``ours``: ``train.py``'s pipeline (discrete SAC + HER + mask, the preset), stopped by
  ``time_limit_min`` (``msrs_torchrl.training.train``).
* ``maskable_ppo``: ``MaskablePPO("MultiInputPolicy")`` with its defaults on 16
  ``msrs_torchrl/MSRS-v0`` environments (SB3's ``DummyVecEnv``); masks from ``action_masks()``.
* ``dqn_her``: ``DQN("MultiInputPolicy")`` with ``HerReplayBuffer`` (future, 4 goals a
  transition, ``copy_info_dict=True``) on ``msrs_torchrl/MSRSGoal-v0``; SB3's DQN has no mask:
  its invalid actions are no-ops that cost the no-op reward, in training and evaluation.

Prints a Markdown table (method, env steps, gradient steps, wall time, success sampled /
deterministic, the first evaluated moment with >= 90%) and writes ``--out``/peers_m{n}.json
and peers_m{n}.png (success against training wall time; ``--replot JSON`` redraws it).
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, exploration_type

from msrs_torchrl.config import PROTOCOLS, compose_config, validate_config
from msrs_torchrl.config.cli import existing_file, module_preset
from msrs_torchrl.evaluation import draw_pairs, run_episodes
from msrs_torchrl.figures.style import plt, save_figure
from msrs_torchrl.training import train

ROOT = Path(__file__).resolve().parents[1]
METHODS = ("ours", "maskable_ppo", "dqn_her")
LABELS = {"ours": "ours (SAC + HER + mask)", "maskable_ppo": "MaskablePPO (sb3-contrib)", "dqn_her": "DQN + HER (SB3)"}
TARGET = 0.9


class Evaluator:
    """Success rates of a policy on fixed pairs, sampled and deterministic."""

    def __init__(self, num_modules: int, max_steps: int, goals: int, seed: int, protocol: str):
        start, sampler = PROTOCOLS[protocol]
        self.starts, self.goals = draw_pairs(num_modules, goals, torch.Generator().manual_seed(seed), sampler, start)
        self.max_steps = max_steps
        self.seed = seed

    def __call__(self, policy) -> dict[str, float]:
        out = {}
        for mode, name in (("sampled", "sampled"), ("greedy", "deterministic")):
            result = run_episodes(policy, self.starts, self.goals, self.max_steps, mode=mode, seed=self.seed,
                                  invalid_action="noop")
            out[name] = result.success_rate
        return out


class SB3Policy:
    """An SB3 model as a TensorDict policy for :func:`run_episodes`: observations from the
    tensordict in the model's own keys, ``deterministic`` unless TorchRL's exploration type
    is random, the mask passed to models that take one."""

    def __init__(self, model, masked: bool):
        self.model = model
        self.masked = masked
        self.keys = list(model.observation_space.spaces)

    def __call__(self, td):
        source = {"positions": td["positions"], "observation": td["positions"], "achieved_goal": td["positions"],
                  "desired_goal": td["desired_goal"], "action_mask": td["action_mask"].to(torch.int8)}
        obs = {key: source[key].numpy() for key in self.keys}
        deterministic = exploration_type() != ExplorationType.RANDOM
        kwargs = {"action_masks": td["action_mask"].numpy()} if self.masked else {}
        action, _ = self.model.predict(obs, deterministic=deterministic, **kwargs)
        td["action"] = torch.as_tensor(action, dtype=torch.int64).reshape(td.batch_size)
        return td


class Schedule:
    """Training-only clock with evaluation points; ``tick()`` evaluates when a point is due
    (its time is left out) and says whether the budget is spent."""

    def __init__(self, budget_s: float, points: int, evaluate, counts):
        self.budget_s = budget_s
        self.due = [budget_s * (k + 1) / points for k in range(points)]
        self.evaluate, self.counts = evaluate, counts
        self.began = time.perf_counter()
        self.paused = 0.0
        self.curve: list[dict] = []

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.began - self.paused

    def tick(self) -> bool:
        if self.due and self.elapsed >= self.due[0]:
            self.record()
        return self.elapsed < self.budget_s

    def record(self) -> None:
        wall = self.elapsed
        while self.due and wall >= self.due[0]:
            self.due.pop(0)
        paused = time.perf_counter()
        self.curve.append({"wall_s": wall, **self.counts(), **self.evaluate()})
        print(f"    {wall / 60:5.1f} min: {self.curve[-1]}", flush=True)
        self.paused += time.perf_counter() - paused


def run_ours(n: int, budget_s: float, points: int, evaluator: Evaluator, seed: int, protocol: str) -> dict:
    start, sampler = PROTOCOLS[protocol]
    cfg = compose_config("config", [f"modules={n}", f"seed={seed}", "threads=1", "logger.progress=false",
                                    "logger.backend=none", "eval.goals=0", f"env.start={start}", f"env.goal_sampler={sampler}",
                                    "epochs=100000", f"time_limit_min={budget_s / 60}"])
    validate_config(cfg)
    state = {}
    schedule = Schedule(budget_s, points, lambda: evaluator(state["policy"]),
                        lambda: {"env_steps": state["counters"].frames, "gradient_steps": state["counters"].gradient_steps})

    def on_epoch(counters, policy):
        state["counters"], state["policy"] = counters, policy
        # train()'s own clock (counters.wall_time) already leaves this hook's time out
        schedule.paused = time.perf_counter() - schedule.began - counters.wall_time
        schedule.tick()

    with tempfile.TemporaryDirectory() as tmp:
        results = train(cfg, Path(tmp), on_epoch=on_epoch)
    if schedule.due:  # the last epoch ended the budget before the last point was recorded
        schedule.paused = time.perf_counter() - schedule.began - results["train_wall_time_s"]
        schedule.record()
    return {"env_steps": results["frames"], "gradient_steps": results["gradient_steps"],
            "wall_s": results["train_wall_time_s"], "curve": schedule.curve}


def _sb3_callback(schedule: Schedule):
    from stable_baselines3.common.callbacks import BaseCallback

    class Budget(BaseCallback):
        def _on_step(self) -> bool:
            return schedule.tick()

    return Budget()


def run_maskable_ppo(n: int, max_steps: int, budget_s: float, points: int, evaluator: Evaluator, seed: int, protocol: str) -> dict:
    from sb3_contrib import MaskablePPO
    from stable_baselines3.common.env_util import make_vec_env

    start, sampler = PROTOCOLS[protocol]
    env = make_vec_env("msrs_torchrl/MSRS-v0", n_envs=16, seed=seed,
                       env_kwargs=dict(num_modules=n, max_steps=max_steps, start=start, goal_sampler=sampler, invalid_action="raise"))
    model = MaskablePPO("MultiInputPolicy", env, seed=seed, verbose=0, device="cpu")
    rollout = model.n_steps * model.n_envs
    per_rollout = model.n_epochs * math.ceil(rollout / model.batch_size)
    counts = lambda: {"env_steps": model.num_timesteps, "gradient_steps": (model.num_timesteps // rollout) * per_rollout}  # noqa: E731
    schedule = Schedule(budget_s, points, lambda: evaluator(SB3Policy(model, masked=True)), counts)
    model.learn(total_timesteps=10**10, callback=_sb3_callback(schedule))
    if schedule.due:
        schedule.record()
    return {**counts(), "wall_s": schedule.elapsed, "curve": schedule.curve}


def run_dqn_her(n: int, max_steps: int, budget_s: float, points: int, evaluator: Evaluator, seed: int, protocol: str) -> dict:
    import gymnasium
    from stable_baselines3 import DQN, HerReplayBuffer

    start, sampler = PROTOCOLS[protocol]
    env = gymnasium.make("msrs_torchrl/MSRSGoal-v0", num_modules=n, max_steps=max_steps, start=start, goal_sampler=sampler, seed=seed)
    model = DQN(
        "MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future", copy_info_dict=True),
        buffer_size=100_000, learning_starts=1_000, seed=seed, verbose=0, device="cpu",
    )
    counts = lambda: {"env_steps": model.num_timesteps, "gradient_steps": model._n_updates}  # noqa: E731
    schedule = Schedule(budget_s, points, lambda: evaluator(SB3Policy(model, masked=False)), counts)
    model.learn(total_timesteps=10**10, callback=_sb3_callback(schedule))
    if schedule.due:
        schedule.record()
    return {**counts(), "wall_s": schedule.elapsed, "curve": schedule.curve}


def plot_peers(results: dict, n: int, protocol: str, goals: int, out_path: Path) -> Path:
    """Success against training wall time, measured points only, for every method."""
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for i, (method, r) in enumerate(results.items()):
        minutes = [p["wall_s"] / 60 for p in r["curve"]]
        for key, style in (("sampled", "-"), ("deterministic", "--")):
            ax.plot(minutes, [100 * p[key] for p in r["curve"]], style, marker="o", color=f"C{i}",
                    label=f"{LABELS[method]}, {key}")
    ax.axhline(100 * TARGET, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("training wall time (min, 1 thread)")
    ax.set_ylabel(f"success on {goals} fresh pairs (%)")
    ax.set_title(f"{n} modules, {protocol} protocol: success against training time")
    ax.set_xlim(left=0)
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, out_path)


def first_reaching(curve: list[dict], target: float) -> str:
    for point in curve:
        best = max(point["sampled"], point["deterministic"])
        if best >= target:
            return f"{point['wall_s'] / 60:.1f} min"
    return "not reached"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modules", type=module_preset, default=4, help="a preset of conf/modules/")
    parser.add_argument("--budget-min", type=float, default=10.0, help="training wall time per method (minutes)")
    parser.add_argument("--points", type=int, default=5, help="evaluations along the budget")
    parser.add_argument("--goals", type=int, default=1000, help="fresh start/goal pairs of every evaluation")
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    parser.add_argument("--protocol", choices=tuple(PROTOCOLS), default="paper")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    parser.add_argument("--replot", type=existing_file, metavar="JSON", help="redraw the figure of an earlier run's JSON and exit")
    args = parser.parse_args()
    if args.replot is not None:
        saved = json.loads(args.replot.read_text())
        st = saved["settings"]
        print(plot_peers(saved["results"], st["modules"], st["protocol"], st["goals"], args.replot.with_suffix(".png")))
        return
    if args.budget_min <= 0 or args.points < 1 or args.goals < 1:
        parser.error("--budget-min must be > 0, --points and --goals >= 1")
    if any(m != "ours" for m in args.methods):
        try:
            import sb3_contrib  # noqa: F401
            import stable_baselines3  # noqa: F401
        except ImportError:
            parser.exit(2, "error: the SB3 peers need the peers extra: pip install -e '.[peers]'\n")
    import msrs_torchrl  # noqa: F401  (registers the Gymnasium ids)

    torch.set_num_threads(1)
    n = args.modules
    max_steps = compose_config("config", [f"modules={n}"]).env.max_steps
    evaluator = Evaluator(n, max_steps, args.goals, seed=10_000 + args.seed, protocol=args.protocol)
    budget_s = 60 * args.budget_min
    results = {}
    for method in args.methods:
        print(f"{method}: {args.budget_min:g} min, {n} modules, {args.protocol} protocol", flush=True)
        if method == "ours":
            results[method] = run_ours(n, budget_s, args.points, evaluator, args.seed, args.protocol)
        elif method == "maskable_ppo":
            results[method] = run_maskable_ppo(n, max_steps, budget_s, args.points, evaluator, args.seed, args.protocol)
        else:
            results[method] = run_dqn_her(n, max_steps, budget_s, args.points, evaluator, args.seed, args.protocol)

    print(f"\n{n} modules, {args.protocol} protocol, {args.budget_min:g} min per method, 1 thread, "
          f"{args.goals} fresh pairs, horizon {max_steps}:\n")
    print("| method | env steps | gradient steps | wall time | success, sampled / deterministic | first >= 90% |")
    print("|---|---|---|---|---|---|")
    for method, r in results.items():
        final = r["curve"][-1]
        print(f"| {LABELS[method]} | {r['env_steps'] / 1e6:.2f} M | {r['gradient_steps']:,} | {r['wall_s'] / 60:.1f} min | "
              f"{100 * final['sampled']:.1f}% / {100 * final['deterministic']:.1f}% | {first_reaching(r['curve'], TARGET)} |")

    args.out.mkdir(parents=True, exist_ok=True)
    stem = f"peers_m{n}" + ("" if args.protocol == "paper" else f"_{args.protocol}")
    (args.out / f"{stem}.json").write_text(json.dumps({"settings": vars(args) | {"out": str(args.out), "max_steps": max_steps},
                                                       "results": results}, indent=1))
    print(f"\nwrote {args.out / (stem + '.json')} and {plot_peers(results, n, args.protocol, args.goals, args.out / (stem + '.png'))}")


if __name__ == "__main__":
    main()
