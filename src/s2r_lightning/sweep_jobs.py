"""How the jobs of a -m sweep report a failure without ending the others.

A job's own error (a config refused at run time, a non-finite loss, a full disk) is printed as
one line and, inside a sweep, recorded in a file named by S2R_SWEEP_FAILURES instead of ending the
process: Hydra's launcher then runs (or, with submitit, awaits) every other job, and the sweep
exits non-zero at the end with one line naming each failed job. A stop signal (Ctrl+C, SIGTERM)
ends a sweep of the basic launcher, which runs its jobs one after the other in this process:
its job has checkpointed, and the same command resumes every job (resume=auto). A job of
submitit's local launcher stopped by a signal (`pkill -TERM -f submitit.core._submit`) checkpoints
and returns, and the sweep ends with one line naming the stopped jobs.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path
from typing import Any

FAILURES_ENV = "S2R_SWEEP_FAILURES"
MULTIRUN_FLAGS = ("-m", "--multirun")


def _job() -> Any | None:
    """Hydra's config of this job when it is a job of a -m sweep, else None."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    if not HydraConfig.initialized():
        return None
    hc = HydraConfig.get()
    return hc if hc.mode == RunMode.MULTIRUN else None


def record_failure(code: int, line: str, environ: dict[str, str] | os._Environ[str] = os.environ) -> bool:
    """Inside a sweep started by `start`: append this job's failure (exit `code`, the one-line
    error) to the sweep's failures file and return True (the job then returns instead of
    exiting). Outside one: False."""
    hc, path = _job(), environ.get(FAILURES_ENV)
    if hc is None or not path:
        return False
    _append(Path(path), hc, {"code": code, "error": line})
    return True


def _append(path: Path, hc: Any, fields: dict[str, Any]) -> None:
    """Append one line for this job (its number, its overrides, `fields`) to the sweep's file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    entry = {"job": int(hc.job.num), "overrides": " ".join(hc.overrides.task), **fields}
    with open(path, "a") as f:  # one short line per job: appends from several processes
        f.write(json.dumps(entry) + "\n")


def _launcher_is(hc: Any, suffix: str) -> bool:
    return str(hc.launcher.get("_target_", "")).endswith(suffix)


def record_stop(signum: int, environ: dict[str, str] | os._Environ[str] = os.environ) -> bool:
    """For a job of submitit's local launcher (each job a process of its own) stopped by a signal,
    checkpointed: note it in the sweep's file and return True, so the job returns instead of
    exiting without a result (which submitit reports to the sweep as a crash with a traceback).
    False for other jobs: a SLURM job's stop may be a preemption that SLURM requeues, and its
    result must come from the requeued run."""
    hc, path = _job(), environ.get(FAILURES_ENV)
    if hc is None or not path or not _launcher_is(hc, ".LocalLauncher"):
        return False
    _append(Path(path), hc, {"stopped": signal.Signals(signum).name})
    return True


def ends_sweep_on_stop(stopped_by: int | None) -> str | None:
    """For a job of the basic launcher stopped by a signal: the line that says the sweep ends
    there; None otherwise (not stopped, not a sweep, or a launcher whose jobs are processes of
    their own)."""
    hc = _job()
    if stopped_by is None or hc is None or not _launcher_is(hc, "BasicLauncher"):
        return None
    name = signal.Signals(stopped_by).name
    return (f"[sweep] stopped by {name} in job {int(hc.job.num)}: the sweep ends here; the same command "
            "continues every job from its checkpoint (resume=auto)")


def start(argv: list[str], environ: dict[str, str] | os._Environ[str] = os.environ) -> Path | None:
    """For a -m sweep, name its failures file (created only when a job fails) in the environment
    its jobs inherit; None for a single run."""
    if not any(a in MULTIRUN_FLAGS for a in argv) or environ.get(FAILURES_ENV):
        return None
    path = Path.cwd() / "runs" / "_sweeps" / f".failed_jobs.{os.getpid()}.{time.time_ns()}"
    environ[FAILURES_ENV] = str(path)
    return path


def finish(path: Path | None, environ: dict[str, str] | os._Environ[str] = os.environ) -> tuple[int, str] | None:
    """After the sweep: (the highest exit code of its failed jobs, 0 when jobs were only stopped;
    a line naming the failed jobs and one naming the stopped ones), or None when no job failed or
    was stopped (or a single run). The file is removed."""
    if path is None:
        return None
    environ.pop(FAILURES_ENV, None)
    if not path.is_file():
        return None
    entries = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    path.unlink()
    failed = [e for e in entries if "stopped" not in e]
    stopped = [e for e in entries if "stopped" in e]
    lines = []
    if failed:
        jobs = "; ".join(f"#{e['job']} ({e['overrides']}): {e['error'].removeprefix('error: ')}" for e in failed)
        lines.append(f"error: sweep: {len(failed)} job(s) failed, the others ran: {jobs}")
    if stopped:
        jobs = "; ".join(f"#{e['job']} ({e['overrides']}) by {e['stopped']}" for e in stopped)
        lines.append(f"[sweep] {len(stopped)} job(s) stopped with a checkpoint before their budget: {jobs}; the same "
                     "command continues them (resume=auto)")
    if not lines:
        return None
    return max((int(e["code"]) for e in failed), default=0), "\n".join(lines)
