"""The benchmark campaign: train the jobs of a plan file in priority order, into the results ledger.

    python benchmarks/campaign.py [run] [--plan benchmarks/campaign_plan.yaml] [--root DIR]
        [--results benchmarks/results] [--jobs N] [--commit] [--stop-after MINUTES] [--quick]
    python benchmarks/campaign.py status | pause | continue   [--root DIR]
    make campaign [ARGS=...]

`run` goes down the plan: a job already in the ledger is skipped; an unfinished one is resumed
from its run directory (`resume=auto`: the newest loadable checkpoint); otherwise it is started.
A finished run is written into the ledger (s2r_lightning.ledger) and, with `--commit`, committed
on its own (only its ledger folder); a start with `--commit` first commits the campaign entries
an earlier start recorded and did not commit (a failed commit, a kill in between). SIGTERM / Ctrl+C stop cleanly: each running job is sent
SIGTERM, checkpoints and exits, and the campaign exits after them. The jobs also get SIGTERM if
the campaign itself dies (kill -9), so a restart finds their run directories free (a job
that was paused when its campaign died is continued by the restart, so it can checkpoint and
exit). One campaign runs per root: a second start under the same root is refused. Killed any
number of times, a job loses at most the env steps since its last checkpoint. `--stop-after M`
does the same by itself M minutes after the start (for a machine lent for a known time: leave
a few minutes for the checkpoint). With a deadline, the next job started is the first in plan
order expected to finish before it (`expected_seconds`: its own recent rate when it has run here,
else the fastest rate of this CPU's finished runs of its task, agent, setting and precision in
the ledger, else another agent's rate here scaled by the two agents' ratio on another CPU, and for
a task that never ran, another task's rate scaled by the action repeats (for a setting that never
ran, the default setting's runs); a job with none of these counts as fitting); when none is, the
plan's first.

A plan job: `task`, `agent`, `seed` (one or a list), and optionally `setting`, `steps`,
`precision`, `variant` (a named override set of the plan's `variants:`; part of the job's
identity: its own run directories and ledger group `<agent>+<variant>`), `set` (overrides for
this job alone, not part of its identity: a job differing from another only by `set` shares
its run directory and ledger entry, so anything that changes what is learned belongs in a
variant) and `generalise`.

Jobs at a time: `--jobs` (default: the plan's `jobs_at_a_time`). Each job runs with
`trainer.threads=auto` and S2R_JOBS_SHARING_CPUS=<jobs>, i.e. cores // jobs torch threads.
`benchmarks/concurrency.py --record` measures which setting gives the most env steps per second
and keeps the measurement in `benchmarks/concurrency/`; `jobs_at_a_time: auto` takes, from the
measurements of this machine class (CPU model, its bf16 flags, the cores in the affinity, the
precision the plan's `auto` resolves to; per agent the geometric mean of its measurements, then
the lowest over the agents: a second job only where every agent measured gains), the fewest
jobs whose steady throughput is within 10 % of the best (each of J jobs takes about J times as
long), and 1 where there is none (or on a GPU).

Code: the jobs run the committed code of HEAD at the campaign's start, not the working tree: a
snapshot of `src/s2r_lightning`, `callbacks` and `conf` at that commit (under the root, put first
on the jobs' PYTHONPATH), so edits made while it runs never reach a job and every ledger entry
names the commit(s) that produced it (`git_commits`, one per resumed segment). `--working-tree`
runs the installed working tree instead (recorded as `<commit>+dirty` when it differs from HEAD).

A job's `generalise: [image, default]` evaluates its final checkpoint in each of those settings
once training is done (`python -m s2r_lightning.evaluate --setting S`, `eval_episodes` episodes on
the evaluation split of the setting's backgrounds) and keeps the results in its ledger entry
(`generalisation.json`); the report turns them into the generalisation table.

Precision `auto` in the plan means the machine's: bf16-mixed where bf16 is native (AMX /
AVX512-BF16 CPUs, Ampere+ GPUs), else 32-true; a job that was started in one precision is
resumed in it. A ledger entry of any precision satisfies a job (the precision is recorded and
shown by the report), unless the job names one.

`pause` / `continue` send SIGSTOP / SIGCONT to the campaign and its jobs (for timing
measurements and test runs beside it); each pause is appended to `<run_dir>.pauses` beside the
running jobs' run directories and subtracted from their ledger wall time (`wall_s`,
`env_steps_per_s`; the pauses in `paused_s`); a resume after a kill drops the pauses that
fell after its checkpoint, as the run's clock drops that time. `status` lists every job: done, running, partial
(started, not running) or pending; for a started one the env step it reached, its last
evaluation, its undisturbed rate over its last 10k env steps of learning (the upper quartile of
its log rows: rows spanning pauses and evaluations are slower) and the hours of training left.

`--quick`: the pipeline check (about two minutes on 2 cores): the plan's first two jobs with 800
env steps in episodes of 400, 50 random policy steps and one-episode evaluations, into a
throwaway root and ledger under runs/campaign_quick (never the repository's ledger).

The last line printed is one JSON object: every job's state.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from s2r_lightning import ledger
from s2r_lightning.budget import final_step, run_action_repeat
from s2r_lightning.cli_runs import log_path, log_tail, start, train_command
from s2r_lightning.evaluate import SETTINGS  # what --setting takes

REPO = Path(__file__).resolve().parents[1]
DEFAULT_PLAN = REPO / "benchmarks" / "campaign_plan.yaml"
DEFAULT_RESULTS = REPO / "benchmarks" / "results"
CONCURRENCY = REPO / "benchmarks" / "concurrency"  # benchmarks/concurrency.py --record writes here
DEFAULT_ROOT = Path(os.environ.get("S2R_CAMPAIGN_ROOT", "~/s2r-runs/campaign")).expanduser()
STATE = "campaign.json"  # in the root: the campaign's pid and its jobs' pids (pause / continue / status)
PAUSED = "paused.json"  # in the root while paused: when, and the run directories of the jobs stopped
QUICK = ["agent.init_steps=50", "env.episode_length=400"]
QUICK_STEPS = 800


class PlanError(ValueError):
    """The plan file cannot be used (one line: the field and what is allowed)."""


@dataclass
class Job:
    key: ledger.Key
    steps: int
    precision: str  # auto | 32-true | bf16-mixed
    overrides: list[str]
    eval_every: int
    eval_episodes: int
    checkpoint_every: int
    generalise: list[str] = field(default_factory=list)  # settings its final checkpoint is evaluated in
    state: str = "pending"  # pending | done | running | finished | failed | stopped
    reached: int = 0
    run_dir: Path | None = None
    proc: subprocess.Popen[bytes] | None = None
    started: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        k = self.key
        return f"{k.task}/{k.label}/{k.setting}/seed_{k.seed}"


JOB_KEYS = {"task", "agent", "seed", "setting", "variant", "precision", "steps", "set", "generalise"}


def load_plan(path: Path) -> tuple[list[Job], int | str]:
    """The plan's jobs in priority order and its jobs_at_a_time (an integer or `auto`)."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    if not path.is_file():
        raise PlanError(f"--plan={str(path)!r} is not a file; allowed: a campaign plan YAML")
    try:
        plan = OmegaConf.to_container(OmegaConf.load(path), resolve=True)
    except (OmegaConfBaseException, ValueError) as err:  # YAML syntax
        raise PlanError(f"{path}: {str(err).splitlines()[0]}") from None
    if not isinstance(plan, dict) or not isinstance(plan.get("jobs"), list) or not plan["jobs"]:
        raise PlanError(f"{path}: 'jobs' must be a non-empty list of {{task, agent, seed, ...}}")
    d = dict(plan.get("defaults") or {})
    variants = dict(plan.get("variants") or {})
    jobs: list[Job] = []
    for i, spec in enumerate(plan["jobs"]):
        where = f"{path}: jobs[{i}]"
        if not isinstance(spec, dict) or not {"task", "agent", "seed"} <= set(spec):
            raise PlanError(f"{where} needs task, agent and seed")
        unknown = set(spec) - JOB_KEYS
        if unknown:
            raise PlanError(f"{where} has unknown key(s) {sorted(unknown)}; allowed: {sorted(JOB_KEYS)}")
        variant = str(spec.get("variant") or "")
        if variant and variant not in variants:
            raise PlanError(f"{where}: variant={variant!r} is not in 'variants'; allowed: {sorted(variants) or 'none defined'}")
        generalise = spec.get("generalise", [])
        if not isinstance(generalise, list) or any(g not in SETTINGS for g in generalise):
            raise PlanError(f"{where}: generalise={generalise!r} is invalid; allowed: a list of {', '.join(SETTINGS)}")
        seeds = spec["seed"] if isinstance(spec["seed"], list) else [spec["seed"]]
        for seed in seeds:
            if not isinstance(seed, int) or seed < 0:
                raise PlanError(f"{where}: seed={seed!r} is invalid; allowed: an integer >= 0 or a list of them")
            precision = str(spec.get("precision", d.get("precision", "auto")))
            if precision not in ("auto", "32-true", "bf16-mixed"):
                raise PlanError(f"{where}: precision={precision!r} is invalid; allowed: auto, 32-true, bf16-mixed")
            key = ledger.Key(str(spec["task"]), str(spec["agent"]), int(seed), str(spec.get("setting", "default")), variant)
            jobs.append(Job(key, int(spec.get("steps", d.get("steps", 100000))), precision,
                            [*map(str, variants.get(variant, [])), *map(str, spec.get("set", []))],
                            int(d.get("eval_every", 10000)), int(d.get("eval_episodes", 10)),
                            int(d.get("checkpoint_every", 10000)), [str(g) for g in generalise]))
    names = [j.name for j in jobs]
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup:
        raise PlanError(f"{path}: job {dup} appears twice")
    slots = plan.get("jobs_at_a_time", 1)
    if slots != "auto" and not (isinstance(slots, int) and not isinstance(slots, bool) and slots >= 1):
        raise PlanError(f"{path}: jobs_at_a_time={slots!r} is invalid; allowed: an integer >= 1 or auto")
    return jobs, slots


