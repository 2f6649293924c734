"""Compare two run directories: are they the same experiment, row for row and bit for bit?

    python -m s2r_lightning.compare runs/a runs/b

Compares metrics.csv (every column but the wall-clock perf/ rates) and the parameters, counters
of checkpoints/last.ckpt. Exit code 0 when identical, 1 otherwise (the first difference printed),
2 for an argument that is not a run directory with both files.
"""

from __future__ import annotations

import csv
import pickle
import sys
from pathlib import Path

import torch


def metric_rows(run_dir: str | Path) -> list[dict[str, str]]:
    """metrics.csv rows without the perf/ columns (rates measured in wall-clock time)."""
    with open(Path(run_dir) / "metrics.csv", newline="") as f:
        return [{k: v for k, v in r.items() if not k.startswith("perf/")} for r in csv.DictReader(f)]


def first_difference(a: str | Path, b: str | Path) -> str | None:
    """None if the runs match; otherwise a one-line description of the first difference."""
    ra, rb = metric_rows(a), metric_rows(b)
    if len(ra) != len(rb):
        return f"metrics.csv: {len(ra)} rows vs {len(rb)}"
    for i, (x, y) in enumerate(zip(ra, rb, strict=True)):
        if x != y:
            keys = [k for k in sorted(set(x) | set(y)) if x.get(k) != y.get(k)]
            return f"metrics.csv row {i} (env_step {x.get('env_step')}): {keys[0]} {x.get(keys[0])!r} vs {y.get(keys[0])!r}"
    ca = torch.load(Path(a) / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    cb = torch.load(Path(b) / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    if ca["counters"] != cb["counters"]:
        return f"counters: {ca['counters']} vs {cb['counters']}"
    sa, sb = ca["state_dict"], cb["state_dict"]
    if set(sa) != set(sb):  # different modules (an aux loss, a view count): not the same experiment
        only_a, only_b = sorted(set(sa) - set(sb)), sorted(set(sb) - set(sa))
        side, names = ("A", only_a) if only_a else ("B", only_b)
        return f"parameters: {len(names)} only in {side}, e.g. {names[0]}"
    for key, value in sa.items():
        if not torch.equal(value, sb[key]):
            return f"parameter {key} differs"
    return None


def run_dir_problem(run_dir: str | Path) -> str | None:
    """Why `run_dir` cannot be compared (one line), or None: it needs its metrics.csv and a
    checkpoints/last.ckpt that loads as this project's."""
    from s2r_lightning import rundir

    d = Path(run_dir)
    for need in (d / "metrics.csv", d / "checkpoints" / "last.ckpt"):
        if not need.is_file():
            return f"{str(run_dir)!r} has no {need.relative_to(d)}; allowed: a run directory of s2r-lightning"
    if not rundir.loadable(d / "checkpoints" / "last.ckpt"):
        return f"{str(run_dir)!r}: checkpoints/last.ckpt is not a checkpoint of s2r-lightning (damaged?); allowed: a run directory of s2r-lightning"
    return None


def main(argv: list[str] | None = None) -> None:
    """Exit 0 when the runs are identical, 1 when they differ, 2 on bad input (one line)."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("usage: python -m s2r_lightning.compare RUN_DIR_A RUN_DIR_B", file=sys.stderr)
        raise SystemExit(2)
    for run_dir in args:
        problem = run_dir_problem(run_dir)
        if problem is not None:
            print(f"error: {problem}", file=sys.stderr)
            raise SystemExit(2)
    try:
        diff = first_difference(*args)
    except (OSError, EOFError, RuntimeError, KeyError, ValueError, TypeError, pickle.UnpicklingError) as err:  # a damaged file
        first = (str(err).strip().splitlines() or [""])[0]
        print(f"error: cannot read the runs to compare ({type(err).__name__}: {first}); allowed: two run "
              "directories of s2r-lightning with intact metrics.csv and checkpoints", file=sys.stderr)
        raise SystemExit(2) from None
    if diff is None:
        print(f"identical: {len(metric_rows(args[0]))} metric rows, final parameters and counters")
        raise SystemExit(0)
    print(f"different: {diff}")
    raise SystemExit(1)


if __name__ == "__main__":
    main()
