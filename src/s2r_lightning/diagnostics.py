"""Training diagnostics per evaluation interval: what a run's losses, their terms and gradient
norms did, kept in kilobytes so the reason behind a learning curve outlives the run directory.

A run's metrics.csv logs one row of `train/*` means every `logger.log_every` updates. Here those
rows are averaged over each evaluation interval (previous evaluation, this evaluation], one row
per evaluation that had training rows before it. A resumed run may log an env step twice (the
steps between its checkpoint and the kill are trained again): the later row of an env step wins,
as it is the one the finished run kept.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

#: logged per training episode, not per update: train.csv of the ledger holds the returns
EPISODE_KEYS = ("train/episode_return", "train/episode_length")


def _is_diagnostic(name: str) -> bool:
    return name.startswith("train/") and name not in EPISODE_KEYS


def logged(metrics: Path) -> dict[float, dict[str, float]]:
    """env_step -> {metric: value} of every finite train/* value in a metrics.csv (later rows of an
    env step replace earlier ones)."""
    out: dict[float, dict[str, float]] = {}
    if not metrics.is_file():
        return out
    with metrics.open(newline="") as f:
        for row in csv.DictReader(f):
            if not row.get("env_step"):
                continue
            values = {}
            for k, v in row.items():
                if k and v and _is_diagnostic(k):
                    x = float(v)
                    if math.isfinite(x):
                        values[k] = x
            if values:
                out.setdefault(float(row["env_step"]), {}).update(values)
    return out


def window_means(metrics: Path, edges: list[float]) -> list[dict[str, float]]:
    """One row per evaluation env step in `edges` (ascending) with training rows logged in
    (previous edge, edge]: {"env_step": edge, "rows": n, metric: mean, ...}."""
    rows = logged(metrics)
    steps = sorted(rows)
    out, lo = [], -math.inf
    for edge in edges:
        inside = [rows[s] for s in steps if lo < s <= edge]
        lo = edge
        if not inside:
            continue
        names = sorted({k for r in inside for k in r})
        mean = {k: sum(r[k] for r in inside if k in r) / sum(1 for r in inside if k in r) for k in names}
        out.append({"env_step": edge, "rows": float(len(inside)), **mean})
    return out


def write(path: Path, windows: list[dict[str, float]]) -> None:
    """diagnostics.csv: env_step, rows, then the metrics by name (empty where a window lacks one)."""
    names = sorted({k for w in windows for k in w} - {"env_step", "rows"})
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_step", "rows", *names])
        for win in windows:
            w.writerow([int(win["env_step"]), int(win["rows"]), *(f"{win[k]:.6g}" if k in win else "" for k in names)])


def read(path: Path) -> list[dict[str, float]]:
    """diagnostics.csv back as rows of floats (missing values left out); [] without the file."""
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return [{k: float(v) for k, v in row.items() if v} for row in csv.DictReader(f)]
