"""Errors a user meets on their own machine, each one line naming the path or size and what to do,
with nothing created or overwritten: a run directory that cannot be made or written, a replay that
does not fit memory, disk or GPU, an output of evaluate / report / export that cannot be written;
and a user's own config directory (`--config-dir`) with an agent or task file of theirs."""

from __future__ import annotations

import errno
import os
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from helpers import TINY, compose_cfg
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException

from s2r_lightning import build, rundir
from s2r_lightning.config import CONF_DIR, group_options, preprocess_argv, user_config_dir, validate
from s2r_lightning.data import storage
from s2r_lightning.errors import ConfigError, ResourceError, check_writable_dir, os_error
from s2r_lightning.schema import composition_error

ROOT = os.geteuid() == 0
ENV = {**os.environ, "HYDRA_FULL_ERROR": "0"}


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "s2r_lightning.train", *args], cwd=cwd, env=ENV,
                          capture_output=True, text=True, timeout=300)


def one_error(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in text, text
    return lines[0]


def tree(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def deny_write_in(monkeypatch: pytest.MonkeyPatch, folder: Path) -> None:
    """No write permission in `folder`: chmod for a regular user; root passes every permission
    check, so there os.access is made to answer as it would for a user without the permission."""
    if not ROOT:
        folder.chmod(0o555)
        return
    real = os.access

    def access(path: str | os.PathLike[str], mode: int, **kw: object) -> bool:
        if Path(path) == folder and mode & os.W_OK:
            return False
        return real(path, mode, **kw)

    monkeypatch.setattr(os, "access", access)


# ------------------------------------------------------------------ the run directory
def test_a_file_where_the_run_dir_should_be_is_refused_and_kept(tmp_path: Path) -> None:
    f = tmp_path / "run"
    f.write_text("mine\n")
    with pytest.raises(ConfigError) as err:
        rundir.create(f)
    assert str(err.value) == f"run_dir={str(f)!r} is a file, not a directory; allowed: a directory path (the file is left as it is)"
    assert f.read_text() == "mine\n"


def test_a_run_dir_under_a_file_is_refused_and_nothing_is_created(tmp_path: Path) -> None:
    f = tmp_path / "notes.txt"
    f.write_text("mine\n")
    with pytest.raises(ConfigError, match=r"run_dir='.*notes\.txt/a/b' lies under the file '.*notes\.txt', not a directory"):
        rundir.create(f / "a" / "b")
    assert tree(tmp_path) == ["notes.txt"] and f.read_text() == "mine\n"


def test_a_parent_without_write_permission_is_refused_before_mkdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    parent = tmp_path / "shared"
    parent.mkdir()
    deny_write_in(monkeypatch, parent)
    try:
        with pytest.raises(ConfigError) as err:
            rundir.create(parent / "runs" / "seed_1")
        line = str(err.value)
        assert f"no permission to write in {str(parent)!r}" in line and "allowed: a directory you can write" in line
        assert "\n" not in line and list(parent.iterdir()) == []
    finally:
        parent.chmod(0o755)


def test_a_read_only_filesystem_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = os.statvfs

    def read_only(path: str | os.PathLike[str]) -> os.statvfs_result:
        st = real(path)
        fields = list(st)
        fields[8] = st.f_flag | os.ST_RDONLY  # f_flag
        return os.statvfs_result(fields)

    monkeypatch.setattr(os, "statvfs", read_only)
    run_dir = tmp_path / "run"
    with pytest.raises(ConfigError, match=rf"run_dir='{run_dir}': '{tmp_path}' is on a read-only filesystem; allowed: a path on a writable filesystem"):
        rundir.create(run_dir)
    assert not run_dir.exists()


@pytest.mark.parametrize(
    ("code", "kind", "says"),
    [
        (errno.EROFS, ConfigError, "is on a read-only filesystem"),
        (errno.EACCES, ConfigError, "permission denied writing"),
        (errno.ENOSPC, ResourceError, "no space left to write"),
        (errno.EDQUOT, ResourceError, "no space left to write"),
        (errno.EIO, ConfigError, "cannot write"),
    ],
)
def test_a_failing_mkdir_is_one_line_naming_the_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, code: int,
                                                     kind: type[Exception], says: str) -> None:
    run_dir = tmp_path / "run"

    def mkdir(self: Path, *a: object, **kw: object) -> None:
        raise OSError(code, os.strerror(code), str(self))

    monkeypatch.setattr(Path, "mkdir", mkdir)
    with pytest.raises(kind) as err:
        rundir.create(run_dir)
    line = str(err.value)
    assert line.startswith(f"run_dir={str(run_dir)!r}: ") and says in line and repr(str(run_dir)) in line
    assert "allowed:" in line and "\n" not in line


def test_a_lock_that_cannot_be_created_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = os.open

    def deny(path: str | os.PathLike[str], flags: int, *a: object) -> int:
        if Path(path).name == rundir.LOCK_NAME:
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real(path, flags, *a)

    monkeypatch.setattr(os, "open", deny)
    with pytest.raises(ConfigError, match=rf"run_dir='{tmp_path}': '{tmp_path}/.lock' is on a read-only filesystem"):
        rundir.RunDirLock(tmp_path).acquire()


def test_write_text_names_the_file_on_a_full_disk(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def full(self: Path, *a: object, **kw: object) -> int:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self))

    monkeypatch.setattr(Path, "write_text", full)
    with pytest.raises(ResourceError, match=rf"no space left to write '{tmp_path}/config.yaml' \(.* GiB free there\)"):
        rundir.write_text(tmp_path, "config.yaml", "seed: 1\n")


