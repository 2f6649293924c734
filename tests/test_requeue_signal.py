"""SIGUSR2, the cluster's time-limit notice: checkpoint at the env step reached, then the requeue.

submitit sends SIGUSR2 `signal_delay_s` before a job's time limit and has installed its own
handler (requeue, exit) before the job runs. A run stops at the next update boundary, writes its
checkpoint, and only then calls that handler; without one it exits 0 like on SIGTERM.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
import torch
from helpers import TINY, compose_cfg, interrupt_after_first_checkpoint
from s2r_lightning.callbacks.graceful_stop import STOP_SIGNALS, EarlySignals, GracefulStop

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGUSR2"), reason="no SIGUSR2 on this platform")

# A budget far beyond the first checkpoint (env step 80): the signal always lands mid-run.
ARGS = [*TINY, "agent=rad", "steps=4000", "eval.every=100000"]


def saved(path: Path) -> dict[str, Any]:
    return torch.load(path, map_location="cpu", weights_only=False, mmap=True)


def test_sigusr2_checkpoints_the_env_step_reached_and_resume_continues_from_it(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    cmd = [sys.executable, "-m", "s2r_lightning.train", *ARGS, f"run_dir={run_dir}"]
    # a moment after the periodic checkpoint: the stop is at a later update boundary
    code, out, err = interrupt_after_first_checkpoint(cmd, run_dir, tmp_path, signal.SIGUSR2, delay_s=0.5)
    assert code == 0, err[-2000:]  # no previous handler: a clean stop, as on SIGTERM
    stopped = re.search(r"stopped by SIGUSR2 at env step (\d+);", out)
    assert stopped, out[-2000:]
    step = int(stopped.group(1))
    assert 80 < step < 4000  # past the periodic checkpoint: the steps since it are kept
    ckpt = run_dir / "checkpoints" / f"step_{step:09d}.ckpt"
    last = saved(run_dir / "checkpoints" / "last.ckpt")
    assert ckpt.is_file() and last["counters"]["env_steps"] == step
    repeat = int(last["run_config"]["task"]["action_repeat"])

    budget = step + 4 * repeat  # the budget may change on resume: four more policy steps
    resumed = subprocess.run(
        [*cmd, "resume=last", f"steps={budget}", "logger.progress=true", "logger.progress_every_s=0.001"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    progress = [int(m.group(1)) for m in re.finditer(r"^env steps (\d+)/", resumed.stdout, re.M)]
    assert progress[0] == step + repeat  # the first policy step after the one checkpointed
    assert f"done: {budget} env steps" in resumed.stdout


def test_the_previous_sigusr2_handler_runs_after_the_checkpoint_and_the_trainer(tmp_path: Path) -> None:
    """In-process, as under submitit: its handler is installed before train() starts."""
    from s2r_lightning.train import train

    run_dir = tmp_path / "run"
    calls: list[tuple[int, int, bool]] = []

    def requeue(signum: int, frame: Any) -> None:  # submitit's checkpoint_and_try_requeue, recorded
        step = saved(run_dir / "checkpoints" / "last.ckpt")["counters"]["env_steps"]
        calls.append((signum, step, signal.getsignal(signal.SIGUSR2) is requeue))

    def notice() -> None:  # the cluster, once the first periodic checkpoint exists
        deadline = time.time() + 240
        while not (run_dir / "checkpoints" / "last.ckpt").exists() and time.time() < deadline:
            time.sleep(0.02)
        time.sleep(0.5)  # past the batch end that wrote it: the stop is at a later update boundary
        os.kill(os.getpid(), signal.SIGUSR2)

    before = signal.signal(signal.SIGUSR2, requeue)
    sigterm = signal.getsignal(signal.SIGTERM)
    try:
        sender = threading.Thread(target=notice, daemon=True)
        sender.start()
        out = train(compose_cfg([*ARGS, f"run_dir={run_dir}"]))
        sender.join(timeout=10)
        # called once, with the checkpoint of the env step the run stopped at already written,
        # and after this project's handlers were taken down again
        step = out["counters"]["env_steps"]
        assert 80 < step < 4000
        assert calls == [(signal.SIGUSR2, step, True)]
        assert signal.getsignal(signal.SIGTERM) == sigterm
    finally:
        signal.signal(signal.SIGUSR2, before)


class _Checkpoint:
    last_saved_step = -1
    last_path = Path("last.ckpt")

    def __init__(self, log: list[str]) -> None:
        self.log = log

    def save(self, trainer: Any, pl_module: Any) -> None:
        self.log.append("checkpoint")


def _fakes() -> tuple[Any, Any]:
    trainer = SimpleNamespace(world_size=1, is_global_zero=True, should_stop=False)
    pl_module = SimpleNamespace(stop_requested=False, counters=SimpleNamespace(total_env_steps=120))
    return trainer, pl_module


@pytest.mark.parametrize("previous", [True, False], ids=["previous_handler", "no_handler"])
def test_the_hand_over_waits_for_the_checkpoint_and_the_end_of_training(previous: bool) -> None:
    log: list[str] = []
    before = signal.signal(signal.SIGUSR2, (lambda s, f: log.append("requeue")) if previous else signal.SIG_DFL)
    try:
        early = EarlySignals()
        early.install()
        stop = GracefulStop(_Checkpoint(log), early)
        trainer, pl_module = _fakes()
        stop.setup(trainer, pl_module, "fit")
        stop.on_train_start(trainer, pl_module)
        os.kill(os.getpid(), signal.SIGUSR2)
        assert log == []  # recorded only: the requeue must wait for the checkpoint
        stop.on_train_batch_end(trainer, pl_module, None, None, 0)
        assert log == ["checkpoint"] and trainer.should_stop
        stop.on_train_end(trainer, pl_module)
        assert log == ["checkpoint"]  # not from inside the trainer's hooks
        early.restore()  # train(), after Trainer.fit returned
        assert log == (["checkpoint", "requeue"] if previous else ["checkpoint"])
    finally:
        signal.signal(signal.SIGUSR2, before)


def test_a_sigusr2_before_the_first_update_stops_and_still_requeues() -> None:
    log: list[str] = []
    before = signal.signal(signal.SIGUSR2, lambda s, f: log.append("requeue"))
    try:
        early = EarlySignals()
        early.install()
        os.kill(os.getpid(), signal.SIGUSR2)  # while the run is being built
        stop = GracefulStop(_Checkpoint(log), early)
        trainer, pl_module = _fakes()
        stop.setup(trainer, pl_module, "fit")
        stop.on_train_start(trainer, pl_module)
        assert pl_module.stop_requested and trainer.should_stop
        stop.on_train_end(trainer, pl_module)
        early.restore()
        assert log == ["requeue"]  # nothing new to checkpoint, the requeue still happens
    finally:
        signal.signal(signal.SIGUSR2, before)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGUSR2], ids=["sigterm", "sigusr2"])
def test_a_signal_during_the_step0_evaluation_stops_before_the_first_update(sig: int) -> None:
    log: list[str] = []
    before = signal.signal(sig, signal.SIG_DFL)
    try:
        early = EarlySignals()
        early.install()
        stop = GracefulStop(_Checkpoint(log), early)
        trainer, pl_module = _fakes()
        stop.setup(trainer, pl_module, "fit")  # nothing yet
        os.kill(os.getpid(), sig)  # the step-0 evaluation runs after setup, before on_train_start
        stop.on_train_start(trainer, pl_module)
        assert pl_module.stop_requested and trainer.should_stop and stop.received == sig
        stop.on_train_end(trainer, pl_module)
        early.restore()
        assert log == []
    finally:
        signal.signal(sig, before)


class _TwoRanks:
    """A strategy whose other rank answers `others[i]` to the i-th reduce_boolean_decision."""

    def __init__(self, *others: bool) -> None:
        self.others, self.calls = others, 0

    def reduce_boolean_decision(self, decision: bool, all: bool = True) -> bool:
        other = self.others[self.calls]
        self.calls += 1
        return (decision and other) if all else (decision or other)


@pytest.mark.parametrize("here", [True, False], ids=["this_rank", "other_rank"])
def test_a_signal_during_the_step0_evaluation_on_one_rank_stops_every_rank_before_the_first_update(here: bool) -> None:
    """Under DDP a signal on one rank during the step-0 evaluation: every rank stops before its
    first update (one rank going on into the update's all-reduce alone would hang)."""
    before = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        early = EarlySignals()
        early.install()
        stop = GracefulStop(_Checkpoint([]), early)
        trainer, pl_module = _fakes()
        # the other rank's signal, if any, comes during the evaluation too
        trainer.world_size, trainer.strategy = 2, _TwoRanks(False, not here)
        stop.setup(trainer, pl_module, "fit")
        stop.first().on_train_start(trainer, pl_module)  # first in the trainer's list
        assert signal.getsignal(signal.SIGTERM) == stop._handler and not pl_module.stop_requested
        if here:
            os.kill(os.getpid(), signal.SIGTERM)  # during the evaluation, in the next callback
        stop.on_train_start(trainer, pl_module)
        assert pl_module.stop_requested and trainer.should_stop
        assert stop.received == (signal.SIGTERM if here else None)
        stop.on_train_end(trainer, pl_module)
        assert signal.getsignal(signal.SIGTERM) == early._handler
        early.restore()
    finally:
        signal.signal(signal.SIGTERM, before)


def test_without_a_signal_no_rank_stops_at_the_start() -> None:
    trainer, pl_module = _fakes()
    trainer.world_size, trainer.strategy = 2, _TwoRanks(False, False)
    stop = GracefulStop(_Checkpoint([]))
    before = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}
    try:
        stop.first().on_train_start(trainer, pl_module)
        stop.on_train_start(trainer, pl_module)
        assert not pl_module.stop_requested and not trainer.should_stop
        assert trainer.strategy.calls == 2  # one agreement before the evaluation, one after
        stop.on_train_end(trainer, pl_module)
        assert {sig: signal.getsignal(sig) for sig in STOP_SIGNALS} == before
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)
