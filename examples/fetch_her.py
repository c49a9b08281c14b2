"""SAC (or TD3) with hindsight relabelling on Gymnasium-Robotics Fetch tasks, from TorchRL's own parts.

TorchRL's ``GymEnv``, ``Collector``, ``ReplayBuffer``, ``SliceSampler``, ``SACLoss`` and
``SoftUpdate``, with one piece from this project: :class:`HindsightRelabel`, a replay-buffer
transform that relabels sampled transitions with goals achieved later in their episode and
recomputes reward *and* termination with the environment's own ``compute_reward`` /
``compute_terminated`` (:class:`GoalEnvReward`). Nothing of the satellite planner is used.

Install and run (one torch thread; a few minutes for FetchReach on a CPU core)::

    pip install -e ".[robotics]"
    python examples/fetch_her.py --env FetchReach-v4 --steps 20000 --seed 0 --out runs/reach
    python examples/fetch_her.py --env FetchPush-v4 --steps 1000000 --out runs/push  # resumable:
    python examples/fetch_her.py --env FetchPush-v4 --steps 1000000 --out runs/push  # goes on

``--buffer torchrl`` / ``torchrl-next`` train the same agent with TorchRL's own
``HERReplayBuffer`` instead (its default keys, or ``achieved_goal_key=("next",
"achieved_goal")``), for comparison. Each run writes ``history.json`` (success rate against env
steps and wall time) and, every ``--checkpoint-every`` steps, a checkpoint it resumes from.

The buffer (``--buffer ours``): a ``SliceSampler`` draws ``--slices`` whole episodes (Fetch
episodes are always 50 steps, ended by the time limit), the transform relabels 80% of the
transitions with "future" goals from the rest of the episode and returns ``--batch-size`` of
them drawn among all sampled steps, so a batch holds transitions of many episodes.
``--buffer ours-paired``: :class:`HindsightSampler` draws ``--batch-size`` single transitions
and for each a future step of its episode, whose achieved goal ``HindsightRelabel(paired=True)``
relabels it with (the faster buffer: two stored rows read a transition).

``--random-eps 0.3`` replaces 30% of the collected actions by uniform random ones (TorchRL's
``EGreedyModule`` after the actor: DDPG+HER's ``random_eps``). ``--algo td3`` trains TorchRL's
``TD3Loss`` instead, DDPG+HER's recipe: a deterministic tanh actor, Gaussian exploration noise
(``--noise``, ``AdditiveGaussianModule``) and ``--action-l2``, a penalty on large actions.
SIGTERM or Ctrl-C stops a run after the episode under way, with a checkpoint when
``--checkpoint-every`` is set.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import HERReplayBuffer, LazyTensorStorage, ReplayBuffer, SliceSampler
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv
from torchrl.envs.gym_like import default_info_dict_reader
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import (
    MLP,
    AdditiveGaussianModule,
    EGreedyModule,
    ProbabilisticActor,
    TanhNormal,
    ValueOperator,
)
from torchrl.objectives import SACLoss, SoftUpdate, TD3Loss

# The one piece of this project; importing it imports the msrs_torchrl package (see README).
from msrs_torchrl.training.her import GoalEnvReward, HindsightRelabel
from msrs_torchrl.training.her_sampler import HindsightSampler

EPISODE_STEPS = 50  # every Fetch task: 50 steps, ended by the time limit only
TRAJ_KEY = ("collector", "traj_ids")
BUFFERS = ("ours", "ours-paired", "torchrl", "torchrl-next")
ALGOS = ("sac", "td3")


@dataclass
class Config:
    env: str = "FetchReach-v4"
    steps: int = 20_000  # env steps of training
    seed: int = 0
    buffer: str = "ours"  # ours | ours-paired | torchrl | torchrl-next
    hidden: list[int] = field(default_factory=lambda: [64, 64])
    batch_size: int = 256
    slices: int = 32  # ours: whole episodes sampled per batch (batch_size drawn among them)
    lr: float = 1e-3
    gamma: float = 0.95
    tau: float = 0.005
    normalize: bool = True  # running normalisation of the network inputs (SB3's VecNormalize)
    alpha_init: float = 0.1  # SAC's entropy coefficient at the start (then tuned, target -dim(A))
    her_ratio: float = 0.8
    random_eps: float = 0.0  # share of collected actions drawn uniformly at random (DDPG+HER's 0.3)
    algo: str = "sac"  # sac: SACLoss (a squashed-Gaussian actor) | td3: TD3Loss (a deterministic actor)
    noise: float = 0.2  # td3: std of the Gaussian noise added to collected actions (DDPG+HER's 0.2)
    action_l2: float = 0.0  # td3: weight of the mean squared action in the actor loss (DDPG+HER's 1.0)
    learning_starts: int = 1_000  # random actions, no updates, before this many steps
    utd: float = 0.5  # gradient steps per env step (done after each episode)
    capacity: int = 1_000_000
    eval_every: int = 2_000
    eval_episodes: int = 20
    checkpoint_every: int = 0  # 0: never
    threads: int = 1


# -- environment -----------------------------------------------------------------------------


def make_env(name: str, seed: int) -> TransformedEnv:
    """A TorchRL env over a Gymnasium-Robotics task, float32, reading ``is_success``."""
    import gymnasium as gym
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    base = GymEnv(name)
    base.set_info_dict_reader(default_info_dict_reader(["is_success"]))
    env = TransformedEnv(base, DoubleToFloat())
    env.set_seed(seed)
    return env


# -- networks and loss -----------------------------------------------------------------------


class RunningNorm:
    """Running mean and variance of the network inputs (observation, achieved and desired goal),
    ``clamp((x - mean) / sqrt(var + eps), -clip, clip)``: SB3's ``VecNormalize(norm_obs=True,
    norm_reward=False)`` rule, updated from every collected episode. The replay buffer keeps
    raw values (relabelling and ``compute_reward`` see real goals); the networks normalise.

    A plain object, not a module: SACLoss copies the Q-network's parameters and buffers for
    its two critics and target, and all of them must read the same statistics."""

    def __init__(self, size: int, clip: float = 10.0, eps: float = 1e-8) -> None:
        self.mean = torch.zeros(size, dtype=torch.float64)
        self.var = torch.ones(size, dtype=torch.float64)
        self.count = 1e-4
        self.clip, self.eps = clip, eps
        self._mean32, self._std32 = self.mean.float(), (self.var + eps).sqrt().float()

    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, x.shape[-1]).double()
        n, mean, var = x.shape[0], x.mean(0), x.var(0, unbiased=False)
        delta, total = mean - self.mean, self.count + n
        self.mean = self.mean + delta * n / total
        self.var = (self.var * self.count + var * n + delta.square() * self.count * n / total) / total
        self.count = total
        self._mean32, self._std32 = self.mean.float(), (self.var + self.eps).sqrt().float()

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self._mean32) / self._std32).clamp(-self.clip, self.clip)

    def state_dict(self) -> dict:
        return {"mean": self.mean, "var": self.var, "count": self.count}

    def load_state_dict(self, state: dict) -> None:
        self.mean, self.var, self.count = state["mean"], state["var"], state["count"]
        self._mean32, self._std32 = self.mean.float(), (self.var + self.eps).sqrt().float()


class _Cat(nn.Module):
    """``head(net(cat(norm(cat(inputs[:k])), inputs[k:])))``: the networks see the normalised
    observation and goals side by side (and the action, not normalised)."""

    def __init__(self, net: nn.Module, norm: RunningNorm, k: int = 3, head: nn.Module | None = None) -> None:
        super().__init__()
        self.net = net
        self.norm = norm
        self.k = k
        self.head = nn.Identity() if head is None else head

    def forward(self, *inputs: torch.Tensor):
        x = self.norm(torch.cat(inputs[: self.k], -1))
        return self.head(self.net(torch.cat([x, *inputs[self.k :]], -1)))


#: the inputs of SB3's MultiInputPolicy on a GoalEnv: observation and both goals
INPUT_KEYS = ["observation", "achieved_goal", "desired_goal"]


def make_agent(env: TransformedEnv, cfg: Config) -> tuple[TensorDictModule, SACLoss | TD3Loss, RunningNorm]:
    keys = INPUT_KEYS
    obs = sum(env.observation_spec[k].shape[-1] for k in keys)
    act = env.action_spec.shape[-1]
    norm = RunningNorm(obs)
    qnet = ValueOperator(
        _Cat(MLP(in_features=obs + act, out_features=1, num_cells=cfg.hidden, activation_class=nn.ReLU), norm),
        in_keys=[*keys, "action"],
    )
    if cfg.algo == "td3":  # DDPG+HER's deterministic actor (tanh into Fetch's [-1, 1] actions), TD3's critics
        actor = TensorDictModule(
            _Cat(MLP(in_features=obs, out_features=act, num_cells=cfg.hidden, activation_class=nn.ReLU), norm,
                 head=nn.Tanh()),
            in_keys=keys, out_keys=["action"],
        )
        loss = TD3Loss(actor, qnet, action_spec=env.action_spec, num_qvalue_nets=2, loss_function="l2")
        loss.make_value_estimator(gamma=cfg.gamma)
        return actor, loss, norm
    actor_net = _Cat(
        MLP(in_features=obs, out_features=2 * act, num_cells=cfg.hidden, activation_class=nn.ReLU),
        norm,
        head=NormalParamExtractor(),  # loc, scale
    )
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=keys, out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=env.action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": env.action_spec.space.low, "high": env.action_spec.space.high},
        return_log_prob=False,
    )
    loss = SACLoss(actor, qnet, num_qvalue_nets=2, loss_function="l2", alpha_init=cfg.alpha_init, delay_qvalue=True)
    loss.make_value_estimator(gamma=cfg.gamma)
    return actor, loss, norm


# -- replay buffers --------------------------------------------------------------------------


def make_buffer(cfg: Config, env: TransformedEnv) -> ReplayBuffer:
    """``ours``: a SliceSampler of whole episodes + :class:`HindsightRelabel`; ``ours-paired``:
    :class:`HindsightSampler` + ``HindsightRelabel(paired=True)``; ``torchrl`` /
    ``torchrl-next``: TorchRL's ``HERReplayBuffer`` over single transitions."""
    storage = LazyTensorStorage(cfg.capacity)
    if cfg.buffer == "ours":
        relabel = HindsightRelabel(
            GoalEnvReward(env),  # reward and termination from the env's own rules
            her_ratio=cfg.her_ratio,
            strategy="future",
            keep=cfg.batch_size,
        )
        return ReplayBuffer(
            storage=storage,
            sampler=SliceSampler(
                slice_len=EPISODE_STEPS, traj_key=TRAJ_KEY, truncated_key=None, strict_length=False,
                cache_values=True,  # index the episodes once per extend, not on every sample
            ),
            batch_size=cfg.slices * EPISODE_STEPS,
            transform=relabel,
        )
    if cfg.buffer == "ours-paired":
        # single transitions, each with a future step of its episode: two rows read a transition
        return ReplayBuffer(
            storage=storage,
            sampler=HindsightSampler("future", traj_key=TRAJ_KEY),
            batch_size=cfg.batch_size,
            transform=HindsightRelabel(GoalEnvReward(env), her_ratio=cfg.her_ratio, paired=True),
        )
    if cfg.buffer in ("torchrl", "torchrl-next"):
        achieved = "achieved_goal" if cfg.buffer == "torchrl" else ("next", "achieved_goal")
        return HERReplayBuffer(
            reward_fn=GoalEnvReward(env, terminated=False),  # it takes a reward only
            her_ratio=cfg.her_ratio,
            strategy="future",
            achieved_goal_key=achieved,
            storage=storage,
            batch_size=cfg.batch_size,
        )
    raise ValueError(f"unknown buffer {cfg.buffer!r}: expected one of {BUFFERS}")


