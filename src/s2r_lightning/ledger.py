"""The results ledger: a few kilobytes per finished run, kept in the repository, so learning
evidence outlives the run directories (checkpoints and replay never enter it).

One entry is a folder `<root>/<task>/<agent>[+<variant>]/<setting>/<precision>/seed_<n>/`:

- `run.json`: identity (task, agent, variant, overrides, setting, precision, seed), budget and
  what was reached (env steps, updates, episodes), the machine (CPU model and flags, or the GPU),
  torch version, git commit, wall time and env steps/s, the date and the exact command.
  `source` says where the numbers come from: `run` (recorded from a run directory by
  `record`), `transcribed` (copied from a published table of an earlier run whose directory is
  gone: evaluation means and stds only) or `reference_implementation` (another project's code
  run outside this repository; its command is recorded, its code never enters the repository).
- `config.yaml`: the run's resolved configuration (runs only), so an entry says what it ran
  even after a default changes.
- `eval.csv`: one row per evaluation, every episode's return when known (the run's own eval.csv).
- `train.csv`: `env_step,return` of every training episode (runs only).
- `diagnostics.csv`: the mean of every logged `train/*` metric (losses and their terms, alpha,
  entropy, gradient norms, S2R's NLLs beside their baselines) over each evaluation interval
  (runs only; s2r_lightning.diagnostics).

When a default changes, `regroup` moves the entries of the old default into a variant group (and
a variant's into the default's), recording the move in their run.json; what they ran stays in
their config.yaml and command.

`read(root)` returns every entry as a `report.RunRecord`, so `make report RUNS=<root>` builds
its tables and curves from the ledger exactly as from run directories.
"""

from __future__ import annotations

import csv
import datetime as dt
import json
import platform
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from s2r_lightning import diagnostics
from s2r_lightning.budget import config_action_repeat, config_ranks, final_step

RUN_JSON = "run.json"
CONFIG_YAML = "config.yaml"
DIAGNOSTICS_CSV = "diagnostics.csv"
#: the final checkpoint evaluated in other background settings: {setting: evaluate's JSON, trimmed}
GENERALISATION_JSON = "generalisation.json"
GENERALISATION_KEYS = ("episode_return_mean", "episode_return_std", "episodes", "returns", "env_step", "seed")
SOURCES = ("run", "transcribed", "reference_implementation")


@dataclass(frozen=True)
class Key:
    """What makes two runs the same experiment (precision aside: it is recorded, not matched)."""

    task: str
    agent: str
    seed: int
    setting: str = "default"
    variant: str = ""  # a named set of overrides ("" = the agent's config as shipped)

    @property
    def label(self) -> str:
        return self.agent + (f"+{self.variant}" if self.variant else "")

    def folder(self, root: Path, precision: str) -> Path:
        return Path(root) / self.task / self.label / self.setting / precision / f"seed_{self.seed}"


@dataclass
class Entry:
    """One ledger entry as read back."""

    path: Path
    meta: dict[str, Any]
    evals: list[dict[str, Any]] = field(default_factory=list)

    @property
    def key(self) -> Key:
        m = self.meta
        return Key(m["task"], m["agent"], int(m["seed"]), m.get("setting", "default"), m.get("variant", ""))

    @property
    def env_steps(self) -> int:
        return int(self.meta.get("env_steps", 0))

    @property
    def ranks(self) -> int:
        """The processes that stepped in lockstep (DDP; 1 for an entry without a config)."""
        cfg = self.config
        return config_ranks(cfg.get("trainer") if cfg else None)

    @property
    def config(self) -> dict[str, Any] | None:
        """The run's resolved configuration (None for an entry without one: a transcribed run)."""
        from omegaconf import OmegaConf

        path = self.path / CONFIG_YAML
        if not path.is_file():
            return None
        cfg = OmegaConf.to_container(OmegaConf.load(path), resolve=True)
        return cfg if isinstance(cfg, dict) else None

    @property
    def generalisation(self) -> dict[str, dict[str, Any]]:
        """{evaluated setting: its result} of the final checkpoint ({} when none was run)."""
        path = self.path / GENERALISATION_JSON
        return json.loads(path.read_text()) if path.is_file() else {}


def git_commit(repo: Path) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True, check=False)
    except OSError:  # no git on this machine
        return None
    return out.stdout.strip() or None


def machine() -> dict[str, Any]:
    """The CPU (model, bf16-relevant flags), the cores this process may use, the GPU if torch sees
    one, and the software."""
    import os

    import torch

    from s2r_lightning.machine import cpu_info

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    info: dict[str, Any] = {"cpu": cpu_info(), "cores": cores, "torch": torch.__version__,
                            "python": platform.python_version()}
    if torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    return info


