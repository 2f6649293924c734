"""DDP on the CPU with 2 processes (gloo): per-rank envs and buffers, ranks in sync, exact resume."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import torch
from helpers import TINY

from s2r_lightning.compare import first_difference, metric_rows

ARGS = [*TINY, "agent=s2r", "steps=320", "eval.every=160", "checkpoint.every=160",
        "trainer.devices=2", "trainer.strategy=ddp", "trainer.accelerator=cpu"]


def cli(run_dir: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "s2r_lightning.train", *ARGS, f"run_dir={run_dir}", *extra]


rows = metric_rows


def test_ddp_two_ranks_train_in_sync_and_resume_exactly(tmp_path: Path) -> None:
    run_a = tmp_path / "a"
    # Every checkpoint all-gathers a parameter checksum and fails the run if ranks differ.
    done = subprocess.run(cli(run_a), cwd=tmp_path, capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stderr[-3000:]
    ckpt = torch.load(run_a / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    side = torch.load(run_a / "checkpoints" / "last.ckpt.rank1", map_location="cpu", weights_only=False)
    # counters are totals over ranks: 320 env steps = 2 ranks x 160
    assert ckpt["counters"]["world_size"] == 2 and ckpt["counters"]["env_steps"] == 160
    # each rank owns its env seed and buffer: different collected data
    f0, f1 = ckpt["EnvDataModule"]["buffer"]["storage"]["frames"], side["buffer"]["storage"]["frames"]
    assert f0.shape == f1.shape and not torch.equal(f0, f1)
    evals = [float(r["env_step"]) for r in rows(run_a) if r["eval/episode_return"] != ""]
    assert evals == [0.0, 160.0, 320.0]  # RAD evaluates at step 0 too

    run_b = tmp_path / "b"
    proc = subprocess.Popen(cli(run_b), cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    target = run_b / "checkpoints" / "step_000000160.ckpt"
    deadline = time.time() + 300
    while not target.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    assert target.exists()
    time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGKILL)  # both ranks die at once
    proc.wait(timeout=60)
    resumed = subprocess.run(cli(run_b, "resume=last"), cwd=tmp_path, capture_output=True, text=True, timeout=400)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert first_difference(run_a, run_b) is None


def _sync_check_worker(rank: int, port: int, perturb: bool, results) -> None:
    import torch.distributed as dist

    from s2r_lightning import ddp
    from s2r_lightning.hyper import SACHyper
    from s2r_lightning.module import SACModule

    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=2)
    try:
        torch.manual_seed(0)  # the same parameters on both ranks
        m = SACModule(obs_shape=(5,), action_dim=2, hp=SACHyper(hidden_dim=8, augment="identity"))
        if perturb and rank == 1:
            with torch.no_grad():
                m.log_alpha.add_(1e-6)
        try:
            ddp.assert_ranks_in_sync(m, env_step=m.counters.total_env_steps)
            results[rank] = "in sync"
        except RuntimeError as err:
            results[rank] = str(err)
    finally:
        dist.destroy_process_group()


def test_rank_sync_check_detects_a_diverged_rank() -> None:
    import socket

    import torch.multiprocessing as mp

    for perturb in (False, True):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        manager = mp.Manager()
        results = manager.dict()
        mp.spawn(_sync_check_worker, args=(port, perturb, results), nprocs=2, join=True)
        if perturb:
            assert all("DDP ranks diverged" in results[r] for r in (0, 1))
        else:
            assert dict(results) == {0: "in sync", 1: "in sync"}


POISON_RANK_1 = """
import os

if os.environ.get("LOCAL_RANK") == "1":  # this rank's critic loss turns NaN from its 41st update on
    import s2r_lightning.module as module

    real, calls = module.critic_loss, [0]

    def poisoned(q1, q2, target):
        calls[0] += 1
        loss, metrics = real(q1, q2, target)
        return (loss * float("nan"), metrics) if calls[0] > 40 else (loss, metrics)

    module.critic_loss = poisoned

from s2r_lightning.train import main

