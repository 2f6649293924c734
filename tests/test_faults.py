"""Faults a run directory must survive (issue 10): crashes before the first checkpoint, two
launches at once, checkpoint files that are not checkpoints, orphaned temporary files."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from cfg import TINY

from s2r_lightning import rundir

ARGS = [*TINY, "agent=rad", "steps=160", "checkpoint.every=80"]


def cli(run_dir: Path, *extra: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "s2r_lightning.train", *ARGS, f"run_dir={run_dir}", *extra],
                          cwd=cwd, capture_output=True, text=True, timeout=300)


def errors(proc: subprocess.CompletedProcess) -> list[str]:
    return [ln for ln in proc.stderr.strip().splitlines() if ln.startswith("error:")]


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished tiny run: step_80, step_160 and last.ckpt."""
    run_dir = tmp_path_factory.mktemp("done") / "run"
    proc = cli(run_dir, cwd=run_dir.parent)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return run_dir


def _copy_run(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst, symlinks=True)
    return dst


# ------------------------------------------------------------------ 1. crash before a checkpoint
def test_a_start_that_never_checkpointed_does_not_block_the_directory(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "config.yaml").write_text("seed: 1\n")  # what a crash before the first checkpoint leaves
    (run_dir / "metrics.csv").write_text("env_step\n8\n")
    proc = cli(run_dir, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "never reached a checkpoint" in proc.stdout
    assert (run_dir / "checkpoints" / "last.ckpt").is_file()
    # the abandoned attempt's outputs are moved aside, not deleted
    assert (run_dir / rundir.ABANDONED / "metrics.csv").read_text() == "env_step\n8\n"


def test_resume_auto_starts_afresh_where_there_is_nothing_to_resume(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    proc = cli(run_dir, "resume=auto", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "resume=auto: no checkpoint" in proc.stdout
    assert (run_dir / "checkpoints" / "last.ckpt").is_file()


def test_resume_auto_continues_from_the_newest_loadable_checkpoint(finished: Path, tmp_path: Path) -> None:
    run_dir = _copy_run(finished, tmp_path / "run")
    last = run_dir / "checkpoints" / "last.ckpt"
    good = run_dir / "checkpoints" / "step_000000080.ckpt"
    last.unlink()
    last.write_bytes(good.read_bytes()[:1000])  # a truncated last.ckpt
    (run_dir / "checkpoints" / "step_000000160.ckpt").write_bytes(b"")  # and an empty newest step file
    start = rundir.decide_start(run_dir, "auto")
    assert start.checkpoint == good and "did not load" in (start.notice or "")
    proc = cli(run_dir, "resume=auto", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f"continuing from {good}" in proc.stdout
    ckpt = torch.load(run_dir / "checkpoints" / "last.ckpt", weights_only=False, map_location="cpu")
    assert ckpt["counters"]["env_steps"] == 160


# ------------------------------------------------------------------ 2. one process per run directory
def test_a_second_process_is_refused_while_the_first_holds_the_directory(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    lock = rundir.RunDirLock(run_dir)
    lock.acquire()  # this test process plays the live owner
    try:
        proc = cli(run_dir, cwd=tmp_path)
    finally:
        lock.release()
    assert proc.returncode == 2
    (line,) = errors(proc)
    assert f"in use by another process (pid {os.getpid()})" in line
    assert sorted(p.name for p in run_dir.iterdir()) == [rundir.LOCK_NAME]  # nothing written


def test_the_lock_dies_with_its_process(tmp_path: Path) -> None:
    code = f"from s2r_lightning.rundir import RunDirLock; RunDirLock({str(tmp_path)!r}).acquire(); import os; os._exit(0)"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
    lock = rundir.RunDirLock(tmp_path)
    lock.acquire()  # no stale lock: the kernel released it when the owner died
    lock.release()


# ------------------------------------------------------------------ 7. files that are not checkpoints
@pytest.mark.parametrize("content", [b"", b"garbage, not a checkpoint", "torch"], ids=["empty", "garbage", "foreign"])
def test_resume_from_a_file_that_is_not_a_checkpoint(tmp_path: Path, content: bytes | str) -> None:
    path = tmp_path / "x.ckpt"
    if content == "torch":
        torch.save({"state_dict": {"w": torch.zeros(2)}}, path)  # a torch file, not ours
    else:
        path.write_bytes(content)
    run_dir = tmp_path / "run"
    proc = cli(run_dir, f"resume={path}", cwd=tmp_path)
    assert proc.returncode == 2
    (line,) = errors(proc)
    assert f"not a checkpoint: {path}" in line
    assert not run_dir.exists()


def test_resume_last_names_the_newest_loadable_checkpoint(finished: Path, tmp_path: Path) -> None:
    run_dir = _copy_run(finished, tmp_path / "run")
    last = run_dir / "checkpoints" / "last.ckpt"
    last.unlink()
    last.write_bytes(b"\0" * 100)
    with pytest.raises(rundir.RunDirError, match="step_000000160.ckpt"):
        rundir.decide_start(run_dir, "last")


def test_orphaned_temporary_files_are_cleaned_at_start(finished: Path, tmp_path: Path) -> None:
    run_dir = _copy_run(finished, tmp_path / "run")
    orphan = run_dir / "checkpoints" / "step_000000240.ckpt.tmp"
    orphan.write_bytes(b"half a checkpoint")
    proc = cli(run_dir, "resume=last", "steps=240", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "removed 1 temporary file" in proc.stdout
    assert not orphan.exists()
    assert not list((run_dir / "checkpoints").glob("*.tmp"))


# ------------------------------------------------------------------ 5. checkpoints and the disk
def test_checkpoints_never_pass_through_tmpdir(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    env = {**os.environ, "TMPDIR": str(tmp_path / "no_such_tmpdir")}  # any use of it would fail
    proc = subprocess.run([sys.executable, "-m", "s2r_lightning.train", *ARGS, "eval.video=false", f"run_dir={run_dir}"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert rundir.loadable(run_dir / "checkpoints" / "last.ckpt")


def test_a_full_disk_at_a_checkpoint_stops_with_the_path_and_keeps_the_last_good_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import errno

    from cfg import compose_cfg

    import s2r_lightning.callbacks.checkpoint as ck
    from s2r_lightning.errors import ResourceError
    from s2r_lightning.train import train

    real, calls = ck.write_file, []

    def fill_disk(obj, path):
        calls.append(path)
        if len(calls) == 2:  # the second checkpoint: write half, then the disk is full
            path.write_bytes(b"partial")
            raise OSError(errno.ENOSPC, "No space left on device")
        real(obj, path)

    monkeypatch.setattr(ck, "write_file", fill_disk)
    run_dir = tmp_path / "run"
    with pytest.raises(ResourceError, match=r"no space left writing checkpoint .*step_000000160\.ckpt: it needs about") as err:
        train(compose_cfg([*ARGS, f"run_dir={run_dir}"]))
    assert "last good checkpoint" in str(err.value) and "untouched" in str(err.value)
    ckpts = run_dir / "checkpoints"
    assert sorted(p.name for p in ckpts.iterdir()) == ["last.ckpt", "step_000000080.ckpt"]  # no temporary left
    assert torch.load(ckpts / "last.ckpt", weights_only=False, map_location="cpu")["counters"]["env_steps"] == 80


# ------------------------------------------------------------------ 6. the memmap replay and the disk
def test_memmap_replay_reserves_its_blocks_up_front(tmp_path: Path) -> None:
    from s2r_lightning.data.storage import make_storage

    st = make_storage("memmap", capacity=500, frame_shape=(3, 32, 32), action_dim=2, frame_dtype=__import__("numpy").uint8,
                      device=torch.device("cpu"), directory=tmp_path)
    frames = tmp_path / "frames.npy"
    assert frames.stat().st_blocks * 512 >= frames.stat().st_size  # not sparse: every block allocated
    del st


def test_memmap_replay_on_a_full_disk_is_a_clear_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import errno

    import numpy as np

    from s2r_lightning.data.storage import make_storage
    from s2r_lightning.errors import ResourceError

    def full(fd, offset, length):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "posix_fallocate", full)
    with pytest.raises(ResourceError, match=r"replay.storage=memmap: no space for .*frames\.npy .* needed.*replay.capacity"):
        make_storage("memmap", capacity=500, frame_shape=(3, 32, 32), action_dim=2, frame_dtype=np.uint8,
                     device=torch.device("cpu"), directory=tmp_path)
    assert not (tmp_path / "frames.npy").exists()
