"""State SAC learning benchmark: cartpole_swingup and cup_catch, 100k env steps, 3 seeds.

Goal: at 100k env steps, a mean over seeds of at least the published State SAC score (S2R
paper Table 1, as reported by RAD / CURL: cartpole_swingup 835, cup_catch 746), with all six runs
done in under 60 minutes on the 2-core development machine.

Each (task, seed) is one subprocess of the training CLI (`python -m s2r_lightning.train
agent=state_sac ...`), `--jobs` of them at a time, each single-threaded (OMP_NUM_THREADS=1, so
torch uses one intra-op thread). The curves and final scores are read back from each run's
`metrics.csv` (the rows with `eval/episode_return`, x = `env_step`).

Settings, and why:
  - agent=state_sac, everything else RAD's / the paper's (batch 128, lr 1e-3, init 1000 policy
    steps, 1 update per policy step, replay 100k), except the MLP width: `--hidden-dim 256` by
    default, a stated benchmark choice. The published State SAC used 1024-unit MLPs (the default
    `state_sac` config keeps 1024): about 80 ms per update on 2 CPU cores, 17 minutes for one
    cartpole run and twice that for cup_catch, so six runs would not fit in 60 minutes.
  - action repeat: the task configs' PlaNet values, cartpole_swingup 8, cup_catch 4 (so 100k env
    steps are 12.5k / 25k policy steps and about 11.5k / 24k updates).
  - evaluation every 10k env steps (and at the end), 10 deterministic episodes; no videos;
    one checkpoint at the end (checkpoint.every=steps).
  - `--quick`: the pipeline check (under a minute): 4k env steps, 1 seed, init 100 policy steps,
    evaluations at 2k and 4k. Same network and batch sizes per update; scores mean nothing.
    It writes to runs/bench_state_quick (and its curves.png there, not to docs/), always rerunning,
    and projects the full benchmark's wall time from its measured speed.

Figures: the final score of a seed is its evaluation at the budget (100k env steps); a task's
final is the mean and sample std (ddof 1) over seeds; it passes when the mean is at least the
published score. The PNG shows the mean and standard error over seeds (seeds faint), x = env
steps, one panel per task, the published 100k score dashed.

Run directories are `<out>/<task>/seed_<seed>`, each with a sidecar `seed_<seed>.bench.json`
(its CLI arguments, exit status, wall and CPU time) and log `seed_<seed>.log`. A finished run whose
arguments match is reused (not rerun); an unfinished one is deleted and rerun; a finished one
with other arguments stops the benchmark unless `--overwrite` is given.

    python benchmarks/state_sac.py [--quick] [--seeds 1 2 3] [--tasks cartpole_swingup cup_catch]
        [--steps 100000] [--hidden-dim 256] [--jobs 2] [--out runs/bench_state]
        [--png docs/bench_state_curves.png] [--overwrite] [--set KEY=VALUE ...]

The last line printed is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import statistics
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from s2r_lightning.budget import final_step, run_action_repeat, task_action_repeat
from s2r_lightning.cli_runs import log_path, log_tail, start, train_command
from s2r_lightning.report import RunRecord, plot_curves, published_score, read_curve

REPO = Path(__file__).resolve().parents[1]

DEFAULT_TASKS = ("cartpole_swingup", "cup_catch")
TIME_GOAL_MIN = 60.0
QUICK = {"steps": 4000, "eval_every": 2000, "init_steps": 100, "seeds": [1]}


@dataclass
class Run(RunRecord):
    """One (task, seed) training run: its record as the report reads it (the action repeat is the
    task's until the run's config.yaml says otherwise) and what its subprocess did."""

    args: list[str] = field(default_factory=list)  # the training CLI's overrides
    steps: int = 0  # env-step budget
    wall_s: float = 0.0
    cpu_s: float = 0.0  # user + system CPU seconds of the subprocess (robust to a busy machine)
    returncode: int | None = None
    reused: bool = False
    ms_per_env_step: float | None = None  # training phase (update + env step), median

    @property
    def sidecar(self) -> Path:
        return self.path.with_name(self.path.name + ".bench.json")


def cli_args(task: str, seed: int, run_dir: Path, a: argparse.Namespace) -> list[str]:
    """The training CLI's overrides for one run."""
    every, init = (QUICK["eval_every"], QUICK["init_steps"]) if a.quick else (10000, None)
    args = [
        "agent=state_sac", f"task={task}", f"seed={seed}", f"steps={a.steps}",
        f"run_dir={run_dir}", "logger=quiet", f"agent.hidden_dim={a.hidden_dim}",
        f"eval.every={every}", "eval.episodes=10", "eval.video=false",
        f"checkpoint.every={a.steps}",
    ]  # fmt: skip
    if init is not None:
        args.append(f"agent.init_steps={init}")
    return args + list(a.set)