#: more jobs at a time are chosen only where they train this many times the env steps per second
MIN_GAIN = 1.1


def measured_jobs_at_a_time(cpu: dict[str, Any], precision: str, cores: int,
                            folder: Path = CONCURRENCY) -> tuple[int, list[Path]]:
    """(jobs at a time, the measurements it comes from): among `benchmarks/concurrency.py`'s
    recorded JSONs of this CPU class (model and bf16 flags), core count and precision, each job
    count's throughput relative to one job alone (its steady throughput where measured) in the
    configuration `trainer.threads=auto` gives it (cores // jobs threads each): per agent the
    geometric mean over its measurements, then the lowest over the agents (the plan mixes them:
    more jobs only where every agent measured gains), over the job counts all of them have; the
    fewest jobs within MIN_GAIN of the best. (1, []) without a measurement."""
    import math

    found: list[tuple[Path, str, dict[int, float]]] = []
    for path in sorted(folder.glob("*.json")) if folder.is_dir() else []:
        try:
            m = json.loads(path.read_text())
            mcpu = m.get("cpu", {})
            if (mcpu.get("model"), sorted(mcpu.get("flags", [])), m.get("cores"), m.get("precision")) != \
                    (cpu.get("model"), sorted(cpu.get("flags", [])), cores, precision):
                continue
            ratios = {int(c["jobs"]): float(c.get("steady_throughput_vs_alone") or c["throughput_vs_alone"])
                      for c in m.get("configs", [])
                      if str(c.get("threads")) == str(max(1, cores // int(c["jobs"])))}
        except (ValueError, KeyError, TypeError, AttributeError) as err:  # not concurrency.py's JSON
            print(f"[campaign] warning: {path.name} left out: not a concurrency measurement ({err!r})", flush=True)
            continue
        if ratios:
            found.append((path, str(m.get("agent", "?")), ratios))
    if not found:
        return 1, []
    sources = [p for p, _, _ in found]
    shared = set.intersection(*(set(r) for _, _, r in found))
    per_agent: dict[str, list[dict[int, float]]] = {}
    for _, agent, ratios in found:
        per_agent.setdefault(agent, []).append(ratios)
    score = {j: min(math.prod(r[j] for r in rs) ** (1 / len(rs)) for rs in per_agent.values()) for j in shared}
    if not score:
        return 1, sources
    # J jobs at a time make each job take about J times as long: more only for a real gain
    best = max(score.values())
    return min(j for j in score if score[j] * MIN_GAIN >= best), sources


def resolve_jobs_at_a_time(slots: int | str) -> int:
    """The plan's `jobs_at_a_time` as a number: `auto` -> measured_jobs_at_a_time on this machine
    (1 on a GPU: the measurements are of CPU runs), said in one line."""
    if slots != "auto":
        return int(slots)
    import torch

    from s2r_lightning.machine import cpu_info
    from s2r_lightning.threads import affinity_cores

    if torch.cuda.is_available():
        print("[campaign] jobs_at_a_time auto: 1 (a GPU: no concurrency measurement applies)", flush=True)
        return 1
    precision, cores = machine_precision(), affinity_cores()
    n, sources = measured_jobs_at_a_time(cpu_info(), precision, cores)
    why = (f"the best of {', '.join(p.name for p in sources)}" if sources else
           "no measurement of this machine class in benchmarks/concurrency/ (benchmarks/concurrency.py --record)")
    print(f"[campaign] jobs_at_a_time auto: {n} ({cores} cores, {precision}; {why})", flush=True)
    return n


# ---------------------------------------------------------------------------------------- state


def machine_precision() -> str:
    import torch

    from s2r_lightning import precision

    return precision.resolve("auto", torch.device("cuda" if torch.cuda.is_available() else "cpu"))


def run_dirs(root: Path, job: Job) -> list[Path]:
    """This job's run directories under root, one per precision it was started in."""
    k = job.key
    base = root / k.task / k.label / k.setting
    return sorted(p for p in base.glob(f"*/seed_{k.seed}") if p.is_dir()) if base.is_dir() else []


def reached(run_dir: Path) -> int:
    """The env step of the run's last evaluation (0 when none)."""
    rows = ledger.eval_rows(run_dir / "eval.csv")
    return int(float(rows[-1]["env_step"])) if rows else 0


def checkpoint_step(run_dir: Path) -> int:
    """The env step of the run's newest numbered checkpoint (0 when none): where a resume starts."""
    steps = [int(p.stem.removeprefix("step_")) for p in (run_dir / "checkpoints").glob("step_*.ckpt")
             if p.stem.removeprefix("step_").isdigit()]
    return max(steps, default=0)


def progress(run_dir: Path) -> int:
    """The newest env step the run logged or checkpointed (a stop's checkpoint may lie past the
    last logged row; a resume continues from the newest checkpoint, at or below this)."""
    steps = ledger.max_env_step(run_dir / "metrics.csv")
    return max(int(steps) if steps else reached(run_dir), checkpoint_step(run_dir))


#: a job's expected time is its training time x this (evaluations, start-up, the final checkpoint)
FIT_MARGIN = 1.1


def _ledger_rates(results: Path) -> dict[tuple[str, str], tuple[int, dict[tuple[str, str, tuple[str, ...]], dict[str, float]]]]:
    """{(setting, task): (the task's action repeat, {(precision, CPU model, CPU flags): {agent: its
    fastest training rate}})} over the ledger's finished runs: an entry's learning rate where it
    has one (entries before it: its rate over its wall time)."""
    out: dict[tuple[str, str], tuple[int, dict[tuple[str, str, tuple[str, ...]], dict[str, float]]]] = {}
    for e in ledger.entries(results):
        m = e.meta
        if m.get("source") != "run" or not m.get("env_steps_per_s") or ledger.other_machines(m):
            continue
        cpu = m.get("machine", {}).get("cpu", {})
        key = (str(m.get("setting", "default")), str(m.get("task")))
        _, groups = out.setdefault(key, (int(m.get("action_repeat") or 0), {}))
        group = groups.setdefault((str(m.get("precision")), str(cpu.get("model")), tuple(sorted(cpu.get("flags", [])))), {})
        rate = float(m.get("learning_env_steps_per_s") or m["env_steps_per_s"])
        group[m["agent"]] = max(group.get(m["agent"], 0.0), rate)
    return out


def _rate_here(groups: dict[tuple[str, str, tuple[str, ...]], dict[str, float]], agent: str,
               where: tuple[str, str, tuple[str, ...]]) -> float | None:
    """`agent`'s rate in the CPU class and precision `where`, from one task's `groups`: its own
    run there, else another agent's there times the two agents' ratio on another CPU class (of
    this precision where one has both, else any); None when these runs cannot tell."""
    here = groups.get(where, {})
    if agent in here:
        return here[agent]
    # the same precision's ratio first (False sorts before True)
    others = [(k[0] != where[0], g) for k, g in groups.items() if k[1:] != where[1:] and agent in g]
    for _, there in sorted(others, key=lambda pair: pair[0]):
        for other, rate in here.items():
            if other in there:
                return rate * there[agent] / there[other]
    return None


def ledger_rate(job: Job, precision: str, results: Path, cpu: dict[str, Any]) -> float | None:
    """The training rate `job` should get on this CPU class in `precision`, from the ledger's runs
    of its task (`_rate_here`: S2R costs about the same multiple of RAD on every CPU); for a task
    that never ran, from another task's runs scaled by the action repeats (an update per policy
    step: env steps per second go with the env steps a policy step takes); for a setting that
    never ran, from the default setting's runs. None when the ledger cannot tell."""
    from s2r_lightning.budget import task_action_repeat

    where = (precision, str(cpu.get("model")), tuple(sorted(cpu.get("flags", []))))
    try:
        repeat: int | None = task_action_repeat(job.key.task, job.overrides)
    except ValueError:  # a task this install does not know: nothing to scale by
        repeat = None
    rates = _ledger_rates(results)
    # a setting that never ran: the default background's runs (the same networks and updates)
    for setting in dict.fromkeys([job.key.setting, "default"]):
        for task in sorted((t for s_, t in rates if s_ == setting), key=lambda t: (t != job.key.task, t)):  # its own first
            other_repeat, groups = rates[(setting, task)]
            if task != job.key.task and not (repeat and other_repeat):
                continue
            rate = _rate_here(groups, job.key.agent, where)
            if rate is not None:
                return rate if task == job.key.task else rate * repeat / other_repeat  # type: ignore[operator]
    return None


def expected_seconds(job: Job, root: Path, results: Path, cpu: dict[str, Any], jobs: int = 1,
                     machine: str | None = None) -> float | None:
    """Seconds `job` still needs on this machine (CPU `cpu`, `ledger.machine_token` `machine`) with
    `jobs` jobs at a time: the env steps after its newest checkpoint at its own recent training
    rate (`pace`, from its segments that ran `jobs` at a time on `machine` where recorded) when it
    has trained here, else at the
    ledger's rate for it on this CPU class (`ledger_rate`), times FIT_MARGIN; None when neither
    is known."""
    run_dir, precision = choose_run_dir(root, job)
    left = max(0, job.steps - checkpoint_step(run_dir)) if run_dir.is_dir() else job.steps
    rate = pace(run_dir, job.steps, jobs, machine).get("env_steps_per_s") if run_dir.is_dir() else None
    if rate is None:
        rate = ledger_rate(job, precision, results, cpu)
    return None if not rate else left / rate * FIT_MARGIN


def fitting_first(jobs: list[Job], root: Path, results: Path, seconds_left: float | None,
                  cpu: dict[str, Any], slots: int = 1, machine: str | None = None) -> tuple[list[Job], list[tuple[Job, float]]]:
    """(`jobs` with those expected to finish within `seconds_left` first, plan order kept within
    each part; the (job, expected seconds) put back). No deadline: `jobs` unchanged."""
    if seconds_left is None:
        return jobs, []
    fits, later = [], []
    for j in jobs:
        need = expected_seconds(j, root, results, cpu, slots, machine)
        (fits if need is None or need <= seconds_left else later).append((j, need))
    return [j for j, _ in fits] + [j for j, _ in later], [(j, n) for j, n in later if n is not None]


def choose_run_dir(root: Path, job: Job) -> tuple[Path, str]:
    """(run_dir, precision): an existing start of this job continues in its own precision."""
    if job.precision != "auto":
        return job.key.folder(root, job.precision), job.precision
    started = [d for d in run_dirs(root, job) if (d / "checkpoints").is_dir()]
    if started:
        best = max(started, key=progress)
        return best, best.parent.name
    p = machine_precision()
    return job.key.folder(root, p), p


def snapshot(root: Path) -> tuple[Path, str]:
    """(folder to put first on PYTHONPATH, commit): the package as committed at HEAD."""
    head = ledger.git_commit(REPO)
    if head is None:
        raise PlanError(f"{REPO} is not a git checkout with a commit: the campaign runs committed code only")
    dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--", "src", "callbacks", "conf"],
                           capture_output=True, text=True, check=False).stdout.strip()
    if dirty:
        print(f"[campaign] note: uncommitted changes under src/ callbacks/ conf/ are not in the jobs' code ({head[:8]})",
              flush=True)
    dest = root / "code" / head
    if not (dest / "s2r_lightning" / "__init__.py").is_file():
        tmp = dest.with_name(dest.name + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        archive = subprocess.run(["git", "-C", str(REPO), "archive", "--format=tar", head, "src/s2r_lightning",
                                  "callbacks", "conf"], capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(tmp)], input=archive, check=True)
        pkg = tmp / "s2r_lightning"
        (tmp / "src" / "s2r_lightning").rename(pkg)  # the installed layout (pyproject's package-dir)
        (tmp / "callbacks").rename(pkg / "callbacks")
        (tmp / "conf").rename(pkg / "conf")
        (tmp / "src").rmdir()
        shutil.rmtree(dest, ignore_errors=True)
        tmp.rename(dest)
    return dest, head


def commit_message(key: ledger.Key, precision: str, final: float | None, env_steps: int) -> str:
    """The one-line message of a ledger entry's commit."""
    score = "?" if final is None else f"{final:.0f}"
    return f"results: {key.label} {key.task} seed {key.seed} ({precision}): {score} at {env_steps} env steps"


def commit_folder(dest: Path, msg: str) -> bool:
    """git-commit `dest` (a ledger folder inside the repository) alone, with `msg`; False (and a
    warning) when git refused. A folder staged by a failed commit is unstaged again, so it never
    rides along in someone's unrelated commit; the next campaign start commits it."""
    dest = Path(dest).resolve()
    rel = dest.relative_to(REPO) if dest.is_relative_to(REPO) else None
    if rel is None:
        return False
    for cmd in (["git", "add", "--", str(rel)], ["git", "commit", "-q", "-m", msg, "--", str(rel)]):
        out = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, check=False)
        if out.returncode != 0:
            print(f"[campaign] warning: {' '.join(cmd[:2])} failed: {out.stderr.strip()[:200]}; the next "
                  "campaign start commits it", flush=True)
            subprocess.run(["git", "reset", "-q", "--", str(rel)], cwd=REPO, capture_output=True, check=False)
            return False
    print(f"[campaign] committed {rel}", flush=True)
    return True


def uncommitted_entries(results: Path) -> list[Path]:
    """The ledger folders under `results` (each holding run.json) with a file git has not
    committed as it is: untracked, staged or changed. [] when `results` is outside the repository
    or git is missing. A deleted entry is left to whoever deleted it."""
    results = Path(results).resolve()
    if not results.is_relative_to(REPO):
        return []
    try:
        out = subprocess.run(["git", "status", "--porcelain", "-z", "--untracked-files=all", "--", str(results)],
                             cwd=REPO, capture_output=True, text=True, check=False)
    except OSError:  # no git on this machine
        return []
    if out.returncode != 0:
        return []
    fields = out.stdout.split("\0")
    folders: set[Path] = set()
    i = 0
    while i < len(fields):
        status, path = fields[i][:2], fields[i][3:]
        i += 2 if "R" in status or "C" in status else 1  # a rename's or copy's source follows
        if not path:
            continue
        for parent in (REPO / path).parents:
            if parent == results or not parent.is_relative_to(results):
                break
            if (parent / ledger.RUN_JSON).is_file() and not parent.name.endswith((".tmp", ".old")):
                folders.add(parent)
                break
    return sorted(folders)


def _die_with_parent() -> None:
    """In the child: SIGTERM when the campaign dies (even by kill -9), so the run checkpoints."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:  # not glibc Linux: the run is left to finish on its own
        pass


def command(job: Job, run_dir: Path, precision: str) -> list[str]:
    k = job.key
    return train_command([f"task={k.task}", f"agent={k.agent}", f"seed={k.seed}", f"setting={k.setting}",
                          f"steps={job.steps}", f"trainer.precision={precision}", "trainer.threads=auto",
                          f"run_dir={run_dir}", "resume=auto", f"eval.every={job.eval_every}",
                          f"eval.episodes={job.eval_episodes}", f"checkpoint.every={job.checkpoint_every}",
                          "logger.progress_every_s=300", *job.overrides])


class Campaign:
    def __init__(self, jobs: list[Job], root: Path, results: Path, jobs_at_a_time: int, commit: bool,
                 stop_after_s: float | None = None) -> None:
        self.jobs, self.root, self.results = jobs, root, Path(results).resolve()  # compared with REPO
        self.slots = max(1, jobs_at_a_time)
        self.commit = commit
        self.stopping = False
        self.deadline = None if stop_after_s is None else time.monotonic() + stop_after_s
        self.code: Path | None = None
        self.head = ""
        self.evaluating: dict[str, int] = {}  # job name -> pid of its `generalise` evaluation
        self.machine = ledger.machine_token(ledger.machine())  # recorded with each segment

    def _write_state(self) -> None:
        live = [j for j in self.jobs if j.proc is not None and j.proc.poll() is None]
        tmp = self.root / (STATE + ".tmp")
        tmp.write_text(json.dumps({"pid": os.getpid(), "jobs": {j.name: j.proc.pid for j in live},  # type: ignore[union-attr]
                                   "run_dirs": {j.name: str(j.run_dir) for j in live},
                                   "evaluating": dict(self.evaluating)}))
        tmp.replace(self.root / STATE)

    def _stop(self, signum: int | None, frame: Any) -> None:
        if not self.stopping:
            why = "--stop-after reached" if signum is None else f"signal {signum}"
            print(f"[campaign] {why}: stopping the running jobs at their next update (checkpoint)", flush=True)
        self.stopping = True
        for j in self.jobs:
            if j.proc is not None and j.proc.poll() is None:
                j.proc.send_signal(signal.SIGTERM)

    def _env(self) -> dict[str, str]:
        """A job's environment: its share of the cores, and the code snapshot."""
        env = dict(os.environ, S2R_JOBS_SHARING_CPUS=str(self.slots))
        if self.code is not None:  # the snapshot first: it shadows the installed working tree
            env["PYTHONPATH"] = os.pathsep.join([str(self.code), *filter(None, [os.environ.get("PYTHONPATH")])])
        return env

    def _generalise(self, job: Job) -> tuple[dict[str, dict[str, Any]], list[str]] | None:
        """(results, failed settings): the job's final checkpoint evaluated in each of its
        `generalise` settings (the evaluation photographs / videos of each;
        `python -m s2r_lightning.evaluate`), one after the other. None when a stop (a signal or
        the --stop-after deadline) arrives meanwhile: the job is then finished again on resume.

        The job has stopped training: the state no longer lists it among the training jobs, so a
        pause now is not taken off its training time; the evaluation's pid is in the state, so
        `pause` stops it too."""
        assert job.run_dir is not None
        ckpt = job.run_dir / "checkpoints" / "last.ckpt"
        out: dict[str, dict[str, Any]] = {}
        failed: list[str] = []
        self._write_state()
        try:
            for setting in job.generalise:
                cmd = [sys.executable, "-m", "s2r_lightning.evaluate", str(ckpt), "--episodes", str(job.eval_episodes),
                       "--setting", setting]
                print(f"[evaluate] {job.name}: its final checkpoint in the {setting} setting", flush=True)
                with log_path(job.run_dir).open("ab") as log:
                    proc = subprocess.Popen(cmd, cwd=REPO, env=self._env(), stdout=subprocess.PIPE, stderr=log,
                                            start_new_session=True, preexec_fn=_die_with_parent)
                    self.evaluating[job.name] = proc.pid
                    self._write_state()
                    while True:
                        try:
                            stdout, _ = proc.communicate(timeout=1.0)
                            break
                        except subprocess.TimeoutExpired:
                            self._check_deadline()
                            if self.stopping:
                                proc.terminate()
                                proc.wait()
                                return None
                if proc.returncode != 0:
                    print(f"[campaign] warning: evaluating {job.name} in {setting} failed (exit {proc.returncode}); "
                          f"see {log_path(job.run_dir)}", flush=True)
                    failed.append(setting)
                    continue
                out[setting] = json.loads(stdout.decode().strip().splitlines()[-1])
                print(f"[evaluate] {job.name} in {setting}: {out[setting]['episode_return_mean']:.1f}", flush=True)
        finally:
            self.evaluating.pop(job.name, None)
            self._write_state()
        return out, failed

    def _check_deadline(self) -> None:
        """Stop the campaign once --stop-after has passed (once: a second SIGTERM could land in a
        job's exit)."""
        if self.deadline is not None and not self.stopping and time.monotonic() >= self.deadline:
            self._stop(None, None)

    def _fitting_first(self, pending: list[Job]) -> list[Job]:
        """`pending` with the jobs expected to finish before --stop-after first (see the module's
        docstring); says which jobs it passed over and why."""
        from s2r_lightning.machine import cpu_info

        left = None if self.deadline is None else self.deadline - time.monotonic()
        order, later = fitting_first(pending, self.root, self.results, left, cpu_info(), self.slots, self.machine)
        if later and order[0] is not pending[0] and left is not None:
            passed = ", ".join(f"{j.name} (~{n / 3600:.1f} h)" for j, n in later if j in pending[:pending.index(order[0])])
            print(f"[campaign] {left / 3600:.1f} h left before --stop-after: {order[0].name} first; passed over, "
                  f"expected to take longer here: {passed}", flush=True)
        return order

    def _start(self, job: Job) -> None:
        run_dir, precision = choose_run_dir(self.root, job)
        run_dir.parent.mkdir(parents=True, exist_ok=True)
        job.run_dir, job.info["precision"] = run_dir, precision
        cmd = command(job, run_dir, precision)
        job.info["command"] = cmd
        env = self._env()
        how = "resume" if checkpoint_step(run_dir) else "start"
        if how == "resume" and (lost := discard_pauses_after_checkpoint(run_dir)):
            print(f"[campaign] {job.name}: {lost} pause(s) after its last checkpoint dropped (that time was lost "
                  "with the segment's tail)", flush=True)
        with (run_dir.parent / f"{run_dir.name}.commits").open("a") as f:  # one line per segment
            # its code, how many jobs shared the cores, where it started, and on what machine
            f.write(f"{self.head} {self.slots} {checkpoint_step(run_dir)} {self.machine}\n")
        at = f"from its checkpoint at env step {checkpoint_step(run_dir)}" if how == "resume" else "from env step 0"
        print(f"[{how}] {job.name} ({precision}) {at} -> {run_dir}", flush=True)
        job.proc = start(cmd, run_dir, cwd=REPO, env=env, append=True, start_new_session=True,
                         preexec_fn=_die_with_parent)
        job.state, job.started = "running", time.time()

    def _finish(self, job: Job) -> None:
        assert job.proc is not None and job.run_dir is not None
        rc = job.proc.returncode
        job.proc = None
        job.reached = reached(job.run_dir)
        minutes = (time.time() - job.started) / 60
        last = final_step(job.steps, run_action_repeat(job.run_dir))
        complete = job.reached >= last and checkpoint_step(job.run_dir) >= last  # final evaluation, then checkpoint
        # our own stop's SIGTERM can land after the final checkpoint, in the job's exit: it is done
        done = complete and (rc == 0 or (self.stopping and rc == -signal.SIGTERM))
        evaluated = self._generalise(job) if done and job.generalise else ({}, [])
        generalisation, failed = evaluated if evaluated is not None else (None, [])
        if done and failed:  # an entry without a setting it asks for would never be completed
            job.state = "failed"
            print(f"[failed] {job.name}: trained, not recorded: its evaluation in {', '.join(failed)} failed; the next "
                  f"campaign start evaluates it again (see {log_path(job.run_dir)})", flush=True)
        elif done and generalisation is not None:
            commits, shared = segments(job.run_dir)
            dest = ledger.record(job.run_dir, self.results, job.key, command=job.info["command"][1:],
                                 overrides=job.overrides, repo=REPO, precision=job.info["precision"],
                                 paused_s=paused_seconds(job.run_dir), generalisation=generalisation,
                                 extra={"git_commit": commits[-1], "git_commits": list(dict.fromkeys(commits)),
                                        # the cores were shared this many ways: in the last segment, in each
                                        "jobs_at_a_time": self.slots, "jobs_at_a_time_per_segment": shared,
                                        # a run resumed elsewhere: its wall time and rates mix machines
                                        "machines_per_segment": segment_machines(job.run_dir)})
            job.state = "finished"
            final = ledger.entries(dest)[0].meta["final_return"]
            print(f"[done] {job.name}: {final:.1f} at {job.reached} env steps ({minutes:.1f} min) -> {dest}", flush=True)
            if self.commit:
                self._commit(job, dest, final)
        elif self.stopping:
            job.state = "stopped"
            print(f"[stopped] {job.name} at env step {progress(job.run_dir)} (exit {rc}); resumes from its last checkpoint",
                  flush=True)
        else:
            job.state = "failed"
            print(f"[failed] {job.name} (exit {rc}) at env step {job.reached}; last lines of {log_path(job.run_dir)}:",
                  flush=True)
            print(log_tail(job.run_dir, 10), flush=True)

    def _commit(self, job: Job, dest: Path, final: float) -> None:
        commit_folder(dest, commit_message(job.key, job.info["precision"], final, job.reached))

    def _commit_leftovers(self) -> None:
        """Commit the ledger entries an earlier start recorded and did not commit (its commit
        failed, or it was killed in between), one commit each, as `_commit` would have."""
        for folder in uncommitted_entries(self.results):
            entry = ledger.entries(folder)[0]
            if entry.meta.get("source") != "run":  # a transcribed entry is its author's to commit
                continue
            final = entry.meta.get("final_return")
            commit_folder(folder, commit_message(entry.key, str(entry.meta.get("precision", "?")),
                                                 None if final is None else float(final), entry.env_steps)
                          + " (recorded earlier, committed by a later start)")

    def _claim_root(self) -> None:
        """One campaign per root: refuse while another one runs; after one that died, let its jobs
        finish their exit first (a job stopped by `pause` holds its SIGTERM until it is continued,
        and its run directory's lock until it exits)."""
        state_file = self.root / STATE
        if not state_file.is_file():
            return
        try:
            state = json.loads(state_file.read_text())
        except ValueError:  # a torn write of a campaign killed mid-write: nothing to reclaim
            return
        pid = int(state.get("pid", 0))
        if pid != os.getpid() and _runs(pid, "campaign.py"):
            raise PlanError(f"a campaign is already running under --root={str(self.root)!r} (pid {pid}); allowed: one "
                            f"campaign per root (stop it with kill -TERM {pid}, or pass another --root)")
        orphans = [int(p) for p in state.get("jobs", {}).values() if _runs(int(p), "s2r_lightning.train")]
        for p in state.get("evaluating", {}).values():  # a dead campaign's paused evaluation: let it go
            if _runs(int(p), "s2r_lightning.evaluate"):
                os.kill(int(p), signal.SIGTERM)
                os.kill(int(p), signal.SIGCONT)
        if orphans:
            end_pause(self.root)  # they were stopped until now: not training time
        for p in orphans:
            print(f"[campaign] a job of the campaign that died is still there (pid {p}): continuing it so it "
                  "checkpoints and exits", flush=True)
            # SIGTERM while it is stopped merges with the one its dying parent sent (at most one is
            # pending), then SIGCONT delivers it: it checkpoints and exits as on any stop
            os.kill(p, signal.SIGTERM)
            os.kill(p, signal.SIGCONT)
        deadline = time.monotonic() + 300
        while any(_runs(p, "s2r_lightning.train") for p in orphans):
            if time.monotonic() > deadline:
                raise PlanError(f"the jobs {orphans} of a campaign that died did not exit within 300 s; allowed: "
                                "start the campaign once they are gone (kill -TERM them)")
            time.sleep(0.5)

    def run(self, working_tree: bool = False) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        self._claim_root()
        self._write_state()  # the root is ours from now on: a second start is refused
        if self.commit:
            self._commit_leftovers()
        (self.root / PAUSED).unlink(missing_ok=True)  # a pause of a campaign that died with no job left
        if working_tree:
            dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--", "src", "callbacks", "conf"],
                                   capture_output=True, text=True, check=False).stdout.strip()
            self.head = (ledger.git_commit(REPO) or "unknown") + ("+dirty" if dirty else "")
        else:
            self.code, self.head = snapshot(self.root)
        signal.signal(signal.SIGTERM, self._stop)
        signal.signal(signal.SIGINT, self._stop)
        for j in self.jobs:
            if ledger.find(self.results, j.key, j.steps, None if j.precision == "auto" else j.precision):
                j.state = "done"
        todo = [j for j in self.jobs if j.state == "pending"]
        print(f"[campaign] {len(self.jobs) - len(todo)} of {len(self.jobs)} jobs in the ledger; "
              f"{self.slots} at a time; root {self.root}", flush=True)
        while True:
            self._check_deadline()
            running = [j for j in self.jobs if j.state == "running"]
            for j in running:
                if j.proc is not None and j.proc.poll() is not None:
                    self._finish(j)
            running = [j for j in self.jobs if j.state == "running"]
            pending = [j for j in self.jobs if j.state == "pending"]
            if not self.stopping:
                free = self.slots - len(running)
                if free > 0 and pending:
                    pending = self._fitting_first(pending)
                for j in pending:
                    if free <= 0:
                        break
                    # the ledger again: another campaign (another root, the same ledger) may have
                    # recorded the job since this one started
                    if ledger.find(self.results, j.key, j.steps, None if j.precision == "auto" else j.precision):
                        j.state = "done"
                        continue
                    self._start(j)
                    free -= 1
            self._write_state()
            if not any(j.state == "running" for j in self.jobs) and (self.stopping or not pending):
                break
            time.sleep(2.0)
        (self.root / STATE).unlink(missing_ok=True)


