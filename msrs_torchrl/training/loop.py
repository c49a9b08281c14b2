"""The training loop: :func:`train` runs a whole training from a config, in-process.

Order as in TorchRL's sota-implementations: logger, seed, env, model, loss, buffer,
optimisers (:func:`~msrs_torchrl.training.assembly.build_training`), collector, loop; the
gradient step is :class:`~msrs_torchrl.training.update.SACUpdate`.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

import torch
import tqdm
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule

from msrs_torchrl.checkpoint import (
    PREVIOUS_NAME,
    Counters,
    atomic_save,
    buffer_dir_of,
    initialise_from,
    policy_state,
    prune_buffers,
    restore_random_state,
    restore_training_state,
    save_buffer,
    save_checkpoint,
)
from msrs_torchrl.envs import invalid_action_mode
from msrs_torchrl.evaluation import evaluate_policy
from msrs_torchrl.networks import actor_network
from msrs_torchrl.training.assembly import build_training
from msrs_torchrl.training.buffers import tag_rows
from msrs_torchrl.training.factories import (
    as_rows,
    make_buffer,
    make_collector,
    shutdown_collector,
)
from msrs_torchrl.training.loggers import make_logger
from msrs_torchrl.training.update import LOGGED_LOSSES

__all__ = ["train", "training_stats", "final_check", "TrainingStopped", "StopSignals"]

log = logging.getLogger("train")

# tqdm guards its bars with a multiprocessing lock by default: a POSIX semaphore that the
# resource tracker reports as leaked when the process is killed. A thread lock does the job.
tqdm.tqdm.set_lock(threading.RLock())


class TrainingStopped(BaseException):
    """A run stopped by SIGINT or SIGTERM: ``saved`` when its last completed epoch
    (``epoch``) is in ``checkpoints/last.pt``; a second signal stops at once (``saved`` False,
    ``epoch`` then the last checkpointed epoch, or None). ``exit_code``: 128 + the signal."""

    def __init__(self, signum: int, epoch: int | None, saved: bool, run_dir: Path):
        self.signum, self.epoch, self.saved, self.run_dir = signum, epoch, saved, Path(run_dir)
        self.signal_name = signal.Signals(signum).name
        self.exit_code = 128 + signum
        super().__init__(self.message())

    def message(self) -> str:
        resume = f"resume with: python train.py resume={self.run_dir}"
        if self.saved:
            return f"stopped at epoch {self.epoch} ({self.signal_name}); {resume}"
        if self.epoch is None:
            return f"stopped at once ({self.signal_name} twice) before the first checkpoint: nothing to resume"
        return f"stopped at once ({self.signal_name} twice), at the checkpoint of epoch {self.epoch}; {resume}"


class StopSignals:
    """SIGINT and SIGTERM while a run trains (installed in the main thread only; the previous
    handlers come back on exit). The first signal sets :attr:`signum`: the loop finishes the
    epoch under way, checkpoints it and stops. A second one raises :class:`TrainingStopped`
    at once, except while a checkpoint is being written (it then stops right after)."""

    def __init__(self):
        self.signum: int | None = None
        self.epoch = 0  # epochs done, for the messages
        self.saved_epoch: int | None = None  # the epoch in checkpoints/last.pt
        self.run_dir = Path(".")
        self.finishing = False  # all epochs done: the final evaluation and files are being written
        self._writing = False
        self._pending = False
        self._saved: dict = {}

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._saved[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._saved.items():
            signal.signal(sig, handler)
        self._saved = {}

    def _handle(self, signum, frame) -> None:
        if self.signum is None:
            self.signum = signum
            name = signal.Signals(signum).name
            again = "Ctrl-C" if signum == signal.SIGINT else name
            doing = ("finishing the final evaluation first" if self.finishing
                     else f"stopping after epoch {self.epoch + 1} with a checkpoint")
            # os.write: a handler may run in the middle of a print (tqdm's), which must not nest.
            os.write(2, f"\n{name}: {doing} ({again} again: stop at once, without that epoch)\n".encode())
            return
        if self._writing:
            self._pending = True
            return
        raise TrainingStopped(signum, self.saved_epoch, False, self.run_dir)

    @contextlib.contextmanager
    def writing(self):
        """A second signal waits until the checkpoint in this block is written."""
        self._writing = True
        try:
            yield
        finally:
            self._writing = False
        if self._pending:
            raise TrainingStopped(self.signum, self.saved_epoch, False, self.run_dir)


def train(
    cfg: DictConfig, run_dir: Path, resume_state: dict | None = None,
    on_epoch: Callable[[Counters, TensorDictModule], None] | None = None,
) -> dict:
    """Train from a validated config into ``run_dir``; ``resume_state`` (a training
    checkpoint of the same config) continues that run. Writes ``checkpoints/last.pt`` every
    ``checkpoint.every`` epochs, after the first epoch that ends ``checkpoint.every_min``
    minutes after the last one, and at the end (the one before is kept as
    ``checkpoints/previous.pt``), then ``policy.pt`` and ``results.json``; returns the results
    (counters, demonstration statistics, final success rates).

    Training ends after ``epochs`` epochs, or after the first epoch that ends past
    ``time_limit_min`` minutes of training wall time (``results["stopped_by_time_limit"]``).
    SIGINT or SIGTERM (when called in the main thread) ends it after the epoch under way,
    checkpointed, with :class:`TrainingStopped` (a second signal: at once). A resumed run
    continues as the uninterrupted run would have, to the bit, with one collector worker and
    ``checkpoint.save_buffer``; without the saved buffer it starts from an empty buffer.
    ``on_epoch(counters, policy)`` runs after every epoch (e.g. an evaluation on fixed goals);
    its own time is left out of the training wall time.
    """
    with StopSignals() as stop:
        stop.run_dir = Path(run_dir)
        if resume_state is not None:
            stop.saved_epoch = stop.epoch = resume_state["counters"]["epoch"]
        return _train(cfg, Path(run_dir), resume_state, on_epoch, stop)


def _train(cfg: DictConfig, run_dir: Path, resume_state: dict | None, on_epoch, stop: StopSignals) -> dict:
    run_dir = Path(run_dir)
    device = cfg.device
    done_epochs = resume_state["counters"]["epoch"] if resume_state is not None else 0
    if cfg.threads:  # train.py sets them too; a caller of train() gets what its config says
        torch.set_num_threads(cfg.threads)
    logger = make_logger(cfg, run_dir, done_epochs)  # Logger
    log.info("device %s, %d torch threads, %d collector worker(s)", device, torch.get_num_threads(), cfg.collector.workers)
    # Seed, env, model, loss, buffers, optimisers and the gradient step, as every benchmark builds them
    parts = build_training(cfg, device, demo_cache=run_dir / "checkpoints" / "demos.pt")
    env, base_env, policy = parts.env, parts.env.base_env, parts.policy
    loss, buffer, demo_buffer, demo_stats = parts.loss, parts.buffer, parts.demo_buffer, parts.demo_stats
    optimizers, counters, update = parts.optimizers, parts.counters, parts.update
    frames_per_epoch = cfg.collector.episodes_per_epoch * cfg.env.max_steps
    if demo_buffer is not None:
        log.info("demonstrations: %s", json.dumps(demo_stats))
    if cfg.network.init_from and resume_state is None:
        loaded = initialise_from(cfg.network.init_from, loss, actor_network(policy), cfg.env.num_modules, cfg.network.kind)
        log.info("initialised from the %s", loaded)
    checkpoints = run_dir / "checkpoints"
    buffers = {"agent": buffer, "demos": demo_buffer}
    kept_buffer = None  # the buffer folder of the newest checkpoint on disk
    if resume_state is not None:
        counters = update.counters = restore_training_state(resume_state, loss, optimizers)
        if cfg.checkpoint.save_buffer:
            kept_buffer = buffer_dir_of(resume_state)
            if kept_buffer is not None and (checkpoints / kept_buffer).is_dir():
                saved_capacity = resume_state["rng"].get("buffers", {}).get("agent", {}).get("capacity")
                _load_buffer(cfg, buffer, checkpoints / kept_buffer, saved_capacity, base_env.reward_function(),
                             cfg.buffer.batch_size - parts.demo_batch)
            else:
                log.warning("no replay buffer saved with the checkpoint of epoch %d: it continues with an empty one",
                            counters.epoch)
        if resume_state.get("_path") is not None and Path(resume_state["_path"]).name == PREVIOUS_NAME:
            # last.pt was unusable: set it aside, so the next checkpoint does not rotate it over previous.pt
            bad = checkpoints / "last.pt"
            if bad.exists():
                os.replace(bad, bad.with_name("last.pt.unusable"))
        log.info("resumed %s at epoch %d (%d frames)", run_dir, counters.epoch, counters.frames)
    remaining = cfg.epochs - counters.epoch
    if remaining <= 0 and (run_dir / "results.json").exists():
        log.info("nothing to do: %d of %d epochs already done", counters.epoch, cfg.epochs)
        return {"epochs": counters.epoch, "success_rate": None}
    # The collector rounds the random frames up to whole epochs; a resume plays those left.
    random_epochs = -(-cfg.collector.init_random_frames // frames_per_epoch)
    random_frames = max(0, random_epochs * frames_per_epoch - counters.frames)
    # Collector (none when only the final evaluation is left: a run stopped after its last epoch)
    collector = make_collector(cfg, env, policy, remaining, device, random_frames, counters.epoch) if remaining > 0 else None
    if resume_state is not None:  # after the collector: building one resets the environments
        restore_random_state(resume_state, base_env, collector, buffers)
    every_min = cfg.checkpoint.every_min
    log.info("checkpoints: %s every %d epochs%s, at the end and on Ctrl-C or SIGTERM%s", checkpoints / "last.pt",
             cfg.checkpoint.every, f" or {every_min:g} min, whichever comes first" if every_min else "",
             " (with the replay buffer)" if cfg.checkpoint.save_buffer else "")

    # Loop
    network = actor_network(policy)
    # Planner time counts too, once: demonstrations kept from before a resume cost nothing now.
    start_wall = counters.wall_time + (0.0 if demo_stats.get("demo_cached") else demo_stats.get("demo_collection_s", 0.0))
    began = time.perf_counter()
    bar = tqdm.tqdm(total=cfg.epochs, initial=counters.epoch, disable=not cfg.logger.progress, desc="epochs")
    saved_at = time.perf_counter()  # of the last checkpoint (or the start)
    collect_began = time.perf_counter()
    for data in _batches(collector, stop):
        data = as_rows(data)
        collect_time = time.perf_counter() - collect_began
        buffer.extend(tag_rows(data, counters.epoch).reshape(-1))
        counters.frames += data.numel()
        metrics = training_stats(data)
        train_began = time.perf_counter()
        last = {}  # the latest value of each logged loss (the actor's come from actor steps)
        for step in range(cfg.gradient_steps_per_epoch):
            batch = buffer.sample()
            if demo_buffer is not None:
                demos = demo_buffer.sample()
                # The agent's batches also hold its logits; keep the keys both share.
                batch = torch.cat([batch.select(*demos.keys(True, True)), demos])
            losses = update(batch.to(device), step)
            last.update({key: losses[key] for key in (*LOGGED_LOSSES, "loss_bc") if key in losses.keys()})
        train_time = time.perf_counter() - train_began
        counters.epoch += 1
        counters.wall_time = start_wall + time.perf_counter() - began
        if on_epoch is not None:
            hook_began = time.perf_counter()
            on_epoch(counters, policy)
            began += time.perf_counter() - hook_began  # the hook's time is not training time
        out_of_time = bool(cfg.time_limit_min) and counters.wall_time >= 60 * cfg.time_limit_min
        if cfg.gradient_steps_per_epoch:
            metrics.update({key: float(value.detach()) for key, value in last.items()})
            metrics["gradient_steps_per_s"] = cfg.gradient_steps_per_epoch / max(train_time, 1e-9)
        metrics["env_steps_per_s"] = data.numel() / max(collect_time, 1e-9)
        metrics["frames"] = float(counters.frames)
        if logger is not None:
            for key, value in metrics.items():
                logger.log_scalar(key, value, step=counters.epoch)
        bar.update(1)
        # alpha is only logged once the actor moves (not during loss.actor_warmup_steps)
        bar.set_postfix({key: f"{metrics[name]:.3f}" for key, name in (("success", "success_rate"), ("alpha", "alpha"))
                         if name in metrics})
        due_by_time = bool(every_min) and time.perf_counter() - saved_at >= 60 * every_min
        if (counters.epoch % cfg.checkpoint.every == 0 or counters.epoch == cfg.epochs or out_of_time or due_by_time
                or stop.signum is not None):
            with stop.writing():
                kept_buffer = _checkpoint(cfg, checkpoints, network, loss, optimizers, counters, base_env, collector,
                                          buffers, kept_buffer, stop.saved_epoch)
            stop.saved_epoch = counters.epoch
            saved_at = time.perf_counter()
            flush = getattr(getattr(logger, "experiment", None), "flush", None)
            if callable(flush):  # TensorBoard buffers its events: the logs keep up with the checkpoint
                flush()
            log.info("epoch %d/%d: %s; checkpoint saved", counters.epoch, cfg.epochs,
                     ", ".join(f"{k}={metrics[k]:.4g}" for k in ("success_rate", "alpha") if k in metrics))
        if stop.signum is not None:
            log.info("stopped by %s after epoch %d", signal.Signals(stop.signum).name, counters.epoch)
            break
        if out_of_time:
            log.info("time limit of %g min reached after epoch %d of %d; to go on: python train.py resume=%s "
                     "time_limit_min=M (M > %g: the limit counts the whole run)", cfg.time_limit_min, counters.epoch,
                     cfg.epochs, run_dir, cfg.time_limit_min)
            break
        stop.epoch = counters.epoch  # a signal from here on stops after the next epoch
        collector.update_policy_weights_()
        collect_began = time.perf_counter()
    bar.close()
    if stop.signum is not None and stop.saved_epoch != counters.epoch:  # the collector ended with the signal
        with stop.writing():
            kept_buffer = _checkpoint(cfg, checkpoints, network, loss, optimizers, counters, base_env, collector,
                                      buffers, kept_buffer, stop.saved_epoch)
        stop.saved_epoch = counters.epoch
        log.info("stopped by %s after epoch %d; checkpoint saved", signal.Signals(stop.signum).name, counters.epoch)
    if collector is not None:
        try:
            shutdown_collector(collector)
        except Exception:
            if stop.signum is None:
                raise
    if stop.signum is not None and counters.epoch < cfg.epochs:
        raise TrainingStopped(stop.signum, counters.epoch, True, run_dir)
    stop.finishing = True

    results = {"epochs": counters.epoch, "frames": counters.frames, "gradient_steps": counters.gradient_steps,
               "train_wall_time_s": counters.wall_time, "stopped_by_time_limit": counters.epoch < cfg.epochs, **demo_stats}
    for mode, rate in final_check(cfg, policy, device).items():
        results[f"eval_success_{mode}"] = rate
        if logger is not None:
            logger.log_scalar(f"eval_success_{mode}", rate, step=counters.epoch)
    atomic_save(policy_state(cfg, network), run_dir / "policy.pt")
    (run_dir / "results.json").write_text(json.dumps(results, indent=2))
    log.info("results: %s", json.dumps(results))
    return results


def _batches(collector, stop: StopSignals):
    """The collector's batches. Once a stop is asked, a collector that fails ends the loop
    instead of the run: its worker processes (``collector.workers > 1``) got the signal too
    (Ctrl-C reaches the terminal's whole process group) and quit, while the last completed
    epoch is still intact in this process, to be checkpointed."""
    if collector is None:
        return
    iterator = iter(collector)
    while True:
        try:
            data = next(iterator)
        except StopIteration:
            return
        except Exception:
            if stop.signum is None:
                raise
            log.info("the collector stopped with the signal during epoch %d", stop.epoch + 1)
            return
        yield data


def _checkpoint(cfg, checkpoints: Path, network, loss, optimizers, counters: Counters, env, collector, buffers: dict,
                kept_buffer: str | None, saved_epoch: int | None) -> str | None:
    """Write ``checkpoints/last.pt`` (and, with ``checkpoint.save_buffer``, the replay buffer
    first); returns the buffer folder it names. A failed write says which checkpoint is left."""
    buffer_dir = None
    try:
        if cfg.checkpoint.save_buffer:
            buffer_dir = save_buffer(buffers["agent"], checkpoints, counters.epoch)
        save_checkpoint(checkpoints / "last.pt", cfg, network, loss, optimizers, counters, env, collector, buffers, buffer_dir)
    except OSError as err:
        new_buffer = checkpoints / f"buffer-{counters.epoch:06d}"
        if cfg.checkpoint.save_buffer and new_buffer.name != kept_buffer:  # no checkpoint names it: free its space
            shutil.rmtree(new_buffer, ignore_errors=True)
        what = str(err) if str(err).startswith("could not write") else (
            f"could not write the replay buffer of epoch {counters.epoch} to {checkpoints}: {err.strerror or err}")
        left = (f"{checkpoints / 'last.pt'} still holds epoch {saved_epoch}" if saved_epoch is not None
                else "the run has no checkpoint yet")
        raise OSError(f"{what}; {left}") from err
    if cfg.checkpoint.save_buffer:
        prune_buffers(checkpoints, {buffer_dir, kept_buffer})
    return buffer_dir


def _load_buffer(cfg, buffer, folder: Path, saved_capacity: int | None, reward_fn, batch_size: int) -> None:
    """Load a replay buffer saved by :func:`~msrs_torchrl.checkpoint.save_buffer`. A resume
    with more ``epochs`` sizes its buffer for more frames than the saved one holds slots for;
    that one never wrapped (it was sized for all the frames of its run), so its content is
    moved over in storage order: the new buffer is the one the longer run would have had."""
    if saved_capacity is None or saved_capacity == buffer.storage.max_size:
        buffer.loads(str(folder))
        return
    saved = make_buffer(cfg, reward_fn, saved_capacity, cfg.seed, batch_size=batch_size)
    saved.loads(str(folder))
    if len(saved):
        buffer.extend(saved.storage[: len(saved)])


def final_check(cfg: DictConfig, policy, device: str = "cpu") -> dict[str, float]:
    """Success rates, sampled and greedy, on ``eval.goals`` fresh goals from the configured
    start and goal distributions (one round of the evaluation protocol; none when 0)."""
    if not cfg.eval.goals:
        return {}
    result = evaluate_policy(
        policy, num_modules=cfg.env.num_modules, max_steps=cfg.env.max_steps, rounds=1, goals=cfg.eval.goals,
        seed=cfg.seed + 10_000, goal_sampler=cfg.env.goal_sampler, start=cfg.env.start, modes=("sampled", "greedy"), planner=False,
        latency_goals=0, invalid_action=invalid_action_mode(cfg.mask.enabled), device=device,
    )
    return {mode: summary["success_rate"]["mean"] for mode, summary in result["summary"].items()}


def training_stats(data: TensorDictBase) -> dict[str, float]:
    """Success rate and episode reward over the episodes that ended in a collected batch."""
    done = data["next", "done"].squeeze(-1)
    episodes = int(done.sum())
    stats = {"episodes": float(episodes)}
    if episodes:
        stats["success_rate"] = float(data["next", "terminated"].squeeze(-1)[done].float().mean())
        stats["episode_reward"] = float(data["next", "episode_reward"].squeeze(-1)[done].mean())
    return stats
