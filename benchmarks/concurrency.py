"""Concurrency: how many training jobs at a time give the most env steps per second on this machine.

    python benchmarks/concurrency.py [--quick] [--agent rad] [--steps 4000] [--precision auto]
                                     [--configs 1x2 2x1 2xdefault]

Each configuration `JxT` starts J identical training runs at once (the training CLI, RAD's
cartpole_swingup settings at full network and batch size, seeds 1..J, in `--precision`: `auto`,
the campaign's, resolves to this machine's bf16-mixed or 32-true), each with T torch threads
(`trainer.threads=T`; `default` = torch's own default, one per core, which is what a run without
the setting gets), and measures every run's training wall time (`perf/elapsed_s`, from the
first update to the end: no start-up, no imports). Figures per configuration:

- per_job_s: each run's training wall time; slowdown = mean per-job time / the time of the run
  alone (configuration 1x<cores>);
- throughput: env steps of all runs / the longest run's wall time, and its ratio to the run alone;
- steady_throughput: the sum over the runs of each one's median logged rate
  (`perf/env_steps_per_s`) over the second half of its learning, and its ratio to the run alone.
  The first updates of a run do not run at a long run's pace (in bf16 on a 2-core EPYC the
  whole-run ratio of two single-threaded jobs to one was 1.58x over 300 updates, while two
  campaign runs beside each other trained about as fast in total as one alone), so this is the
  figure the choice rests on.

`best_jobs_at_a_time` is the J of the highest steady throughput: the value for the campaign plan's
`jobs_at_a_time` on this machine. Nothing else heavy may run beside it (pause a campaign with
`python benchmarks/campaign.py pause`). `--quick`: 800 env steps, 50 random policy steps (the
pipeline check, ~3 minutes on 2 cores). `--record` also writes the JSON into
`benchmarks/concurrency/` (`<date>_<agent>_<precision>_<cpu>_<cores>c.json`), where the
campaign's `jobs_at_a_time: auto` finds the measurements of its machine class (`--quick` runs are
not recorded: their mix of random and learning steps is not a training run's). The last printed
line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

from s2r_lightning.cli_runs import train_command
from s2r_lightning.ledger import csv_rows, training_wall
from s2r_lightning.machine import cpu_info
from s2r_lightning.threads import affinity_cores

REPO = Path(__file__).resolve().parents[1]
RECORDS = REPO / "benchmarks" / "concurrency"


def parse_config(text: str) -> tuple[int, str]:
    jobs, _, threads = text.partition("x")
    if not jobs.isdigit() or int(jobs) < 1 or not (threads == "default" or threads.isdigit() and int(threads) >= 1):
        raise SystemExit(f"error: --configs {text!r} is invalid; allowed: JxT with J >= 1 and T >= 1 or 'default' (e.g. 2x1)")
    return int(jobs), threads


def measure(jobs: int, threads: str, a: argparse.Namespace, work: Path) -> dict[str, Any]:
    procs, dirs = [], []
    env = dict(os.environ)
    env.pop("S2R_JOBS_SHARING_CPUS", None)
    for seed in range(1, jobs + 1):
        run_dir = work / f"{jobs}x{threads}" / f"seed_{seed}"
        dirs.append(run_dir)
        cmd = train_command([f"task={a.task}", f"agent={a.agent}", f"seed={seed}", f"steps={a.steps}",
                             f"agent.init_steps={a.init_steps}", f"eval.every={10 * a.steps}", "eval.episodes=1",
                             "eval.video=false", "logger.progress=false", "logger.tensorboard=false",
                             f"checkpoint.every={10 * a.steps}", f"run_dir={run_dir}", f"trainer.precision={a.precision}"])
        if threads != "default":
            cmd.append(f"trainer.threads={threads}")
        else:  # torch's own default: as many threads as cores, whatever else runs
            cmd.append(f"trainer.threads={affinity_cores()}")
        procs.append(subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE))
    t0 = time.perf_counter()
    for p in procs:
        _, err = p.communicate()
        if p.returncode != 0:
            raise SystemExit(f"error: a {jobs}x{threads} run failed (exit {p.returncode}): {err.decode()[-500:]}")
    wall = time.perf_counter() - t0
    per = [training_wall(d) for d in dirs]
    per = [(wall or 0.0, steps) for wall, steps in per]
    steady = [steady_rate(d / "metrics.csv") for d in dirs]
    return {"jobs": jobs, "threads": threads, "per_job_s": [s for s, _ in per], "env_steps": [n for _, n in per],
            "process_wall_s": wall, "throughput": sum(n for _, n in per) / max(s for s, _ in per),
            "steady_env_steps_per_s": steady,
            "steady_throughput": sum(steady) if all(r is not None for r in steady) else None}


def steady_rate(metrics: Path) -> float | None:
    """The median logged env steps per second over the second half of a run's learning (rows
    with updates); None with fewer than two such rows."""
    import statistics

    rows = [(float(r["env_step"]), float(r["perf/env_steps_per_s"])) for r in csv_rows(metrics)
            if r.get("perf/env_steps_per_s") and r.get("env_step") and float(r.get("updates") or 0) > 0]
    if len(rows) < 2:
        return None
    mid = (rows[0][0] + rows[-1][0]) / 2
    return statistics.median(v for step, v in rows if step >= mid)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--agent", default="rad")
    p.add_argument("--task", default="cartpole_swingup")
    p.add_argument("--steps", type=int, default=4000, help="env steps per run (cartpole: 8 per policy step)")
    p.add_argument("--init-steps", type=int, default=100, help="random policy steps before the first update")
    p.add_argument("--configs", nargs="+", default=None, help="JxT configurations (default: 1x<cores> 2x1 2xdefault)")
    p.add_argument("--record", action="store_true", help="keep the JSON in benchmarks/concurrency/ for the campaign")
    p.add_argument("--precision", default="auto", choices=["auto", "32-true", "bf16-mixed"],
                   help="trainer.precision of every run (auto: the machine's, as the campaign runs)")
    a = p.parse_args(argv)
    if a.precision == "auto":
        import torch

        from s2r_lightning import precision

        a.precision = precision.resolve("auto", torch.device("cpu"))
    cores = affinity_cores()
    if a.quick:
        a.steps, a.init_steps = 800, 50
    configs = [parse_config(c) for c in (a.configs or [f"1x{cores}", "2x1", "2xdefault"])]
    if configs[0][0] != 1:
        raise SystemExit("error: --configs must start with a single job (1xT): the others are measured against it")
    results = []
    with tempfile.TemporaryDirectory(prefix="s2r_concurrency_") as tmp:
        for jobs, threads in configs:
            print(f"[{jobs}x{threads}] ...", flush=True)
            r = measure(jobs, threads, a, Path(tmp))
            results.append(r)
            print(f"[{jobs}x{threads}] per job {', '.join(f'{s:.0f}' for s in r['per_job_s'])} s; "
                  f"{r['throughput']:.1f} env steps/s", flush=True)
    alone = results[0]["per_job_s"][0]
    steady_alone = results[0]["steady_throughput"]
    for r in results:
        r["slowdown"] = sum(r["per_job_s"]) / len(r["per_job_s"]) / alone
        r["throughput_vs_alone"] = r["throughput"] / results[0]["throughput"]
        r["steady_throughput_vs_alone"] = (r["steady_throughput"] / steady_alone
                                           if r["steady_throughput"] and steady_alone else None)
    best = max(results, key=lambda r: r["steady_throughput_vs_alone"] or r["throughput_vs_alone"])
    print("| config | per-job training s | slowdown vs alone | env steps/s (all jobs) | vs alone "
          "| steady env steps/s (all jobs) | vs alone |")
    print("|---|---|---|---|---|---|---|")
    for r in results:
        steady = f"{r['steady_throughput']:.1f}" if r["steady_throughput"] else "-"
        steady_vs = f"{r['steady_throughput_vs_alone']:.2f}x" if r["steady_throughput_vs_alone"] else "-"
        print(f"| {r['jobs']} x {r['threads']} threads | {', '.join(f'{s:.0f}' for s in r['per_job_s'])} | "
              f"{r['slowdown']:.2f}x | {r['throughput']:.1f} | {r['throughput_vs_alone']:.2f}x | {steady} | {steady_vs} |")
    out = {"agent": a.agent, "task": a.task, "steps": a.steps, "init_steps": a.init_steps, "cores": cores,
           "precision": a.precision, "cpu": cpu_info(), "quick": a.quick, "configs": results,
           "best_jobs_at_a_time": best["jobs"], "best_config": f"{best['jobs']}x{best['threads']}",
           "two_jobs_each_within_2.2x": all(r["slowdown"] <= 2.2 for r in results
                                            if r["jobs"] == 2 and r["threads"] != "default"),
           "date": time.strftime("%Y-%m-%d")}
    if a.record and not a.quick:
        out["recorded"] = str(record(out).relative_to(REPO))
    print(json.dumps(out))


def record(out: dict[str, Any], folder: Path = RECORDS) -> Path:
    """Write one measurement where the campaign looks for it; returns its path (a second
    measurement of the same kind on the same day gets a numbered name, nothing is overwritten)."""
    slug = re.sub(r"[^a-z0-9]+", "-", f"{out['cpu']['model']} {' '.join(out['cpu']['flags'])}".lower()).strip("-")
    folder.mkdir(parents=True, exist_ok=True)
    stem = f"{out['date']}_{out['agent']}_{out['precision']}_{slug}_{out['cores']}c"
    path, n = folder / f"{stem}.json", 2
    while path.exists():
        path, n = folder / f"{stem}_{n}.json", n + 1
    path.write_text(json.dumps(out, indent=1) + "\n")
    return path


if __name__ == "__main__":
    main()
