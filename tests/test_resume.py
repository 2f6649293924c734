"""Exact resume: a run killed after a checkpoint and resumed equals the uninterrupted run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import TINY, interrupt_after_first_checkpoint, killed_and_resumed

from s2r_lightning.compare import first_difference, metric_rows

ARGS = [*TINY, "agent=s2r", "steps=240", "checkpoint.every=80", "eval.every=80", "trainer.deterministic=true"]


def cli(run_dir: Path, *extra: str, precision: str = "32-true") -> list[str]:
    return [sys.executable, "-m", "s2r_lightning.train", *ARGS, f"trainer.precision={precision}",
            f"run_dir={run_dir}", *extra]


rows = metric_rows


class Reference(type(Path())):  # type: ignore[misc]
    """The reference run's directory, carrying the precision it ran in."""

    precision: str = "32-true"


@pytest.fixture(scope="module", params=["32-true", "bf16-mixed"])
def reference(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Reference:
    """An uninterrupted run in each precision: exact resume and determinism must hold in both."""
    run_a = Reference(tmp_path_factory.mktemp("a") / "run")
    run_a.precision = request.param
    subprocess.run(cli(run_a, precision=run_a.precision), check=True, capture_output=True, timeout=300)
    return run_a


def _interrupt(run_b: Path, sig: int, cwd: Path, precision: str) -> tuple[int, str, str]:
    """Start a run, send `sig` once its first periodic checkpoint exists; (exit code, out, err)."""
    return interrupt_after_first_checkpoint(cli(run_b, precision=precision), run_b, cwd, sig)


def _interrupt_and_resume(run_b: Path, sig: int, cwd: Path, precision: str) -> subprocess.CompletedProcess:
    for attempt in range(3):
        # On a loaded machine the rest of this tiny run can finish before the signal lands (exit
        # 0, no stop message): that attempt tests nothing, so try again in a fresh directory.
        run = run_b.with_name(f"{run_b.name}_{attempt}")
        code, out, err = _interrupt(run, sig, cwd, precision)
        if sig == signal.SIGKILL:
            assert code == -signal.SIGKILL
            break
        assert code == 0, err[-2000:]  # a clean stop after checkpointing
        if f"stopped by {signal.Signals(sig).name}" in out:
            break
    else:
        pytest.fail(f"{signal.Signals(sig).name} landed after the end of training in 3 attempts")
    run.rename(run_b)
    return subprocess.run(cli(run_b, "resume=last", precision=precision), cwd=cwd, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM, signal.SIGINT], ids=["sigkill", "sigterm", "sigint"])
def test_killed_run_resumes_bit_exact(reference: Reference, tmp_path: Path, sig: int) -> None:
    run_b = tmp_path / "run"
    done = _interrupt_and_resume(run_b, sig, tmp_path, reference.precision)
    assert done.returncode == 0, done.stderr[-3000:]
    # same losses, episode and eval returns row for row; same counters and final parameters
    assert first_difference(reference, run_b) is None
    assert len(rows(run_b)) > 10


def test_a_checkpoint_between_the_updates_of_one_step_resumes_bit_exact(tmp_path: Path) -> None:
    # updates_per_step=3: the checkpoint at env step 80 is written after the first of the three
    # updates of the step that crosses it; the resume makes the other two before stepping on.
    import torch

    ref, run_b = killed_and_resumed(lambda d, *e: cli(d, "agent.updates_per_step=3", *e), tmp_path)
    ckpt = torch.load(run_b / "checkpoints" / "step_000000080.ckpt", map_location="cpu", weights_only=False, mmap=True)
    assert ckpt["counters"]["updates"] % 3 == 1  # written between the updates of a step
    assert first_difference(ref, run_b) is None
    # The final checkpoint holds the last step's every update and no unwritten metrics, so a
    # resume of the finished run owes nothing and writes no row
    final = torch.load(ref / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    last_row = [r for r in rows(ref) if r.get("train/critic_loss")][-1]
    assert final["counters"]["env_steps"] == 240 and final["counters"]["updates"] % 3 == 0
    assert float(last_row["env_step"]) == 240.0 and float(last_row["updates"]) == final["counters"]["updates"]
    assert final["metric_sums"]["counts"] == {}
    before = rows(ref)
    again = subprocess.run(cli(ref, "agent.updates_per_step=3", "resume=auto"), cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    assert rows(ref) == before


def test_resume_refuses_another_config(reference: Path, tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "s2r_lightning.train", *ARGS, f"run_dir={reference}", "resume=last", "agent=rad"],
        cwd=tmp_path, capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 2
    assert "agent.name: 's2r' -> 'rad'" in proc.stderr and "allow_config_change" in proc.stderr


def test_same_command_twice_is_deterministic(reference: Reference, tmp_path: Path) -> None:
    again = tmp_path / "run"
    subprocess.run(cli(again, precision=reference.precision), check=True, capture_output=True, timeout=300, env={**os.environ})
    assert rows(again) == rows(reference)


def test_checkpoint_files_and_keep_last(reference: Path) -> None:
    ckpts = sorted(p.name for p in (reference / "checkpoints").iterdir())
    # every=80 over 240 env steps: 80, 160, 240, keep_last=3; last.ckpt is the newest, no temp files
    assert ckpts == ["last.ckpt", "step_000000080.ckpt", "step_000000160.ckpt", "step_000000240.ckpt"]
    assert os.path.samefile(reference / "checkpoints" / "last.ckpt", reference / "checkpoints" / "step_000000240.ckpt")


def test_the_final_checkpoint_holds_no_unwritten_metrics(reference: Reference) -> None:
    """The last interval's row is in metrics.csv before the final checkpoint is written: a run
    killed after that checkpoint (before its process exits) has lost no row, and a resume of it,
    which makes no update, has nothing to write."""
    import torch

    ckpt = torch.load(reference / "checkpoints" / "step_000000240.ckpt", map_location="cpu", weights_only=False)
    assert ckpt["counters"]["env_steps"] == 240
    assert ckpt["metric_sums"]["sums"] == {} and ckpt["metric_sums"]["counts"] == {}
    update_rows = [r for r in rows(reference) if r.get("train/critic_loss")]
    assert update_rows and float(update_rows[-1]["env_step"]) == 240.0


def test_resume_auto_of_a_finished_run_returns_its_final_score_and_trains_nothing(tmp_path: Path) -> None:
    """What a replayed sweep or search (make sweep, make tune: resume=auto) gets for a trial whose
    run is already done: its stored final evaluation, without a step more."""
    from helpers import compose_cfg

    from s2r_lightning.train import train

    run = tmp_path / "run"
    args = [*TINY, "agent=state_sac", f"run_dir={run}", "eval.video=false"]
    first = train(compose_cfg(args))
    rows = metric_rows(run)
    again = train(compose_cfg([*args, "resume=auto"]))
    assert first is not None and again == first
    assert metric_rows(run) == rows  # no update, no evaluation, no row added
