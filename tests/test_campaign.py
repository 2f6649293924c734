"""The campaign: plan checks, the ledger it writes, and a kill -9 that loses nothing but the steps
since the last checkpoint."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import BENCHMARKS, TINY, load_benchmark

from s2r_lightning import ledger
from s2r_lightning.report import scan, summarise

SCRIPT = BENCHMARKS / "campaign.py"
REPO = BENCHMARKS.parent
TINY_SET = [a for a in TINY if not a.startswith(("steps=", "eval.every=", "checkpoint.every=", "eval.episodes="))]


def write_plan(path: Path, jobs: list[dict], jobs_at_a_time: object = 1, **defaults: object) -> Path:
    import yaml  # PyYAML comes with omegaconf

    d = {"steps": 240, "eval_every": 80, "eval_episodes": 1, "checkpoint_every": 80, **defaults}
    path.write_text(yaml.safe_dump({"defaults": d, "jobs_at_a_time": jobs_at_a_time,
                                    "variants": {"wide": ["agent.hidden_dim=48"]}, "jobs": jobs}))
    return path


def campaign(*args: str) -> list[str]:
    return [sys.executable, str(SCRIPT), *args]


@pytest.mark.parametrize(
    ("jobs", "message"),
    [([{"task": "cartpole_swingup", "agent": "rad"}], "needs task, agent and seed"),
     ([{"task": "cartpole_swingup", "agent": "rad", "seed": 1, "colour": "red"}], "unknown key"),
     ([{"task": "cartpole_swingup", "agent": "rad", "seed": 1, "variant": "narrow"}], "variant='narrow'"),
     ([{"task": "cartpole_swingup", "agent": "rad", "seed": "x"}], "seed='x'"),
     ([{"task": "cartpole_swingup", "agent": "rad", "seed": [1, 1]}], "appears twice"),
     ([{"task": "cartpole_swingup", "agent": "rad", "seed": 1, "precision": "fp8"}], "precision='fp8'"),
     ([{"task": "cartpole_swingup", "agent": "rad", "seed": 1, "generalise": ["photo"]}], "generalise=['photo']")],
)
def test_bad_plans_are_one_line_errors(tmp_path: Path, jobs: list[dict], message: str) -> None:
    plan = write_plan(tmp_path / "plan.yaml", jobs)
    out = subprocess.run(campaign("status", "--plan", str(plan), "--root", str(tmp_path / "r")),
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert message in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("value", [0, "two", True, 1.5])
def test_a_bad_jobs_at_a_time_is_a_one_line_error(tmp_path: Path, value: object) -> None:
    plan = write_plan(tmp_path / "plan.yaml", [{"task": "cartpole_swingup", "agent": "rad", "seed": 1}], jobs_at_a_time=value)
    out = subprocess.run(campaign("status", "--plan", str(plan), "--root", str(tmp_path / "r")),
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "jobs_at_a_time=" in out.stderr and "allowed: an integer >= 1 or auto" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr


def test_auto_jobs_at_a_time_is_the_best_measured_on_this_machine_class(tmp_path: Path) -> None:
    cp = load_benchmark("campaign")
    cc = load_benchmark("concurrency")
    cpu = {"model": "Test CPU", "flags": ["avx512_bf16", "avx2"]}

    def measured(agent: str, ratios: dict[str, float], precision: str = "bf16-mixed", flags: list[str] | None = None,
                 cores: int = 2) -> Path:
        configs = [{"jobs": int(c.split("x")[0]), "threads": c.split("x")[1], "throughput_vs_alone": r}
                   for c, r in ratios.items()]
        return cc.record({"agent": agent, "cores": cores, "precision": precision, "date": "2026-12-22",
                          "cpu": {"model": "Test CPU", "flags": flags if flags is not None else ["avx2", "avx512_bf16"]},
                          "configs": configs}, tmp_path)

    assert cp.measured_jobs_at_a_time(cpu, "bf16-mixed", 2, tmp_path) == (1, [])  # nothing measured: one job
    (tmp_path / "notes.json").write_text("{not json")  # a stray file is left out with a warning
    (tmp_path / "other.json").write_text(json.dumps({"cpu": cpu, "cores": 2, "precision": "bf16-mixed", "configs": [{}]}))
    assert cp.measured_jobs_at_a_time(cpu, "bf16-mixed", 2, tmp_path) == (1, [])
    a = measured("rad", {"1x2": 1.0, "2x1": 1.7, "2x2": 2.5})  # 2x2 is not what threads=auto gives two jobs
    measured("s2r", {"1x2": 1.0, "2x1": 1.6}, precision="32-true")  # another precision
    measured("s2r", {"1x2": 1.0, "2x1": 3.0}, flags=["avx2"])  # another CPU class
    measured("s2r", {"1x4": 1.0, "2x2": 3.0}, cores=4)  # another core count
    assert cp.measured_jobs_at_a_time(cpu, "bf16-mixed", 2, tmp_path) == (2, [a])
    b = measured("s2r", {"1x2": 1.0, "2x1": 0.5})  # the agents disagree: the lower decides
    assert b.name.endswith("_2c.json") and b != a
    assert cp.measured_jobs_at_a_time(cpu, "bf16-mixed", 2, tmp_path) == (1, sorted([a, b]))
    assert cp.measured_jobs_at_a_time({"model": "Test CPU", "flags": ["avx2"]}, "32-true", 2, tmp_path)[0] == 1
    again = measured("s2r", {"1x2": 1.0, "2x1": 0.5})  # the same kind on the same day: a new file, none replaced
    assert again.name.endswith("_2c_2.json") and b.is_file()
    for path in (b, again):
        path.unlink()
    s2r = measured("s2r", {"1x2": 1.0, "2x1": 1.05})  # rad gains, s2r does not: its jobs would only take twice as long
    assert cp.measured_jobs_at_a_time(cpu, "bf16-mixed", 2, tmp_path)[0] == 1  # (a geometric mean, 1.34, would run 2)
    s2r.unlink()
    measured("s2r", {"1x2": 1.0, "2x1": 1.5})
    measured("s2r", {"1x2": 1.0, "2x1": 1.3})  # an agent's repeats: their geometric mean, 1.40, against rad's 1.7
    assert cp.measured_jobs_at_a_time(cpu, "bf16-mixed", 2, tmp_path)[0] == 2
    steady = measured("curl", {"1x2": 1.0, "2x1": 2.0})
    data = json.loads(steady.read_text())  # a steady-state figure overrides the whole-run one
    data["configs"][1]["steady_throughput_vs_alone"] = 1.02
    steady.write_text(json.dumps(data))
    assert cp.measured_jobs_at_a_time(cpu, "bf16-mixed", 2, tmp_path)[0] == 1


def test_concurrency_steady_rate_is_the_second_half_of_learning(tmp_path: Path) -> None:
    cc = load_benchmark("concurrency")
    metrics = tmp_path / "metrics.csv"
    assert cc.steady_rate(metrics) is None  # no file
    rows = [(800, 0, 90.0), (1600, 100, 5.0), (2400, 200, 6.0), (3200, 300, 9.0), (4000, 400, 10.0), (4800, 500, 11.0)]
    metrics.write_text("env_step,updates,perf/env_steps_per_s,train/episode_return\n"
                       + "".join(f"{s},{u},{r},\n" for s, u, r in rows) + "4800,500,,3.0\n")
    # the random-action rows (no updates) and the first half of learning are left out
    assert cc.steady_rate(metrics) == 10.0
    metrics.write_text("env_step,updates,perf/env_steps_per_s\n800,0,90.0\n1600,100,5.0\n")
    assert cc.steady_rate(metrics) is None  # one learning row: no window


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 240) -> None:
    deadline = time.time() + timeout
    while not path.exists():
        assert proc.poll() is None, proc.communicate()[0]
        assert time.time() < deadline, f"{path} never appeared"
        time.sleep(0.05)


def test_kill_9_resumes_and_the_ledger_gets_every_job(tmp_path: Path) -> None:
    jobs = [{"task": "cartpole_swingup", "agent": "rad", "seed": 1, "set": TINY_SET},
            {"task": "cartpole_swingup", "agent": "rad", "seed": 2, "variant": "wide", "set": TINY_SET,
             "generalise": ["default", "image"]}]
    plan = write_plan(tmp_path / "plan.yaml", jobs)
    root, results = tmp_path / "runs", tmp_path / "results"
    args = ["run", "--plan", str(plan), "--root", str(root), "--results", str(results)]
    precision = load_benchmark("campaign").machine_precision()  # the plan's `auto`: bf16-mixed where native
    first = root / "cartpole_swingup" / "rad" / "default" / precision / "seed_1"
    proc = subprocess.Popen(campaign(*args), cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            env=dict(os.environ, S2R_CAMPAIGN_ROOT=str(root)))
    _wait_for(first / "checkpoints" / "last.ckpt", proc)
    child = json.loads((root / "campaign.json").read_text())["jobs"]["cartpole_swingup/rad/default/seed_1"]
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    # the job got SIGTERM from its dying parent, checkpointed and left: its run_dir is free
    deadline = time.time() + 120
    while time.time() < deadline:
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        pytest.fail("the job outlived the campaign killed with -9")
    assert not (results / "cartpole_swingup").exists() or not any(results.rglob("run.json"))
    newest = max(int(p.stem.removeprefix("step_")) for p in (first / "checkpoints").glob("step_*.ckpt"))

    out = subprocess.run(campaign(*args), cwd=REPO, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    assert (f"[resume] cartpole_swingup/rad/default/seed_1 ({precision}) from its checkpoint at env step {newest} "
            in out.stdout)
    assert "[start] cartpole_swingup/rad+wide/default/seed_2" in out.stdout
    status = json.loads(out.stdout.strip().splitlines()[-1])
    assert [j["state"] for j in status["jobs"]] == ["done", "done"]

    # the resumed run has one evaluation per due step, none lost or doubled
    with (first / "eval.csv").open() as f:
        assert [int(r["env_step"]) for r in csv.DictReader(f)] == [0, 80, 160, 240]
    entries = ledger.entries(results)
    assert {(e.key.label, e.key.seed) for e in entries} == {("rad", 1), ("rad+wide", 2)}
    for e in entries:
        m = e.meta
        assert m["source"] == "run" and m["env_steps"] == 240 and m["precision"] == precision
        assert m["machine"]["cpu"]["model"] and m["machine"]["torch"]
        assert m["wall_s"] > 0 and m["env_steps_per_s"] > 0 and "trainer.threads=auto" in m["command"]
        assert m["jobs_at_a_time"] == 1
        assert (e.path / "eval.csv").read_text() == (root / e.path.relative_to(results) / "eval.csv").read_text()
        assert (e.path / "train.csv").read_text().startswith("env_step,return")
    wide = next(e for e in entries if e.key.variant == "wide")
    assert wide.meta["overrides"][0] == "agent.hidden_dim=48"
    # its final checkpoint evaluated in the settings the plan named, into its entry
    assert "[evaluate] cartpole_swingup/rad+wide/default/seed_2 in image: " in out.stdout
    assert sorted(wide.generalisation) == ["default", "image"]
    assert wide.generalisation["image"]["env_step"] == 240 and len(wide.generalisation["image"]["returns"]) == 1
    assert next(e for e in entries if e.key.seed == 1).generalisation == {}
    # the jobs ran a snapshot of HEAD, recorded once per segment (start, then resume)
    head = ledger.git_commit(REPO)
    assert (root / "code" / head / "s2r_lightning" / "conf" / "train.yaml").is_file()
    assert (root / "code" / head / "s2r_lightning" / "callbacks" / "__init__.py").is_file()
    first_entry = next(e for e in entries if e.key.seed == 1)
    assert first_entry.meta["git_commits"] == [head] and first_entry.meta["git_commit"] == head
    lines = (first.parent / "seed_1.commits").read_text().splitlines()
    here = ledger.machine_token(ledger.machine())
    assert lines[0] == f"{head} 1 0 {here}" and lines[1].startswith(f"{head} 1 ") and int(lines[1].split()[2]) == newest
    assert first_entry.meta["machines_per_segment"] == [here, here] and ledger.other_machines(first_entry.meta) == 0
    assert first_entry.meta["jobs_at_a_time_per_segment"] == [1, 1]

    # a third start finds everything in the ledger and trains nothing
    again = subprocess.run(campaign(*args), cwd=REPO, capture_output=True, text=True, timeout=120)
    assert "2 of 2 jobs in the ledger" in again.stdout and "[start]" not in again.stdout

    # the report reads the ledger like run directories
    summary = summarise(scan(results), [240], reps=50)
    assert summary["cartpole_swingup/rad/default"]["columns"]["240"]["n"] == 1
    assert summary["cartpole_swingup/rad+wide/default"]["columns"]["240"]["vs_rad"] is None  # no common seed


def test_stop_after_stops_the_campaign_cleanly_by_itself(tmp_path: Path) -> None:
    jobs = [{"task": "cartpole_swingup", "agent": "rad", "seed": 1, "set": TINY_SET}]
    plan = write_plan(tmp_path / "plan.yaml", jobs, steps=100000)  # far more than 20 s allow
    root, results = tmp_path / "runs", tmp_path / "results"
    out = subprocess.run(campaign("run", "--plan", str(plan), "--root", str(root), "--results", str(results),
                                  "--stop-after", "0.33"), cwd=REPO, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "[campaign] --stop-after reached: stopping the running jobs" in out.stdout
    assert json.loads(out.stdout.strip().splitlines()[-1])["jobs"][0]["state"] != "done"
    assert not any(results.rglob("run.json"))
    bad = subprocess.run(campaign("run", "--plan", str(plan), "--root", str(root), "--stop-after", "0"),
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and bad.stderr.strip() == "error: --stop-after=0 is invalid; allowed: minutes > 0"


def _proc_state(pid: int) -> str:
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]


def fake(marker: str, on_term_exit: bool = False) -> subprocess.Popen:
    """A process whose command line holds `marker` (what the campaign checks before it signals a
    pid), up when this returns; with on_term_exit it exits 0 on SIGTERM, as a training job does."""
    code = "import signal, sys, time\n"
    if on_term_exit:
        code += "signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))\n"
    proc = subprocess.Popen([sys.executable, "-c", code + "print('up', flush=True)\ntime.sleep(60)", marker],
                            stdout=subprocess.PIPE)
    assert proc.stdout is not None and proc.stdout.readline() == b"up\n"  # exec'd: its own command line
    return proc


def test_pause_stops_the_jobs_and_their_pauses_come_off_the_ledger_wall(tmp_path: Path) -> None:
    cp = load_benchmark("campaign")
    root = tmp_path / "runs"
    run_dir = root / "cartpole_swingup" / "rad" / "default" / "32-true" / "seed_1"
    run_dir.mkdir(parents=True)
    procs = [fake("campaign.py"), fake("s2r_lightning.train")]  # the campaign and its job
    try:
        (root / "campaign.json").write_text(json.dumps({"pid": procs[0].pid, "jobs": {"cartpole_swingup/rad/default/seed_1": procs[1].pid}}))
        cp.signal_campaign(root, signal.SIGSTOP)  # a state without run_dirs: the job's one run directory
        time.sleep(0.05)
        assert [_proc_state(p.pid) for p in procs] == ["T", "T"]
        shown = subprocess.run(campaign("status", "--root", str(root)), capture_output=True, text=True, timeout=120)
        assert "paused since" in shown.stdout and json.loads(shown.stdout.strip().splitlines()[-1])["paused_since"] > 0
        time.sleep(0.3)
        out = cp.signal_campaign(root, signal.SIGCONT)
        assert [_proc_state(p.pid) for p in procs] != ["T", "T"] and out["paused_s"] >= 0.3
        assert not (root / cp.PAUSED).exists()
    finally:
        for p in procs:
            p.kill()
            p.wait()
    first = cp.paused_seconds(run_dir)
    assert 0.3 <= first < 120  # the pause, status call included
    (run_dir.parent / "seed_1.pauses").write_text((run_dir.parent / "seed_1.pauses").read_text() + "100.0 160.0\n")
    assert cp.paused_seconds(run_dir) == pytest.approx(first + 60.0)

    # the ledger's wall time is the training time less the pauses
    (run_dir / "config.yaml").write_text("steps: 240\ntask:\n  action_repeat: 8\n")
    (run_dir / "eval.csv").write_text("env_step,updates,episodes,return_mean\n240,20,1,12.5\n")
    (run_dir / "metrics.csv").write_text("env_step,perf/elapsed_s,train/episode_return\n240,300.0,3.0\n")
    key = ledger.Key("cartpole_swingup", "rad", 1, "default", "")
    dest = ledger.record(run_dir, tmp_path / "results", key, command=["train"], overrides=[], repo=REPO,
                         precision="32-true", paused_s=60.0)
    meta = json.loads((dest / "run.json").read_text())
    assert meta["wall_s"] == 240.0 and meta["env_steps_per_s"] == 1.0 and meta["paused_s"] == 60.0


def test_a_resume_drops_the_pauses_of_the_tail_a_kill_lost(tmp_path: Path) -> None:
    # A kill -9 loses the time since the last checkpoint (the clock resumes from the checkpoint's
    # elapsed_s): pauses in that tail must not come off the kept time too.
    cp = load_benchmark("campaign")
    run_dir = tmp_path / "seed_1"
    (run_dir / "checkpoints").mkdir(parents=True)
    for step, saved in ((10000, 1000.0), (20000, 2000.0)):
        ckpt = run_dir / "checkpoints" / f"step_{step:09d}.ckpt"
        ckpt.write_bytes(b"x")
        os.utime(ckpt, (saved, saved))
    pauses = run_dir.parent / "seed_1.pauses"
    pauses.write_text("500.0 560.0\n1500.0 1530.0\n2100.0 2400.0\n2500.0 2510.0\n")
    assert cp.paused_seconds(run_dir) == pytest.approx(400.0)
    assert cp.discard_pauses_after_checkpoint(run_dir) == 2
    assert pauses.read_text() == "500.0 560.0\n1500.0 1530.0\n" and cp.paused_seconds(run_dir) == pytest.approx(90.0)
    assert cp.discard_pauses_after_checkpoint(run_dir) == 0  # a clean stop's resume drops nothing
    assert pauses.read_text() == "500.0 560.0\n1500.0 1530.0\n"
    (run_dir / "checkpoints" / "step_000020000.ckpt").unlink()
    (run_dir / "checkpoints" / "step_000010000.ckpt").unlink()
    assert cp.discard_pauses_after_checkpoint(run_dir) == 0  # no checkpoint: a start, not a resume
    assert cp.paused_seconds(run_dir) == pytest.approx(90.0)


def test_one_campaign_per_root_and_a_dead_ones_stopped_job_is_let_go(tmp_path: Path) -> None:
    cp = load_benchmark("campaign")
    root = tmp_path / "runs"
    root.mkdir()
    other = fake("campaign.py")
    try:
        (root / "campaign.json").write_text(json.dumps({"pid": other.pid, "jobs": {}}))
        with pytest.raises(cp.PlanError, match=rf"^a campaign is already running under --root=.* \(pid {other.pid}\); allowed: one campaign per root"):
            cp.Campaign([], root, tmp_path / "results", 1, False).run(working_tree=True)
    finally:
        other.kill()
        other.wait()
    # the campaign is paused, then dies (kill -9): its job gets SIGTERM, which waits while it is stopped
    other, job = fake("campaign.py"), fake("s2r_lightning.train", on_term_exit=True)
    try:
        run_dir = root / "cartpole_swingup" / "rad" / "default" / "32-true" / "seed_1"
        run_dir.mkdir(parents=True)
        (root / "campaign.json").write_text(json.dumps({"pid": other.pid, "jobs": {"cartpole_swingup/rad/default/seed_1": job.pid},
                                                        "run_dirs": {"cartpole_swingup/rad/default/seed_1": str(run_dir)}}))
        cp.signal_campaign(root, signal.SIGSTOP)
        other.kill()
        other.wait()
        job.send_signal(signal.SIGTERM)  # what its dying parent sends
        time.sleep(0.2)
        assert _proc_state(job.pid) == "T"
        shown = subprocess.run(campaign("status", "--root", str(root)), capture_output=True, text=True, timeout=120)
        assert "paused since" not in shown.stdout  # a dead campaign is not "paused"
        cp.Campaign([], root, tmp_path / "results", 1, False)._claim_root()
        assert job.wait(timeout=10) == 0  # continued, it handled its SIGTERM and left
        assert cp.paused_seconds(run_dir) >= 0.2 and not (root / cp.PAUSED).exists()
    finally:
        job.kill()
        job.wait()


def test_pause_refuses_a_dead_campaign_and_never_signals_a_reused_pid(tmp_path: Path) -> None:
    cp = load_benchmark("campaign")
    root = tmp_path / "runs"
    root.mkdir()
    stranger = subprocess.Popen(["sleep", "60"])  # a process that took over the dead job's pid
    dead = subprocess.Popen(["true"])
    dead.wait()
    try:
        (root / "campaign.json").write_text(json.dumps({"pid": dead.pid, "jobs": {"a/b/default/seed_1": stranger.pid}}))
        with pytest.raises(cp.PlanError, match=rf"^no campaign is running under --root=.*left from one that died, pid {dead.pid}"):
            cp.signal_campaign(root, signal.SIGSTOP)
        assert not (root / cp.PAUSED).exists()
        live = fake("campaign.py")
        try:
            (root / "campaign.json").write_text(json.dumps({"pid": live.pid, "jobs": {"a/b/default/seed_1": stranger.pid}}))
            assert cp.signal_campaign(root, signal.SIGSTOP)["signalled"] == [live.pid]
            time.sleep(0.05)
            assert _proc_state(stranger.pid) != "T" and _proc_state(live.pid) == "T"
            assert cp.signal_campaign(root, signal.SIGCONT)["signalled"] == [live.pid]
        finally:
            live.kill()
            live.wait()
    finally:
        stranger.kill()
        stranger.wait()


def test_each_segment_records_how_many_jobs_shared_the_cores(tmp_path: Path) -> None:
    cp = load_benchmark("campaign")
    run_dir = tmp_path / "seed_1"
    assert cp.segments(run_dir) == ([], [])
    (tmp_path / "seed_1.commits").write_text("aaa\nbbb 1\n\nbbb 2\n")  # a line from before the count was kept
    assert cp.segments(run_dir) == (["aaa", "bbb", "bbb"], [None, 1, 2])
    assert cp.segment_machines(run_dir) == [None, None, None]
    (tmp_path / "seed_1.commits").write_text("aaa 1 0\nbbb 1 10400 AMD_EPYC/avx2\n")
    assert cp.segment_machines(run_dir) == [None, "AMD_EPYC/avx2"]


def test_a_run_trained_on_several_machines_says_so() -> None:
    epyc = {"cpu": {"model": "AMD EPYC", "flags": ["avx2"]}}
    spr = {"cpu": {"model": "Intel(R) Xeon(R) Platinum", "flags": ["avx512f", "amx_bf16"]}, "gpu": "NVIDIA H100 80GB HBM3"}
    assert ledger.machine_token(epyc) == "AMD_EPYC/avx2"
    assert ledger.machine_token(spr) == "Intel(R)_Xeon(R)_Platinum/amx_bf16,avx512f/NVIDIA_H100_80GB_HBM3"
    assert ledger.machine_token({"cpu": {"model": "X", "flags": []}}) == "X/-"
    assert ledger.other_machines({"machine": epyc}) == 0  # recorded before segments named machines
    assert ledger.other_machines({"machine": epyc, "machines_per_segment": [None, "AMD_EPYC/avx2"]}) == 0
    meta = {"machine": epyc, "machines_per_segment": [ledger.machine_token(spr), "AMD_EPYC/avx2", ledger.machine_token(spr)]}
    assert ledger.other_machines(meta) == 1
    from s2r_lightning.report import RunRecord, runs_lines

    row = runs_lines([RunRecord(path=Path("x"), task="cartpole_swingup", agent="rad", setting="default", seed=1, action_repeat=8,
                                precision="32-true", source="run", date="2026-12-25", meta=meta)])[-1]
    assert "| AMD EPYC (+1 other) |" in row


def test_a_job_s_pace_comes_from_its_segments_run_as_the_campaign_now_runs(tmp_path: Path) -> None:
    cp = load_benchmark("campaign")
    run_dir = tmp_path / "seed_1"
    run_dir.mkdir()
    rows = [(8800, 100, 20.0), (9600, 200, 19.0), (10400, 300, 21.0),  # alone, from env step 0
            (11200, 400, 10.0), (12000, 500, 9.0), (12800, 600, 11.0),  # beside a second job, from 10400
            (13600, 700, 18.0), (14400, 800, 20.0)]  # alone again, from 12800
    (run_dir / "metrics.csv").write_text("env_step,updates,perf/env_steps_per_s\n"
                                         + "".join(f"{s},{u},{r}\n" for s, u, r in rows))
    commits = tmp_path / "seed_1.commits"
    commits.write_text("aaa\nbbb\n")  # older lines: nothing known, every row counts
    assert cp.spans_with(run_dir, 1) is None
    commits.write_text("aaa 1 0 M1\nbbb 2 10400 M1\nbbb 1 12800 M2\n")  # resumed on another machine
    assert cp.spans_with(run_dir, 1, "M1") == [(0.0, 10400.0)] and cp.spans_with(run_dir, 1, "M2") == [(12800.0, float("inf"))]
    commits.write_text("aaa 1 0\nbbb 2 10400\nbbb 1 12800\n")
    assert cp.spans_with(run_dir, 1, "M1") == cp.spans_with(run_dir, 1)  # segments with no machine record count
    assert cp.spans_with(run_dir, 1) == [(0.0, 10400.0), (12800.0, float("inf"))]
    assert cp.spans_with(run_dir, 2) == [(10400.0, 12800.0)]
    assert cp.spans_with(run_dir, 3) == []
    assert cp.pace(run_dir, 20000, 2)["env_steps_per_s"] == pytest.approx(10.5)  # upper quartile of 9, 10, 11
    assert cp.pace(run_dir, 20000, 1)["env_steps_per_s"] > 19.5
    assert "env_steps_per_s" not in cp.pace(run_dir, 20000, 3)  # never ran so: the ledger's rate decides
    assert cp.pace(run_dir, 20000)["env_steps_per_s"] > 10.5  # every row


def finished_run(run_dir: Path) -> None:
    """A run directory whose training reached its budget (240 env steps, action repeat 8)."""
    run_dir.mkdir(parents=True)
    (run_dir / "config.yaml").write_text("steps: 240\ntask:\n  action_repeat: 8\n")
    (run_dir / "eval.csv").write_text("env_step,updates,episodes,return_mean\n240,20,1,12.5\n")
    (run_dir / "metrics.csv").write_text("env_step,perf/elapsed_s,train/episode_return\n240,300.0,3.0\n")
    (run_dir.parent / f"{run_dir.name}.commits").write_text("abc\n")
    (run_dir / "checkpoints").mkdir()
    (run_dir / "checkpoints" / "step_000000240.ckpt").write_bytes(b"x")  # the final checkpoint (a name here)


def test_a_failed_generalisation_leaves_the_job_unrecorded(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cp = load_benchmark("campaign")
    root, results = tmp_path / "runs", tmp_path / "results"
    job = cp.Job(ledger.Key("cartpole_swingup", "rad", 1, "default", ""), 240, "32-true", [], 80, 1, 80, ["image"])
    job.run_dir = root / "cartpole_swingup" / "rad" / "default" / "32-true" / "seed_1"
    finished_run(job.run_dir)
    job.info = {"command": ["python", "train"], "precision": "32-true"}
    job.proc = subprocess.Popen(["true"])
    job.proc.wait()
    c = cp.Campaign([job], root, results, 1, False)
    monkeypatch.setattr(c, "_generalise", lambda j: ({}, ["image"]))
    c._finish(job)
    assert job.state == "failed" and ledger.entries(results) == []


def test_the_stop_after_deadline_ends_a_generalisation_in_progress(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cp = load_benchmark("campaign")
    root = tmp_path / "runs"
    job = cp.Job(ledger.Key("cartpole_swingup", "rad", 1, "default", ""), 240, "32-true", [], 80, 1, 80, ["image"])
    job.run_dir = root / "cartpole_swingup" / "rad" / "default" / "32-true" / "seed_1"
    finished_run(job.run_dir)
    real = subprocess.Popen
    started: list[subprocess.Popen] = []

    def slow_evaluation(cmd: list[str], **kw: object) -> subprocess.Popen:
        assert "s2r_lightning.evaluate" in cmd
        started.append(real([sys.executable, "-c", "import time; time.sleep(60)"], **kw))  # type: ignore[call-overload]
        return started[-1]

    monkeypatch.setattr(cp.subprocess, "Popen", slow_evaluation)
    c = cp.Campaign([job], root, tmp_path / "results", 1, False, stop_after_s=0.5)
    assert c._generalise(job) is None  # stopped: the job is finished again on resume
    # the evaluation was ended by a signal, not waited for (it would have slept 60 s, then exited 0)
    assert c.stopping and started[0].poll() is not None and started[0].returncode < 0
    state = json.loads((root / cp.STATE).read_text())
    assert state["evaluating"] == {} and state["run_dirs"] == {}  # not training, not evaluating


def test_with_a_deadline_the_first_job_expected_to_finish_goes_first(tmp_path: Path) -> None:
    cp = load_benchmark("campaign")
    root, results = tmp_path / "runs", tmp_path / "results"
    here = {"model": "Some CPU", "flags": ["avx2"]}

    def job(agent: str, seed: int) -> object:
        return cp.Job(ledger.Key("cartpole_swingup", agent, seed, "default", ""), 100_000, "32-true", [], 10_000, 1, 10_000)

    def entry(seed: int, rate: float, cpu: dict, agent: str = "rad", precision: str = "32-true") -> None:  # a finished run
        d = ledger.Key("cartpole_swingup", agent, seed).folder(results, precision)
        d.mkdir(parents=True)
        (d / "run.json").write_text(json.dumps({"source": "run", "task": "cartpole_swingup", "agent": agent, "seed": seed,
                                                "setting": "default", "precision": precision, "env_steps_per_s": rate,
                                                "action_repeat": 8, "machine": {"cpu": cpu}}))

    entry(1, 10.0, here)                                       # 100k env steps here: ~2.8 h
    entry(2, 100.0, {"model": "Some CPU", "flags": ["avx2", "avx512f"]})  # another CPU class: not counted
    entry(7, 1000.0, here)  # recorded here, trained mostly on a faster machine: its rate is not this CPU's
    mixed = ledger.Key("cartpole_swingup", "rad", 7).folder(results, "32-true") / "run.json"
    meta = json.loads(mixed.read_text())
    meta["machines_per_segment"] = ["Fast_CPU/avx512_bf16", None, ledger.machine_token({"cpu": here})]
    mixed.write_text(json.dumps(meta))
    rad5, s2r2 = job("rad", 5), job("s2r", 2)
    assert cp.expected_seconds(rad5, root, results, here) == pytest.approx(100_000 / 10.0 * cp.FIT_MARGIN)
    assert cp.expected_seconds(s2r2, root, results, here) is None  # no rate known: counts as fitting
    order, later = cp.fitting_first([rad5, s2r2], root, results, 3600.0, here)
    assert order == [s2r2, rad5] and [j for j, _ in later] == [rad5]
    assert cp.fitting_first([rad5, s2r2], root, results, 20_000.0, here)[0] == [rad5, s2r2]
    assert cp.fitting_first([rad5, s2r2], root, results, None, here)[0] == [rad5, s2r2]  # no deadline: plan order

    # a started job: what is left after its checkpoint, at its own recent rate
    run = rad5.key.folder(root, "32-true")
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "step_90000.ckpt").write_bytes(b"")
    (run / "metrics.csv").write_text("env_step,updates,perf/env_steps_per_s\n" +
                                     "".join(f"{s},{s // 8},20.0\n" for s in range(80_000, 90_001, 1000)))
    assert cp.expected_seconds(rad5, root, results, here) == pytest.approx(10_000 / 20.0 * cp.FIT_MARGIN)
    assert cp.fitting_first([s2r2, rad5], root, results, 3600.0, here)[0] == [s2r2, rad5]

    # S2R never ran here, but ran beside RAD on another CPU class: RAD's rate here times that ratio
    other = {"model": "Other CPU", "flags": ["avx2"]}
    entry(3, 40.0, other)
    entry(4, 16.0, other, agent="s2r")
    assert cp.expected_seconds(s2r2, root, results, here) == pytest.approx(100_000 / (10.0 * 16.0 / 40.0) * cp.FIT_MARGIN)
    entry(5, 5.0, other, agent="s2r", precision="bf16-mixed")  # bf16's ratio there, 0.5: 32-true's comes first
    entry(6, 10.0, other, precision="bf16-mixed")
    assert cp.expected_seconds(s2r2, root, results, here) == pytest.approx(100_000 / 4.0 * cp.FIT_MARGIN)
    assert cp.expected_seconds(job("curl", 1), root, results, here) is None  # CURL never ran anywhere

    # a task that never ran: another task's rate scaled by the action repeats (cup_catch 4, cartpole 8)
    cup = cp.Job(ledger.Key("cup_catch", "rad", 1, "default", ""), 100_000, "32-true", [], 10_000, 1, 10_000)
    assert cp.expected_seconds(cup, root, results, here) == pytest.approx(100_000 / (10.0 * 4 / 8) * cp.FIT_MARGIN)
    cup.overrides = ["task.action_repeat=8"]
    assert cp.expected_seconds(cup, root, results, here) == pytest.approx(100_000 / 10.0 * cp.FIT_MARGIN)
    # a setting that never ran: the default background's runs
    image = cp.Job(ledger.Key("cartpole_swingup", "rad", 1, "image", ""), 100_000, "32-true", [], 10_000, 1, 10_000)
    assert cp.expected_seconds(image, root, results, here) == pytest.approx(100_000 / 10.0 * cp.FIT_MARGIN)


def test_the_learning_rate_leaves_out_the_warm_up_and_disturbed_rows(tmp_path: Path) -> None:
    metrics = tmp_path / "metrics.csv"
    rows = [(1000, 0, 100.0), (2000, 0, 100.0),                   # random-action warm-up: no updates
            (3000, 125, 10.0), (4000, 250, 10.0), (5000, 375, 2.0),  # 2.0: a row spanning a pause
            (6000, 500, 10.0), (7000, 625, 20.0), (8000, 750, 20.0)]
    metrics.write_text("env_step,updates,perf/env_steps_per_s\n" + "".join(f"{s},{u},{r}\n" for s, u, r in rows))
    assert ledger.learning_rate(metrics) == pytest.approx(17.5)      # upper quartile of 10, 10, 2, 10, 20, 20
    assert ledger.learning_rate(metrics, window=1000) == pytest.approx(20.0)  # the last 1000 env steps: 20, 20
    metrics.write_text("env_step,updates,perf/env_steps_per_s\n1000,0,100.0\n")
    assert ledger.learning_rate(metrics) is None and ledger.learning_rate(tmp_path / "none.csv") is None


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, check=True).stdout


def _fake_entry(folder: Path, seed: int, final: float, source: str = "run") -> Path:
    folder.mkdir(parents=True)
    meta = {"source": source, "task": "cartpole_swingup", "agent": "s2r", "variant": "shared_crop", "seed": seed,
            "precision": "32-true", "final_return": final, "env_steps": 100000}
    (folder / ledger.RUN_JSON).write_text(json.dumps(meta))
    (folder / "eval.csv").write_text(f"env_step,updates,episodes,return_mean\n100000,12000,100,{final}\n")
    return folder


def test_a_recorded_run_left_uncommitted_is_committed_by_the_next_start(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    camp = load_benchmark("campaign")
    repo = (tmp_path / "repo").resolve()
    repo.mkdir()
    _git(repo, "init", "-q")
    _git(repo, "config", "user.email", "t@example.invalid")
    _git(repo, "config", "user.name", "t")
    (repo / "README").write_text("x\n")
    _git(repo, "add", "README")
    _git(repo, "commit", "-q", "-m", "init")
    monkeypatch.setattr(camp, "REPO", repo)
    results = repo / "benchmarks" / "results"
    group = results / "cartpole_swingup" / "s2r+shared_crop" / "default" / "32-true"
    # a commit refused by a hook: the folder must not stay staged for the user's next commit
    hook = repo / ".git" / "hooks" / "pre-commit"
    hook.write_text("#!/bin/sh\nexit 1\n")
    hook.chmod(0o755)
    refused = _fake_entry(group / "seed_1", 1, 612.4)
    assert not camp.commit_folder(refused, "results: s2r+shared_crop seed 1")
    assert _git(repo, "diff", "--cached", "--name-only") == ""
    hook.unlink()
    killed = _fake_entry(group / "seed_2", 2, 701.0)  # recorded, then the campaign died
    _fake_entry(group / "seed_3.tmp", 3, 1.0)  # a write a kill interrupted: not an entry
    typed = _fake_entry(group / "seed_4", 4, 500.0, source="transcribed")  # its author's to commit
    (repo / "notes.txt").write_text("the user's own file\n")
    assert camp.uncommitted_entries(results) == [refused, killed, typed]
    assert camp.uncommitted_entries(tmp_path / "elsewhere") == []  # outside the repository

    monkeypatch.chdir(repo)  # a relative --results is the same ledger
    camp.Campaign([], tmp_path / "root", Path("benchmarks/results"), 1, True)._commit_leftovers()
    subjects = _git(repo, "log", "--format=%s").splitlines()
    assert subjects[:2] == [
        "results: s2r+shared_crop cartpole_swingup seed 2 (32-true): 701 at 100000 env steps (recorded earlier, committed by a later start)",
        "results: s2r+shared_crop cartpole_swingup seed 1 (32-true): 612 at 100000 env steps (recorded earlier, committed by a later start)",
    ]
    for rev, seed in (("HEAD", 2), ("HEAD~1", 1)):  # one commit per entry, holding only its folder
        files = _git(repo, "show", "--name-only", "--format=", rev).split()
        assert files and all(f.startswith(f"benchmarks/results/cartpole_swingup/s2r+shared_crop/default/32-true/seed_{seed}/") for f in files)
    left = sorted(line[3:] for line in _git(repo, "status", "--porcelain", "--untracked-files=all").splitlines())
    assert left == ["benchmarks/results/cartpole_swingup/s2r+shared_crop/default/32-true/seed_3.tmp/eval.csv",
                    "benchmarks/results/cartpole_swingup/s2r+shared_crop/default/32-true/seed_3.tmp/run.json",
                    "benchmarks/results/cartpole_swingup/s2r+shared_crop/default/32-true/seed_4/eval.csv",
                    "benchmarks/results/cartpole_swingup/s2r+shared_crop/default/32-true/seed_4/run.json",
                    "notes.txt"]
    assert camp.uncommitted_entries(results) == [typed]


@pytest.mark.parametrize("final_checkpoint", [True, False], ids=["after_final_checkpoint", "before_it"])
def test_a_stop_signal_in_a_finished_job_s_exit_still_records_it(tmp_path: Path, final_checkpoint: bool) -> None:
    """The --stop-after SIGTERM reaching a job after its final checkpoint (exit -15): recorded, not
    resumed once more; before that checkpoint the job is stopped and resumes."""
    cp = load_benchmark("campaign")
    root, results = tmp_path / "runs", tmp_path / "results"
    job = cp.Job(ledger.Key("cartpole_swingup", "rad", 1, "default", ""), 240, "32-true", [], 80, 1, 80, [])
    job.run_dir = root / "cartpole_swingup" / "rad" / "default" / "32-true" / "seed_1"
    finished_run(job.run_dir)
    if not final_checkpoint:  # killed inside the final checkpoint's write: the previous one is the newest
        (job.run_dir / "checkpoints" / "step_000000240.ckpt").rename(job.run_dir / "checkpoints" / "step_000000160.ckpt")
    job.info = {"command": ["python", "train"], "precision": "32-true"}
    job.proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    c = cp.Campaign([job], root, results, 1, False)
    c.stopping = True  # the deadline passed: the campaign sent the stop
    job.proc.send_signal(signal.SIGTERM)
    job.proc.wait()
    assert job.proc.returncode == -signal.SIGTERM
    c._finish(job)
    assert job.state == ("finished" if final_checkpoint else "stopped")
    assert len(ledger.entries(results)) == (1 if final_checkpoint else 0)
