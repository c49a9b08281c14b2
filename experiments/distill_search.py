"""Expert iteration: the policy search's plans distilled into the policy alone.

    python experiments/distill_search.py --modules 20 --checkpoint pretrained/factorised20_paper.pt \
        --out runs/distill20 --rounds 6 --pairs 200 --time-limit-min 90
    python experiments/distill_search.py --out runs/distill20 --resume    # goes on after a stop
    python experiments/distill_search.py --modules 20 --also-modules 4 6 8 10 --handover failures \
        --checkpoint pretrained/factorised20_mixed.pt --dataset runs/distill20/dataset.pt --out runs/sizes

The policy search (beam search guided by the policy) solves every line and random start at 20
modules within 1.1-1.7 x the lower bound, where the policy alone solves 84-91% and 56-76%; SAC
fine-tuning did not close that gap (docs/large-n.md). This closes it by imitation, DAgger-style
(Ross et al. 2011): each round

1. draws ``--pairs`` fresh (start, goal) pairs, half from the line and half from random grown
   shapes (growth goals), and lets the *current* policy play each for a random number of steps
   (0 to half the horizon; none in the first round), so the states it is taught from are
   the ones it reaches itself;
2. plans from there with the policy search guided by the current policy (``--beam``, then 4x
   where that finds nothing), labels every state on each plan with its planned move, and adds
   them to the dataset of all rounds; with ``--handover failures`` it also plays the policy
   alone (``--probe-modes``: loop-free and sampled) on ``--probe-pairs`` more fresh pairs and plans from
   ``--per-failure`` configurations of every failed episode, so the labels land where the
   policy goes wrong (``--pairs 0``: only there; at 50 modules the policy alone fails in the
   last stretch, where the search's plans are tens of moves, not hundreds);
   ``--also-modules`` does the same at other module counts (``--also-pairs`` each), into
   the one network (module-factorised: no weight depends on n); ``--displaced K`` adds ``K``
   endgames a round at every size, goals with their most enclosed module moved out beside them
   (``evaluation.displaced_module_pairs``: a goal cell walled in, to fill by a detour, the
   endgame the policy loses at 50 modules), searched to at most ``DISPLACED_DEPTH`` moves;
3. trains the actor by behaviour cloning (the masked actor's cross-entropy on the labelled
   moves; ``--epochs`` passes over the dataset, Adam at ``--lr``); ``--anchor W`` adds ``W`` x
   the KL divergence from the starting policy to the actor on the same states, so the labels
   move its probabilities without making it more certain everywhere (the drawn modes need
   its spread);
4. measures the policy alone (``--eval-modes``: sampled and loop-free) on fixed held-out pairs (``--eval-pairs``
   of each start, ``--eval-seed``: the same pairs whatever ``--seed``; line starts only at the
   ``--also-modules`` sizes) at the horizon ``default_max_steps(n)``.

``--out`` keeps ``policy.pt`` (a policy file: ``load_policy``, ``plan.py``, ``evaluate.py`` and
``experiments/large_n_planning.py`` read it) after every round, ``best.pt`` (the round with the
highest mean of the held-out rates), ``dataset.pt`` (``{module count: TensorDict}``; ``--dataset``
starts another run from it), ``optimizer.pt`` and ``history.json``;
all written atomically, so a stop loses at most the round under way, and ``--resume`` goes on
from them (Adam's moments included; its rate is the resuming command's ``--lr``).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from torch.distributions import kl_divergence
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm import tqdm

from msrs_torchrl import lattice
from msrs_torchrl.checkpoint import (
    CHECKPOINT_FORMAT,
    atomic_save,
    atomic_write_text,
    load_checkpoint,
    policy_from_state,
)
from msrs_torchrl.config.cli import existing_file
from msrs_torchrl.envs import MSRSEnv, default_max_steps
from msrs_torchrl.evaluation import (
    displaced_module_pairs,
    draw_pairs,
    replay_valid_batch,
    run_episodes,
)
from msrs_torchrl.evaluation.modes import MODES
from msrs_torchrl.networks import actor_network, build_network
from msrs_torchrl.training.demonstrations import behaviour_cloning_loss, search_planner

STARTS = ("line", "random")

#: The modes the policy alone is probed and measured in unless told (``--probe-modes``, ``--eval-modes``).
PROBE_MODES = ("loop_free", "sampled")
EVAL_MODES = ("sampled", "loop_free")

#: The deepest search from a displaced-module endgame: their plans take a few to about a hundred
#: moves (docs/large-n.md), and a search that finds none within the horizon would cost a full one.
DISPLACED_DEPTH = 200


def draw_mixed(n: int, count: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """``count`` pairs, the first half from the line, the rest from random grown shapes."""
    half = count // 2
    parts = [draw_pairs(n, k, generator, start=start) for k, start in ((half, "line"), (count - half, "random")) if k]
    if not parts:  # --pairs 0: a round plans only from the failures of --handover failures
        empty = torch.zeros(0, n, 3, dtype=torch.int64)
        return empty, empty.clone()
    return torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])


@torch.no_grad()
def handover_states(policy, starts, goals, max_steps: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Let ``policy`` play (sampled) from each start for a random 0 to ``max_steps`` steps;
    the configurations where it stops, with their goals, dropping the pairs it solved."""
    count, n = starts.shape[0], starts.shape[1]
    stop_at = torch.randint(0, max_steps + 1, (count,), generator=generator)
    env = MSRSEnv(num_modules=n, batch_size=(count,), max_steps=max_steps + 1)  # given pairs: it draws none
    td = env.reset(TensorDict({"positions": starts, "desired_goal": goals}, batch_size=[count]))
    kept = starts.clone()
    solved = torch.zeros(count, dtype=torch.bool)
    with set_exploration_type(ExplorationType.RANDOM):
        for t in range(int(stop_at.max())):
            moving = (t < stop_at) & ~solved
            action = torch.where(moving, policy(td)["action"], lattice.noop_action(n))
            td = env.step(td.set("action", action))["next"]
            kept[moving] = td["positions"][moving]
            solved |= moving & td["terminated"].squeeze(-1)
    return kept[~solved], goals[~solved]