@pytest.mark.integration
def test_cli_run_dir_under_a_file_exits_2_with_one_line_and_keeps_the_file(tmp_path: Path) -> None:
    f = tmp_path / "results"
    f.write_text("mine\n")
    proc = cli(*TINY, "agent=rad", f"run_dir={f}/run", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr[-2000:]
    line = one_error(proc.stderr)
    assert f"run_dir='{f}/run' lies under the file '{f}'" in line and "allowed:" in line
    assert tree(tmp_path) == ["results"] and f.read_text() == "mine\n"


def test_a_task_with_unbounded_actions_is_one_line_and_nothing_is_created(tmp_path: Path) -> None:
    # lqr's actuators have no control range (+-1e10): scaled onto it, a policy's actions blow the
    # physics up and the first update is non-finite; refused before the run directory exists
    proc = cli(*TINY, "agent=rad", "task=lqr_lqr_2_1", f"run_dir={tmp_path}/run", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr[-2000:]
    line = one_error(proc.stderr)
    assert line.startswith("error: task.name='lqr_lqr_2_1' is invalid: its actuators are unbounded") and "allowed:" in line
    assert tree(tmp_path) == []


# ------------------------------------------------------------------ the replay: memory, disk, GPU
def fake_env(*, pixels: bool = True, repeat: int = 4, per_episode: int = 250) -> SimpleNamespace:
    frame = (3, 100, 100) if pixels else (24,)
    obs = (9, 100, 100) if pixels else (24,)
    return SimpleNamespace(frame_shape=frame, observation_shape=obs, action_shape=(6,), action_repeat=repeat,
                           max_policy_steps=per_episode)


def replay_cfg(tmp_path: Path, *extra: str) -> object:
    return compose_cfg(["agent=rad", f"run_dir={tmp_path / 'run'}", "trainer.devices=1", *extra])


def test_slots_filled_are_the_run_s_steps_and_resets_capped_by_capacity(tmp_path: Path) -> None:
    env = fake_env(repeat=4, per_episode=250)
    # 100k env steps / repeat 4: 25000 policy steps, 100 episodes (+1 reset at most)
    assert build.replay_slots_filled(replay_cfg(tmp_path, "steps=100000", "replay.capacity=200000"), env, 1) == 25101
    assert build.replay_slots_filled(replay_cfg(tmp_path, "steps=100000", "replay.capacity=1000"), env, 1) == 1000
    assert build.replay_slots_filled(replay_cfg(tmp_path, "steps=100000", "replay.capacity=200000"), env, 2) == 12551


def test_a_ram_replay_beyond_available_memory_is_refused_naming_both(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(storage, "memory_available", lambda: 2 * 2**30)
    cfg = replay_cfg(tmp_path, "replay.storage=ram", "steps=1000000", "replay.capacity=100000")
    with pytest.raises(ResourceError) as err:
        build.check_replay_fits(cfg, fake_env(), device=torch.device("cpu"))
    line = str(err.value)
    # 100000 slots of 3x100x100 B frames + 6 float32 actions + an int64 id (once: a checkpoint
    # writes them from the buffer itself), plus the metadata
    need = 100000 * (30000 + 24 + 8) + 100000 * (8 + 15)
    assert line.startswith(f"replay.storage=ram: the replay needs {need / 2**30:.2f} GiB of memory (100000 frame slots of 30032 B")
    assert "but 2.00 GiB is available" in line
    assert "allowed: replay.storage=memmap" in line and "a smaller replay.capacity=" in line and "\n" not in line
    assert not (tmp_path / "run").exists()


def test_a_ram_replay_that_fits_once_is_accepted(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # 2.8 GiB of slots: a checkpoint writes them from the buffer, so 4 GiB is enough
    monkeypatch.setattr(storage, "memory_available", lambda: 4 * 2**30)
    cfg = replay_cfg(tmp_path, "replay.storage=ram", "steps=1000000", "replay.capacity=100000")
    build.check_replay_fits(cfg, fake_env(), device=torch.device("cpu"))


def test_auto_storage_on_a_cpu_is_checked_as_ram(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(storage, "memory_available", lambda: 2**30)
    cfg = replay_cfg(tmp_path, "replay.storage=auto", "steps=1000000")
    with pytest.raises(ResourceError, match=r"^replay\.storage=auto \(ram here\): the replay needs"):
        build.check_replay_fits(cfg, fake_env(), device=torch.device("cpu"))


def test_a_short_run_counts_only_the_slots_it_fills(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # capacity 1M slots would be 28 GiB, but 10k env steps fill ~2.5k slots (np.zeros maps pages lazily)
    monkeypatch.setattr(storage, "memory_available", lambda: 2**30)
    cfg = replay_cfg(tmp_path, "replay.storage=ram", "steps=10000", "replay.capacity=1000000")
    build.check_replay_fits(cfg, fake_env(), device=torch.device("cpu"))


def test_no_memory_reader_skips_the_check(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(storage, "memory_available", lambda: None)  # not Linux
    cfg = replay_cfg(tmp_path, "replay.storage=ram", "steps=100000000", "replay.capacity=10000000")
    build.check_replay_fits(cfg, fake_env(), device=torch.device("cpu"))


def test_a_device_replay_beyond_the_gpu_s_free_memory_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(storage, "device_memory_free", lambda device: 2**30)
    monkeypatch.setattr(storage, "memory_available", lambda: 2**40)
    cfg = replay_cfg(tmp_path, "replay.storage=device", "replay.capacity=100000")
    with pytest.raises(ResourceError) as err:
        build.check_replay_fits(cfg, fake_env(), device=torch.device("cuda"))
    line = str(err.value)
    assert line.startswith(f"replay.storage=device: the replay needs {100000 * 30024 / 2**30:.2f} GiB on cuda")
    assert "1.00 GiB is free there" in line and "replay.storage=ram or replay.storage=memmap" in line


def test_a_memmap_replay_beyond_the_free_disk_is_refused_before_run_dir_exists(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import s2r_lightning.errors as errors_mod

    monkeypatch.setattr(errors_mod, "free_bytes", lambda path: 2**30)
    cfg = replay_cfg(tmp_path, "replay.storage=memmap", "replay.capacity=100000")
    with pytest.raises(ResourceError) as err:
        build.check_replay_fits(cfg, fake_env(), device=torch.device("cpu"))
    line = str(err.value)
    assert f"needs {100000 * 30032 / 2**30:.2f} GiB of disk" in line and f"{str(tmp_path)!r} has 1.00 GiB free" in line
    assert "replay.storage=ram" in line and "a smaller replay.capacity=" in line
    assert not (tmp_path / "run").exists()


def test_a_reopened_memmap_needs_no_new_space(tmp_path: Path) -> None:
    shape = dict(capacity=50, frame_shape=(3, 8, 8), frame_dtype=np.uint8, action_dim=2)
    assert storage.memmap_new_bytes(tmp_path, **shape) == 50 * (192 + 8 + 8)
    st = storage.make_storage("memmap", device=torch.device("cpu"), directory=tmp_path, **shape)
    del st
    assert storage.memmap_new_bytes(tmp_path, **shape) == 0


def test_the_memmap_storage_checks_the_disk_before_creating_a_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import s2r_lightning.errors as errors_mod

    monkeypatch.setattr(errors_mod, "free_bytes", lambda path: 1000)
    target = tmp_path / "replay" / "rank_0"
    with pytest.raises(ResourceError, match=rf"no space for the replay in '{target}' \(.* needed, 0.00 GiB free\)"):
        storage.make_storage("memmap", capacity=500, frame_shape=(3, 32, 32), frame_dtype=np.uint8, action_dim=2,
                             device=torch.device("cpu"), directory=target)
    assert tree(tmp_path) == []


def test_a_ram_storage_the_kernel_refuses_is_a_resource_error(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*a: object, **kw: object) -> np.ndarray:
        raise MemoryError

    monkeypatch.setattr(np, "zeros", refuse)
    with pytest.raises(ResourceError, match=r"replay\.storage=ram: .* GiB for replay\.capacity=10 cannot be allocated; allowed: replay\.storage=memmap"):
        storage.make_storage("ram", capacity=10, frame_shape=(3, 8, 8), frame_dtype=np.uint8, action_dim=2,
                             device=torch.device("cpu"), directory=None)


def test_memory_available_reads_meminfo_and_a_cgroup_limit(tmp_path: Path) -> None:
    if Path("/proc/meminfo").is_file():
        avail = storage.memory_available()
        assert avail is not None and avail > 0
    level = tmp_path / "job"
    level.mkdir()
    (level / "memory.max").write_text(f"{8 * 2**30}\n")
    (level / "memory.current").write_text(f"{6 * 2**30}\n")
    (level / "memory.stat").write_text(f"anon 1\ninactive_file {2**30}\n")
    assert storage._cgroup_level_left(level, "memory.max", "memory.current", "inactive_file") == 3 * 2**30
    (level / "memory.max").write_text("max\n")
    assert storage._cgroup_level_left(level, "memory.max", "memory.current", "inactive_file") is None


def test_train_refuses_a_replay_beyond_memory_before_creating_run_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from s2r_lightning.train import train

    monkeypatch.setattr(storage, "memory_available", lambda: 1000)
    run_dir = tmp_path / "run"
    with pytest.raises(ResourceError, match=r"replay\.storage=ram: the replay needs .* but 0\.00 GiB is available"):
        train(compose_cfg([*TINY, "agent=rad", "replay.storage=ram", f"run_dir={run_dir}"]))
    assert tree(tmp_path) == []


# ------------------------------------------------------------------ outputs of evaluate, report, export
def fake_checkpoint(path: Path) -> Path:
    """A file `rundir.loadable` accepts: the CLIs' output checks run before the agent is rebuilt."""
    torch.save({"counters": {}, "run_config": {}, "state_dict": {}}, path)
    return path


def test_evaluate_refuses_a_video_folder_under_a_file_before_any_episode(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from s2r_lightning.evaluate import main

    ckpt = fake_checkpoint(tmp_path / "last.ckpt")
    blocker = tmp_path / "clips"
    blocker.write_text("mine\n")
    with pytest.raises(SystemExit) as ex:
        main([str(ckpt), "--video", "--out", str(blocker / "v")])
    assert ex.value.code == 2
    line = one_error(capsys.readouterr().err)
    assert f"--out='{blocker}/v' lies under the file '{blocker}'" in line
    assert blocker.read_text() == "mine\n" and tree(tmp_path) == ["clips", "last.ckpt"]


def test_export_refuses_a_folder_it_cannot_write(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from s2r_lightning.export import main

    ckpt = fake_checkpoint(tmp_path / "last.ckpt")
    locked = tmp_path / "exports"
    locked.mkdir()
    deny_write_in(monkeypatch, locked)
    try:
        with pytest.raises(SystemExit) as ex:
            main([str(ckpt), "--out", str(locked / "policy.pt")])
        assert ex.value.code == 2
        line = one_error(capsys.readouterr().err)
        assert f"--out='{locked}/policy.pt': no permission to write in '{locked}'" in line
        assert list(locked.iterdir()) == []
    finally:
        locked.chmod(0o755)


def test_export_on_a_full_disk_keeps_the_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    import s2r_lightning.policy as policy
    from s2r_lightning.export import main

    ckpt = fake_checkpoint(tmp_path / "last.ckpt")
    out = tmp_path / "policy.pt"
    out.write_bytes(b"the previous export")
    monkeypatch.setattr(build, "load_module", lambda path: object())
    monkeypatch.setattr(policy, "export_dict", lambda module, with_critic: {"counters": {}, "run_config": {}})

    def full(obj: object, f: str | os.PathLike[str], *a: object, **kw: object) -> None:
        Path(f).write_bytes(b"half")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(f))

    monkeypatch.setattr(torch, "save", full)
    with pytest.raises(SystemExit) as ex:
        main([str(ckpt), "--out", str(out), "--force"])
    assert ex.value.code == 1
    line = one_error(capsys.readouterr().err)
    assert f"--out='{out}': no space left to write '{out}.tmp'" in line
    assert out.read_bytes() == b"the previous export" and tree(tmp_path) == ["last.ckpt", "policy.pt"]


def test_report_refuses_an_out_under_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from test_report import fake_run

    from s2r_lightning.report import main

    fake_run(tmp_path / "runs", "cup_catch", "rad", 1, {100000: 700.0}, repeat=4)
    blocker = tmp_path / "out"
    blocker.write_text("mine\n")
    with pytest.raises(SystemExit) as ex:
        main([str(tmp_path / "runs"), "--out", str(blocker / "report"), "--reps", "10"])
    assert ex.value.code == 2  # a user's mistake
    assert capsys.readouterr().err.strip().splitlines() == [
        f"error: --out='{blocker}/report' lies under the file '{blocker}', not a directory; allowed: a directory path (the file is left as it is)"]
    assert blocker.read_text() == "mine\n"


def test_report_on_a_full_disk_leaves_the_docs_file_as_it_was(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from test_report import fake_run

    from s2r_lightning.report import main

    fake_run(tmp_path / "runs", "cup_catch", "rad", 1, {100000: 700.0}, repeat=4)
    docs = tmp_path / "results.md"
    before = "# Results\n<!-- results:begin -->\nold\n<!-- results:end -->\n"
    docs.write_text(before)
    real = Path.write_text

    def full_for_docs(self: Path, text: str, *a: object, **kw: object) -> int:
        if self.name.startswith("results.md"):
            real(self, text[: len(text) // 2])  # a partial write, then the disk is full
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self))
        return real(self, text, *a, **kw)

    monkeypatch.setattr(Path, "write_text", full_for_docs)
    with pytest.raises(SystemExit) as ex:
        main([str(tmp_path / "runs"), "--out", str(tmp_path / "report"), "--reps", "10", "--docs", str(docs)])
    msg = str(ex.value.code)
    assert msg.startswith(f"error: report: no space left to write '{docs}.tmp'") and "\n" not in msg
    assert docs.read_text() == before and not (tmp_path / "results.md.tmp").exists()


def test_check_writable_dir_and_os_error_name_what_the_user_gave() -> None:
    with pytest.raises(ConfigError, match=r"^--out='/dev/null/x' lies under the file '/dev/null'"):
        check_writable_dir("--out='/dev/null/x'", "/dev/null/x")
    err = os_error("--out='p'", OSError(errno.ENOTDIR, "Not a directory", "/dev/null/x/y"))
    assert str(err) == "--out='p': '/dev/null' is a file, not a directory; allowed: a directory path (the file is left as it is)"


# ------------------------------------------------------------------ --config-dir: a user's own agent and task files
@pytest.fixture
def my_conf(tmp_path: Path) -> Path:
    d = tmp_path / "myconf"
    (d / "agent").mkdir(parents=True)
    (d / "task").mkdir()
    (d / "agent" / "my_rad.yaml").write_text(
        "# RAD with a bigger batch and translate: an existing agent plus overrides\n"
        "defaults:\n  - rad\n  - _self_\nname: my_rad\nbatch_size: 64\naugment: translate\ncrop_size: 108\n"
    )
    (d / "task" / "hopper_hop_ar4.yaml").write_text("name: hopper_hop\naction_repeat: 4\n")
    return d


def compose_with(config_dir: Path, args: list[str]) -> object:
    """Compose as the CLI does with --config-dir (the compose API adds a search path instead)."""
    argv = preprocess_argv(["--config-dir", str(config_dir), *args])
    assert argv[:2] == ["--config-dir", str(config_dir.resolve())]
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        try:
            return compose(config_name="train", overrides=[f"hydra.searchpath=[file://{config_dir}]", *argv[2:]])
        except ConfigCompositionException as err:
            config_err = composition_error(err)
            if config_err is None:
                raise
            raise config_err from None


def test_a_user_agent_and_task_compose_and_validate(my_conf: Path) -> None:
    cfg = compose_with(my_conf, ["agent=my_rad", "task=hopper_hop_ar4"])
    validate(cfg)
    assert cfg.agent.name == "my_rad" and cfg.agent.batch_size == 64 and cfg.agent.augment == "translate"
    assert cfg.agent.feature_dim == 50  # from rad -> _base
    assert cfg.task.name == "hopper_hop" and cfg.task.action_repeat == 4 and cfg.task.actor_lr is None
    assert cfg.run_dir.startswith("runs/hopper_hop/my_rad/")
    assert "my_rad" in group_options("agent", my_conf) and "my_rad" not in group_options("agent")


def test_a_user_file_that_does_not_fit_the_schema_is_one_line_naming_it(my_conf: Path) -> None:
    (my_conf / "agent" / "typo.yaml").write_text("defaults:\n  - rad\n  - _self_\nname: typo\nbatch_sise: 64\n")
    with pytest.raises(ConfigError) as err:
        compose_with(my_conf, ["agent=typo"])
    # (the file's full path is named by the CLI, whose search path holds --config-dir: see below)
    assert re.match(r"agent\.batch_sise is not a config key \(in \S*agent/typo\.yaml\) \(did you mean agent\.batch_size\?\)",
                    str(err.value))
    (my_conf / "agent" / "badtype.yaml").write_text("defaults:\n  - rad\n  - _self_\nname: b\nbatch_size: many\n")
    with pytest.raises(ConfigError, match=r"^agent\.batch_size='many' is invalid \(in \S*agent/badtype\.yaml\); allowed: an integer$"):
        compose_with(my_conf, ["agent=badtype"])
    # a file of the project's own is still named as conf/'s
    (my_conf / "agent" / "base_typo.yaml").write_text("defaults:\n  - _base\n  - _self_\nname: t\n")
    with pytest.raises(ConfigError, match=r"^agent\.nope is not a config key; allowed"):
        compose_with(my_conf, ["agent=base_typo", "agent.nope=1"])


def test_config_dir_refusals(tmp_path: Path, my_conf: Path) -> None:
    with pytest.raises(ConfigError, match=r"^--config-dir='.*nowhere' is not a directory; allowed: a directory of group folders"):
        user_config_dir(["--config-dir", str(tmp_path / "nowhere"), "agent=rad"])
    with pytest.raises(ConfigError, match=r"^-cd needs a directory"):
        user_config_dir(["agent=rad", "-cd"])
    (my_conf / "agent" / "rad.yaml").write_text("defaults:\n  - _base\nname: rad\n")
    with pytest.raises(ConfigError, match=r"agent/rad\.yaml' has the name of the project's agent=rad, which Hydra would use instead; allowed: another file name \(e\.g\. my_rad\.yaml\)"):
        user_config_dir([f"--config-dir={my_conf}"])
    with pytest.raises(ConfigError, match=r"agent='my_rad' is not a known agent; allowed: .*rad.*, or a file of your own, DIR/agent/my_rad\.yaml, with --config-dir DIR"):
        preprocess_argv(["agent=my_rad"])


def test_config_dir_forms_reach_hydra_as_the_directory_checked(my_conf: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(my_conf.parent)
    absolute = str(my_conf.resolve())
    assert preprocess_argv(["--config-dir=myconf", "agent=my_rad"]) == [f"--config-dir={absolute}", "agent=my_rad"]
    assert preprocess_argv(["-cd", "myconf", "agent=my_rad,rad", "-m"]) == ["-cd", absolute, "agent=my_rad,rad", "-m"]
    assert preprocess_argv(["--cfg", "job", "steps=1e5"]) == ["--cfg", "job", "steps=100000"]


def test_cli_config_dir_with_a_user_agent_and_task(my_conf: Path, tmp_path: Path) -> None:
    proc = cli("--config-dir", str(my_conf), "agent=my_rad", "task=hopper_hop_ar4", "--cfg", "job", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = proc.stdout
    assert "name: my_rad" in out and "batch_size: 64" in out and "augment: translate" in out
    assert "name: hopper_hop" in out and "action_repeat: 4" in out
    (my_conf / "agent" / "typo.yaml").write_text("defaults:\n  - rad\n  - _self_\nname: typo\nbatch_sise: 64\n")
    proc = cli(f"--config-dir={my_conf}", "agent=typo", "--cfg", "job", cwd=tmp_path)
    assert proc.returncode == 2
    line = one_error(proc.stderr)
    assert line.startswith(f"error: agent.batch_sise is not a config key (in {my_conf}/agent/typo.yaml)")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["myconf"]  # --cfg job writes nothing


@pytest.mark.parametrize("argv", [
    ["-m", "seed=1,2", "run_dir=RUN"],
    ["--multirun", "seed=range(1,3)", "run_dir=RUN"],
    ["hydra.mode=MULTIRUN", "agent=rad,s2r", "+run_dir=RUN"],
    ["-m", "hydra/sweeper=tune", "run_dir=RUN"],  # Optuna's trials
])
def test_one_literal_run_dir_for_a_sweep_of_several_jobs_is_refused(argv: list[str]) -> None:
    with pytest.raises(ConfigError, match=r"^run_dir='RUN' is the same for every job of this -m sweep.*allowed: one distinct "
                       r"run_dir per job, a run_dir with \$\{hydra:job\.num\}"):
        preprocess_argv(argv)


@pytest.mark.parametrize(("argv", "message"), [
    (["-m", "run_dir=A,B", "seed=1,2"], "run_dir=A,B gives 2 folder(s) to 4 jobs"),
    (["-m", "run_dir=A,A"], "run_dir=A,A gives 1 folder(s) to 2 jobs"),
    (["-m", "run_dir=A,B", "agent=rad", "seed=range(1,4)"], "run_dir=A,B gives 2 folder(s) to 6 jobs"),
    (["-m", "run_dir=A,B", "hydra/sweeper=tune"], "run_dir=A,B gives 2 folder(s) to more jobs"),
])
def test_a_swept_run_dir_with_fewer_folders_than_jobs_is_refused(argv: list[str], message: str) -> None:
    with pytest.raises(ConfigError, match="^" + re.escape(message)):
        preprocess_argv(argv)


@pytest.mark.parametrize("argv", [
    ["-m", "seed=1", "run_dir=RUN"],  # one job
    ["seed=1,2", "run_dir=RUN"],  # not a sweep: Hydra refuses the list itself
    ["-m", "seed=1,2", "run_dir=RUN/${hydra:job.num}"],
    ["-m", "seed=1,2", "run_dir=RUN/seed_${seed}${s2r_sweep_suffix:}"],  # the suffix leaves the seed out
    ["-m", "seed=1,2"],  # the default path names each job
    ["-m", "run_dir=A,B"],  # one folder per job
    ["-m", "run_dir=A,B", "seed=3", "agent=rad"],
    ["-m", "run_dir=A/${hydra:job.num},B", "seed=1,2"],  # an interpolation: the user's naming
])
def test_a_sweep_whose_jobs_get_their_own_run_dirs_passes(argv: list[str]) -> None:
    assert preprocess_argv(argv) == argv


def test_a_sweep_into_one_run_dir_stops_before_any_job(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    proc = cli("-m", "agent=rad", "seed=1,2", f"run_dir={run_dir}", cwd=tmp_path)
    assert proc.returncode == 2
    assert "is the same for every job of this -m sweep" in one_error(proc.stderr)
    assert tree(tmp_path) == []


@pytest.mark.parametrize("args", [["task=nope"], ["agent.batch_size=0"], ["--help"]], ids=["task", "value", "help"])
def test_help_and_a_bad_value_answer_without_the_training_stack(args: list[str], tmp_path: Path) -> None:
    code = ("import sys\nfrom s2r_lightning.train import main\nsys.argv = ['s2r-train', *sys.argv[1:]]\n"
            "try:\n    main()\nexcept SystemExit as e:\n    print('exit', e.code)\n"
            "print('imported:', sorted(m for m in ('lightning', 's2r_lightning.fit') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code, *args], cwd=tmp_path, env=ENV, capture_output=True,
                         text=True, timeout=300)
    assert out.stdout.strip().splitlines()[-1] == "imported: []", out.stdout + out.stderr
    if args != ["--help"]:
        assert "exit 2" in out.stdout and one_error(out.stderr).startswith("error: ")
        assert not list(tmp_path.iterdir())  # nothing written


def test_compare_refuses_what_is_not_a_run_dir_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from s2r_lightning.compare import main

    half = tmp_path / "half"
    half.mkdir()
    (half / "metrics.csv").write_text("env_step\n0\n")
    damaged = tmp_path / "damaged"
    (damaged / "checkpoints").mkdir(parents=True)
    (damaged / "metrics.csv").write_text("env_step\n0\n")
    (damaged / "checkpoints" / "last.ckpt").write_bytes(b"not a checkpoint")
    for args, needle in (([str(tmp_path / "nope"), str(half)], "has no metrics.csv"),
                         ([str(half), str(half)], "has no checkpoints/last.ckpt"),
                         ([str(damaged), str(damaged)], "checkpoints/last.ckpt is not a checkpoint of s2r-lightning"),
                         ([str(half)], "usage:")):
        with pytest.raises(SystemExit) as exit_:
            main(args)
        err = capsys.readouterr().err
        assert exit_.value.code == 2 and needle in err and err.count("\n") == 1 and "Traceback" not in err, err