# ---------------------------------------------------------------------------------------- CLI


def live_state(root: Path) -> dict[str, Any] | None:
    """The state of the campaign running under root; None when none runs (no state, or one left by
    a campaign that died)."""
    try:
        state = json.loads((root / STATE).read_text())
    except (OSError, ValueError):  # no campaign, or a torn write of one killed mid-write
        return None
    return state if _runs(int(state.get("pid", 0)), "campaign.py") else None


def live_run_dirs(root: Path) -> set[str]:
    """The run directories of the jobs a live campaign under root is training now."""
    state = live_state(root)
    return set(state.get("run_dirs", {}).values()) if state else set()


#: env steps of the most recent training the `status` rate is measured over
PACE_WINDOW = 10_000


def pace(run_dir: Path, budget: int, jobs: int | None = None, machine: str | None = None) -> dict[str, Any]:
    """The run's last evaluation; its undisturbed training rate (`ledger.learning_rate` over its
    last PACE_WINDOW env steps of learning; with `jobs`, of the segments that ran that many jobs at
    a time, and on `machine` if given, where they are recorded); the hours to `budget` env steps at
    that rate (evaluations not included)."""
    out: dict[str, Any] = {}
    evals = ledger.eval_rows(run_dir / "eval.csv")
    if evals:
        out["last_eval"] = {"env_step": int(float(evals[-1]["env_step"])),
                            "return": round(float(evals[-1]["return_mean"]), 1)}
    spans = spans_with(run_dir, jobs, machine) if jobs is not None else None
    rate = ledger.learning_rate(run_dir / "metrics.csv", PACE_WINDOW, spans=spans)
    if rate is not None:
        out["env_steps_per_s"] = round(rate, 2)
        out["hours_left"] = round(max(0, budget - progress(run_dir)) / rate / 3600, 2)
    return out