def machine_token(info: dict[str, Any]) -> str:
    """`machine()`'s CPU model, bf16-relevant flags and GPU as one token without whitespace: what
    a campaign records for each training segment, and what tells two machines apart."""
    cpu = info.get("cpu", {})
    parts = [str(cpu.get("model", "unknown")), ",".join(sorted(cpu.get("flags", []))) or "-"]
    if info.get("gpu"):
        parts.append(str(info["gpu"]))
    return "_".join("/".join(parts).split())


def other_machines(meta: dict[str, Any]) -> int:
    """How many machines other than the recording one (`machine`) trained segments of the run
    (`machines_per_segment`; segments without a record are not counted): its wall time and rates
    then mix machines."""
    if not meta.get("machine"):
        return 0
    here = machine_token(meta["machine"])
    return len({m for m in meta.get("machines_per_segment") or [] if m is not None and m != here})


def csv_rows(path: Path) -> list[dict[str, Any]]:
    """A CSV file's rows as dicts ([] when there is no file)."""
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


eval_rows = csv_rows  # an eval.csv's rows


def train_returns(metrics: Path) -> list[tuple[float, float]]:
    """(env step, return) of every training episode a metrics.csv logged, in order."""
    out = []
    if metrics.is_file():
        with metrics.open(newline="") as f:
            for row in csv.DictReader(f):
                if row.get("train/episode_return") and row.get("env_step"):
                    out.append((float(row["env_step"]), float(row["train/episode_return"])))
    return out


def max_env_step(metrics: Path) -> float:
    """The newest env step a metrics.csv logged (0 when it has none)."""
    steps = 0.0
    if metrics.is_file():
        with metrics.open(newline="") as f:
            for row in csv.DictReader(f):
                if row.get("env_step"):
                    steps = max(steps, float(row["env_step"]))
    return steps


def learning_rate(metrics: Path, window: int | None = None,
                  spans: list[tuple[float, float]] | None = None) -> float | None:
    """A run's undisturbed training rate: the upper quartile of its log rows' env steps per
    second while learning (updates > 0; the random-action warm-up runs several times faster),
    over its last `window` env steps of learning (all of them for None), of the rows in `spans`
    ((lo, hi] env-step intervals; all rows for None). Rows that span a pause, an evaluation or a
    second job on the cores are slower, and the quartile leaves them out as long as they are
    under three quarters of the rows. None without such rows."""
    import statistics

    rows = [(float(r["env_step"]), float(r["perf/env_steps_per_s"])) for r in csv_rows(metrics)
            if r.get("perf/env_steps_per_s") and r.get("env_step") and float(r.get("updates") or 0) > 0]
    if spans is not None:
        rows = [(step, v) for step, v in rows if any(lo < step <= hi for lo, hi in spans)]
    if not rows:
        return None
    recent = [v for step, v in rows if window is None or step >= rows[-1][0] - window]
    rate = statistics.quantiles(recent, n=4, method="inclusive")[2] if len(recent) > 1 else recent[0]
    return rate if rate > 0 else None


def training_wall(run_dir: Path) -> tuple[float | None, float]:
    """(wall seconds of training summed over resumed segments, the last env step) from a run's
    metrics.csv; (None, 0) without one."""
    wall, steps = None, 0.0
    metrics = run_dir / "metrics.csv"
    if metrics.is_file():
        with metrics.open(newline="") as f:
            for row in csv.DictReader(f):
                if row.get("perf/elapsed_s"):
                    wall = max(wall or 0.0, float(row["perf/elapsed_s"]))
                if row.get("env_step"):
                    steps = max(steps, float(row["env_step"]))
    return wall, steps


