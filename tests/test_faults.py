"""Faults a run directory must survive: crashes before the first checkpoint, two
launches at once, checkpoint files that are not checkpoints, orphaned temporary files."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from helpers import TINY
from omegaconf import OmegaConf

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


def test_an_abandoned_start_takes_its_best_checkpoint_with_it(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    (run_dir / "checkpoints").mkdir(parents=True)
    (run_dir / "metrics.csv").write_text("env_step\n8\n")
    # save_best writes at the evaluation at env step 0, before any periodic checkpoint
    (run_dir / "checkpoints" / "best.ckpt").write_bytes(b"the earlier attempt's best")
    start = rundir.decide_start(run_dir, None)
    assert start.abandon and start.checkpoint is None
    rundir.abandon_outputs(run_dir)
    assert not (run_dir / "checkpoints" / "best.ckpt").exists()
    assert (run_dir / rundir.ABANDONED / "checkpoints" / "best.ckpt").read_bytes() == b"the earlier attempt's best"
    assert (run_dir / rundir.ABANDONED / "metrics.csv").is_file()
    # a second abandoned attempt gets a folder of its own: the first is kept
    (run_dir / "metrics.csv").write_text("env_step\n16\n")
    assert rundir.abandon_outputs(run_dir) == run_dir / f"{rundir.ABANDONED}_2"
    assert (run_dir / rundir.ABANDONED / "metrics.csv").read_text() == "env_step\n8\n"
    assert (run_dir / f"{rundir.ABANDONED}_2" / "metrics.csv").read_text() == "env_step\n16\n"


def test_resume_auto_with_no_loadable_checkpoint_moves_the_old_ones_out_of_the_new_run_s_way(tmp_path: Path) -> None:
    """Checkpoints that do not load (an older code version's, truncated ones) go with the old
    outputs: left in place, step_000000160.ckpt would outrank the new run's own (keep_last keeps
    the newest env steps; resume=auto would try it first)."""
    run_dir = tmp_path / "run"
    ckpts = run_dir / "checkpoints"
    ckpts.mkdir(parents=True)
    (run_dir / "metrics.csv").write_text("env_step\n8\n")
    for name in ("step_000000160.ckpt", "step_000000160.ckpt.rank1", "last.ckpt"):
        (ckpts / name).write_bytes(b"not a checkpoint")
    proc = cli(run_dir, "resume=auto", "checkpoint.keep_last=1", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "none of its checkpoints loads" in proc.stdout and str(run_dir / rundir.ABANDONED) in proc.stdout
    moved = run_dir / rundir.ABANDONED / "checkpoints"
    assert sorted(p.name for p in moved.iterdir()) == ["last.ckpt", "step_000000160.ckpt", "step_000000160.ckpt.rank1"]
    assert sorted(p.name for p in ckpts.glob("step_*")) == ["step_000000160.ckpt"]  # the new run's own, kept
    assert rundir.loadable(ckpts / "step_000000160.ckpt") and rundir.loadable(ckpts / "last.ckpt")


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
    code = (f"from s2r_lightning.rundir import RunDirLock; RunDirLock({str(tmp_path)!r}).acquire(); "
            "print('held', flush=True); import sys; sys.stdin.read(); import os; os._exit(0)")
    child = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "held"
        with pytest.raises(rundir.RunDirError, match="in use by another process"):
            rundir.RunDirLock(tmp_path).acquire()  # the live owner holds it
    finally:
        child.kill()  # dies without releasing anything itself
        child.wait(timeout=60)
    lock = rundir.RunDirLock(tmp_path)
    lock.acquire()  # no stale lock: the kernel released it when the owner died
    lock.release()


def test_a_filesystem_without_locks_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import errno
    import fcntl

    def no_flock(fd: int, op: int) -> None:
        raise OSError(errno.ENOSYS, os.strerror(errno.ENOSYS))

    monkeypatch.setattr(fcntl, "flock", no_flock)  # a cluster filesystem mounted without flock
    with pytest.raises(rundir.RunDirError, match=r"is on a filesystem without file locks \(Function not implemented\); allowed: "):
        rundir.RunDirLock(tmp_path).acquire()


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


def test_a_two_rank_checkpoint_without_its_rank_state_is_passed_over(tmp_path: Path) -> None:
    """A kill between the ranks' writes leaves last.ckpt of one env step beside rank 1's state of
    the previous one, or a step checkpoint whose rank 1 state was never written."""
    ckpts = tmp_path / "checkpoints"
    ckpts.mkdir()

    def checkpoint(name: str, per_rank: int, side: int | None) -> None:
        torch.save({"counters": {"world_size": 2, "env_steps": per_rank}, "run_config": {}, "state_dict": {}}, ckpts / name)
        if side is not None:
            torch.save({"collector": {}, "buffer": {}, "env_steps": side}, rundir.rank_sidecar(ckpts / name, 1))

    checkpoint("step_000000160.ckpt", 80, 80)
    checkpoint("step_000000320.ckpt", 160, 160)
    checkpoint("last.ckpt", 160, 80)  # rank 0 linked last.ckpt to step 320; rank 1 died before its link
    assert rundir.loadable(ckpts / "last.ckpt") and not rundir.resumable(ckpts / "last.ckpt")
    assert rundir.decide_start(tmp_path, "auto").checkpoint == ckpts / "step_000000320.ckpt"
    with pytest.raises(rundir.RunDirError, match=r"rank 1's state last.ckpt.rank1 is from env step 80, the checkpoint "
                                                 r"from 160 .*step_000000320.ckpt"):
        rundir.decide_start(tmp_path, "last")

    checkpoint("step_000000480.ckpt", 240, None)  # rank 0 wrote it; rank 1's state never came
    checkpoint("last.ckpt", 240, None)
    assert rundir.decide_start(tmp_path, "auto").checkpoint == ckpts / "step_000000320.ckpt"
    with pytest.raises(rundir.RunDirError, match="rank 1's state step_000000480.ckpt.rank1 is missing"):
        rundir.decide_start(tmp_path, str(ckpts / "step_000000480.ckpt"))
    rundir.rank_sidecar(ckpts / "step_000000480.ckpt", 1).write_bytes(b"not a torch file")
    assert rundir.decide_start(tmp_path, "auto").checkpoint == ckpts / "step_000000320.ckpt"
    torch.save({"counters": {"env_steps": 240}, "run_config": {}, "state_dict": {}}, ckpts / "last.ckpt")
    assert rundir.decide_start(tmp_path, "last").checkpoint == ckpts / "last.ckpt"  # one rank: nothing beside it


def test_orphaned_temporary_files_are_cleaned_at_start(finished: Path, tmp_path: Path) -> None:
    run_dir = _copy_run(finished, tmp_path / "run")
    orphan = run_dir / "checkpoints" / "step_000000240.ckpt.tmp"
    orphan.write_bytes(b"half a checkpoint")
    proc = cli(run_dir, "resume=last", "steps=240", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "removed 1 temporary file" in proc.stdout
    assert not orphan.exists()
    assert not list((run_dir / "checkpoints").glob("*.tmp"))
    # the longer budget is this segment's: config.yaml holds it, the first segment's is kept
    assert "config.yaml now holds this segment's config (steps: 160 -> 240)" in proc.stdout
    assert OmegaConf.load(run_dir / "config.yaml").steps == 240
    assert OmegaConf.load(run_dir / "config.until_160.yaml").steps == 160


def test_a_resume_that_changes_only_how_it_was_launched_keeps_config_yaml(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    first = "seed: 1\nsteps: 160\nresume: null\nallow_config_change: false\neval:\n  every: 80\n"
    (run_dir / "config.yaml").write_text(first)
    again = first.replace("resume: null", "resume: auto").replace("allow_config_change: false", "allow_config_change: true")
    assert rundir.refresh_config(run_dir, again, 160) is None
    assert (run_dir / "config.yaml").read_text() == first and not list(run_dir.glob("config.until_*"))
    note = rundir.refresh_config(run_dir, again.replace("every: 80", "every: 40"), 160)
    assert note == "config.yaml now holds this segment's config (eval.every: 80 -> 40); the previous one is config.until_160.yaml"
    assert (run_dir / "config.until_160.yaml").read_text() == first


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

    import s2r_lightning.callbacks.checkpoint as ck
    from helpers import compose_cfg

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


# ------------------------------------------------------------------ 8. a damaged metrics.csv
def test_resume_truncates_a_damaged_metrics_tail(finished: Path, tmp_path: Path) -> None:
    run_dir = _copy_run(finished, tmp_path / "run")
    # resume from step 80: the rows after it, and the damage a killed writer left, go
    (run_dir / "checkpoints" / "last.ckpt").unlink()
    os.link(run_dir / "checkpoints" / "step_000000080.ckpt", run_dir / "checkpoints" / "last.ckpt")
    (run_dir / "checkpoints" / "step_000000160.ckpt").unlink()
    metrics = run_dir / "metrics.csv"
    good = metrics.read_bytes()
    metrics.write_bytes(good + b"160.0,1.2,\x00\x00\x00garbage\n3,4")
    proc = cli(run_dir, "resume=last", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    from s2r_lightning.compare import metric_rows

    assert metric_rows(run_dir) == metric_rows(finished)  # the same rows as the uninterrupted run

    def evals(d: Path) -> list[tuple[str, str]]:  # eval.csv: rows past the checkpoint dropped, then redone
        import csv

        with (d / "eval.csv").open(newline="") as f:
            return [(r["env_step"], r["returns"]) for r in csv.DictReader(f)]

    assert evals(run_dir) == evals(finished) and [s for s, _ in evals(run_dir)] == ["0", "80", "160"]


def test_an_evaluation_written_after_its_checkpoint_is_redone_once(finished: Path, tmp_path: Path) -> None:
    """A stop inside the final evaluation leaves a checkpoint whose last evaluation is the one
    before; the resume redoes it, writes its row and, making no update, saves no new checkpoint.
    Every later resume redoes it again: eval.csv must not keep the earlier row beside it."""
    import csv

    run_dir = _copy_run(finished, tmp_path / "run")
    ckpts = run_dir / "checkpoints"
    ckpt = torch.load(ckpts / "step_000000080.ckpt", map_location="cpu", weights_only=False)
    states = [v for v in ckpt["callbacks"].values() if isinstance(v, dict) and "last_eval_step" in v]
    assert len(states) == 1 and states[0]["last_eval_step"] == 80
    states[0]["last_eval_step"], states[0]["history"] = 0, states[0]["history"][:1]  # saved before its evaluation
    (ckpts / "last.ckpt").unlink()
    (ckpts / "step_000000160.ckpt").unlink()
    torch.save(ckpt, ckpts / "last.ckpt")
    eval_csv = run_dir / "eval.csv"
    rows = eval_csv.read_text().splitlines(keepends=True)
    eval_csv.write_text("".join(rows[:3]))  # 0 and 80: the row at 80 was written after the save
    proc = cli(run_dir, "resume=last", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    with eval_csv.open(newline="") as f:
        assert [r["env_step"] for r in csv.DictReader(f)] == ["0", "80", "160"]


def test_read_vouched_rows_stops_at_the_first_damaged_row(tmp_path: Path) -> None:
    from s2r_lightning.loggers import read_vouched_rows

    path = tmp_path / "m.csv"
    path.write_bytes(b"env_step,loss\n8,1.0\n16,2.0\n24,3.0\n32,\xff\xfe\n40,5.0\n")
    keys, rows = read_vouched_rows(str(path), 100)
    assert keys == ["env_step", "loss"] and [r["env_step"] for r in rows] == ["8", "16", "24"]
    assert [r["env_step"] for r in read_vouched_rows(str(path), 16)[1]] == ["8", "16"]
    path.write_bytes(b"\x00\x00\x00")
    assert read_vouched_rows(str(path), 100) == ([], [])


# ------------------------------------------------------------------ 9. signals
def test_a_sigterm_before_training_starts_stops_cleanly_and_leaves_a_usable_directory(tmp_path: Path) -> None:
    import signal
    import time

    run_dir = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "s2r_lightning.train", *ARGS, f"run_dir={run_dir}"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (run_dir / "config.yaml").exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)  # just after config.yaml appeared
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err[-2000:]
    assert "stopped by SIGTERM" in out
    again = cli(run_dir, "resume=auto", cwd=tmp_path)  # the requeue makes progress
    assert again.returncode == 0, again.stderr[-2000:]
    assert rundir.loadable(run_dir / "checkpoints" / "last.ckpt")


def test_budget_not_a_multiple_of_the_action_repeat_is_said(tmp_path: Path) -> None:
    proc = cli(tmp_path / "run", "task=cartpole_swingup", "steps=100", "eval.every=1000", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "steps=100 is not a multiple of the action repeat (8): the run stops at 96 env steps" in proc.stdout


# ------------------------------------------------------------------ 3. every value checked up front
@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        (["agent.actor_lr=inf"], "agent.actor_lr"),
        (["agent.critic_lr=nan"], "agent.critic_lr"),
        (["agent.aux.lr=inf"], "agent.aux.lr"),
        (["seed=4294967295"], "seed"),
        (["seed=4294900000"], "seed"),  # + eval.seed_offset 100000 overflows
        (["replay.capacity=3"], "replay.capacity"),
        (["agent.crop_size=8", "env.image_size=16"], "agent.num_layers"),
        (["agent.log_std_min=2", "agent.log_std_max=-10"], "agent.log_std_max"),
        (["task=cartpole_swingup", "env.episode_length=4"], "env.episode_length"),
        (["agent.aux.latent_dim=0"], "agent.aux.latent_dim"),
        (["agent.aux.beta.start=inf"], "agent.aux.beta.start"),
        (["agent.aux.beta.per_view=[{start:1e-4,end:1e-2}]"], "agent.aux.beta.per_view"),
        (["agent.aux.learn_predictor_std=maybe"], "agent.aux.learn_predictor_std"),
        (["eval.video=1"], "eval.video"),
        (["trainer.deterministic=yes"], "trainer.deterministic"),
        (["agent.share_next_crop=0"], "agent.share_next_crop"),
        (["task.name={a:1}"], "task.name"),
        (["logger.progress_every_s=0"], "logger.progress_every_s"),
        (["agent.log_prob_correction=none"], "agent.log_prob_correction"),
    ],
)
def test_bad_values_are_refused_before_anything_runs(overrides: list[str], key: str) -> None:
    from helpers import compose_cfg

    from s2r_lightning.config import ConfigError, validate

    with pytest.raises(ConfigError, match=key.replace(".", r"\.")) as err:
        validate(compose_cfg(overrides))
    assert "\n" not in str(err.value) and "allowed" in str(err.value)


@pytest.mark.parametrize(
    ("args", "must_name"),
    [
        (["task.name={a:1}"], "task.name"),
        (["env.camera_id=7"], "env.camera_id"),
        (["agent.actor_lr=inf"], "agent.actor_lr"),
    ],
)
def test_cli_bad_values_exit_2_with_one_line_and_write_nothing(tmp_path: Path, args: list[str], must_name: str) -> None:
    run_dir = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "s2r_lightning.train", *ARGS, *args, f"run_dir={run_dir}"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr[-2000:]
    (line,) = errors(proc)
    assert must_name in line and "Traceback" not in proc.stderr
    assert not run_dir.exists()


# ------------------------------------------------------------------ 4. background files decoded at setup
def _media_dir(tmp_path: Path, kind: str, bad: bytes | None) -> Path:
    import imageio.v3 as iio
    import numpy as np

    d = tmp_path / kind
    d.mkdir(parents=True)
    frame = (np.arange(32 * 32 * 3) % 251).astype(np.uint8).reshape(32, 32, 3)
    if kind == "image":
        iio.imwrite(d / "a.png", frame)
        if bad is not None:
            (d / "b.png").write_bytes(bad)
    else:
        iio.imwrite(d / "a.gif", np.stack([frame, frame[::-1]]))
        if bad is not None:
            (d / "b.mp4").write_bytes(bad)
    return d


@pytest.mark.parametrize("kind", ["image", "video"])
@pytest.mark.parametrize("bad", [b"", b"\x89PNG\r\n\x1a\n truncated", b"not media at all"], ids=["empty", "truncated", "garbage"])
@pytest.mark.parametrize("split", ["source_dir", "eval_source_dir"])
def test_a_bad_background_file_is_named_before_the_run_starts(tmp_path: Path, kind: str, bad: bytes, split: str) -> None:
    from helpers import compose_cfg

    from s2r_lightning import build

    good, broken = _media_dir(tmp_path / "g", kind, None), _media_dir(tmp_path / "b", kind, bad)
    dirs = {"source_dir": good, "eval_source_dir": good, split: broken}
    cfg = compose_cfg([f"setting={kind}", *(f"setting.background.{k}={v}" for k, v in dirs.items())])
    with pytest.raises(ValueError, match=rf"setting\.background\.{split}: cannot (decode image|open video) .*b\.(png|mp4)") as err:
        build.verify_backgrounds(cfg)
    assert "pyav" not in str(err.value) and "\n" not in str(err.value)
    build.verify_backgrounds(compose_cfg([f"setting={kind}", f"setting.background.source_dir={good}"]))  # good ones pass


def test_cli_refuses_a_corrupt_background_and_creates_no_run_dir(tmp_path: Path) -> None:
    broken = _media_dir(tmp_path, "image", b"garbage")
    run_dir = tmp_path / "run"
    proc = cli(run_dir, "setting=image", f"setting.background.source_dir={broken}", cwd=tmp_path)
    assert proc.returncode == 2
    (line,) = errors(proc)
    assert "b.png" in line and not run_dir.exists()


# ------------------------------------------------------------------ 10. MUJOCO_GL
@pytest.mark.parametrize("extra", [[], ["task=cup_cach"]], ids=["known_task", "misspelt_task"])
def test_cli_refuses_a_gl_backend_that_cannot_render(tmp_path: Path, extra: list[str]) -> None:
    """Also where the task name is looked up in dm_control's suite (which needs rendering) before
    Hydra runs: one line, exit 2, no traceback."""
    run_dir = tmp_path / "run"
    env = {k: v for k, v in os.environ.items() if k not in ("PYOPENGL_PLATFORM", "S2R_LIGHTNING_GL_CHECKED")}
    env["MUJOCO_GL"] = "glfw"  # no display here
    proc = subprocess.run([sys.executable, "-m", "s2r_lightning.train", *ARGS, f"run_dir={run_dir}", *extra],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    (line,) = errors(proc)
    assert "MUJOCO_GL='glfw' cannot render here" in line and not run_dir.exists()


def test_the_non_finite_message_names_the_checkpoint_left_or_says_there_is_none(tmp_path: Path) -> None:
    from s2r_lightning.metrics_log import NonFiniteLossError
    from s2r_lightning.train import nonfinite_message

    err = NonFiniteLossError("non-finite critic_loss at env step 96")
    assert nonfinite_message(err, tmp_path).endswith("no checkpoint was written before it")
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "last.ckpt").write_bytes(b"x")
    msg = nonfinite_message(err, tmp_path)
    assert msg.startswith("error: non-finite critic_loss at env step 96") and str(tmp_path / "checkpoints" / "last.ckpt") in msg


def test_a_double_ctrl_c_leaves_a_directory_that_resume_auto_continues(tmp_path: Path) -> None:
    import signal
    import time

    run_dir = tmp_path / "run"
    args = [*ARGS, "steps=4000", "checkpoint.every=100000", f"run_dir={run_dir}"]  # no checkpoint before the kill
    proc = subprocess.Popen([sys.executable, "-m", "s2r_lightning.train", *args], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (run_dir / "metrics.csv").exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.05)
    proc.send_signal(signal.SIGINT)  # the second one stops at once (KeyboardInterrupt)
    proc.communicate(timeout=120)
    assert proc.returncode != 0 and not (run_dir / "checkpoints" / "last.ckpt").exists()
    again = cli(run_dir, "resume=auto", cwd=tmp_path)
    assert again.returncode == 0, again.stderr[-2000:]
    assert rundir.loadable(run_dir / "checkpoints" / "last.ckpt")


def test_a_checkpoint_from_before_a_new_setting_resumes_with_a_notice(finished: Path, tmp_path: Path) -> None:
    run_dir = _copy_run(finished, tmp_path / "run")
    path = run_dir / "checkpoints" / "step_000000080.ckpt"
    ckpt = torch.load(path, weights_only=False, map_location="cpu")
    del ckpt["run_config"]["agent"]["log_prob_correction"]  # as a checkpoint of an older version
    torch.save(ckpt, path)
    proc = cli(run_dir, f"resume={path}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "predates agent.log_prob_correction='exact'" in proc.stdout
    changed = cli(run_dir, f"resume={path}", "agent.critic_lr=0.5", cwd=tmp_path)  # a real change still refused
    assert changed.returncode == 2 and "agent.critic_lr" in changed.stderr


def test_the_lock_is_released_when_train_returns(tmp_path: Path) -> None:
    from helpers import compose_cfg

    from s2r_lightning.train import train

    run_dir = tmp_path / "run"
    train(compose_cfg([*ARGS, f"run_dir={run_dir}", "steps=80"]))
    train(compose_cfg([*ARGS, f"run_dir={run_dir}", "steps=160", "resume=last"]))  # same process, same dir
    lock = rundir.RunDirLock(run_dir)
    lock.acquire()
    lock.release()


def test_the_checkpoint_reader_maps_every_tensor_to_the_cpu(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Lightning's reader keeps each tensor on the device it was saved from (rank 0's cuda:0 for
    # every DDP rank); ours asks torch.load for the CPU, whatever Lightning passes
    from lightning.pytorch.plugins.io import TorchCheckpointIO
    from s2r_lightning.callbacks.checkpoint import RunDirCheckpointIO

    io = RunDirCheckpointIO()
    path = tmp_path / "c.ckpt"
    io.save_checkpoint({"w": torch.ones(2)}, path)
    seen: list[object] = []
    real = TorchCheckpointIO.load_checkpoint

    def spy(self: object, p: object, map_location: object = None, weights_only: object = None) -> dict:
        seen.append(map_location)
        return real(self, p, map_location=map_location, weights_only=weights_only)  # type: ignore[arg-type]

    monkeypatch.setattr(TorchCheckpointIO, "load_checkpoint", spy)
    loaded = io.load_checkpoint(path, map_location=lambda storage, loc: storage)
    assert seen == ["cpu"] and loaded["w"].device.type == "cpu" and loaded["w"].tolist() == [1.0, 1.0]


def test_a_resume_from_an_older_checkpoint_sets_the_later_ones_aside(finished: Path, tmp_path: Path) -> None:
    """Resuming from step_80 of a run that reached 160: the later checkpoint and last.ckpt (its
    link) go to superseded_after_80/ with the logs as they were, so neither keep_last's pruning
    nor a later resume can take the old future for the new run's; the run goes on from 80."""
    run_dir = _copy_run(finished, tmp_path / "run")
    ckpts = run_dir / "checkpoints"
    (ckpts / "last.ckpt").unlink()
    os.link(ckpts / "step_000000160.ckpt", ckpts / "last.ckpt")  # as the run left it (copytree broke the link)
    old_eval, old_160 = (run_dir / "eval.csv").read_text(), (ckpts / "step_000000160.ckpt").stat().st_ino
    proc = cli(run_dir, f"resume={ckpts / 'step_000000080.ckpt'}", "checkpoint.keep_last=1", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    aside = run_dir / "superseded_after_80"
    assert "older than the run's newest checkpoint (env step 160)" in proc.stdout and str(aside) in proc.stdout
    assert sorted(p.name for p in (aside / "checkpoints").iterdir()) == ["last.ckpt", "step_000000160.ckpt"]
    assert (aside / "checkpoints" / "step_000000160.ckpt").stat().st_ino == old_160
    assert (aside / "eval.csv").read_text() == old_eval
    # the resumed run's own checkpoints: keep_last=1 kept its newest, not the superseded one
    assert sorted(p.name for p in ckpts.glob("step_*.ckpt")) == ["step_000000160.ckpt"]
    assert (ckpts / "step_000000160.ckpt").stat().st_ino != old_160
    assert os.path.samefile(ckpts / "last.ckpt", ckpts / "step_000000160.ckpt")


def test_set_aside_later_leaves_a_run_without_later_checkpoints_alone(finished: Path, tmp_path: Path) -> None:
    run_dir = _copy_run(finished, tmp_path / "run")
    assert rundir.set_aside_later(run_dir, 160) is None
    assert not list(run_dir.glob("superseded_after*"))
    first = rundir.set_aside_later(run_dir, 0)
    assert first is not None and first[1] == 160 and first[0].name == "superseded_after_0"
    (run_dir / "checkpoints" / "step_000000120.ckpt").write_bytes(b"x")
    (run_dir / "checkpoints" / "step_000000120.ckpt.rank1").write_bytes(b"y")
    second = rundir.set_aside_later(run_dir, 0)  # the same step again: a folder of its own
    assert second is not None and second[0].name == "superseded_after_0_2"
    assert sorted(p.name for p in (second[0] / "checkpoints").iterdir()) == ["step_000000120.ckpt", "step_000000120.ckpt.rank1"]