def status(jobs: list[Job], root: Path, results: Path) -> list[dict[str, Any]]:
    """Every job's state: done (in the ledger), running (a live campaign's job), partial (started,
    not running) or pending; for a started job the env step it reached and its `pace` (from its
    segments run with as many jobs at a time as its latest)."""
    out = []
    live = live_run_dirs(root)
    for j in jobs:
        entry = ledger.find(results, j.key, j.steps, None if j.precision == "auto" else j.precision)
        if entry is not None:
            row = {"job": j.name, "state": "done", "precision": entry.meta.get("precision"),
                   "source": entry.meta.get("source"), "final": entry.meta.get("final_return")}
        else:
            dirs = run_dirs(root, j)
            best = max(dirs, key=progress) if dirs else None
            state = "pending"
            if best is not None and str(best) in live:
                state = "running"
            elif best is not None and progress(best):
                state = "partial"
            row = {"job": j.name, "state": state,
                   "reached": progress(best) if best else 0, "precision": best.parent.name if best else None}
            if best is not None:  # at the pace of its latest segment's job count, where recorded
                counts = segments(best)[1]
                row.update(pace(best, j.steps, counts[-1] if counts else None))
        out.append(row)
    return out


def status_line(row: dict[str, Any]) -> str:
    """One job's line of `status`."""
    head = f"  {row['job']:<48} {row['state']:<8} "
    if row["state"] == "done":
        return head + f"{row['final']:.1f} ({row['precision']}, {row['source']})"
    text = f"{row['reached']} env steps" + (f" ({row['precision']})" if row["precision"] else "")
    if "last_eval" in row:
        text += f"; eval {row['last_eval']['return']:.1f} at {row['last_eval']['env_step']}"
    if "hours_left" in row:
        text += f"; {row['env_steps_per_s']:.1f} env steps/s, about {row['hours_left']:.1f} h to go"
    return head + text


