"""Fetch tasks side by side: HindsightRelabel, TorchRL's HERReplayBuffer (two keys), SB3's HER.

Every variant trains SAC with the same network sizes, batch size, updates per env step,
learning rate, discount, target rate, relabelling ratio (0.8 = SB3's n_sampled_goal=4) and seeds,
and is evaluated the same way (``--eval-episodes`` deterministic episodes every
``--eval-every`` env steps; success = ``is_success`` at the episode's last step):

- ``ours``: ``examples/fetch_her.py`` with :class:`HindsightRelabel` (SliceSampler of whole
  episodes, 256 transitions kept among them, reward and termination from the env);
- ``ours-paired``: the same with :class:`HindsightSampler` (256 single transitions, each with
  a future step of its episode) and ``HindsightRelabel(paired=True)``;
- ``torchrl``: the same agent with ``torchrl.data.HERReplayBuffer`` (default keys: "future"
  goals read from the root ``achieved_goal``);
- ``torchrl-next``: the same with ``achieved_goal_key=("next", "achieved_goal")``;
- ``sb3``: Stable-Baselines3's ``SAC`` + ``HerReplayBuffer`` (``MultiInputPolicy``, the same
  inputs: observation, achieved and desired goal).

Commands (1 torch thread; each run writes ``docs/results-data/fetch/<env>_<variant>_s<seed>.json``
and is skipped when that file is complete, so a stopped sweep goes on where it stopped)::

    python experiments/fetch_compare.py run --env FetchReach-v4 --steps 10000
    python experiments/fetch_compare.py run --env FetchPush-v4 --variants ours --seeds 0 \\
        --steps 1000000 --hidden 256 256 --tau 0.05 --eval-every 5000 --checkpoint-every 10000 \\
        --time-limit 840
    python experiments/fetch_compare.py report   # figures docs/figures/fetch_*.png, the table

FetchPush runs checkpoint under ``runs/fetch/`` and resume from there (``--time-limit`` stops
a run cleanly after that many seconds, as does SIGTERM or Ctrl-C after the episode under way; run
the same command again to go on). ``--random-eps 0.3`` collects 30% of the actions uniformly at
random (DDPG+HER's exploration), a run of its own (``ours-eps0.3``); ``--tag NAME`` names a run
with other settings of its own (``ours-eps0.3+NAME``). ``contacts RUN`` reads a
run's checkpointed buffer and says how often its episodes moved the object::

    python experiments/fetch_compare.py contacts runs/fetch/FetchPush-v4_ours_s0
"""

from __future__ import annotations

import argparse
import gc
import json
import re
import signal
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))

DATA = ROOT / "docs" / "results-data" / "fetch"
FIGURES = ROOT / "docs" / "figures"
RUNS = ROOT / "runs" / "fetch"
VARIANTS = ("ours", "ours-paired", "torchrl", "torchrl-next", "sb3")
LABELS = {
    "ours": "HindsightRelabel (ours)",
    "ours-paired": "HindsightSampler + HindsightRelabel(paired) (ours)",
    "torchrl": "torchrl HERReplayBuffer (default keys)",
    "torchrl-next": 'torchrl HERReplayBuffer (("next", "achieved_goal"))',
    "sb3": "SB3 SAC + HerReplayBuffer",
}


def run_name(variant: str, random_eps: float = 0.0, tag: str = "") -> str:
    """``ours``; ``ours-eps0.3`` for a run whose collection takes 30% random actions;
    ``ours-eps0.3+TAG`` for one with other settings of its own (``--tag``)."""
    name = f"{variant}-eps{random_eps:g}" if random_eps else variant
    return f"{name}+{tag}" if tag else name


def result_path(env: str, name: str, seed: int) -> Path:
    return DATA / f"{env}_{name}_s{seed}.json"


def label(name: str) -> str:
    name, _, tag = name.partition("+")
    variant, _, eps = name.partition("-eps")
    return LABELS[variant] + (f", {float(eps):.0%} random actions" if eps else "") + (f" ({tag})" if tag else "")