def record(run_dir: Path, root: Path, key: Key, *, command: list[str], overrides: list[str], repo: Path,
           precision: str, paused_s: float = 0.0, extra: dict[str, Any] | None = None,
           generalisation: dict[str, dict[str, Any]] | None = None) -> Path:
    """Write the ledger entry of the finished run in `run_dir`; return its folder. `paused_s`:
    seconds the run was stopped (SIGSTOP) while training, taken off its wall time.
    `generalisation`: {setting: `python -m s2r_lightning.evaluate`'s JSON} of its final checkpoint.

    The entry is written to a temporary folder and renamed into place, so a kill leaves either
    the whole entry or none (an existing entry for the same key and precision is replaced)."""
    from omegaconf import OmegaConf

    run_dir = Path(run_dir)
    cfg = OmegaConf.load(run_dir / "config.yaml")
    evals = eval_rows(run_dir / "eval.csv")
    if not evals:
        raise ValueError(f"{run_dir}: no eval.csv rows: not a finished run")
    last = evals[-1]
    wall, steps = training_wall(run_dir)
    if wall is not None and 0 < paused_s < wall:  # a pause longer than the training: not during it
        wall -= paused_s
    rate = steps / wall if wall else None
    meta: dict[str, Any] = {
        "source": "run", "task": key.task, "agent": key.agent, "variant": key.variant, "overrides": list(overrides),
        "setting": key.setting, "precision": precision, "seed": key.seed, "budget_env_steps": int(cfg.steps),
        "action_repeat": config_action_repeat(cfg.task), "env_steps": int(float(last["env_step"])),
        "updates": int(float(last["updates"])), "episodes": int(float(last["episodes"])),
        "final_return": float(last["return_mean"]), "wall_s": wall, "env_steps_per_s": rate, "paused_s": paused_s,
        "learning_env_steps_per_s": learning_rate(run_dir / "metrics.csv"),
        "date": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d"), "git_commit": git_commit(repo),
        "machine": machine(), "command": " ".join(command),
    }
    meta.update(extra or {})
    dest = key.folder(root, precision)
    tmp = dest.with_name(dest.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    shutil.copyfile(run_dir / "eval.csv", tmp / "eval.csv")
    shutil.copyfile(run_dir / "config.yaml", tmp / CONFIG_YAML)
    train = train_returns(run_dir / "metrics.csv")
    with (tmp / "train.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_step", "return"])
        w.writerows([int(s), f"{r:.6g}"] for s, r in train)
    edges = [float(r["env_step"]) for r in evals]
    diagnostics.write(tmp / DIAGNOSTICS_CSV, diagnostics.window_means(run_dir / "metrics.csv", edges))
    if generalisation:
        trimmed = {k: {f: v[f] for f in GENERALISATION_KEYS if f in v} for k, v in generalisation.items()}
        (tmp / GENERALISATION_JSON).write_text(json.dumps(trimmed, indent=1, sort_keys=True) + "\n")
    (tmp / RUN_JSON).write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")
    if dest.exists():  # renamed aside first: a kill while deleting it must not leave half an entry
        old = dest.with_name(dest.name + ".old")
        shutil.rmtree(old, ignore_errors=True)
        dest.rename(old)
        tmp.rename(dest)
        shutil.rmtree(old)
    else:
        tmp.rename(dest)
    return dest


def regroup(entry: Entry, root: Path, *, variant: str, overrides: list[str], why: str) -> Path:
    """Move `entry` into the group of `variant` ("" = its agent as shipped) with `overrides`, when a
    default changed and the runs of the old default become a variant (or a variant becomes the
    default): its numbers, config.yaml and command stay as recorded; run.json gets the new variant
    and overrides and appends {from, why, date} to its `regrouped` list. Returns the new folder.
    Refused (ValueError) where an entry of the new key and precision already exists."""
    meta = dict(entry.meta)
    old_label = entry.key.label
    meta["regrouped"] = [*meta.get("regrouped", []), {
        "from": {"variant": meta.get("variant", ""), "overrides": list(meta.get("overrides", []))}, "why": why,
        "date": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d")}]
    meta["variant"], meta["overrides"] = variant, list(overrides)
    new = Entry(entry.path, meta, entry.evals)
    dest = new.key.folder(root, str(meta.get("precision")))
    if dest.exists():
        raise ValueError(f"{dest}: an entry of {new.key.label} seed {new.key.seed} in this precision is there already; "
                         f"{old_label}'s entry {entry.path} is left where it is")
    dest.parent.mkdir(parents=True, exist_ok=True)
    (entry.path / RUN_JSON).write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")
    entry.path.rename(dest)
    for folder in entry.path.parents:  # the emptied group folders (never `root` or above)
        if folder == Path(root) or Path(root) not in folder.parents or any(folder.iterdir()):
            break
        folder.rmdir()
    return dest


def entries(root: Path) -> list[Entry]:
    """Every entry under `root` (folders holding run.json), sorted by path."""
    out = []
    for meta_path in sorted(Path(root).rglob(RUN_JSON)):
        if meta_path.parent.name.endswith((".tmp", ".old")):
            continue  # a write a kill interrupted, or the entry it replaces
        meta = json.loads(meta_path.read_text())
        out.append(Entry(meta_path.parent, meta, eval_rows(meta_path.parent / "eval.csv")))
    return out


def find(root: Path, key: Key, budget: int, precision: str | None = None) -> Entry | None:
    """The entry that satisfies `key` at `budget` env steps (any precision unless one is named)."""
    for e in entries(root):
        if e.key != key or (precision is not None and e.meta.get("precision") != precision):
            continue
        if e.env_steps >= final_step(budget, int(e.meta.get("action_repeat", 1)), e.ranks):
            return e
    return None