def _runs(pid: int, marker: str) -> bool:
    """Whether process `pid` is alive (not a zombie) and its command line holds `marker`, so a
    reused pid is not taken for the process it replaced (Linux /proc; elsewhere: never)."""
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):  # gone, or no /proc
        return False
    return pid > 0 and marker.encode() in cmdline and state != "Z"


def segments(run_dir: Path) -> tuple[list[str], list[int | None]]:
    """(the commit of each training segment of `run_dir`, the jobs that ran at a time in each: None
    where the line predates that record), from `<run_dir>.commits` (one `<commit> [<jobs>
    [<env step it started from> [<machine>]]]` line per start or resume)."""
    lines = _segment_lines(run_dir)
    return [ln[0] for ln in lines], [_int_at(ln, 1) for ln in lines]


def segment_machines(run_dir: Path) -> list[str | None]:
    """The machine (`ledger.machine_token`) each training segment of `run_dir` ran on, from the
    fourth field of its `.commits` lines: None where a line predates that record."""
    return [ln[3] if len(ln) > 3 else None for ln in _segment_lines(run_dir)]


def _segment_lines(run_dir: Path) -> list[list[str]]:
    path = run_dir.parent / f"{run_dir.name}.commits"
    return [ln.split() for ln in path.read_text().splitlines() if ln.strip()] if path.is_file() else []