main()
"""


def test_a_non_finite_loss_on_one_rank_stops_every_rank(tmp_path: Path) -> None:
    """The NaN reaches rank 0 through the gradient all-reduce: both ranks stop with the one-line
    error (none waits forever in a collective for the other) and the last good checkpoint stays."""
    script = tmp_path / "poison_rank_1.py"
    script.write_text(POISON_RANK_1)
    run_dir = tmp_path / "run"
    args = [a for a in ARGS if not a.startswith("steps=")]
    proc = subprocess.run([sys.executable, str(script), *args, "steps=640", f"run_dir={run_dir}"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=400)
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr and "Connection closed" not in proc.stderr, proc.stderr[-3000:]
    (line,) = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]  # rank 0's, once
    m = re.fullmatch(r"error: non-finite \w+ at env step (\d+); run stopped; the last good checkpoint is (\S+)", line)
    assert m and Path(m.group(2)) == run_dir / "checkpoints" / "last.ckpt", line
    last = torch.load(run_dir / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert 0 < last["counters"]["env_steps"] * 2 < int(m.group(1)) < 640
    assert all(torch.isfinite(v).all() for v in last["state_dict"].values() if v.is_floating_point())


def _nan_watch_worker(rank: int, port: int, results) -> None:
    import torch.distributed as dist

    from s2r_lightning.metrics_log import MetricAccumulator, NonFiniteLossError

    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=2)
    try:
        acc = MetricAccumulator()
        acc.across_ranks = True
        acc.watch("critic_loss", torch.tensor(float("nan") if rank == 1 else 1.0), env_step=104)
        acc.watch("actor_loss", torch.tensor(float("nan") if rank == 0 else 1.0), env_step=96)
        acc.add({"train/critic_loss": torch.tensor(1.0)})
        try:
            acc.check(local=True)  # this rank's own losses alone: no collective
            results[(rank, "local")] = "finite"
        except NonFiniteLossError as err:
            results[(rank, "local")] = str(err)
        for how in ("check", "flush"):  # collective: every rank names the earliest over both
            try:
                getattr(acc, how)()
                results[(rank, how)] = "finite"
            except NonFiniteLossError as err:
                results[(rank, how)] = str(err)
    finally:
        dist.destroy_process_group()


def test_a_non_finite_loss_on_either_rank_is_seen_by_both() -> None:
    import socket

    import torch.multiprocessing as mp

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    results = mp.Manager().dict()
    mp.spawn(_nan_watch_worker, args=(port, results), nprocs=2, join=True)
    assert results[(0, "local")] == "non-finite actor_loss at env step 96; run stopped"
    assert results[(1, "local")] == "non-finite critic_loss at env step 104; run stopped"
    for rank in (0, 1):
        for how in ("check", "flush"):  # the earliest, not the first watched
            assert results[(rank, how)] == "non-finite actor_loss at env step 96; run stopped"


def _sigterm_after_first_checkpoint(run_dir: Path, whole_group: bool) -> subprocess.CompletedProcess:
    proc = subprocess.Popen(cli(run_dir, "steps=3200"), cwd=run_dir.parent, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    target = run_dir / "checkpoints" / "step_000000160.ckpt"
    deadline = time.time() + 300
    while not target.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    assert target.exists(), "no periodic checkpoint was written"
    time.sleep(1.0)  # mid-update on both ranks
    if whole_group:  # a cluster's notice reaches every rank (srun --signal, scancel)
        os.killpg(proc.pid, signal.SIGTERM)
    else:  # kill <pid> of the launching process: rank 0 alone
        proc.send_signal(signal.SIGTERM)
    try:
        out, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        raise AssertionError(f"the ranks did not stop within 120 s of SIGTERM (a deadlock): {err[-2000:]}") from None
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def test_sigterm_stops_every_rank_at_one_checkpoint(tmp_path: Path) -> None:
    """SIGTERM to rank 0 alone or to every rank: all ranks stop at one env step with a checkpoint
    (and rank 1's state beside it), exit 0, and the run resumes."""
    for whole_group in (False, True):
        run = tmp_path / f"group_{whole_group}"
        done = _sigterm_after_first_checkpoint(run, whole_group)
        assert done.returncode == 0, done.stderr[-3000:]
        assert "stopped by SIGTERM" in done.stdout, done.stdout[-2000:]
        last = run / "checkpoints" / "last.ckpt"
        ckpt = torch.load(last, map_location="cpu", weights_only=False)
        side = torch.load(last.with_name("last.ckpt.rank1"), map_location="cpu", weights_only=False)
        step = int(ckpt["counters"]["env_steps"])  # per rank
        assert step > 80 and int(side["env_steps"]) == step  # both ranks' states at one env step
        # it continues from there: a short budget past the stop
        resumed = subprocess.run(cli(run, "resume=last", f"steps={2 * step + 160}"), cwd=tmp_path,
                                 capture_output=True, text=True, timeout=400)
        assert resumed.returncode == 0, resumed.stderr[-3000:]
