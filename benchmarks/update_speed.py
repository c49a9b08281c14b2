"""One gradient step and one policy call, the previous path beside today's, in the same run.

    python benchmarks/update_speed.py --threads 1            # presets 4 and 6, 50 repeats
    python benchmarks/update_speed.py --modules 6 --repeats 20

For each preset it loads the trained actor of ``pretrained/mlp{n}_paper.pt`` (a trained policy's
peaked log-probabilities are what takes torch's slow ``exp`` path), fills the preset's replay
buffer from a collector with it, and times as medians over ``--repeats`` (the gradient step: the mean),
the previous and today's calls interleaved:

- ``policy call``: the actor on one collector batch of the preset's ``episodes_per_epoch``
  environments, with TorchRL's ``MaskedCategorical(neg_inf=-1e9)`` (previous) and with
  ``msrs_torchrl.networks.MaskedCategorical`` (today: no slow ``exp``, and collection's
  inverse-CDF sampler), and the sampling alone, torch's multinomial against inverse CDF;
- ``loss forward``: ``DiscreteSACLoss.forward`` on a sampled batch (previous: every loss on
  every step) against ``LeanDiscreteSACLoss`` on an actor step and on a critic step;
- ``gradient step``: sample + losses + backward + Adam + delayed actor and target updates,
  averaged over an even number of steps (half of them actor steps): previous (TorchRL's
  distribution and loss, Adam per tensor) against today's ``SACUpdate`` (lean loss, fused Adam),
  and today's against the same with ``compile=true`` (the loss compiled, after its warm-up, which
  is printed), with ``optim.bf16=true`` and with 2 torch threads (run it on an idle machine);
- ``every action vs taken``: the loss and its backward, on a critic step and on an actor step,
  with the critics' output layer over every action (what the loss does for a network it
  cannot split) against the taken action's row of its weights only (the MLP's path);
- ``TorchRL helpers vs direct``: the loss and its backward through TorchRL's tensordict helpers
  (``LeanDiscreteSACLoss._torchrl_forward``: same math) against the networks called on the
  batch's tensors (today's ``forward``), actor and critic steps alternating;
- ``matrix products alone``: every matrix product of two of today's gradient steps (one actor,
  one critic step), as the profiler records them, replayed on random contiguous tensors of the
  same shapes: what fp32 on this CPU cannot go below without fewer or cheaper products.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule
from timing import time_pair_ms
from torchrl.modules import MaskedCategorical as TorchRLMaskedCategorical
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import DiscreteSACLoss, SoftUpdate

from msrs_torchrl.checkpoint import Counters, load_checkpoint
from msrs_torchrl.config import compose_config
from msrs_torchrl.networks import NEG_INF, MaskedCategorical, actor_network
from msrs_torchrl.training import (
    SACUpdate,
    make_buffer,
    make_collector,
    make_env,
    make_loss,
    make_models,
    make_optimizers,
    sac_loss,
    tag_rows,
)

ROOT = Path(__file__).resolve().parents[1]


def previous_path(cfg, policy, qvalue, env):
    """The pipeline before the speed work: TorchRL's distribution, loss and per-tensor Adam."""
    logits = TensorDictModule(actor_network(policy), in_keys=["positions", "desired_goal"], out_keys=["logits"])
    actor = ProbabilisticActor(
        logits, in_keys={"logits": "logits", "mask": "action_mask"}, distribution_class=TorchRLMaskedCategorical,
        distribution_kwargs={"neg_inf": NEG_INF}, spec=env.action_spec,
    )
    loss = DiscreteSACLoss(
        actor_network=actor, qvalue_network=qvalue, action_space="categorical", num_actions=env.base_env.num_actions,
        num_qvalue_nets=2, loss_function="l2", alpha_init=math.exp(cfg.loss.init_log_alpha),
        target_entropy_weight=cfg.loss.target_entropy_weight, delay_qvalue=True,
    )
    loss.make_value_estimator(gamma=cfg.loss.gamma)
    optim_cfg = cfg.copy()
    optim_cfg.optim.fused = False
    return actor, loss, make_optimizers(optim_cfg, loss), SoftUpdate(loss, tau=cfg.loss.tau)


GEMMS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm")