def _int_at(tokens: list[str], i: int) -> int | None:
    return int(tokens[i]) if len(tokens) > i and tokens[i].isdigit() else None


def spans_with(run_dir: Path, jobs: int, machine: str | None = None) -> list[tuple[float, float]] | None:
    """The env-step spans of `run_dir`'s segments that ran `jobs` jobs at a time ((start, next
    segment's start]), and on `machine` (`ledger.machine_token`) if given (a segment without a
    machine record counts), so a rate comes from rows trained as the campaign now runs ([] when
    none did: the ledger's rate is the better guess); None when no segment records both its job
    count and its start (every row counts then)."""
    lines = _segment_lines(run_dir)
    starts = [_int_at(ln, 2) for ln in lines]
    if not any(s is not None and _int_at(ln, 1) is not None for ln, s in zip(lines, starts, strict=True)):
        return None
    spans = []
    for i, ln in enumerate(lines):
        start = starts[i]
        if start is None or _int_at(ln, 1) != jobs or (machine is not None and len(ln) > 3 and ln[3] != machine):
            continue
        nxt = next((s for s in starts[i + 1:] if s is not None), None)
        spans.append((float(start), float(nxt) if nxt is not None else float("inf")))
    return spans


def pauses_path(run_dir: Path) -> Path:
    """`<run_dir>.pauses`: one line `stop continue` (epoch seconds) per pause of the run."""
    return run_dir.with_name(run_dir.name + ".pauses")


