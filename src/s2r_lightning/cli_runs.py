"""Training runs started as subprocesses of the training CLI (`python -m s2r_lightning.train`), as
the benchmark scripts start them: the command, and the console log beside the run directory
(`<run_dir>.log`: the run directory itself belongs to the run, which may delete or replace it)."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any


def train_command(overrides: Sequence[str]) -> list[str]:
    """The training CLI under this interpreter (so it sees the same installed packages)."""
    return [sys.executable, "-m", "s2r_lightning.train", *overrides]


def log_path(run_dir: Path) -> Path:
    return run_dir.with_name(run_dir.name + ".log")


def start(cmd: Sequence[str], run_dir: Path, *, cwd: Path, env: Mapping[str, str], append: bool = False,
          **popen: Any) -> subprocess.Popen[bytes]:
    """Start `cmd` with stdout and stderr into the run's log: appended to (a resumed run keeps the
    log of its earlier segments) or written afresh. `popen`: further subprocess.Popen options."""
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    with log_path(run_dir).open("ab" if append else "wb") as log:  # the child keeps its own copy
        return subprocess.Popen(list(cmd), cwd=cwd, env=dict(env), stdout=log, stderr=subprocess.STDOUT, **popen)


def log_tail(run_dir: Path, lines: int) -> str:
    """The last `lines` lines of the run's log, indented under a failure message."""
    tail = log_path(run_dir).read_text(errors="replace").strip().splitlines()[-lines:]
    return "\n".join("    " + line for line in tail)