@torch.no_grad()
def failure_states(policy, starts, goals, max_steps: int, per_failure: int, generator: torch.Generator,
                   seed: int, after: float = 0.0,
                   modes: tuple[str, ...] = PROBE_MODES) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """Where the policy alone goes wrong: each pair played in each of ``modes`` for
    ``max_steps``; from every failed episode, ``per_failure`` configurations drawn from its
    trajectory after the fraction ``after`` of it (0: its start included), with their goals;
    and the failures per mode."""
    picked, picked_goals, failures = [], [], {}
    for mode in modes:
        result = run_episodes(policy, starts, goals, max_steps, mode=mode, seed=seed)
        failed = (~result.success).nonzero().flatten()
        failures[mode] = len(failed)
        if not len(failed):
            continue
        trajectory = replay_valid_batch(starts[failed], result.actions[failed])  # (failed, max_steps + 1, n, 3)
        step = torch.randint(int(after * max_steps), max_steps + 1, (len(failed), per_failure), generator=generator)
        picked.append(trajectory[torch.arange(len(failed))[:, None], step].flatten(0, 1))
        picked_goals.append(goals[failed].repeat_interleave(per_failure, dim=0))
    if not picked:
        return starts[:0], goals[:0], failures
    return torch.cat(picked), torch.cat(picked_goals), failures


