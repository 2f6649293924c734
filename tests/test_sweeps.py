"""Hydra sweeps: every job its own run directory, nothing written into the current directory,
the submitit local launcher, and `make sweep`'s seed ranges."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

TINY_SWEEP = ["preset=smoke", "agent=rad", "task=cartpole_swingup", "steps=96", "env.episode_length=48",
              "agent.init_steps=4", "eval.every=96", "eval.episodes=1", "eval.video=false", "logger=quiet"]


def sweep(cwd: Path, *args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "s2r_lightning.train", "-m", *TINY_SWEEP, *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600, env=env)


def run_dirs(root: Path) -> list[Path]:
    return sorted(p.parent for p in root.rglob("config.yaml"))


def test_a_hyperparameter_sweep_gives_every_job_its_own_run_dir(tmp_path: Path) -> None:
    proc = sweep(tmp_path, "agent.batch_size=8,16")
    assert proc.returncode == 0, proc.stderr[-2000:]
    dirs = run_dirs(tmp_path / "runs")
    assert len(dirs) == 2 and {d.name.split(",")[0] for d in dirs} == {"agent.batch_size=8", "agent.batch_size=16"}
    # the budget and cadence are no part of the path: a later sweep with more steps resumes these runs
    assert not [d for d in dirs if "steps=" in d.name.replace("init_steps=", "") or "eval.every=" in d.name]
    assert all((d / "checkpoints" / "last.ckpt").is_file() for d in dirs)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs"]  # no multirun.yaml or .hydra here
    assert list((tmp_path / "runs" / "_sweeps").glob("*/multirun.yaml"))


#: what `make sweep LAUNCHER=local` adds: each job's torch threads from the launcher's cpus_per_task
LOCAL_THREADS = "trainer.threads=${hydra:launcher.cpus_per_task}"


def test_the_submitit_local_launcher_runs_a_seed_sweep(tmp_path: Path) -> None:
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    # two GPUs for the sweep (a CPU build of torch ignores them): each job keeps one of its own
    proc = sweep(tmp_path, "hydra/launcher=local", "seed=1,2", "resume=auto", LOCAL_THREADS,
                 env={**os.environ, "S2R_LOCAL_GPUS": "2"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    dirs = run_dirs(tmp_path / "runs")
    assert [d.parent.name for d in dirs] == ["seed_1", "seed_2"]
    job_logs = "".join(p.read_text() for p in (tmp_path / "runs" / "_sweeps").rglob(".submitit/*/*_log.out"))
    for job in (0, 1):
        assert f"[sweep] job {job} trains on GPU {job} of 0,1 (CUDA_VISIBLE_DEVICES; trainer.devices=1)" in job_logs
    assert not [d for d in dirs if "threads" in d.name]  # how fast a job runs is no part of its path
    assert all((d / "checkpoints" / "last.ckpt").is_file() for d in dirs)
    # ${hydra:...} resolved inside each job, to the launcher's cpus_per_task (1), not trainer's `auto`
    assert [OmegaConf.load(d / "config.yaml").trainer.threads for d in dirs] == [1, 1]
    stamps = [(d / "checkpoints" / "last.ckpt").stat().st_mtime_ns for d in dirs]
    again = sweep(tmp_path, "hydra/launcher=local", "seed=1,2", "resume=auto", LOCAL_THREADS)  # a requeue: both resume
    assert again.returncode == 0, again.stderr[-2000:]
    # each job found its own finished run and continued it in place: no new run dirs, no start
    # set aside as abandoned, the final checkpoints kept (nothing was left to train)
    assert run_dirs(tmp_path / "runs") == dirs
    assert not [d for d in dirs if (d / "abandoned_start").exists()]
    assert [(d / "checkpoints" / "last.ckpt").stat().st_mtime_ns for d in dirs] == stamps


@pytest.mark.parametrize("gpus", [None, "2"])
def test_the_local_launcher_gives_jobs_the_gpus_of_s2r_local_gpus(monkeypatch: pytest.MonkeyPatch, gpus: str | None) -> None:
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    from s2r_lightning.config import CONF_DIR

    if gpus is None:
        monkeypatch.delenv("S2R_LOCAL_GPUS", raising=False)
    else:
        monkeypatch.setenv("S2R_LOCAL_GPUS", gpus)
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        cfg = compose(config_name="train", overrides=["hydra/launcher=local"], return_hydra_config=True)
    launcher = instantiate(cfg.hydra.launcher)  # what submitit's local executor is given
    # submitit sets each job's CUDA_VISIBLE_DEVICES to 0..gpus_per_node-1 ("" for 0: no GPU)
    assert launcher.params["gpus_per_node"] == (0 if gpus is None else 2)


def make_sweep_line(*variables: str) -> str:
    repo = Path(__file__).resolve().parents[1]
    out = subprocess.run(["make", "-n", "-s", "-C", str(repo), "sweep", *variables, "STAMP="],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.replace("\\\n", " ").splitlines()  # the SEEDS check, then the command
    return " ".join(next(line for line in lines if "s2r_lightning.train" in line).split())


def test_make_sweep_local_passes_the_gpu_count_and_the_threads() -> None:
    line = make_sweep_line("LAUNCHER=local", "GPUS=2")
    assert line.startswith("S2R_LOCAL_GPUS=2 ") and f"'{LOCAL_THREADS}'" in line
    assert re.match(r"S2R_LOCAL_GPUS=\d+ ", make_sweep_line("LAUNCHER=local"))  # nvidia-smi's count, else 0
    slurm = make_sweep_line("LAUNCHER=slurm")
    assert "S2R_LOCAL_GPUS" not in slurm and "trainer.threads" not in slurm  # SLURM sizes its own jobs


def test_sweeping_a_task_without_a_config_file_is_refused(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "s2r_lightning.train", "-m", "task=cup_catch,hopper_stand"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "'hopper_stand' cannot be swept" in proc.stderr


def test_make_sweep_turns_a_seed_range_into_hydra_syntax(tmp_path: Path) -> None:
    repo = Path(__file__).resolve().parents[1]
    out = subprocess.run(["make", "-n", "-s", "-C", str(repo), "sweep", "TASKS=cup_catch,walker_walk", "AGENTS=s2r,rad",
                          "SEEDS=1-5", "LAUNCHER=slurm", "STAMP="], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    line = " ".join(next(x for x in out.stdout.replace("\\\n", " ").splitlines() if "s2r_lightning.train" in x).split())
    for part in ("-m", "task=cup_catch,walker_walk", "agent=s2r,rad", "seed=1,2,3,4,5", "hydra/launcher=slurm", "resume=auto"):
        assert part in line
    assert '"seed=1,3,4,5,9"' in make_sweep_line("SEEDS=1,3-5,9,4")  # ranges among seeds, duplicates once


def assert_make_refuses(target: str, variable: str, value: str, allowed: str) -> None:
    """`make target VARIABLE=value` fails naming the variable and what is allowed, starting nothing."""
    repo = Path(__file__).resolve().parents[1]
    out = subprocess.run(["make", "-s", "-C", str(repo), target, f"{variable}={value}", "STAMP="],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode != 0 and f"error: {variable}='{value}' is invalid; allowed: {allowed}" in out.stderr
    assert "s2r_lightning.train" not in out.stdout  # nothing started


@pytest.mark.parametrize("seeds", ["5-1", "1-", "a", "1,,2", "1-3-5", "", "4294967296", "4294967290-4294967299", "1-20000"])
def test_make_sweep_refuses_seeds_it_cannot_read(seeds: str) -> None:
    assert_make_refuses("sweep", "SEEDS", seeds, "seeds below 2**32 and ranges")


@pytest.mark.parametrize("launcher", ["foo", "submitit_local", "submitit_slurm", ""])
def test_make_sweep_refuses_a_launcher_it_does_not_configure(launcher: str) -> None:
    # submitit_local / submitit_slurm exist in Hydra but skip conf/hydra/launcher's settings
    assert_make_refuses("sweep", "LAUNCHER", launcher, "basic (one job after the other), local")


def test_make_sweep_writes_large_seeds_as_integers() -> None:
    # awk's default number format would print 2147483648 as 2.14748e+09
    assert '"seed=2147483646,2147483647,2147483648,2147483649"' in make_sweep_line("SEEDS=2147483646-2147483649")


@pytest.mark.parametrize("trials", ["0", "-2", "x", ""])
def test_make_tune_refuses_a_search_of_no_trials(trials: str) -> None:
    assert_make_refuses("tune", "TRIALS", trials, "an integer >= 1")


def test_make_tune_resumes_the_trials_a_replayed_search_finds() -> None:
    repo = Path(__file__).resolve().parents[1]
    out = subprocess.run(["make", "-n", "-s", "-C", str(repo), "tune", "TASK=cartpole_swingup", "STAMP="],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    line = " ".join(out.stdout.replace("\\\n", " ").split())
    assert "hydra/sweeper=tune" in line and "resume=auto" in line


def test_the_direct_form_of_a_search_of_no_trials_is_one_line() -> None:
    from s2r_lightning.config import ConfigError, preprocess_argv

    with pytest.raises(ConfigError, match=r"^hydra\.sweeper\.n_trials='0' is invalid; allowed: an integer >= 1"):
        preprocess_argv(["-m", "hydra/sweeper=tune", "hydra.sweeper.n_trials=0"])
    assert "hydra.sweeper.n_trials=5" in preprocess_argv(["-m", "hydra/sweeper=tune", "hydra.sweeper.n_trials=5"])


@pytest.mark.parametrize(("visible", "devices", "job", "expected"), [
    (["0", "1", "2", "3"], 1, 2, ["2"]),
    (["0", "1", "2", "3"], 1, 5, ["1"]),  # more jobs than GPUs: round robin
    (["0", "1", "2", "3"], 2, 1, ["2", "3"]),
    (["0", "1", "2"], 2, 1, ["0", "1"]),  # one whole group of two fits
    (["4", "6"], 1, 1, ["6"]),  # the ids submitit gave, not 0..N-1
    (["0", "1"], 2, 1, ["0", "1"]),  # nothing narrower fits
    ([], 1, 0, []),  # no GPU
])
def test_a_local_sweep_job_keeps_its_own_gpu_group(visible: list[str], devices: int, job: int, expected: list[str]) -> None:
    from s2r_lightning.sweep_gpus import job_gpus

    assert job_gpus(visible, devices, job) == expected


def test_pinning_narrows_cuda_visible_devices_only_for_a_count_of_devices() -> None:
    from s2r_lightning.sweep_gpus import pin_local_sweep_job

    cfg = OmegaConf.create({"trainer": {"devices": 1}})
    environ = {"CUDA_VISIBLE_DEVICES": "0,1,2"}
    assert pin_local_sweep_job(cfg, environ, job_num=4) == (
        "[sweep] job 4 trains on GPU 1 of 0,1,2 (CUDA_VISIBLE_DEVICES; trainer.devices=1)")
    assert environ == {"CUDA_VISIBLE_DEVICES": "1"}
    for devices in ("auto", [0, 1], -1):
        environ = {"CUDA_VISIBLE_DEVICES": "0,1"}
        assert pin_local_sweep_job(OmegaConf.create({"trainer": {"devices": devices}}), environ, job_num=1) is None
        assert environ == {"CUDA_VISIBLE_DEVICES": "0,1"}
    assert pin_local_sweep_job(cfg, {"CUDA_VISIBLE_DEVICES": "0,1"}) is None  # not a job of a local sweep


def test_a_sweep_started_on_some_gpus_keeps_to_them() -> None:
    from s2r_lightning.sweep_gpus import pin_local_sweep_job

    # the caller's CUDA_VISIBLE_DEVICES=2,3: submitit shows each job 0,1, which mean GPUs 2 and 3
    cfg = OmegaConf.create({"trainer": {"devices": 1}})
    environ = {"CUDA_VISIBLE_DEVICES": "0,1", "S2R_LOCAL_VISIBLE": "2,3"}
    assert pin_local_sweep_job(cfg, environ, job_num=1) == (
        "[sweep] job 1 trains on GPU 3 of 0,1 (CUDA_VISIBLE_DEVICES; trainer.devices=1)")
    assert environ["CUDA_VISIBLE_DEVICES"] == "3"
    environ = {"CUDA_VISIBLE_DEVICES": "0,1", "S2R_LOCAL_VISIBLE": "2,3"}  # devices=auto: both of them
    assert pin_local_sweep_job(OmegaConf.create({"trainer": {"devices": "auto"}}), environ, job_num=0) is not None
    assert environ["CUDA_VISIBLE_DEVICES"] == "2,3"
    line = make_sweep_line("LAUNCHER=local", "CUDA_VISIBLE_DEVICES=5,7")
    assert line.startswith("S2R_LOCAL_GPUS=2 S2R_LOCAL_VISIBLE=5,7 ")


def test_a_failing_job_does_not_end_the_sweep_and_the_sweep_says_so(tmp_path: Path) -> None:
    # job 0 is refused at run time (no episodes to evaluate), job 1 still runs to its end
    proc = sweep(tmp_path, "eval.episodes=0,1")
    assert proc.returncode == 2, proc.stderr[-2000:]
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("error: sweep: 1 job(s) failed, the others ran: #0 (") and "eval.episodes=0" in last
    assert "Traceback" not in proc.stderr
    dirs = run_dirs(tmp_path / "runs")
    assert any((d / "checkpoints" / "last.ckpt").is_file() and "eval.episodes=1" in d.name for d in dirs)
    assert not list((tmp_path / "runs" / "_sweeps").glob(".failed_jobs.*"))  # read and removed


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_stop_signal_ends_a_sweep_of_the_basic_launcher(tmp_path: Path, sig: str) -> None:
    import signal
    import time

    cmd = [sys.executable, "-m", "s2r_lightning.train", "-m", *TINY_SWEEP, "seed=1,2", "steps=4000",
           "checkpoint.every=96", "env.episode_length=48"]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 240
    while not list((tmp_path / "runs").rglob("step_*.ckpt")) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(getattr(signal, sig))
    out, err = proc.communicate(timeout=240)
    assert proc.returncode == 0, err[-2000:]
    assert f"[sweep] stopped by {sig} in job 0: the sweep ends here" in out
    assert [d.parent.name for d in run_dirs(tmp_path / "runs")] == ["seed_1"]  # job 1 never started


def test_an_unknown_launcher_is_one_line() -> None:
    proc = subprocess.run([sys.executable, "-m", "s2r_lightning.train", "-m", "hydra/launcher=lcoal", "preset=smoke"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip() == ("error: hydra/launcher='lcoal' is not a known option; allowed: basic, local, slurm, "
                                   "submitit_local, submitit_slurm")


def test_make_sweep_local_notes_more_jobs_than_cores() -> None:
    repo, cores = Path(__file__).resolve().parents[1], len(os.sched_getaffinity(0))

    def stderr(seeds: str) -> str:  # PY=true: the recipe runs, the sweep does not
        out = subprocess.run(["make", "-s", "-C", str(repo), "sweep", "TASKS=cup_catch", "AGENTS=rad", f"SEEDS={seeds}",
                              "LAUNCHER=local", "GPUS=0", "PY=true", "STAMP="], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        return out.stderr

    over = stderr(f"1-{cores + 1}")
    assert f"starts all {cores + 1} jobs at once on {cores} cores" in over and "2x slower" in over
    assert "note:" not in stderr(f"1-{cores}")


@pytest.mark.parametrize("argv", [["-m", "trainer.threads=1,2"], ["-m", "seed=1,2", "logger=default,quiet"], ["-m", "steps=1000,2000"]])
def test_sweeping_a_key_the_run_dir_leaves_out_is_refused(argv: list[str]) -> None:
    from s2r_lightning.config import preprocess_argv
    from s2r_lightning.errors import ConfigError

    with pytest.raises(ConfigError, match="is swept but is not part of the run directory's path"):
        preprocess_argv(argv)


@pytest.mark.parametrize(("argv", "repeated"), [(["-m", "seed=1,2,1"], "'1'"), (["-m", "agent=s2r,rad,s2r"], "'s2r'"),
                                                (["-m", "seed=3", "agent.batch_size=8,16,8,16"], "'8', '16'")])
def test_a_swept_value_given_twice_is_refused(argv: list[str], repeated: str) -> None:
    from s2r_lightning.config import preprocess_argv
    from s2r_lightning.errors import ConfigError

    with pytest.raises(ConfigError, match=f": {repeated} given more than once"):
        preprocess_argv(argv)
    # a run_dir that numbers the jobs keeps them apart: the user asked for the repeat
    assert preprocess_argv([*argv, "run_dir=runs/r/${hydra:job.num}"])[-1] == "run_dir=runs/r/${hydra:job.num}"


@pytest.mark.parametrize("argv", [["-m", "trainer.threads=2", "seed=1,2"], ["-m", "trainer.threads=1,2", "run_dir=runs/t/${hydra:job.num}"],
                                  ["-m", "agent.batch_size=128,256"]])
def test_a_sweep_whose_jobs_get_their_own_folders_passes(argv: list[str]) -> None:
    from s2r_lightning.config import preprocess_argv

    assert preprocess_argv(argv)[-1] == argv[-1]


@pytest.mark.parametrize("launcher", ["local", "slurm"])
def test_a_sweeps_folder_holds_its_pid_and_its_submitit_logs(launcher: str) -> None:
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    from hydra import compose, initialize_config_dir

    from s2r_lightning.config import CONF_DIR

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        cfg = compose(config_name="train", overrides=[f"hydra/launcher={launcher}"], return_hydra_config=True)
    sweep_dir = str(cfg.hydra.sweep.dir)
    assert re.fullmatch(rf"runs/_sweeps/\d{{4}}-\d\d-\d\d_\d\d-\d\d-\d\d-{os.getpid()}", sweep_dir)  # two in one second
    assert str(cfg.hydra.launcher.submitit_folder) == f"{sweep_dir}/.submitit/%j"


def test_sweeping_two_agent_files_of_one_name_is_refused(tmp_path: Path) -> None:
    from s2r_lightning.config import CONF_DIR, preprocess_argv
    from s2r_lightning.errors import ConfigError

    (tmp_path / "agent").mkdir()
    mine = (CONF_DIR / "agent" / "s2r.yaml").read_text()  # a copy of s2r's file that keeps its name
    (tmp_path / "agent" / "mine.yaml").write_text(mine)
    with pytest.raises(ConfigError, match="'s2r' and 'mine' both have name 's2r'"):
        preprocess_argv(["-m", "agent=s2r,mine", "--config-dir", str(tmp_path)])
    (tmp_path / "agent" / "mine.yaml").write_text(mine.replace("\nname: s2r", "\nname: mine", 1))
    assert "agent=s2r,mine" in preprocess_argv(["-m", "agent=s2r,mine", "--config-dir", str(tmp_path)])


def test_sigterm_to_a_local_launcher_job_checkpoints_and_the_sweep_names_it(tmp_path: Path) -> None:
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    import time

    cmd = [sys.executable, "-m", "s2r_lightning.train", "-m", *TINY_SWEEP, "hydra/launcher=local", "seed=1",
           LOCAL_THREADS, "steps=40000", "checkpoint.every=96", "replay.capacity=40000"]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 300
        while not list((tmp_path / "runs").rglob("step_*.ckpt")):  # the job trains: a periodic checkpoint
            assert proc.poll() is None and time.time() < deadline, proc.communicate()
            time.sleep(0.2)
        # the job's own process (submitit's, with the sweep's folder in its command line)
        subprocess.run(["pkill", "-TERM", "-f", f"submitit.core._submit {tmp_path}"], check=True)
        out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err[-2000:]
    assert "[sweep] 1 job(s) stopped with a checkpoint before their budget: #0 (" in err and ") by SIGTERM;" in err
    assert "Traceback" not in err and "UncompletedJobError" not in err
    (last,) = (tmp_path / "runs").rglob("last.ckpt")
    assert last.is_file()


@pytest.mark.parametrize(("argv", "left_out"), [
    (["-m", "seed=1,2", "trainer.precision=32-true,bf16-mixed", "run_dir=runs/x/seed_${seed}"], "trainer.precision"),
    (["-m", "agent.batch_size=64,128", "run_dir=runs/${task.name}/${seed}"], "agent.batch_size"),
    (["-m", "agent.batch_size=range(64,192,64)", "run_dir=runs/${agent.name}"], "agent.batch_size"),
    (["-m", "hydra.sweeper.params.agent.critic_lr=interval(1e-4,1e-3)", "run_dir=runs/${seed}"], "agent.critic_lr"),
    (["-m", "trainer.threads=1,2", "run_dir=runs/${seed}"], "trainer.threads"),
    # the suffix appends the swept keys but those of the default path and the cadence keys
    (["-m", "preset=none,smoke", "run_dir=runs/p${s2r_sweep_suffix:}"], "preset"),
    (["-m", "seed=1,2", "run_dir=runs/mine${s2r_sweep_suffix:}"], "seed"),
    (["-m", "seed=1,2", "run_dir=runs/${hydra:job.override_dirname}"], "seed"),
    # a group by its name only: two agents may share any other value
    (["-m", "agent=rad,s2r", "run_dir=runs/${agent.critic_lr}/${seed}"], "agent"),
    # an Optuna search: its parameters from the sweeper's file, or given as a dict
    (["-m", "hydra/sweeper=tune", "run_dir=runs/tune/${seed}"], "agent.critic_lr"),
    (["-m", "hydra/sweeper=tune", "hydra.sweeper.params={agent.actor_lr: 'interval(1e-4,1e-3)'}",
      "run_dir=runs/t/${agent.critic_lr}/${agent.aux.beta.end}"], "agent.actor_lr"),
])
def test_an_interpolated_run_dir_that_leaves_out_a_swept_key_is_refused(argv: list[str], left_out: str) -> None:
    from s2r_lightning.config import preprocess_argv
    from s2r_lightning.errors import ConfigError

    with pytest.raises(ConfigError, match=rf": {left_out} is swept but run_dir=\S+ does not contain it"):
        preprocess_argv(argv)


@pytest.mark.parametrize("argv", [
    ["-m", "seed=1,2", "run_dir=runs/x/seed_${seed}"],
    ["-m", "agent=rad,s2r", "seed=1,2", "run_dir=runs/${agent.name}/${seed}"],  # a group by its name
    ["-m", "agent.batch_size=64,128", "run_dir=runs/${agent}/${seed}"],  # a node above the key
    ["-m", "agent.batch_size=64,128", "run_dir=runs/${now:%H}/${hydra:job.num}"],
    ["-m", "trainer.threads=1,2", "run_dir=runs/${seed}/threads_${trainer.threads}"],
    ["-m", "seed=1", "agent.batch_size=64", "run_dir=runs/${seed}"],  # one job
    ["-m", "seed=1,2", "agent.batch_size=8,16", "run_dir=runs/mine/${seed}${s2r_sweep_suffix:}"],
    ["-m", "hydra/sweeper=tune", "run_dir=runs/tune/${seed}${s2r_sweep_suffix:}"],
    ["-m", "hydra/sweeper=tune", "run_dir=runs/tune/${agent.critic_lr}/${agent.aux.beta.end}"],
    ["-m", "agent.batch_size=8,16", "run_dir=runs/${oc.select:agent.batch_size,0}"],
])
def test_an_interpolated_run_dir_that_names_every_job_passes(argv: list[str]) -> None:
    from s2r_lightning.config import preprocess_argv

    assert preprocess_argv(argv)[-1] == argv[-1]
