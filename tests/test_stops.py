"""Stops that lose nothing: SIGTERM / SIGINT / kill -9 and resume, time-based checkpoints, a full
disk, a corrupt ``last.pt``, and the resume edge cases (see docs/stops.md)."""

from __future__ import annotations

import errno
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

import msrs_torchrl.checkpoint as checkpoint_module
from msrs_torchrl.checkpoint import load_checkpoint
from msrs_torchrl.config import compose_config, validate_config
from msrs_torchrl.training import train
from msrs_torchrl.training.loop import StopSignals, TrainingStopped

ROOT = Path(__file__).resolve().parents[1]

torch.set_num_threads(1)

TINY = [
    "modules=3",
    "collector.episodes_per_epoch=8",
    "gradient_steps_per_epoch=4",
    "buffer.batch_size=32",
    "buffer.slice_len=8",
    "eval.goals=8",
    "logger.progress=false",
    "threads=1",
]
#: The run that is stopped and resumed, and run whole for reference: 8 short epochs whose only
#: scheduled checkpoint is the last one (the stops make the others).
EXACT = [*TINY, "epochs=8", "gradient_steps_per_epoch=24", "checkpoint.every=100", "checkpoint.every_min=0",
         "checkpoint.save_buffer=true"]
#: Logged values that are timings, not results.
TIMINGS = ("env_steps_per_s", "gradient_steps_per_s")


def train_in_process(run_dir: Path, *overrides: str, **kwargs) -> dict:
    cfg = compose_config("config", overrides)
    validate_config(cfg)
    return train(cfg, run_dir, **kwargs)


def start_train(run_dir: Path, *overrides: str) -> tuple[subprocess.Popen, Path]:
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1"}
    stderr = run_dir.with_name(run_dir.name + ".stderr")
    with stderr.open("w") as handle:
        process = subprocess.Popen(
            [sys.executable, str(ROOT / "train.py"), *overrides, f"hydra.run.dir={run_dir}"],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=handle, text=True, env=env,
        )
    return process, stderr


def logged_epochs(run_dir: Path) -> int:
    frames = run_dir / "msrs_sac" / "scalars" / "frames.csv"
    return len(frames.read_text().splitlines()) if frames.exists() else 0