def paused_seconds(run_dir: Path) -> float:
    """The seconds the run spent paused (SIGSTOP) over all its segments."""
    path = pauses_path(run_dir)
    if not path.is_file():
        return 0.0
    total = 0.0
    for line in path.read_text().splitlines():
        stop, _, cont = line.partition(" ")
        total += max(0.0, float(cont) - float(stop))
    return total


def discard_pauses_after_checkpoint(run_dir: Path) -> int:
    """Drop the pauses that began after the run's newest checkpoint (those of a segment's tail that
    a kill -9 lost: its wall time went with it, see clock.TrainClock); returns how many. Called when
    the run resumes from that checkpoint. A stopped process saves nothing, so no pause straddles
    a checkpoint; after a clean stop (its own checkpoint) nothing is dropped."""
    path = pauses_path(run_dir)
    ckpts = list((run_dir / "checkpoints").glob("step_*.ckpt"))
    if not path.is_file() or not ckpts:
        return 0
    saved = max(c.stat().st_mtime for c in ckpts)
    lines = path.read_text().splitlines()
    kept = [line for line in lines if float(line.partition(" ")[0]) < saved]
    if len(kept) < len(lines):
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text("".join(line + "\n" for line in kept))
        tmp.replace(path)
    return len(lines) - len(kept)