def labelled_plans(guide, starts, goals, beam: int, max_depth: int) -> tuple[TensorDict, int]:
    """Every state of the guide's searched plans with its planned move (``positions``,
    ``desired_goal``, ``action_mask``, ``action``), and how many pairs found no plan (at
    ``beam``, then 4 x ``beam``)."""
    if not len(starts):  # --pairs 0 and a policy that failed no probe
        return TensorDict({}, batch_size=[0]), 0
    plans = search_planner(guide, beam, max_depth)(starts, goals)  # an empty plan: none found
    failed = int((torch.tensor([not plan for plan in plans]) & ~lattice.matches_goal(starts, goals)).sum())
    rows = {"positions": [], "desired_goal": [], "action": []}
    for start, goal, plan in zip(starts, goals, plans, strict=True):
        if not plan:
            continue
        state = start  # each state depends on the one before: one plan at a time
        for action in plan:
            rows["positions"].append(state)
            state = lattice.apply_actions(state, torch.tensor(action))
        rows["desired_goal"].append(goal.expand(len(plan), -1, -1))
        rows["action"].append(torch.as_tensor(plan, dtype=torch.int64))
    if not rows["action"]:
        return TensorDict({}, batch_size=[0]), failed
    positions = torch.stack(rows["positions"])
    data = TensorDict({
        "positions": positions, "action_mask": lattice.valid_action_mask(positions),  # all states in one call
        "desired_goal": torch.cat(rows["desired_goal"]), "action": torch.cat(rows["action"]),
    }, batch_size=[len(rows["positions"])])
    return data, failed


def anchored_loss(actor, batch, anchor=None, weight: float = 0.0) -> torch.Tensor:
    """Behaviour cloning on ``batch``, plus ``weight`` x KL(``anchor`` || ``actor``) on its
    states where ``anchor`` (a frozen policy) is given."""
    loss = behaviour_cloning_loss(actor, batch)
    if anchor is None or not weight:
        return loss
    with torch.no_grad():
        reference = anchor.get_dist(batch)
    # Both are masked by the same action_mask: torch's Categorical KL counts the masked actions as 0.
    return loss + weight * kl_divergence(reference, actor.get_dist(batch)).mean()


def clone_epochs(actor, optimizer, data, epochs: int, batch_size: int, generator: torch.Generator,
                 anchor=None, anchor_weight: float = 0.0) -> float:
    """``epochs`` shuffled passes of behaviour cloning over ``data`` (a TensorDict, or a dict of
    them by module count: each batch holds one size, the batches of all sizes in one shuffled
    order), anchored to ``anchor`` where given (:func:`anchored_loss`); the last pass's mean loss."""
    datasets = list(data.values()) if isinstance(data, dict) else [data]
    network = actor_network(actor).train()
    losses = []
    for _ in range(epochs):
        losses = []
        batches = []
        for which, part in enumerate(datasets):
            order = torch.randperm(part.shape[0], generator=generator)
            batches += [(which, order[begin:begin + batch_size]) for begin in range(0, len(order), batch_size)]
        for i in torch.randperm(len(batches), generator=generator).tolist():
            which, index = batches[i]
            loss = anchored_loss(actor, datasets[which][index], anchor, anchor_weight)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            losses.append(float(loss.detach()))
    network.eval()
    return sum(losses) / max(len(losses), 1)


def held_out(policy, eval_pairs: dict, seed: int, modes: tuple[str, ...] = EVAL_MODES) -> dict:
    """The policy alone on the held-out pairs (``{name: (starts, goals)}``, each at its size's
    horizon ``default_max_steps``): success per name and mode, as ``{name}_{mode}``."""
    out = {}
    for name, (starts, goals) in eval_pairs.items():
        for mode in modes:
            out[f"{name}_{mode}"] = run_episodes(policy, starts, goals, default_max_steps(starts.shape[1]),
                                                 mode=mode, seed=seed).success_rate
    return out