def wait_for(process: subprocess.Popen, condition, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and process.poll() is None:
        if condition():
            return
        time.sleep(0.01)
    raise AssertionError(f"the run ended (status {process.returncode}) or timed out before it could be stopped")


def log_rows(run_dir: Path) -> dict[str, str]:
    scalars = run_dir / "msrs_sac" / "scalars"
    return {p.stem: p.read_text() for p in sorted(scalars.glob("*.csv")) if p.stem not in TIMINGS}


def assert_same_run(run_dir: Path, reference: Path) -> None:
    """Same weights (actor, critics, targets, alpha), optimisers, counters and log rows."""
    ours = load_checkpoint(run_dir / "checkpoints" / "last.pt", training=True)
    theirs = load_checkpoint(reference / "checkpoints" / "last.pt", training=True)
    for key in ("epoch", "frames", "gradient_steps", "actor_updates"):
        assert ours["counters"][key] == theirs["counters"][key], key
    assert ours["loss"].keys() == theirs["loss"].keys()
    for key, value in theirs["loss"].items():
        assert torch.equal(ours["loss"][key], value), key
    for name, optimizer in theirs["optimizers"].items():
        for index, state in optimizer["state"].items():
            for key, value in state.items():
                assert torch.equal(ours["optimizers"][name]["state"][index][key], value), (name, index, key)
    assert log_rows(run_dir) == log_rows(reference)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The EXACT run, uninterrupted."""
    run_dir = tmp_path_factory.mktemp("uninterrupted") / "run"
    train_in_process(run_dir, *EXACT)
    return run_dir


# --------------------------------------------------------------------------- signals


def test_sigterm_mid_run_checkpoints_and_the_resumed_run_is_the_uninterrupted_one(tmp_path, reference, run_script_in_process):
    run_dir = tmp_path / "run"
    process, stderr = start_train(run_dir, *EXACT)
    wait_for(process, lambda: logged_epochs(run_dir) >= 2)
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=60) == 128 + signal.SIGTERM
    err = stderr.read_text()
    assert "Traceback" not in err
    last_line = err.strip().splitlines()[-1]
    match = re.fullmatch(rf"stopped at epoch (\d+) \(SIGTERM\); resume with: python train.py resume={re.escape(str(run_dir))}", last_line)
    assert match, last_line
    stopped = int(match[1])
    assert 2 <= stopped < 8
    assert load_checkpoint(run_dir / "checkpoints" / "last.pt", training=True)["counters"]["epoch"] == stopped
    assert logged_epochs(run_dir) == stopped  # the epoch under way was finished, not dropped
    assert not (run_dir / "policy.pt").exists() and not (run_dir / "results.json").exists()

    resumed = run_script_in_process("train", f"resume={run_dir}")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert_same_run(run_dir, reference)
    assert len(list((run_dir / ".hydra").glob("resumed-*"))) == 1


def test_sigint_after_a_checkpoint_saves_the_epoch_and_resumes(tmp_path, run_script_in_process):
    run_dir = tmp_path / "run"
    process, stderr = start_train(run_dir, *TINY, "epochs=500", "checkpoint.every=2")
    wait_for(process, lambda: (run_dir / "checkpoints" / "last.pt").exists())
    process.send_signal(signal.SIGINT)
    assert process.wait(timeout=60) == 128 + signal.SIGINT
    err = stderr.read_text()
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    match = re.fullmatch(rf"stopped at epoch (\d+) \(SIGINT\); resume with: python train.py resume={re.escape(str(run_dir))}",
                         err.strip().splitlines()[-1])
    assert match, err[-2000:]
    stopped = int(match[1])
    assert load_checkpoint(run_dir / "checkpoints" / "last.pt", training=True)["counters"]["epoch"] == stopped

    resumed = run_script_in_process("train", f"resume={run_dir}", f"epochs={stopped + 1}")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert load_checkpoint(run_dir / "checkpoints" / "last.pt")["counters"]["epoch"] == stopped + 1
    assert (run_dir / "results.json").exists()


def test_kill_9_after_a_checkpoint_then_resume_is_the_uninterrupted_run(tmp_path, reference, run_script_in_process):
    run_dir = tmp_path / "run"
    overrides = [o for o in EXACT if not o.startswith("checkpoint.every=")] + ["checkpoint.every=3"]
    process, _ = start_train(run_dir, *overrides)
    wait_for(process, lambda: (run_dir / "checkpoints" / "last.pt").exists() and logged_epochs(run_dir) >= 4)
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=60)
    assert load_checkpoint(run_dir / "checkpoints" / "last.pt", training=True)["counters"]["epoch"] < logged_epochs(run_dir)

    resumed = run_script_in_process("train", f"resume={run_dir}")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert_same_run(run_dir, reference)


def test_a_first_signal_asks_for_a_stop_a_second_stops_at_once():
    before = signal.getsignal(signal.SIGTERM)
    with StopSignals() as stop:
        stop.saved_epoch = 3
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.01)
        assert stop.signum == signal.SIGTERM
        with pytest.raises(TrainingStopped) as stopped:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.01)
        assert not stopped.value.saved and stopped.value.exit_code == 143 and stopped.value.epoch == 3
        with pytest.raises(TrainingStopped):  # not while a checkpoint is written: right after it
            with stop.writing():
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.01)
    assert signal.getsignal(signal.SIGTERM) is before


# --------------------------------------------------------------------------- checkpoints


def test_checkpoints_come_by_time_too_and_the_start_up_line_says_when(tmp_path, caplog):
    seen = []

    def hook(counters, policy):  # runs before the epoch's checkpoint: sees the previous one
        last = tmp_path / "checkpoints" / "last.pt"
        seen.append(load_checkpoint(last)["counters"]["epoch"] if last.exists() else None)

    with caplog.at_level("INFO", logger="train"):
        train_in_process(tmp_path, *TINY, "epochs=3", "checkpoint.every=100", "checkpoint.every_min=1e-6", on_epoch=hook)
    assert seen == [None, 1, 2]
    assert load_checkpoint(tmp_path / "checkpoints" / "previous.pt")["counters"]["epoch"] == 2
    assert "checkpoints/last.pt every 100 epochs or 1e-06 min, whichever comes first, at the end and on Ctrl-C or SIGTERM" in caplog.text


def test_full_disk_at_a_checkpoint_is_one_line_and_keeps_the_previous_one(tmp_path, monkeypatch, run_script_in_process):
    real_write = checkpoint_module._write_file
    calls = []

    def write(obj, path):
        calls.append(path)
        if len(calls) == 2:  # the second checkpoint: the disk fills up half way
            Path(path).write_bytes(b"\0" * 100)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real_write(obj, path)

    monkeypatch.setattr(checkpoint_module, "_write_file", write)
    run_dir = tmp_path / "run"
    result = run_script_in_process("train", *TINY, "epochs=3", "checkpoint.every=1", f"hydra.run.dir={run_dir}")
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    last = run_dir / "checkpoints" / "last.pt"
    assert result.stderr.strip().splitlines()[-1] == (
        f"error: could not write the checkpoint of epoch 2 to {last}: No space left on device (errno ENOSPC); "
        f"{last} still holds epoch 1"
    )
    assert load_checkpoint(last, training=True)["counters"]["epoch"] == 1
    assert sorted(p.name for p in last.parent.iterdir()) == ["last.pt"]  # no temporary file left


def test_a_corrupt_last_checkpoint_resumes_from_the_previous_one(tmp_path, run_script_in_process):
    run_dir = tmp_path / "run"
    train_in_process(run_dir, *TINY, "epochs=3", "checkpoint.every=1")
    (run_dir / "results.json").unlink()  # as if stopped after epoch 3: resume goes on to the end
    last = run_dir / "checkpoints" / "last.pt"
    last.write_bytes(last.read_bytes()[:1000])
    result = run_script_in_process("train", f"resume={run_dir}", "epochs=4")
    assert result.returncode == 0, result.stderr[-3000:]
    log = (run_dir / "train.log").read_text()
    assert f"{last} is unusable (checkpoint {last} is corrupt" in log
    assert f"resuming from {run_dir / 'checkpoints' / 'previous.pt'} (epoch 2)" in log
    assert load_checkpoint(last, training=True)["counters"]["epoch"] == 4
    assert load_checkpoint(run_dir / "checkpoints" / "previous.pt", training=True)["counters"]["epoch"] == 3
    assert (run_dir / "checkpoints" / "last.pt.unusable").exists()
    steps = [int(line.split(",")[0]) for line in (run_dir / "msrs_sac" / "scalars" / "frames.csv").read_text().splitlines()]
    assert steps == [1, 2, 3, 4]  # epoch 3 again, logged once


def test_no_checkpoint_yet_says_why(tmp_path, run_script_in_process):
    run_dir = tmp_path / "run"
    result = run_script_in_process("train", *TINY, "epochs=2", "checkpoint.every=50", f"hydra.run.dir={run_dir}")
    assert result.returncode == 0, result.stderr[-3000:]
    for name in ("checkpoints/last.pt", "checkpoints/previous.pt", "policy.pt", "results.json"):
        (run_dir / name).unlink(missing_ok=True)  # as if killed before its first checkpoint
    result = run_script_in_process("train", f"resume={run_dir}")
    assert result.returncode == 2
    line = result.stderr.strip().splitlines()[-1]
    assert re.fullmatch(
        rf"error: no checkpoint yet in {re.escape(str(run_dir))}: the run stopped at epoch 2, \d+\.\d min after it "
        r"started, before its first checkpoint \(checkpoints come every 50 epochs or every 5 min, at the end and on "
        r"Ctrl-C or SIGTERM\); start it again without resume=", line), line
    assert not list((run_dir / ".hydra").glob("resumed-*"))


# --------------------------------------------------------------------------- resume edge cases


def test_resume_of_a_finished_run_writes_nothing_and_fewer_epochs_is_an_error(tmp_path, run_script_in_process):
    run_dir = tmp_path / "run"
    assert run_script_in_process("train", *TINY, "epochs=2", f"hydra.run.dir={run_dir}").returncode == 0

    def snapshot():
        return {p.relative_to(run_dir): p.read_bytes() for p in sorted(run_dir.rglob("*")) if p.is_file()}

    before = snapshot()
    for extra in ([], ["epochs=2"]):
        result = run_script_in_process("train", f"resume={run_dir}", *extra)
        assert result.returncode == 0, result.stderr[-3000:]
        assert result.stdout.strip() == f"nothing to do: {run_dir} is finished (2 of 2 epochs); add epochs=N with N > 2 to train it further"
        assert "wrote:" not in result.stdout
        assert snapshot() == before

    result = run_script_in_process("train", f"resume={run_dir}", "epochs=1")
    assert result.returncode == 2
    assert result.stderr.strip().splitlines()[-1] == f"error: epochs=1 is below the 2 epochs {run_dir} has done: give epochs=2 or more"
    assert snapshot() == before


def test_atomic_text_writes_replace_whole_files_and_leave_no_partial(tmp_path, monkeypatch):
    path = tmp_path / "out" / "rows.json"
    checkpoint_module.atomic_write_text(path, "first\n")
    checkpoint_module.atomic_write_text(path, "second\n")
    assert path.read_text() == "second\n" and sorted(p.name for p in path.parent.iterdir()) == ["rows.json"]

    def torn(self, text):  # a stop (here: a full disk) in the middle of writing the new text
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Path, "write_text", torn)
    with pytest.raises(OSError):
        checkpoint_module.atomic_write_text(path, "third\n")
    monkeypatch.undo()
    assert path.read_text() == "second\n" and sorted(p.name for p in path.parent.iterdir()) == ["rows.json"]