def matrix_products(step) -> list:
    """Replayable calls of every top-level matrix product in two calls of ``step``."""
    with torch.profiler.profile(record_shapes=True) as prof:
        step()
        step()
    calls = []
    for event in prof.events():
        parent = event.cpu_parent
        while parent is not None and parent.name not in GEMMS:
            parent = parent.cpu_parent
        if event.name in GEMMS and parent is None:  # products inside products counted once
            op = getattr(torch, event.name.removeprefix("aten::"))
            tensors = [torch.randn(*shape) for shape in event.input_shapes if shape]
            calls.append((op, tensors))
    return calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--modules", nargs="+", type=int, default=[4, 6], help="presets with a pretrained policy")
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--no-compile", action="store_true", help="leave out the compile=true row (its warm-up is slow)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, medians of {args.repeats} (ms)")
    print(f"{'preset':>6} {'batch':>6} {'what':<34} {'previous':>9} {'today':>9} {'ratio':>6}")
    for n in args.modules:
        bench_preset(n, args.repeats, compiled=not args.no_compile)


def bench_preset(n: int, repeats: int, compiled: bool = True) -> None:
    """Print the rows of one preset."""
    cfg = compose_config("config", [f"modules={n}"])
    torch.manual_seed(0)
    envs = cfg.collector.episodes_per_epoch
    env = make_env(cfg, envs, seed=0)
    policy, loss_actor, qvalue = make_models(cfg, env.action_spec)
    actor_network(policy).load_state_dict(load_checkpoint(ROOT / "pretrained" / f"mlp{n}_paper.pt")["actor"])
    buffer = make_buffer(cfg, env.base_env.reward_function(), 2 * envs * cfg.env.max_steps, seed=0)
    collector = make_collector(cfg, env, policy, epochs=2)
    for epoch, data in enumerate(collector):
        buffer.extend(tag_rows(data, epoch).reshape(-1))
    collector.shutdown()
    observation = env.reset()

    old_actor, old_loss, old_optimizers, old_target = previous_path(cfg, policy, qvalue, env)
    lean, target = make_loss(cfg, loss_actor, qvalue, env.base_env.num_actions)
    lean.load_state_dict(old_loss.state_dict())
    update = SACUpdate(lean, make_optimizers(cfg, lean), target, Counters(),
                       cfg.loss.actor_update_every, cfg.loss.target_update_every)
    batch = buffer.sample()

    def old_step(step=[0, 0]):  # noqa: B006  (step and actor-update counters kept across calls)
        losses = old_loss(buffer.sample())
        actor_step = step[0] % cfg.loss.actor_update_every == 0
        total = losses["loss_qvalue"] + (losses["loss_actor"] + losses["loss_alpha"] if actor_step else 0)
        for opt in old_optimizers.values():
            opt.zero_grad(set_to_none=True)
        total.backward()
        old_optimizers["critic"].step()
        if actor_step:
            old_optimizers["actor"].step()
            old_optimizers["alpha"].step()
            step[1] += 1
            if step[1] % cfg.loss.target_update_every == 0:
                old_target.step()
        step[0] += 1

    def new_step(step=[0]):  # noqa: B006
        update(buffer.sample(), step[0])
        step[0] += 1

    # compile=true: the same networks and loss state, compiled in place
    compiled_cfg = cfg.copy()
    compiled_cfg.compile = True
    compiled_policy, compiled_actor, compiled_q = make_models(compiled_cfg, env.action_spec)
    actor_network(compiled_policy).load_state_dict(actor_network(policy).state_dict())
    compiled_loss, compiled_target = make_loss(compiled_cfg, compiled_actor, compiled_q, env.base_env.num_actions)
    compiled_loss.load_state_dict(lean.state_dict())
    compiled_update = SACUpdate(compiled_loss, make_optimizers(cfg, compiled_loss), compiled_target, Counters(),
                                cfg.loss.actor_update_every, cfg.loss.target_update_every)

    def compiled_step(step=[0]):  # noqa: B006
        compiled_update(buffer.sample(), step[0])
        step[0] += 1

    # optim.bf16=true: the same loss state, forward passes under bfloat16 autocast
    bf16_loss, bf16_target = make_loss(cfg, *make_models(cfg, env.action_spec)[1:], env.base_env.num_actions)
    bf16_loss.load_state_dict(lean.state_dict())
    bf16_update = SACUpdate(bf16_loss, make_optimizers(cfg, bf16_loss), bf16_target, Counters(),
                            cfg.loss.actor_update_every, cfg.loss.target_update_every, bf16=True)

    def bf16_step(step=[0]):  # noqa: B006
        bf16_update(buffer.sample(), step[0])
        step[0] += 1

    if compiled:
        began = time.perf_counter()
        for _ in range(2 * cfg.loss.actor_update_every):  # both kinds of step, compiled once each
            compiled_step()
        print(f"{n:>6} {cfg.buffer.batch_size:>6} {'compile=true warm-up (s)':<34} {'':>9} {time.perf_counter() - began:>9.2f}")

    products = matrix_products(new_step)
    with torch.no_grad():
        logits = actor_network(policy)(observation["positions"], observation["desired_goal"])
    mask = observation["action_mask"]

    def products_only():
        for op, tensors in products:
            op(*tensors)

    def loss_step(forward, step=[0]):  # noqa: B006
        actor_step = step[0] % cfg.loss.actor_update_every == 0
        out = forward(buffer.sample(), actor_step)
        total = out["loss_qvalue"] + (out["loss_actor"] + out["loss_alpha"] if actor_step else 0)
        lean.zero_grad(set_to_none=True)
        total.backward()
        step[0] += 1

    def head_step(actor_step: bool, every_action: bool):
        """Loss and backward of one kind of step, the critics' output layer over every action
        (what the loss does for a network it cannot split) or on the taken action's row."""
        def run():
            split = sac_loss._split_head
            if every_action:
                sac_loss._split_head = lambda qnet: None
            try:
                out = lean(batch, actor_step=actor_step)
                total = out["loss_qvalue"] + (out["loss_actor"] + out["loss_alpha"] if actor_step else 0)
                lean.zero_grad(set_to_none=True)
                total.backward()
            finally:
                sac_loss._split_head = split
        return run

    def two_threads_step(step=[0]):  # noqa: B006  (today's step with torch's 2 threads)
        threads = torch.get_num_threads()
        torch.set_num_threads(2)
        try:
            update(buffer.sample(), step[0])
        finally:
            torch.set_num_threads(threads)
        step[0] += 1

    median, mean = statistics.median, statistics.mean
    rows = [
        (f"policy call ({envs} envs)", lambda: old_actor(observation.clone()), lambda: policy(observation.clone()), median),
        ("  its sampling: multinomial vs inverse CDF", lambda: MaskedCategorical(logits, mask, NEG_INF).sample(),
         lambda: MaskedCategorical(logits, mask, NEG_INF, sampler="inverse_cdf").sample(), median),
        ("loss forward, actor step", lambda: old_loss(batch.clone()), lambda: lean(batch.clone(), actor_step=True), median),
        ("loss forward, critic step", lambda: old_loss(batch.clone()), lambda: lean(batch.clone(), actor_step=False), median),
        # the mean over whole pairs of steps: half of them update the actor
        ("gradient step (sample + update)", old_step, new_step, mean),
        ("  today vs today with compile=true", new_step, compiled_step, mean),
        ("  today vs today with optim.bf16=true", new_step, bf16_step, mean),
        ("  today, 1 thread vs 2 threads", new_step, two_threads_step, mean),
        ("loss + backward, TorchRL helpers vs direct", lambda: loss_step(lean._torchrl_forward),
         lambda: loss_step(lambda td, actor_step: lean(td, actor_step=actor_step)), mean),
        ("  critic step, every action vs taken", head_step(False, True), head_step(False, False), median),
        ("  actor step, every action vs taken", head_step(True, True), head_step(True, False), median),
        # two steps' products per call: halved below
        ("  today vs its matrix products alone", lambda: (new_step(), new_step()), products_only, mean),
    ]
    if not compiled:
        rows = [row for row in rows if "compile" not in row[0]]
    repeats = repeats + repeats % 2
    for name, old, new, reduce in rows:
        before, after = time_pair_ms(old, new, repeats, reduce, warmup=4)
        if name.endswith("matrix products alone"):
            before, after = before / 2, after / 2
        print(f"{n:>6} {cfg.buffer.batch_size:>6} {name:<34} {before:>9.2f} {after:>9.2f} {before / after:>6.2f}", flush=True)


if __name__ == "__main__":
    main()