def round_labels(actor, m: int, pairs: int, r: int, args: argparse.Namespace, generator: torch.Generator) -> tuple[TensorDict, dict]:
    """One round's labelled plans at ``m`` modules: ``pairs`` fresh pairs (from round 2, handed
    over by the policy's play), with ``--handover failures`` the configurations of its failed
    episodes on ``--probe-pairs`` more; and what it counted."""
    horizon = default_max_steps(m)
    starts, goals = draw_mixed(m, pairs, generator)
    if r > 1 and len(starts):  # from where the current policy gets to (round 1: the expert's own states)
        starts, goals = handover_states(actor, starts, goals, horizon // 2, generator)
    info = {}
    if args.handover == "failures":
        more = draw_mixed(m, args.probe_pairs, generator)
        failed_at, failed_goals, probe = failure_states(actor, *more, horizon, args.per_failure, generator,
                                                        args.seed * 1000 + r, args.failure_after,
                                                        tuple(args.probe_modes))
        starts, goals = torch.cat([starts, failed_at]), torch.cat([goals, failed_goals])
        info = {f"probe_{mode}_failed": count for mode, count in probe.items()}
    guide = copy.deepcopy(actor).eval()
    new, failed = labelled_plans(guide, starts, goals, args.beam, horizon)
    if args.displaced and m >= 3:
        endgames = displaced_module_pairs(m, args.displaced, generator)
        more, more_failed = labelled_plans(guide, *endgames, args.beam, min(horizon, DISPLACED_DEPTH))
        info |= {"displaced_no_plan": more_failed, "displaced_frames": int(more.shape[0])}
        if more.shape[0]:  # an empty TensorDict has no keys to concatenate with
            new = torch.cat([new, more]) if new.shape[0] else more
    return new, {"pairs_planned": int(starts.shape[0]), **info, "no_plan": failed, "new_frames": int(new.shape[0])}


def distilled_config(config: dict, args: argparse.Namespace, next_round: int = 1) -> dict:
    """The starting policy's config, saying what this run trained on: line and random starts
    (``env.start: mixed``) at ``--modules``, and the distillation's settings (``distill``; a
    run from a policy distilled before keeps that one's under ``distill.previous``). A resumed
    run's policy file says it already; settings this command changes are added to
    ``distill.resumed``, each with the round ``from`` which they hold."""
    config = copy.deepcopy(config)
    distill = {"from": str(args.checkpoint), "dataset": None if args.dataset is None else str(args.dataset),
               "pairs": args.pairs, "beam": args.beam, "epochs": args.epochs, "lr": args.lr,
               "batch_size": args.batch_size, "seed": args.seed, "handover": args.handover,
               "also_modules": list(args.also_modules), "also_pairs": args.also_pairs, "displaced": args.displaced,
               "anchor": args.anchor}
    if args.handover == "failures":
        distill |= {"probe_pairs": args.probe_pairs, "per_failure": args.per_failure, "failure_after": args.failure_after,
                    "probe_modes": list(args.probe_modes)}
    if not args.resume:
        if "distill" in config:
            distill["previous"] = config["distill"]
        config["distill"] = distill
    else:
        held = dict(config["distill"])  # the run's first settings, then each resumption's changes
        for change in held.get("resumed", []):
            held |= change
        changed = {k: v for k, v in distill.items() if k not in ("from", "dataset") and held.get(k) != v}
        if changed:
            config["distill"]["resumed"] = [*config["distill"].get("resumed", []), {"from_round": next_round, **changed}]
    config["env"].update(num_modules=args.modules, start="mixed", goal_sampler="growth",
                         max_steps=default_max_steps(args.modules))
    config["seed"] = args.seed
    return config


def _policy_file(state: dict, actor, rounds: int) -> dict:
    """A policy file of ``actor`` after ``rounds`` rounds."""
    config = copy.deepcopy(state["config"])
    config["distill"]["rounds"] = rounds
    return {"format": CHECKPOINT_FORMAT, "config": config,
            "actor": {k: v.detach().cpu().clone() for k, v in actor_network(actor).state_dict().items()}}


def widened_state(state: dict) -> dict:
    """A factorised policy file's state with ``goal_neighbourhood`` inputs added, at zero weight
    (:meth:`ModuleFactorisedNet.widened`): the same policy, able to learn from the new inputs."""
    network_config = dict(state["config"].get("network", {}))
    if network_config.get("kind") != "factorised":
        raise ValueError("a factorised policy is needed")
    network = build_network(2, lattice.num_actions(2), network_config)  # the weights do not depend on n
    network.load_state_dict(state["actor"])
    config = copy.deepcopy(state["config"])
    config["network"]["goal_neighbourhood"] = True
    return {**state, "config": config, "actor": network.widened().state_dict()}


def load_dataset(path: Path, n: int) -> dict | None:
    """An earlier run's labelled plans, ``{module count: TensorDict}`` (a run before
    ``--also-modules`` saved one TensorDict, of ``n`` modules), or None if ``path`` holds no such thing."""
    try:
        data = torch.load(path, weights_only=False)
    except Exception:  # a corrupt or foreign file: the caller says so in one line
        return None
    if isinstance(data, TensorDict):
        data = {n: data}
    keys = {"positions", "desired_goal", "action", "action_mask"}
    if not isinstance(data, dict) or not all(
            isinstance(m, int) and isinstance(part, TensorDict) and keys <= set(part.keys()) and part.shape[0]
            and part["positions"].shape[1:] == (m, 3) for m, part in data.items()):
        return None
    return data


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--modules", type=int, default=20)
    parser.add_argument("--checkpoint", type=existing_file, default=Path("pretrained/factorised20_paper.pt"),
                        help="the policy to start from (a factorised policy file or training checkpoint)")
    parser.add_argument("--out", type=Path, required=True, help="folder for policy.pt, best.pt, dataset.pt, history.json")
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--pairs", type=int, default=200, help="fresh pairs planned per round (half line, half random; 0 with "
                        "--handover failures or --displaced: those only)")
    parser.add_argument("--handover", choices=("play", "failures"), default="play",
                        help="play: plan from where the policy gets to in a random number of steps; failures: that, "
                             "and from configurations of the policy's failed episodes on --probe-pairs more pairs")
    parser.add_argument("--probe-pairs", type=int, default=500, help="--handover failures: pairs the policy plays alone per round")
    parser.add_argument("--per-failure", type=int, default=2, help="--handover failures: configurations planned from per failed episode")
    parser.add_argument("--probe-modes", nargs="+", choices=MODES, default=list(PROBE_MODES),
                        help="--handover failures: the modes the probe pairs are played in")
    parser.add_argument("--failure-after", type=float, default=0.0,
                        help="--handover failures: draw those configurations after this fraction of the episode (0 to 1; "
                             "0.5: its second half, where a failed episode wanders near its goal)")
    parser.add_argument("--dataset", type=existing_file, default=None,
                        help="a dataset.pt of an earlier run to start from (its labelled plans, of any module counts, are kept and trained on)")
    parser.add_argument("--also-modules", type=int, nargs="*", default=[],
                        help="smaller (or other) module counts distilled alongside --modules, line and random starts each")
    parser.add_argument("--also-pairs", type=int, default=50, help="fresh pairs per round at each --also-modules size")
    parser.add_argument("--displaced", type=int, default=0,
                        help="displaced-module endgames (a goal cell walled in) planned per round at every size")
    parser.add_argument("--beam", type=int, default=64)
    parser.add_argument("--epochs", type=int, default=3, help="passes over the whole dataset per round")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--lr", type=float, default=1e-4)
    parser.add_argument("--eval-pairs", type=int, default=100, help="held-out pairs of each start")
    parser.add_argument("--eval-modes", nargs="+", choices=MODES, default=list(EVAL_MODES),
                        help="the modes the held-out pairs are played in (best.pt: the round with the highest sum)")
    parser.add_argument("--anchor", type=float, default=0.0,
                        help="weight of the KL divergence from the starting policy in the loss (0: behaviour cloning alone)")
    parser.add_argument("--goal-neighbourhood", action="store_true",
                        help="give the goal tokens their 26 neighbouring cells as inputs (zero weights at first: "
                             "the starting policy's outputs; a factorised policy without them)")
    parser.add_argument("--seed", type=int, default=0, help="seeds the training pairs, hand-overs and batches")
    parser.add_argument("--eval-seed", type=int, default=10_000, help="seeds the held-out pairs (the same for every --seed)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--time-limit-min", type=float, default=0, help="no new round after this many minutes (0: none)")
    parser.add_argument("--resume", action="store_true", help="go on from --out's policy.pt, dataset.pt and history.json")
    args = parser.parse_args(argv)
    least_pairs = 0 if args.handover == "failures" or args.displaced else 1  # the failures or endgames alone can fill a round
    if args.modules < 2 or min(args.rounds, args.beam, args.epochs, args.batch_size, args.eval_pairs,
                               args.probe_pairs, args.per_failure) < 1 or min(args.pairs, args.also_pairs) < least_pairs \
            or args.lr <= 0 or any(m < 2 or m == args.modules for m in args.also_modules) \
            or not 0 <= args.failure_after <= 1 or args.displaced < 0 or args.anchor < 0:
        parser.error("need --modules >= 2, --also-modules >= 2 and other than --modules, --lr > 0, "
                     "--rounds, --probe-pairs, --per-failure, --beam, --epochs, --batch-size, --eval-pairs >= 1, "
                     "--pairs and --also-pairs >= 1 (>= 0 with --handover failures or --displaced), --displaced >= 0, "
                     "--failure-after in [0, 1], --anchor >= 0")
    torch.set_num_threads(args.threads)
    n, sizes = args.modules, [args.modules, *sorted(set(args.also_modules))]
    files = {name: args.out / f"{name}.pt" for name in ("policy", "best", "dataset", "optimizer")}
    history_file = args.out / "history.json"
    if args.resume:
        missing = [str(p) for p in (files["policy"], files["dataset"], history_file) if not p.is_file()]
        if missing:
            parser.exit(2, f"distill_search.py: error: --resume: {', '.join(missing)} missing; start without --resume\n")
        state = load_checkpoint(files["policy"])
        data = load_dataset(files["dataset"], n)
        if data is None:
            parser.exit(2, f"distill_search.py: error: --resume: {files['dataset']} is not a dataset of this run\n")
        history = json.loads(history_file.read_text())
    else:
        if history_file.exists():
            parser.exit(2, f"distill_search.py: error: {args.out} holds a run already; --resume it or pick another --out\n")
        state = load_checkpoint(args.checkpoint)
        data = {}
        if args.dataset is not None:
            data = load_dataset(args.dataset, n)
            if data is None:
                parser.exit(2, f"distill_search.py: error: --dataset {args.dataset}: not a dataset.pt of distill_search.py\n")
        history = {"args": {k: str(v) for k, v in vars(args).items()}, "rounds": []}
        if args.goal_neighbourhood:
            try:
                state = widened_state(state)
            except ValueError as error:
                parser.exit(2, f"distill_search.py: error: --goal-neighbourhood: {args.checkpoint}: {error}\n")
    try:
        actor = policy_from_state(state, args.checkpoint, num_modules=n)
        for m in sizes[1:]:  # every size it is taught and measured at
            policy_from_state(state, args.checkpoint, num_modules=m)
    except ValueError as error:  # a policy of another size (an MLP serves its own n only)
        parser.exit(2, f"distill_search.py: error: {error}\n")
    state = {**state, "config": distilled_config(state["config"], args, next_round=len(history["rounds"]))}
    optimizer = torch.optim.Adam(actor_network(actor).parameters(), lr=args.lr)
    anchor = None
    if args.anchor:  # the run's first policy: a resumed run's is the file its first command started from
        source = Path(state["config"]["distill"]["from"]) if args.resume else args.checkpoint
        try:
            anchor = policy_from_state(load_checkpoint(source), source, num_modules=n).eval()
        except (OSError, ValueError) as error:
            parser.exit(2, f"distill_search.py: error: --anchor: the starting policy {source}: {error}\n")
        for parameter in actor_network(anchor).parameters():
            parameter.requires_grad_(False)
    if args.resume and files["optimizer"].is_file():
        optimizer.load_state_dict(torch.load(files["optimizer"], weights_only=False))
        for group in optimizer.param_groups:  # Adam's moments go on; the rate is this command's --lr
            group["lr"] = args.lr
    torch.manual_seed(args.seed)  # the hand-overs' sampled actions (run_episodes reseeds for its own)
    eval_pairs = {s: draw_pairs(n, args.eval_pairs, torch.Generator().manual_seed(args.eval_seed), start=s) for s in STARTS}
    # The other sizes: line starts only (their per-n models' rows), keys m{size}_line.
    eval_pairs |= {f"m{m}_line": draw_pairs(m, args.eval_pairs, torch.Generator().manual_seed(args.eval_seed), start="line")
                   for m in sizes[1:]}
    args.out.mkdir(parents=True, exist_ok=True)
    began = time.perf_counter()
    if not history["rounds"]:  # round 0: the starting policy, measured the same way
        history["rounds"].append({"round": 0, "frames": 0, **held_out(actor, eval_pairs, args.seed, tuple(args.eval_modes))})
        print(json.dumps(history["rounds"][-1]), flush=True)
        for name in ("policy", "best"):
            atomic_save(_policy_file(state, actor, 0), files[name])
        atomic_save(data, files["dataset"])
        atomic_write_text(history_file, json.dumps(history, indent=1) + "\n")
    for r in tqdm(range(len(history["rounds"]), args.rounds + 1), desc="rounds", unit="round", file=sys.stdout):
        if args.time_limit_min and time.perf_counter() - began > 60 * args.time_limit_min:
            print(f"time limit: stopping before round {r}", flush=True)
            break
        t0 = time.perf_counter()
        gen = torch.Generator().manual_seed(args.seed * 1000 + r)
        row = {"round": r}
        for m in sizes:
            new, info = round_labels(actor, m, args.pairs if m == n else args.also_pairs, r, args, gen)
            if new.shape[0]:
                data[m] = torch.cat([data[m], new]) if m in data else new
            row |= info if m == n else {f"m{m}_{k}": v for k, v in info.items()}
        planned = time.perf_counter() - t0
        loss = clone_epochs(actor, optimizer, data, args.epochs, args.batch_size, gen, anchor, args.anchor)
        row |= {"frames": int(data[n].shape[0]) if n in data else 0,
                **{f"m{m}_frames": int(data[m].shape[0]) for m in sizes[1:] if m in data},
                "bc_loss": loss, "plan_s": planned, "train_s": time.perf_counter() - t0 - planned,
                **held_out(actor, eval_pairs, args.seed, tuple(args.eval_modes))}
        row["round_s"] = time.perf_counter() - t0
        history["rounds"].append(row)
        atomic_save(_policy_file(state, actor, r), files["policy"])
        atomic_save(data, files["dataset"])
        atomic_save(optimizer.state_dict(), files["optimizer"])
        rates = [f"{name}_{mode}" for name in eval_pairs for mode in args.eval_modes]
        score = [sum(x.get(k, 0.0) for k in rates) for x in history["rounds"]]
        if score[-1] >= max(score):
            atomic_save(_policy_file(state, actor, r), files["best"])
        atomic_write_text(history_file, json.dumps(history, indent=1) + "\n")
        print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