# -- SB3 ---------------------------------------------------------------------------------------


def run_sb3(cfg, out: Path, time_limit: float | None) -> dict:
    """SB3's SAC + HerReplayBuffer with ``cfg``'s settings; resumable from ``out``."""
    import gymnasium as gym
    import gymnasium_robotics
    import torch
    from stable_baselines3 import SAC, HerReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    torch.set_num_threads(cfg.threads)
    gym.register_envs(gymnasium_robotics)
    venv = DummyVecEnv([lambda: gym.make(cfg.env)])
    if cfg.normalize and (out / "sb3_vecnormalize.pkl").exists():
        env = VecNormalize.load(str(out / "sb3_vecnormalize.pkl"), venv)
    elif cfg.normalize:  # the inputs normalised as examples/fetch_her.py's RunningNorm does
        env = VecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=10.0)
    else:
        env = venv
    eval_env = gym.make(cfg.env)
    eval_env.reset(seed=cfg.seed + 10_000)
    episode = 50
    state_file = out / "sb3_state.json"
    state = json.loads(state_file.read_text()) if state_file.exists() else {"history": [], "train_time_s": 0.0}

    def evaluate(model) -> float:
        wins = 0.0
        for _ in range(cfg.eval_episodes):
            obs, _ = eval_env.reset()
            for _ in range(episode):
                seen = env.normalize_obs(obs) if cfg.normalize else obs  # training statistics
                action, _ = model.predict(seen, deterministic=True)
                obs, _, terminated, truncated, info = eval_env.step(action)
                if terminated or truncated:
                    break
            wins += float(info["is_success"])
        return wins / cfg.eval_episodes

    class Every(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.t0 = time.perf_counter()
            self.started = time.perf_counter()

        def _on_step(self) -> bool:
            steps = self.num_timesteps
            if steps % cfg.eval_every == 0:
                state["train_time_s"] += time.perf_counter() - self.t0
                success = evaluate(self.model)
                state["history"].append({"steps": steps, "train_time_s": round(state["train_time_s"], 2), "success": success})
                rate = steps / state["train_time_s"]
                print(f"{cfg.env} sb3 seed {cfg.seed}: {steps} steps, success {success:.2f}, "
                      f"{state['train_time_s']:.0f} s ({rate:.0f} steps/s)", flush=True)
                if cfg.checkpoint_every and steps % cfg.checkpoint_every == 0:
                    save(self.model)
                self.t0 = time.perf_counter()
                if time_limit is not None and time.perf_counter() - self.started > time_limit:
                    return False
            return True

    def save(model) -> None:
        out.mkdir(parents=True, exist_ok=True)
        model.save(out / "sb3_model.zip")
        model.save_replay_buffer(out / "sb3_buffer.pkl")
        if cfg.normalize:
            env.save(str(out / "sb3_vecnormalize.pkl"))
        state_file.write_text(json.dumps(state))

    if (out / "sb3_model.zip").exists() and state["history"]:
        model = SAC.load(out / "sb3_model.zip", env=env, device="cpu")
        model.load_replay_buffer(out / "sb3_buffer.pkl")
        done = model.num_timesteps
    else:
        model = SAC(
            "MultiInputPolicy",
            env,
            replay_buffer_class=HerReplayBuffer,
            replay_buffer_kwargs={"n_sampled_goal": round(cfg.her_ratio / (1 - cfg.her_ratio)), "goal_selection_strategy": "future"},
            learning_rate=cfg.lr,
            buffer_size=cfg.capacity,
            learning_starts=cfg.learning_starts,
            batch_size=cfg.batch_size,
            tau=cfg.tau,
            gamma=cfg.gamma,
            ent_coef=f"auto_{cfg.alpha_init}",
            train_freq=(episode, "step"),
            gradient_steps=int(round(cfg.utd * episode)),
            policy_kwargs={"net_arch": list(cfg.hidden)},
            seed=cfg.seed,
            device="cpu",
            verbose=0,
        )
        done = 0
        state["history"].append({"steps": 0, "train_time_s": 0.0, "success": evaluate(model)})
    if done < cfg.steps:
        model.learn(cfg.steps - done, callback=Every(), reset_num_timesteps=False)
    if cfg.checkpoint_every:
        save(model)
    return {"history": state["history"], "updates": int(model._n_updates)}


# -- one run ----------------------------------------------------------------------------------


def run_one(cfg, variant: str, time_limit: float | None, tag: str = "") -> dict:
    import torch

    out = RUNS / f"{cfg.env}_{run_name(variant, cfg.random_eps, tag)}_s{cfg.seed}"
    start = time.perf_counter()
    if variant == "sb3":
        record = run_sb3(cfg, out, time_limit)
    else:
        import fetch_her

        cfg.buffer = variant
        run = fetch_her.Run(cfg, out if cfg.checkpoint_every else None)
        if time_limit is not None:  # stop cleanly at the first checkpoint after the limit
            cfg_steps = cfg.steps
            while run.steps < cfg_steps and time.perf_counter() - start < time_limit and run.stop_signal is None:
                run.cfg.steps = min(cfg_steps, run.steps + (cfg.checkpoint_every or cfg.eval_every))
                run.train()
            run.cfg.steps = cfg_steps
        else:
            run.train()
        record = {"history": run.history, "updates": run.updates, "stopped_by": run.stop_signal}
        del run
    gc.collect()
    torch.set_num_threads(cfg.threads)
    return record


def cmd_run(args: argparse.Namespace) -> None:
    import fetch_her

    DATA.mkdir(parents=True, exist_ok=True)
    if not re.fullmatch(r"[A-Za-z0-9.-]*", args.tag):
        sys.exit(f"fetch_compare.py: --tag {args.tag!r}: letters, digits, '.' and '-' only (it names files)")
    if "sb3" in args.variants and (args.random_eps or args.algo != "sac"):
        sys.exit("fetch_compare.py: --random-eps and --algo are for our agent only (the SB3 peer is its SAC)")
    if args.algo == "sac" and args.action_l2:
        sys.exit("fetch_compare.py: --action-l2 is for --algo td3")
    if args.algo != "sac" and not args.tag:
        sys.exit("fetch_compare.py: --algo td3 needs a --tag (its runs and results are named by it)")
    for seed in args.seeds:
        for variant in args.variants:
            path = result_path(args.env, run_name(variant, args.random_eps, args.tag), seed)
            if path.exists() and json.loads(path.read_text())["history"][-1]["steps"] >= args.steps:
                print(f"{path.name}: done, skipped", flush=True)
                continue
            cfg = fetch_her.Config(
                env=args.env, steps=args.steps, seed=seed, hidden=list(args.hidden), batch_size=args.batch_size,
                slices=args.slices, lr=args.lr, gamma=args.gamma, tau=args.tau, utd=args.utd, alpha_init=args.alpha_init,
                eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                checkpoint_every=args.checkpoint_every, threads=1, normalize=not args.no_normalize,
                random_eps=args.random_eps, algo=args.algo, noise=args.noise, action_l2=args.action_l2,
            )
            record = run_one(cfg, variant, args.time_limit, args.tag)
            stopped_by = record.pop("stopped_by", None)
            cfg_dict = {k: v for k, v in vars(cfg).items()}
            cfg_dict["buffer"] = variant
            path.write_text(json.dumps({"variant": variant, "config": cfg_dict, **record}, indent=1))
            last = record["history"][-1]
            print(f"wrote {path.relative_to(ROOT)}: {last}", flush=True)
            if stopped_by is not None:  # SIGTERM / Ctrl-C: saved; the same command goes on
                sys.exit(f"stopped by {signal.Signals(stopped_by).name} at {last['steps']} steps; "
                         "run the same command to go on")


# -- figures and table ------------------------------------------------------------------------


def load(env: str) -> dict[str, list[dict]]:
    """Every run of ``env`` by run name (``ours``, ``ours-eps0.3``, ...), variants in order."""
    runs: dict[str, list[dict]] = {}
    for variant in VARIANTS:
        others = [*DATA.glob(f"{env}_{variant}-eps*_s*.json"), *DATA.glob(f"{env}_{variant}+*_s*.json")]
        names = {variant} | {p.name[len(env) + 1:].rsplit("_s", 1)[0] for p in others}
        for name in sorted(names):
            for path in sorted(DATA.glob(f"{env}_{name}_s*.json")):
                runs.setdefault(name, []).append(json.loads(path.read_text()))
    return runs


def first_reaching(history: list[dict], level: float, key: str) -> float | None:
    for row in history:
        if row["success"] >= level:
            return row[key]
    return None


def cmd_report(args: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = ["| task | buffer | seeds | env steps | success at the end (per seed) | "
             "first eval ≥ 95% (steps, per seed) | train time (s, mean) | steps/s |",
             "|---|---|---|---|---|---|---|---|"]
    for env in args.envs:
        runs = load(env)
        if not runs:
            continue
        fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
        for i, (variant, records) in enumerate(runs.items()):
            color = f"C{i}"
            for j, rec in enumerate(records):
                h = rec["history"]
                steps = [r["steps"] for r in h]
                wall = [r["train_time_s"] for r in h]
                succ = [r["success"] for r in h]
                legend = label(variant) if j == 0 else None
                axes[0].plot(steps, succ, color=color, alpha=0.8, label=legend, marker=".")
                axes[1].plot(wall, succ, color=color, alpha=0.8, label=legend, marker=".")
            steps_end = min(rec["history"][-1]["steps"] for rec in records)
            ends = ", ".join(f"{rec['history'][-1]['success']:.2f}" for rec in records)
            firsts = ", ".join(str(first_reaching(rec["history"], 0.95, "steps") or "–") for rec in records)
            t = np.mean([rec["history"][-1]["train_time_s"] for rec in records])
            rate = np.mean([rec["history"][-1]["steps"] / max(rec["history"][-1]["train_time_s"], 1e-9) for rec in records])
            lines.append(f"| {env} | {label(variant)} | {len(records)} | {steps_end:,} | {ends} | {firsts} | {t:.0f} | {rate:.0f} |")
        axes[0].set_xlabel("env steps")
        axes[1].set_xlabel("training wall time (s, evaluation excluded)")
        for ax in axes:
            ax.set_ylabel("success rate")
            ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
        # below both panels: long run names would cover the curves inside one
        rows = -(-len(runs) // 2)
        fig.legend(*axes[0].get_legend_handles_labels(), loc="lower center", ncol=2, fontsize=8, frameon=False)
        fig.suptitle(f"{env}: hindsight relabelling, one line per seed (1 torch thread, shared 2-core CPU)")
        fig.tight_layout(rect=(0, 0.045 * rows + 0.01, 1, 1))
        FIGURES.mkdir(parents=True, exist_ok=True)
        name = FIGURES / f"fetch_{env.split('-')[0].removeprefix('Fetch').lower()}.png"
        fig.savefig(name, dpi=110)
        plt.close(fig)
        print(f"wrote {name.relative_to(ROOT)}")
    print("\n".join(lines))


def cmd_contacts(args: argparse.Namespace) -> None:
    """How often a run's collected episodes moved the object (FetchPush: the achieved goal is the
    object's position), per tenth of the run, from the checkpointed buffer: a policy that never
    learns to reach the object shows no rise here, whatever its success."""
    import torch
    from tensordict import TensorDict

    run = Path(args.run)
    storage = run / "buffer" / "storage"
    if not storage.is_dir():
        sys.exit(f"fetch_compare.py contacts: no checkpointed buffer in {run} (expected {storage})")
    steps = json.loads((run / "history.json").read_text())["history"][-1]["steps"]
    td = TensorDict.load_memmap(storage)
    n = min(steps, td.shape[0]) // 50 * 50  # whole 50-step episodes, never past the last checkpoint
    start = td["achieved_goal"][:n].reshape(-1, 50, 3)[:, 0]
    reached = td["next", "achieved_goal"][:n].reshape(-1, 50, 3)
    goal = td["desired_goal"][:n].reshape(-1, 50, 3)[:, 0]
    success = td["next", "is_success"][:n].reshape(-1, 50)[:, -1].float()
    moved = (reached - start[:, None]).norm(dim=-1).amax(-1)  # farthest the object got from its start
    near = (goal - start).norm(dim=-1) < 0.05  # goals met before any move (Fetch's 5 cm)
    episodes = moved.shape[0]
    print(f"{run.name}: {episodes} episodes ({n:,} steps)")
    print("| episodes | object moved > 1 cm | > 5 cm | success at the end | success, goal > 5 cm away |")
    print("|---|---|---|---|---|")
    for part in torch.arange(episodes).tensor_split(args.parts):
        a, b = int(part[0]), int(part[-1]) + 1
        far = ~near[a:b]
        print(f"| {a:,}-{b:,} | {(moved[a:b] > 0.01).float().mean():.3f} | {(moved[a:b] > 0.05).float().mean():.3f} | "
              f"{success[a:b].mean():.3f} | {success[a:b][far].mean():.3f} |")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="train the variants (skips finished runs)")
    r.add_argument("--env", default="FetchReach-v4")
    r.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    r.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    r.add_argument("--steps", type=int, default=20_000)
    r.add_argument("--hidden", nargs="+", type=int, default=[64, 64])
    r.add_argument("--batch-size", type=int, default=256)
    r.add_argument("--slices", type=int, default=32)
    r.add_argument("--lr", type=float, default=1e-3)
    r.add_argument("--gamma", type=float, default=0.95)
    r.add_argument("--tau", type=float, default=0.005)
    r.add_argument("--utd", type=float, default=0.5)
    r.add_argument("--alpha-init", type=float, default=0.1)
    r.add_argument("--eval-every", type=int, default=1_000)
    r.add_argument("--eval-episodes", type=int, default=20)
    r.add_argument("--checkpoint-every", type=int, default=0)
    r.add_argument("--no-normalize", action="store_true", help="no running normalisation of the inputs")
    r.add_argument("--random-eps", type=float, default=0.0,
                   help="ours / torchrl: share of collected actions drawn at random (DDPG+HER: 0.3); its own run name")
    r.add_argument("--algo", choices=("sac", "td3"), default="sac", help="ours / torchrl: SACLoss or TD3Loss")
    r.add_argument("--noise", type=float, default=0.2, help="td3: std of the exploration noise")
    r.add_argument("--action-l2", type=float, default=0.0, help="td3: penalty on large actions (DDPG+HER: 1.0)")
    r.add_argument("--tag", default="", help="a name for a run with settings of its own: runs/fetch/<env>_<variant>+TAG_s<seed>")
    r.add_argument("--time-limit", type=float, default=None, help="seconds per run, then stop at a checkpoint")
    rep = sub.add_parser("report", help="figures and the markdown table")
    rep.add_argument("--envs", nargs="+", default=["FetchReach-v4", "FetchPush-v4"])
    c = sub.add_parser("contacts", help="how often a FetchPush run's episodes moved the object")
    c.add_argument("run", help="a run folder with a checkpoint, e.g. runs/fetch/FetchPush-v4_ours_s0")
    c.add_argument("--parts", type=int, default=10)
    args = p.parse_args(argv)
    {"run": cmd_run, "report": cmd_report, "contacts": cmd_contacts}[args.cmd](args)


if __name__ == "__main__":
    main()