def training_ms_per_env_step(metrics: Path) -> float | None:
    """The median training-phase ms per env step (update + env step) of a metrics.csv."""
    with metrics.open(newline="") as f:
        rates = [float(row["perf/env_steps_per_s"]) for row in csv.DictReader(f) if row.get("perf/env_steps_per_s")]
    return 1e3 / statistics.median(rates) if rates else None


def finished(run: Run) -> bool:
    """True when the run directory holds an evaluation at the full budget."""
    metrics = run.path / "metrics.csv"
    if not metrics.is_file():
        return False
    evals = read_curve(metrics)
    return bool(evals) and max(evals) >= final_step(run.steps, run.action_repeat)


def prepare(runs: list[Run], overwrite: bool) -> list[Run]:
    """Mark reusable runs, clear stale ones; return the runs still to do."""
    todo = []
    for run in runs:
        side = json.loads(run.sidecar.read_text()) if run.sidecar.is_file() else None
        done = finished(run)
        if done and not overwrite and side is not None and side.get("returncode") == 0:
            if side.get("args") != run.args:
                raise SystemExit(
                    f"error: {run.path} holds a finished run with other settings "
                    f"({side.get('args')}); pass --overwrite or another --out"
                )
            run.reused, run.returncode, run.wall_s = True, 0, float(side["wall_s"])
            run.cpu_s = float(side.get("cpu_s", 0.0))
            continue
        if done and not overwrite and side is None:
            raise SystemExit(f"error: {run.path} holds a finished run not made by this "
                             "benchmark; pass --overwrite or another --out")  # fmt: skip
        for p in (run.path, run.sidecar, log_path(run.path)):
            if p.is_dir():
                shutil.rmtree(p)
            elif p.exists():
                p.unlink()
        todo.append(run)
    return todo


def execute(todo: list[Run], jobs: int, env: dict[str, str]) -> None:
    """Run the CLI subprocesses, `jobs` at a time, longest (most policy steps) first."""
    queue = sorted(todo, key=lambda r: -r.steps / r.action_repeat)
    active: list[tuple[Run, subprocess.Popen[bytes], float]] = []
    try:
        while queue or active:
            while queue and len(active) < jobs:
                run = queue.pop(0)
                proc = start(train_command(run.args), run.path, cwd=REPO, env=env)
                print(f"[start] {run.task} seed {run.seed}", flush=True)
                active.append((run, proc, time.perf_counter()))
            time.sleep(0.2)
            for item in list(active):
                run, proc, started = item
                pid, status, usage = os.wait4(proc.pid, os.WNOHANG)  # reaps it: CPU time too
                if pid == 0:
                    continue
                proc.returncode = os.waitstatus_to_exitcode(status)
                active.remove(item)
                run.returncode, run.wall_s = proc.returncode, time.perf_counter() - started
                run.cpu_s = usage.ru_utime + usage.ru_stime
                finish(run)
    finally:  # interrupted: stop the runs this benchmark started (they would be rerun anyway)
        for _, proc, _ in active:
            if proc.returncode is None:
                proc.terminate()
                proc.wait()


def finish(run: Run) -> None:
    """Record a finished subprocess: its sidecar file and one status line (with the log tail)."""
    run.sidecar.write_text(json.dumps({
        "args": run.args, "returncode": run.returncode, "wall_s": run.wall_s, "cpu_s": run.cpu_s,
    }))  # fmt: skip
    state = "done" if run.returncode == 0 else f"FAILED (exit {run.returncode})"
    print(f"[{state}] {run.task} seed {run.seed}: {run.wall_s / 60:.2f} min "
          f"(CPU {run.cpu_s / 60:.2f} min)", flush=True)  # fmt: skip
    if run.returncode != 0:
        print(log_tail(run.path, 15), flush=True)


def collect(run: Run) -> None:
    """Read a finished run's evaluation curve, speed and action repeat."""
    metrics = run.path / "metrics.csv"
    if metrics.is_file():
        run.evals, run.ms_per_env_step = read_curve(metrics), training_ms_per_env_step(metrics)
    if (run.path / "config.yaml").is_file():
        run.action_repeat = run_action_repeat(run.path)


def mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and sample std (ddof 1; 0 for a single value)."""
    mean = statistics.fmean(values)
    return mean, statistics.stdev(values) if len(values) > 1 else 0.0


def summarise(task: str, runs: list[Run], steps: int) -> dict[str, Any]:
    """Per-task figures: final score per seed (its evaluation at `steps`, or within one policy
    step below it, as the report reads a column), mean, std, pass."""
    finals = {r.seed: v for r in runs if (v := r.at(steps)) is not None}
    published = published_score(task, "state_sac")
    complete = len(finals) == len(runs)
    out: dict[str, Any] = {
        "final_mean": None, "final_std": None, "finals": finals,
        "published": published[0] if published else None,
        "passed": None, "complete": complete,
        "action_repeat": runs[0].action_repeat if runs else None,
        "ms_per_env_step": None,
        "run_minutes": {r.seed: round(r.wall_s / 60, 3) for r in runs},
        "cpu_minutes": {r.seed: round(r.cpu_s / 60, 3) for r in runs},
    }  # fmt: skip
    speeds = [r.ms_per_env_step for r in runs if r.ms_per_env_step is not None]
    if speeds:
        out["ms_per_env_step"] = statistics.fmean(speeds)
    if finals:
        out["final_mean"], out["final_std"] = mean_std(list(finals.values()))
    if published:  # a missing or failed seed fails the task
        out["passed"] = bool(finals) and complete and out["final_mean"] >= published[0]
    return out


def plot(tasks: list[str], runs: list[Run], png: Path, title: str) -> None:
    """One panel per task through `make report`'s code: mean +- s.e. over seeds, published marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(tasks), figsize=(5.2 * len(tasks), 4.0), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        plot_curves(ax, runs, task, [100000])
    fig.suptitle(title)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)
    plt.close(fig)


def makespan(durations: list[float], jobs: int) -> float:
    """Wall time of running `durations` `jobs` at a time, longest first (as execute() does)."""
    lanes = [0.0] * jobs
    for d in sorted(durations, reverse=True):
        lanes[lanes.index(min(lanes))] += d
    return max(lanes)