# -- evaluation ------------------------------------------------------------------------------


@torch.no_grad()
def evaluate(env: TransformedEnv, actor: ProbabilisticActor, episodes: int) -> float:
    """Success rate of the deterministic policy: ``is_success`` at the last step."""
    wins = 0.0
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(episodes):
            td = env.rollout(EPISODE_STEPS, actor, break_when_any_done=True)
            wins += float(td["next", "is_success"][-1])
    return wins / episodes


# -- training --------------------------------------------------------------------------------


class Run:
    """The state of one training run: env, agent, buffer, counters; saves and resumes."""

    def __init__(self, cfg: Config, out: str | os.PathLike | None = None) -> None:
        torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        self.cfg = cfg
        self.out = None if out is None else Path(out)
        self.env = make_env(cfg.env, cfg.seed)
        self.eval_env = make_env(cfg.env, cfg.seed + 10_000)
        self.actor, self.loss, self.norm = make_agent(self.env, cfg)
        self.optim = torch.optim.Adam(self.loss.parameters(), lr=cfg.lr)
        self.target = SoftUpdate(self.loss, tau=cfg.tau)
        self.rb = make_buffer(cfg, self.env)
        self.steps = 0
        self.episodes = 0
        self.updates = 0
        self.train_time = 0.0  # seconds of collection and updates (evaluation excluded)
        self.history: list[dict] = []
        self._update_debt = 0.0
        self.stop_signal: int | None = None  # the signal that stopped training, if any
        if self.out is not None and (self.out / "state.pt").exists():
            self.load()

    # one gradient step
    def update(self) -> dict[str, float]:
        batch = self.rb.sample()
        losses = self.loss(batch)
        if self.cfg.action_l2:  # DDPG+HER's penalty on large actions, in the actor's loss
            actions = self.actor(batch.select(*INPUT_KEYS).clone())["action"]
            losses["loss_action_l2"] = self.cfg.action_l2 * actions.square().mean()
        # each term trains its own networks (the losses detach the others' parameters)
        total = sum(value for key, value in losses.items() if key.startswith("loss"))
        self.optim.zero_grad()
        total.backward()
        self.optim.step()
        self.target.step()
        self.updates += 1
        return {k: float(v.detach()) for k, v in losses.items() if k.startswith("loss")}

    def add_episode(self, data) -> None:
        data = data.reshape(-1)
        if self.cfg.normalize:
            first = torch.cat([data[k][:1] for k in INPUT_KEYS], -1)  # the reset observation
            rest = torch.cat([data["next", k] for k in INPUT_KEYS], -1)
            self.norm.update(torch.cat([first, rest]))
        # one id per episode over the whole run, resumes included (the collector's restart at 0)
        data.set(TRAJ_KEY, torch.full(data.shape, self.episodes, dtype=torch.int64))
        self.rb.extend(data)
        self.steps += data.numel()
        self.episodes += 1

    def collection_policy(self):
        """The actor; for ``td3`` Gaussian noise on its actions (``AdditiveGaussianModule``); with
        ``random_eps`` a uniform random action instead on that share of steps (``EGreedyModule``).
        Both act only when exploring, so the deterministic evaluation sees the actor alone."""
        eps, modules = self.cfg.random_eps, [self.actor]
        if self.cfg.algo == "td3":  # a deterministic actor explores by Gaussian noise (clipped to the bounds)
            modules.append(AdditiveGaussianModule(self.env.action_spec, sigma_init=self.cfg.noise,
                                                  sigma_end=self.cfg.noise, annealing_num_steps=1))
        if eps:
            modules.append(EGreedyModule(self.env.action_spec, eps_init=eps, eps_end=eps))
        return modules[0] if len(modules) == 1 else TensorDictSequential(*modules)

    def collector(self) -> Collector:
        left = self.cfg.steps - self.steps
        return Collector(
            self.env,
            self.collection_policy(),
            frames_per_batch=EPISODE_STEPS,  # one whole episode per batch
            total_frames=left,
            init_random_frames=max(0, self.cfg.learning_starts - self.steps),
            auto_register_policy_transforms=False,
        )

    def train(self, log: bool = True) -> list[dict]:
        """Train to ``cfg.steps`` (or until SIGTERM / Ctrl-C: the episode under way is finished,
        saved when checkpointing, and :attr:`stop_signal` is set) and return the history."""
        with self._stop_on_signals():
            return self._train(log)

    @contextlib.contextmanager
    def _stop_on_signals(self):
        """The first SIGINT or SIGTERM sets :attr:`stop_signal`, and the previous handler comes
        back at once, so a second one stops the run where it is (main thread only)."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        previous = {}

        def handle(signum, frame):
            self.stop_signal = signum
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            saved = " with a checkpoint" if self.cfg.checkpoint_every and self.out is not None else ""
            os.write(2, f"\n{signal.Signals(signum).name}: stopping after this episode{saved}\n".encode())

        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, handle)
        try:
            yield
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    def _train(self, log: bool) -> list[dict]:
        cfg = self.cfg
        if self.steps >= cfg.steps or self.stop_signal is not None:
            return self.history
        if not self.history:
            self._evaluate(log)
        collector = self.collector()
        t0 = time.perf_counter()
        try:
            for data in collector:
                self.add_episode(data)
                if self.steps > cfg.learning_starts:  # as SB3: after the first learning_starts steps
                    self._update_debt += cfg.utd * data.numel()
                    while self._update_debt >= 1:
                        self.update()
                        self._update_debt -= 1
                if self.steps % cfg.eval_every == 0 or self.steps >= cfg.steps:
                    self.train_time += time.perf_counter() - t0
                    self._evaluate(log)
                    if cfg.checkpoint_every and self.out is not None and (
                        self.steps % cfg.checkpoint_every == 0 or self.steps >= cfg.steps
                    ):
                        self.save()
                    t0 = time.perf_counter()
                if self.steps >= cfg.steps:
                    break
                if self.stop_signal is not None:  # SIGTERM / Ctrl-C: this episode and its updates are kept
                    self.train_time += time.perf_counter() - t0
                    if cfg.checkpoint_every and self.out is not None:
                        self.save()
                    break
        finally:
            collector.shutdown()
        if self.out is not None:
            self.write_history()
        return self.history

    def _evaluate(self, log: bool) -> None:
        success = evaluate(self.eval_env, self.actor, self.cfg.eval_episodes)
        row = {"steps": self.steps, "train_time_s": round(self.train_time, 2), "success": success}
        self.history.append(row)
        if log:
            rate = self.steps / self.train_time if self.train_time else 0.0
            print(f"{self.cfg.env} {self.cfg.buffer} seed {self.cfg.seed}: {self.steps} steps, "
                  f"success {success:.2f}, {self.train_time:.0f} s ({rate:.0f} steps/s)", flush=True)

    # -- saving and resuming (every collector batch is a whole episode: nothing is lost) ----

    def write_history(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        record = {"config": asdict(self.cfg), "history": self.history, "updates": self.updates}
        (self.out / "history.json").write_text(json.dumps(record, indent=1))

    def save(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        self.rb.dumps(self.out / "buffer")
        state = {
            "config": asdict(self.cfg),
            "loss": self.loss.state_dict(),
            "optim": self.optim.state_dict(),
            "norm": self.norm.state_dict(),
            "counters": (self.steps, self.episodes, self.updates, self.train_time, self._update_debt),
            "history": self.history,
            "rng": torch.get_rng_state(),
        }
        torch.save(state, self.out / "state.tmp")
        os.replace(self.out / "state.tmp", self.out / "state.pt")
        self.write_history()

    def load(self) -> None:
        state = torch.load(self.out / "state.pt", weights_only=False)
        theirs = state["config"].get("algo", "sac")
        if theirs != self.cfg.algo:
            raise ValueError(f"{self.out}: a checkpoint of --algo {theirs}, not {self.cfg.algo}; use another --out")
        self.loss.load_state_dict(state["loss"])
        self.optim.load_state_dict(state["optim"])
        self.norm.load_state_dict(state["norm"])
        self.steps, self.episodes, self.updates, self.train_time, self._update_debt = state["counters"]
        self.history = state["history"]
        torch.set_rng_state(state["rng"])
        self.rb.loads(self.out / "buffer")


def parse_args(argv: list[str] | None = None) -> tuple[Config, str | None]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    defaults = Config()
    for name, value in asdict(defaults).items():
        flag = "--" + name.replace("_", "-")
        if isinstance(value, list):
            p.add_argument(flag, type=int, nargs="+", default=value)
        elif isinstance(value, bool):
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=value)
        else:
            p.add_argument(flag, type=type(value), default=value)
    p.add_argument("--out", default=None, help="folder for history.json and checkpoints")
    args = vars(p.parse_args(argv))
    out = args.pop("out")
    cfg = Config(**args)
    if cfg.buffer not in BUFFERS:
        p.error(f"--buffer must be one of {BUFFERS}")
    if cfg.algo not in ALGOS:
        p.error(f"--algo must be one of {ALGOS}")
    if cfg.algo != "td3" and cfg.action_l2:
        p.error("--action-l2 is for --algo td3 (SAC's actor is kept near zero by its entropy term)")
    return cfg, out


def main(argv: list[str] | None = None) -> None:
    cfg, out = parse_args(argv)
    run = Run(cfg, out)
    history = run.train()
    print(json.dumps(history[-1]))


if __name__ == "__main__":
    main()