def _state_run_dirs(root: Path, state: dict[str, Any]) -> list[Path]:
    """The running jobs' run directories (a state written before they were recorded in it: the
    job's one run directory under the root, where it has exactly one)."""
    if "run_dirs" in state:
        return [Path(d) for d in state["run_dirs"].values()]
    out = []
    for name in state["jobs"]:
        task, label, setting, seed = name.split("/")
        found = sorted((root / task / label / setting).glob(f"*/{seed}"))
        out += found if len(found) == 1 else []
    return out


def signal_campaign(root: Path, sig: int) -> dict[str, Any]:
    """SIGSTOP (pause) or SIGCONT (continue) the campaign and its jobs; a continue records the
    pause in each stopped job's `<run_dir>.pauses`."""
    state_file = root / STATE
    if not state_file.is_file():
        raise PlanError(f"no campaign is running under --root={str(root)!r} (no {STATE})")
    state = json.loads(state_file.read_text())
    campaign_pid = int(state["pid"])
    # only the processes the state names that still are what it says (a pid may have been reused)
    pids = [pid for pid, marker in [(campaign_pid, "campaign.py"),
                                    *((int(p), "s2r_lightning.train") for p in state["jobs"].values()),
                                    *((int(p), "s2r_lightning.evaluate") for p in state.get("evaluating", {}).values())]
            if _runs(pid, marker)]
    paused = root / PAUSED
    if sig == signal.SIGSTOP:
        if campaign_pid not in pids:
            raise PlanError(f"no campaign is running under --root={str(root)!r} (its {STATE} is left from one that "
                            f"died, pid {campaign_pid}); allowed: pause a running campaign")
        if not paused.is_file():  # a second pause keeps the first one's start
            paused.write_text(json.dumps({"t": time.time(), "run_dirs": [str(d) for d in _state_run_dirs(root, state)]}))
    out: dict[str, Any] = {}
    if sig == signal.SIGCONT:  # the pause ends now: recorded before the jobs run again
        took = end_pause(root)
        if took is not None:
            out["paused_s"] = round(took, 1)
    sent = []
    for pid in pids:
        try:
            os.kill(pid, sig)
            sent.append(pid)
        except ProcessLookupError:
            pass
    return {"signalled": sent, **out}


def end_pause(root: Path) -> float | None:
    """Close the pause in progress (if any): append it to each stopped job's `<run_dir>.pauses`;
    its length in seconds."""
    paused = root / PAUSED
    if not paused.is_file():
        return None
    info = json.loads(paused.read_text())
    now = time.time()
    for d in info["run_dirs"]:
        with pauses_path(Path(d)).open("a") as f:
            f.write(f"{info['t']:.3f} {now:.3f}\n")
    paused.unlink()
    return now - float(info["t"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("action", nargs="?", default="run", choices=["run", "status", "pause", "continue"])
    p.add_argument("--plan", type=Path, default=DEFAULT_PLAN)
    p.add_argument("--root", type=Path, default=None, help="run directories (default: $S2R_CAMPAIGN_ROOT or ~/s2r-runs/campaign)")
    p.add_argument("--results", type=Path, default=None, help="the ledger (default: benchmarks/results)")
    p.add_argument("--jobs", type=int, default=None, help="jobs at a time (default: the plan's jobs_at_a_time)")
    p.add_argument("--commit", action="store_true", help="git-commit each finished run's ledger folder")
    p.add_argument("--stop-after", type=float, default=None, metavar="MINUTES",
                   help="stop cleanly (each job checkpoints) this many minutes after the start")
    p.add_argument("--quick", action="store_true", help="pipeline check: two tiny jobs into runs/campaign_quick")
    p.add_argument("--working-tree", action="store_true", help="run the working tree's code, not a snapshot of HEAD")
    a = p.parse_args(argv)
    try:
        if a.jobs is not None and a.jobs < 1:
            raise PlanError(f"--jobs={a.jobs} is invalid; allowed: an integer >= 1")
        if a.stop_after is not None and not a.stop_after > 0:
            raise PlanError(f"--stop-after={a.stop_after:g} is invalid; allowed: minutes > 0")
        jobs, slots = load_plan(a.plan)
        root = a.root.expanduser() if a.root else DEFAULT_ROOT
        results = a.results or DEFAULT_RESULTS
        if a.quick:
            base = REPO / "runs" / "campaign_quick"
            root, results = base / "runs", base / "results"
            if a.action == "run" and live_state(root) is None:  # a fresh check; a live one refuses below
                shutil.rmtree(base, ignore_errors=True)
            jobs = jobs[:2]
            for j in jobs:
                j.steps, j.eval_every, j.eval_episodes, j.checkpoint_every = QUICK_STEPS, QUICK_STEPS, 1, 400
                j.overrides = [*j.overrides, *QUICK]
            a.commit = False
        if a.action in ("pause", "continue"):
            out = signal_campaign(root, signal.SIGSTOP if a.action == "pause" else signal.SIGCONT)
            print(json.dumps(out))
            return 0
        if a.action == "run":
            stop_after_s = None if a.stop_after is None else a.stop_after * 60
            n = a.jobs or resolve_jobs_at_a_time(slots)
            Campaign(jobs, root, results, n, a.commit, stop_after_s).run(working_tree=a.working_tree)
    except PlanError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    rows = status(jobs, root, results)
    for r in rows:
        print(status_line(r))
    paused = root / PAUSED
    since = float(json.loads(paused.read_text())["t"]) if paused.is_file() and live_state(root) else None
    if since is not None:
        print(f"  paused since {time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(since))}: "
              f"python benchmarks/campaign.py continue resumes it")
    print(json.dumps({"root": str(root), "results": str(results), "jobs": rows, "paused_since": since}))
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except BrokenPipeError:  # `status | head`: the reader left; nothing more to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so the exit's flush is quiet
        raise SystemExit(141) from None  # 128 + SIGPIPE, as a shell tool that met a closed pipe