def projection(runs: list[Run], a: argparse.Namespace) -> dict[str, Any] | None:
    """From a quick run: projected minutes of the full benchmark (100k steps, 3 seeds, 2 jobs).

    Per run: quick wall time + (extra training env steps) x the measured training-phase ms per
    env step + (extra evaluations) x an upper bound on one evaluation's cost (all of the quick
    run's non-training time: start-up, init phase and its evaluations). Conservative. The
    `uncontended` figure scales each run by its CPU / wall ratio: what an otherwise idle machine
    would take when other processes slowed the quick run down.
    """
    full_steps, full_evals, seeds, jobs = 100000, 10, 3, 2
    per_task: dict[str, float] = {}
    ratio: dict[str, float] = {}
    for task in {r.task for r in runs}:
        rs = [r for r in runs if r.task == task and r.ms_per_env_step and r.returncode == 0]
        if not rs:
            return None
        repeat = rs[0].action_repeat
        ms = statistics.fmean(x.ms_per_env_step or 0.0 for x in rs)
        wall = statistics.fmean(x.wall_s for x in rs)
        train_quick = (a.steps - QUICK["init_steps"] * repeat) * ms / 1e3
        n_evals = max(1, a.steps // QUICK["eval_every"])
        eval_bound = max(0.0, wall - train_quick) / n_evals
        train_full = (full_steps - 1000 * repeat) * ms / 1e3
        per_task[task] = wall + train_full - train_quick + (full_evals - n_evals) * eval_bound
        ratio[task] = min(1.0, statistics.fmean(x.cpu_s for x in rs) / wall) if wall else 1.0
    walls = [per_task[t] for t in per_task for _ in range(seeds)]
    idle = [per_task[t] * ratio[t] for t in per_task for _ in range(seeds)]
    return {
        "run_minutes": {t: round(v / 60, 2) for t, v in per_task.items()},
        "cpu_per_wall": {t: round(v, 3) for t, v in ratio.items()},
        "total_minutes": round(makespan(walls, jobs) / 60, 2),
        "uncontended_total_minutes": round(makespan(idle, jobs) / 60, 2),
        "seeds": seeds, "jobs": jobs,
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true",
                        help="pipeline check: 4k env steps, 1 seed, 2 evaluations (< 1 minute)")
    parser.add_argument("--tasks", nargs="+", default=list(DEFAULT_TASKS))
    parser.add_argument("--seeds", nargs="+", type=int, default=None,
                        help="default 1 2 3 (quick: 1)")
    parser.add_argument("--steps", type=int, default=None,
                        help="env steps (default 100000; quick 4000)")
    parser.add_argument("--hidden-dim", type=int, default=256,
                        help="actor / critic MLP width (published State SAC: 1024)")
    parser.add_argument("--jobs", type=int, default=2, help="runs at a time (one core each)")
    parser.add_argument("--out", type=Path, default=None,
                        help="run directories (default runs/bench_state; "
                             "quick: runs/bench_state_quick)")
    parser.add_argument("--png", type=Path, default=None,
                        help="curves (default docs/bench_state_curves.png; quick <out>/curves.png)")
    parser.add_argument("--overwrite", action="store_true", help="rerun runs that already finished")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="extra training-CLI override for every run (repeatable)")
    a = parser.parse_args()
    a.seeds = a.seeds or (QUICK["seeds"] if a.quick else [1, 2, 3])
    a.steps = a.steps or (QUICK["steps"] if a.quick else 100000)
    a.out = (a.out or Path("runs/bench_state_quick" if a.quick else "runs/bench_state")).resolve()
    a.png = a.png or (a.out / "curves.png" if a.quick else REPO / "docs/bench_state_curves.png")
    overwrite = a.overwrite or a.quick  # a pipeline check always runs

    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    from s2r_lightning.envs.rendering import ensure_gl_backend

    ensure_gl_backend()  # probed once here: the children inherit MUJOCO_GL
    env.update({k: os.environ[k] for k in ("MUJOCO_GL", "PYOPENGL_PLATFORM") if k in os.environ})

    runs = []
    for task in a.tasks:
        for seed in a.seeds:
            run_dir = a.out / task / f"seed_{seed}"
            runs.append(Run(run_dir, task, "state_sac", "default", seed, task_action_repeat(task, a.set),
                            args=cli_args(task, seed, run_dir, a), steps=a.steps))
    t0 = time.perf_counter()
    todo = prepare(runs, overwrite)
    print(f"State SAC benchmark: {len(runs)} runs ({len(runs) - len(todo)} reused), "
          f"{a.steps} env steps, hidden {a.hidden_dim}, {a.jobs} at a time -> {a.out}", flush=True)
    execute(todo, a.jobs, env)
    total_min = (time.perf_counter() - t0) / 60
    for run in runs:
        collect(run)

    per_task = {t: summarise(t, [r for r in runs if r.task == t], a.steps) for t in a.tasks}
    title = (f"State SAC, hidden {a.hidden_dim}, {a.steps} env steps, {len(a.seeds)} seed(s)"
             + (" [quick: pipeline check]" if a.quick else ""))  # fmt: skip
    plot(a.tasks, runs, a.png, title)

    print()
    print(f"{'task':18s} {'AR':>3s} {'final (mean ± std)':>20s} {'per seed':>24s} "
          f"{'published':>9s} {'result':>7s} {'ms/env step':>11s}")  # fmt: skip
    for task, s in per_task.items():
        final = "-"
        if s["final_mean"] is not None:
            final = f"{s['final_mean']:.1f} ± {s['final_std']:.1f}"
        seeds = " ".join(f"{v:.0f}" for v in s["finals"].values()) or "-"
        pub = f"{s['published']:.0f}" if s["published"] is not None else "-"
        res = {True: "pass", False: "FAIL", None: "-"}[s["passed"]]
        ms = f"{s['ms_per_env_step']:.2f}" if s["ms_per_env_step"] is not None else "-"
        print(f"{task:18s} {s['action_repeat'] or '-':>3} {final:>20s} {seeds:>24s} "
              f"{pub:>9s} {res:>7s} {ms:>11s}")  # fmt: skip
    reused = sum(r.reused for r in runs)
    print(f"total wall time: {total_min:.2f} min for {len(todo)} runs "
          f"({reused} reused; goal < {TIME_GOAL_MIN:.0f} min for the six full runs)")
    proj = projection(runs, a) if a.quick else None
    if a.quick:
        print("quick mode: a pipeline check; the scores mean nothing.")
        if proj:
            print(f"projected full benchmark (100k, 3 seeds, 2 jobs): {proj['total_minutes']:.1f} "
                  f"min as measured, {proj['uncontended_total_minutes']:.1f} min on an idle "
                  f"machine (per run: {proj['run_minutes']} min)")  # fmt: skip
    print(f"curves: {a.png}")
    failed = [f"{r.task}/seed_{r.seed}" for r in runs if r.returncode != 0]
    summary = {
        "per_task": per_task,
        "total_minutes": round(total_min, 3),
        "time_goal_minutes": TIME_GOAL_MIN,
        # the time goal is for the full benchmark, all of it run by this invocation
        "time_passed": (total_min < TIME_GOAL_MIN
                        if not a.quick and not reused and a.steps == 100000 else None),
        "hidden_dim": a.hidden_dim,
        "quick": a.quick,
        "steps": a.steps,
        "seeds": a.seeds,
        "jobs": a.jobs,
        "reused_runs": reused,
        "failed_runs": failed,
        "overrides": a.set,
        "projected_full": proj,
        "out": str(a.out),
        "png": str(a.png),
    }
    print(json.dumps(summary))
    if failed:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
