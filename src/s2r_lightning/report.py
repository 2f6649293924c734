"""Run directories -> the paper's Table 1, learning curves and aggregate scores.

    python -m s2r_lightning.report RUNS [--out OUT] [--columns 100000 500000]
    make report RUNS=runs [OUT=report]

Scans every run directory under RUNS (a folder holding config.yaml and metrics.csv) and every
results-ledger entry (a folder holding run.json: s2r_lightning.ledger), groups the runs by
(task, agent[+variant], setting) and writes OUT/report.md with:

- a Table-1-style table: at each column (100k and 500k env steps by default) the mean +- standard
  error of the deterministic evaluation over seeds and the number of seeds, with the paper's
  published mean +- std beside it (`published_scores.json`, shipped in the package); the standard
  error is the sample standard deviation (n - 1) over sqrt(n). A run's value at a column is its
  evaluation at that env step (the nearest within one policy step: a periodic evaluation fires
  at the first policy step past the multiple, and a budget that is not a multiple of the action
  repeat ends just short of it). Runs that have not reached a column
  are listed by name with the env step they reached and their budget, never silently dropped
  (the docs and the README list those that stopped short of their own budget);
- learning curves, one PNG per task (`curves_<task>.png`, mean +- s.e. over seeds, one line per
  agent / setting, drawn at the evaluation steps every one of its seeds has, so a line never
  changes the seeds it averages; the published 100k / 500k points marked) and one grid of all tasks;
- per group and column: the values per seed (with each run's precision), the IQM over seeds with
  a 95 % bootstrap CI (rliable: scipy's trim_mean(0.25), which drops floor(n/4) seeds at each end;
  shown from MIN_IQM_SEEDS seeds, as with fewer it trims nothing; at 4 seeds its percentile
  interval is still the seeds' range, from 5 it is narrower), and, for every agent with a `rad` group on the same task and
  setting, the paired-by-seed difference (agent minus RAD: mean +- s.e. of the per-seed
  differences, and in how many seeds the agent is ahead; RAD's run of a seed in the agent's
  precision where it has one); for a variant group (`agent+variant`) also the paired difference to
  its own agent (variant minus agent), the A/B it exists for; every pair is listed with both
  values and their precisions, so each paired figure can be rebuilt from the page. A seed with runs in several precisions counts once per column:
  the group's most common precision is taken among its runs that reached the column. A run
  directory under a folder named `<agent>+<variant>` (the campaign's layout) is in that group;
- with at least two tasks: aggregate scores per column with rliable (IQM of returns / 1000 with
  95 % stratified-bootstrap confidence intervals; agents need runs on every task, the seeds
  counted as in the table, the first min-over-tasks of them) and performance profiles
  (`profiles_<column>.png`). Every bootstrap is seeded, each agent's on its own: the same ledger
  gives the same report, and adding an agent leaves the others' intervals as they were.

Evaluations with a non-finite return are left out of a run's curve (the run then reached its last
finite evaluation). One seed has no standard error and no confidence interval: shown as `-`.

The last printed line is one JSON object with the table's figures.
"""

from __future__ import annotations

import csv
import json
import math
import statistics
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from s2r_lightning.errors import ConfigError, OneLineParser

PUBLISHED = Path(__file__).with_name("published_scores.json")
DMC_MAX_RETURN = 1000.0


@dataclass
class RunRecord:
    """One run directory's identity and its evaluation curve."""

    path: Path
    task: str
    agent: str
    setting: str
    seed: int
    action_repeat: int
    evals: dict[float, float] = field(default_factory=dict)  # env_step -> mean eval return
    precision: str = "?"
    source: str = "run"  # run | transcribed | reference_implementation (ledger entries)
    date: str = ""
    meta: dict[str, Any] = field(default_factory=dict)  # a ledger entry's run.json
    generalisation: dict[str, dict[str, Any]] = field(default_factory=dict)  # setting -> final checkpoint's result
    episodes: int | None = None  # episodes per evaluation (None: not recorded)
    budget: int | None = None  # the env steps the run was to train (None: not recorded)
    settings: dict[str, Any] | None = None  # experiment_settings of its config (None: not recorded)
    ranks: int = 1  # processes stepping in lockstep (DDP): the total env step moves by ranks x repeat

    @property
    def stride(self) -> int:
        """Total env steps of one policy step of every rank: how far apart two steps of the run lie."""
        return self.action_repeat * self.ranks

    @property
    def group(self) -> tuple[str, str, str]:
        return self.task, self.agent, self.setting

    @property
    def reached(self) -> float:
        return max(self.evals, default=0.0)

    def at(self, step: float) -> float | None:
        """The evaluation at `step`, or None: the nearest within one policy step either side (a
        periodic evaluation fires at the first policy step at or past a multiple of its cadence;
        a budget that is not a multiple of the action repeat ends just short of it)."""
        hits = [s for s in self.evals if abs(s - step) < self.stride]
        return self.evals[min(hits, key=lambda s: (abs(s - step), -s))] if hits else None

    def meant_to_reach(self, step: int) -> bool:
        """Whether the run's budget reaches `step` (within one policy step; True when unknown)."""
        return self.budget is None or self.budget > step - self.stride

    def shortfall(self) -> str:
        """'<path> (at <env step> of <budget>)': where a run that has not reached a column stopped."""
        of = f" of {self.budget}" if self.budget is not None else ""
        return f"{self.path} (at {int(self.reached)}{of})"


def read_curve(metrics: Path) -> dict[float, float]:
    """env_step -> eval/episode_return from a metrics.csv (rows without an evaluation skipped)."""
    out: dict[float, float] = {}
    with metrics.open(newline="") as f:
        for row in csv.DictReader(f):
            if row.get("eval/episode_return") and row.get("env_step"):
                value = float(row["eval/episode_return"])
                if math.isfinite(value):  # a non-finite return is no score
                    out[float(row["env_step"])] = value
    return dict(sorted(out.items()))


def scan(root: Path) -> list[RunRecord]:
    """Every run directory (config.yaml + metrics.csv) and ledger entry (run.json) under `root`,
    sorted by group and seed."""
    from omegaconf import OmegaConf

    from s2r_lightning import ledger
    from s2r_lightning.budget import config_action_repeat, config_ranks

    runs = []
    for config in sorted(root.rglob("config.yaml")):
        d = config.parent
        if not (d / "metrics.csv").is_file() or (d / ledger.RUN_JSON).is_file() or any(p.startswith("abandoned_start") for p in d.parts):
            continue  # not a run directory (a ledger entry keeps its run's config.yaml too)
        cfg = OmegaConf.load(config)
        repeat = config_action_repeat(cfg.task)
        agent = str(cfg.agent.name)
        # a folder named <agent>+<variant> above the run (the campaign's layout) is its group
        label = next((part for part in reversed(d.relative_to(root).parts) if part.startswith(agent + "+")), agent)
        episodes = OmegaConf.select(cfg, "eval.episodes", default=None)
        budget = OmegaConf.select(cfg, "steps", default=None)
        runs.append(RunRecord(d, str(cfg.task.name), label, str(cfg.setting.name), int(cfg.seed),
                              int(repeat), read_curve(d / "metrics.csv"),
                              precision=str(OmegaConf.select(cfg, "trainer.precision", default="?")),
                              episodes=int(episodes) if episodes is not None else None,
                              budget=int(budget) if budget is not None else None,
                              settings=experiment_settings(OmegaConf.to_container(cfg, resolve=True)),
                              ranks=config_ranks(cfg.get("trainer"))))
    for e in ledger.entries(root):
        m, conf = e.meta, e.config
        evals = {float(r["env_step"]): float(r["return_mean"]) for r in e.evals
                 if r.get("return_mean") and math.isfinite(float(r["return_mean"]))}
        counts = {int(float(r["n_episodes"])) for r in e.evals if r.get("n_episodes")}
        runs.append(RunRecord(e.path, m["task"], e.key.label, m.get("setting", "default"), int(m["seed"]),
                              int(m.get("action_repeat", 1)), dict(sorted(evals.items())),
                              precision=str(m.get("precision", "?")), source=str(m.get("source", "run")),
                              date=str(m.get("date", "")), meta=m, generalisation=e.generalisation,
                              episodes=max(counts) if len(counts) == 1 else None,
                              budget=int(m["budget_env_steps"]) if m.get("budget_env_steps") else None,
                              settings=experiment_settings(conf), ranks=config_ranks(conf.get("trainer") if conf else None)))
    return sorted(runs, key=lambda r: (r.group, r.seed, str(r.path)))


#: the config sections that define the experiment; the rest (trainer, logger, checkpoint, paths)
#: say how it was run, and seed and precision are columns of their own
EXPERIMENT_SECTIONS = ("task", "agent", "setting", "env", "replay", "steps")


def experiment_settings(cfg: Any) -> dict[str, Any] | None:
    """{dotted key: value} of a resolved config's experiment sections (None without a config)."""
    if not isinstance(cfg, dict):
        return None
    out: dict[str, Any] = {}

    def walk(prefix: str, value: Any) -> None:
        if isinstance(value, dict):
            for k, v in value.items():
                walk(f"{prefix}.{k}", v)
        else:
            out[prefix] = value

    for section in EXPERIMENT_SECTIONS:
        if section in cfg:
            walk(section, cfg[section])
    return out


def config_differences(runs: list[RunRecord]) -> list[str]:
    """One line per group whose counted runs did not all run the same experiment: each setting
    they all record that differs, with the seeds of each value (`agent.share_next_crop: false
    (s1, s2), true (s3)`). Keys only some configs have (the schema grew) and runs without a
    recorded config (transcribed) are left out. [] when every group is uniform."""
    lines = []
    for group in sorted({r.group for r in runs}):
        known = [r for r in one_per_seed([r for r in runs if r.group == group]) if r.settings is not None]
        if len(known) < 2:
            continue
        shared = set.intersection(*(set(r.settings or {}) for r in known))
        diffs = []
        for key in sorted(shared):
            seeds: dict[str, list[int]] = {}
            for r in known:
                seeds.setdefault(json.dumps((r.settings or {})[key]), []).append(r.seed)
            if len(seeds) > 1:
                diffs.append(f"`{key}`: " + ", ".join(f"{v} ({', '.join(f's{s}' for s in ss)})" for v, ss in seeds.items()))
        if diffs:
            lines.append(f"- {' / '.join(group)}: " + "; ".join(diffs))
    return lines


def unchecked_configs(runs: list[RunRecord]) -> list[str]:
    """Per group, the counted seeds whose run recorded no config (transcribed, or from before the
    ledger kept it): config_differences cannot compare them. `task / agent / setting: s1 (source,
    date), ...`; [] when every counted run has its config."""
    lines = []
    for group in sorted({r.group for r in runs}):
        blind = [r for r in one_per_seed([r for r in runs if r.group == group]) if r.settings is None]
        if blind:
            lines.append(" / ".join(group) + ": " + ", ".join(
                f"s{r.seed} ({r.source}{', ' + r.date if r.date else ''})" for r in blind))
    return lines


def one_per_seed(members: list[RunRecord], among: list[RunRecord] | None = None) -> list[RunRecord]:
    """One run per seed: where a seed has runs in several precisions, the group's most common
    precision wins (then the newest date), so every seed counts once. `among`: choose from these
    runs only (those that reached a column), the precisions still counted over all members."""
    counts: dict[str, int] = {}
    for r in members:
        counts[r.precision] = counts.get(r.precision, 0) + 1
    best: dict[int, RunRecord] = {}
    for r in members if among is None else among:
        cur = best.get(r.seed)
        if cur is None or (counts[r.precision], r.date) > (counts[cur.precision], cur.date):
            best[r.seed] = r
    return [best[s] for s in sorted(best)]


#: the fewest seeds the table shows an IQM for: below 4, trim_mean(0.25) trims nothing (the IQM is
#: the mean). The 95 % percentile interval of the bootstrap is the seeds' range up to 4 seeds (a
#: resample with 3 of its 4 draws the lowest seed has probability 13/256 > 2.5 %), narrower from 5
MIN_IQM_SEEDS = 4


def iqm_ci(values: list[float], reps: int = 2000, seed: int = 0) -> tuple[float, float | None, float | None]:
    """(IQM, 95 % CI low, high) of one group's per-seed values (rliable: interquartile mean,
    percentile bootstrap over seeds). One value: that value and no interval (None, None)."""
    import numpy as np

    if len(values) == 1:
        return values[0], None, None
    from rliable import metrics

    scores = {"g": np.asarray(values, dtype=float)[:, None]}  # (runs, 1 task)
    point, ci = seeded_interval_estimates(scores, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=reps, seed=seed)
    return float(point["g"][0]), float(ci["g"][0][0]), float(ci["g"][1][0])


def seeded_interval_estimates(scores: dict[str, Any], func: Any, reps: int, seed: int = 0) -> tuple[Any, Any]:
    """rly.get_interval_estimates, reproducible: rliable's StratifiedBootstrap draws its resamples
    from numpy's global generator whatever random_state it is given, so that generator is seeded
    for the call and put back after it (a caller's own numpy stream is left as it was)."""
    import numpy as np
    from rliable import library as rly

    state = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():  # arch's notice about random_state
            warnings.simplefilter("ignore", FutureWarning)
            return rly.get_interval_estimates(scores, func, reps=reps, random_state=np.random.RandomState(seed))
    finally:
        np.random.set_state(state)


def by_precision(runs: list[RunRecord], step: int) -> dict[int, dict[str, float]]:
    """{seed: {precision: evaluation at `step`}} of the runs that reached it (the newest run where a
    seed has two in one precision)."""
    out: dict[int, dict[str, float]] = {}
    for r in sorted(runs, key=lambda r: r.date):
        v = r.at(step)
        if v is not None:
            out.setdefault(r.seed, {})[r.precision] = v
    return out


def paired(vals: dict[int, float], base: dict[int, float]) -> dict[str, Any] | None:
    """Per-seed difference vals - base over the seeds both have: mean, s.e., n, ahead."""
    seeds = sorted(set(vals) & set(base))
    if not seeds:
        return None
    diffs = [vals[s] - base[s] for s in seeds]
    mean, se = mean_se(diffs)
    return {"seeds": seeds, "mean": mean, "se": se, "n": len(seeds), "ahead": sum(d > 0 for d in diffs)}


def published() -> dict[str, Any]:
    return json.loads(PUBLISHED.read_text())


def published_score(task: str, agent: str, steps: int = 100000) -> tuple[float, float] | None:
    """(mean, std) of `agent` on `task` at `steps` in the shipped table (default setting), or None
    where the table has no such entry. The one source for every benchmark's published column."""
    entry = published()["scores"].get(str(steps), {}).get(task, {}).get(agent)
    return (float(entry[0]), float(entry[1])) if entry else None


def mean_se(values: list[float]) -> tuple[float, float | None]:
    """(mean, standard error with ddof 1); one value has no standard error: None."""
    mean = statistics.fmean(values)
    return mean, (statistics.stdev(values) / math.sqrt(len(values)) if len(values) > 1 else None)


def summarise(runs: list[RunRecord], columns: list[int], reps: int = 2000) -> dict[str, Any]:
    """Per group and column: values per seed, mean, s.e., IQM + CI, n, the paired difference to
    RAD, and the runs that fall short."""
    pub = published()["scores"]
    out: dict[str, Any] = {}
    for group in sorted({r.group for r in runs}):
        task, agent, setting = group
        group_runs = [r for r in runs if r.group == group]
        entry: dict[str, Any] = {"task": task, "agent": agent, "setting": setting, "columns": {},
                                 "sources": sorted({r.source for r in one_per_seed(group_runs)})}
        for c in columns:
            # per column: a seed counts with a run that reached it, whichever of its runs that is
            hits = [(r, r.at(c)) for r in one_per_seed(group_runs, among=[r for r in group_runs if r.at(c) is not None])]
            vals = {r.seed: float(v) for r, v in hits if v is not None}
            missing = [r for r in one_per_seed(group_runs) if r.seed not in vals]
            col: dict[str, Any] = {"values": vals, "precision": {r.seed: r.precision for r, _ in hits},
                                   "transcribed": sorted(r.seed for r, _ in hits if r.source == "transcribed"), "n": len(vals),
                                   "not_reached": [r.shortfall() for r in missing],
                                   "short_of_budget": [r.shortfall() for r in missing if r.meant_to_reach(c)],
                                   "by_precision": by_precision(group_runs, c)}
            if vals:
                col["mean"], col["se"] = mean_se(list(vals.values()))
                col["iqm"], col["iqm_lo"], col["iqm_hi"] = (
                    iqm_ci(list(vals.values()), reps=reps) if len(vals) >= MIN_IQM_SEEDS else (None, None, None))
            p = pub.get(str(c), {}).get(task, {}).get(agent.split("+")[0]) if setting == "default" and "+" not in agent else None
            col["published"] = p
            entry["columns"][str(c)] = col
        out["/".join(group)] = entry
    for e in out.values():  # paired by seed against RAD of the same task and setting
        rad = out.get(f"{e['task']}/rad/{e['setting']}")
        # a variant (agent+variant) also against its own agent: the A/B the variant exists for
        base = out.get(own_agent_key(e))
        for c, col in e["columns"].items():
            col["vs_rad"] = None if rad is None or e["agent"] == "rad" else paired(col["values"], partner_values(rad["columns"][c], col))
            col["vs_base"] = None if base is None else paired(col["values"], partner_values(base["columns"][c], col))
    return out


def own_agent_key(e: dict[str, Any]) -> str:
    """The summary key of a variant group's own agent (`s2r+independent_crop` -> `s2r`); "" for a plain agent."""
    return f"{e['task']}/{e['agent'].split('+')[0]}/{e['setting']}" if "+" in e["agent"] else ""


def partner_values(base: dict[str, Any], col: dict[str, Any]) -> dict[int, float]:
    """{seed: value} of the base group's column to pair `col` with: the base's run of a seed in
    the precision of `col`'s run where it has one, else the base's counted run."""
    return {s: base["by_precision"].get(s, {}).get(col["precision"].get(s, ""), v) for s, v in base["values"].items()}


def partner_precision(base: dict[str, Any], col: dict[str, Any], seed: int) -> str:
    """The precision of the base's run that partner_values pairs with `col`'s run of `seed`."""
    own = col["precision"].get(seed, "")
    return own if own in base["by_precision"].get(seed, {}) else base["precision"][seed]


PRECISION_MARK = {"32-true": "f", "bf16-mixed": "b"}


def _pm(mean: float, se: float | None, n: int, sign: bool = False) -> str:
    """'mean ± s.e.'; one seed has no standard error: 'mean ± -'."""
    m = f"{mean:+.0f}" if sign else f"{mean:.0f}"
    return f"{m} ± {se:.0f}" if n > 1 and se is not None else f"{m} ± -"


def _iqm_cell(col: dict[str, Any]) -> str:
    """'IQM [lo, hi]'; fewer than MIN_IQM_SEEDS seeds: '- (n < 4)'."""
    if col["iqm"] is None:
        return f"- (n < {MIN_IQM_SEEDS})"
    return f"{col['iqm']:.0f} [{col['iqm_lo']:.0f}, {col['iqm_hi']:.0f}]"


def _mark(precision: str) -> str:
    return PRECISION_MARK.get(precision, "?")


def _seed_cell(col: dict[str, Any]) -> str:
    copied = set(col.get("transcribed", ()))
    return ", ".join(f"{v:.0f}{_mark(col['precision'][s])}{'t' if s in copied else ''}"
                     for s, v in sorted(col["values"].items()))


def table_lines(summary: dict[str, Any], columns: list[int], short: str = "not_reached") -> list[str]:
    """The Markdown table: per group and column, mean ± s.e. (n), IQM [95 % CI], the per-seed
    values (f = 32-true, b = bf16-mixed), the paired difference to RAD and the published score;
    below it the runs not in a column's figures: `short` "not_reached" (every one) or
    "short_of_budget" (those whose budget reaches the column)."""
    head = "| task | agent | setting | " + " | ".join(
        f"{k}k mean ± s.e. (n) | {k}k IQM [95 % CI] | {k}k per seed | {k}k minus RAD, paired (ahead) | {k}k published (its step unit: see Caution)"
        for k in (c // 1000 for c in columns)) + " |"
    lines = [head, "|" + "---|" * (3 + 5 * len(columns))]
    for e in summary.values():
        if not any(e["columns"][str(c)]["n"] for c in columns):
            continue
        agent = e["agent"] + (" (RAD's own code)" if e["sources"] == ["reference_implementation"] else "")
        cells = [e["task"], agent, e["setting"]]
        for c in columns:
            col = e["columns"][str(c)]
            if col["n"]:
                cells += [f"{_pm(col['mean'], col['se'], col['n'])} ({col['n']})",
                          _iqm_cell(col), _seed_cell(col)]
                d = col.get("vs_rad")
                cells.append(f"{_pm(d['mean'], d['se'], d['n'], sign=True)} ({d['ahead']}/{d['n']})" if d else "-")
            else:
                cells += ["not reached", "-", "-", "-"]
            cells.append(f"{col['published'][0]:.0f} ± {col['published'][1]:.0f}" if col["published"] else "-")
        lines.append("| " + " | ".join(cells) + " |")
    missing = [(e, c, s) for e in summary.values() for c in columns for s in e["columns"][str(c)][short]]
    if missing:
        what = "have not reached a column" if short == "not_reached" else "stopped short of their budget"
        lines += ["", f"Runs that {what} (not in its figures):", ""]
        lines += [f"- {c // 1000}k, {e['task']} / {e['agent']} / {e['setting']}: {s}" for e, c, s in missing]
    return lines


def pair_lines(summary: dict[str, Any], columns: list[int], against: str) -> list[str]:
    """Every paired figure with its pairs: per group and column, each seed's value and its
    partner's (precision marked: f = 32-true, b = bf16-mixed), and the difference (mean ± s.e. of
    the per-seed differences, seeds ahead). `against`: "rad" (every agent against RAD of its task
    and setting) or "base" (a variant `agent+variant` against its own agent). [] when none."""
    rows = []
    for e in summary.values():
        base = summary.get(f"{e['task']}/rad/{e['setting']}" if against == "rad" else own_agent_key(e))
        for c in columns:
            col = e["columns"][str(c)]
            d = col.get("vs_rad" if against == "rad" else "vs_base")
            if base is None or not d:
                continue
            bcol = base["columns"][str(c)]
            partner = partner_values(bcol, col)
            per = ", ".join(f"s{s}: {col['values'][s]:.0f}{_mark(col['precision'][s])} vs "
                            f"{partner[s]:.0f}{_mark(partner_precision(bcol, col, s))}" for s in d["seeds"])
            rows.append(f"| {e['task']} | {e['agent']} | {base['agent']} | {e['setting']} | {c // 1000}k | {per} | "
                        f"{_pm(d['mean'], d['se'], d['n'], sign=True)} ({d['ahead']} of {d['n']}) |")
    if not rows:
        return []
    return ["| task | agent | against | setting | env steps | per seed: agent vs against | agent minus against, paired (seeds ahead) |",
            "|---|---|---|---|---|---|---|", *rows]


def variant_lines(summary: dict[str, Any], columns: list[int]) -> list[str]:
    """The variant A/Bs: pair_lines against each variant's own agent."""
    return pair_lines(summary, columns, against="base")


def summary_lines(summary: dict[str, Any], column: int) -> list[str]:
    """A short table for the README: mean ± s.e. (n) at one column and the paired gap to RAD."""
    k = column // 1000
    lines = [f"| task | agent | setting | {k}k env steps: mean ± s.e. (seeds) | minus RAD, paired by seed (seeds ahead; RAD's run in the agent's precision where it has one) |",
             "|---|---|---|---|---|"]
    for e in summary.values():
        col = e["columns"][str(column)]
        if not col["n"]:
            continue
        d = col.get("vs_rad")
        agent = e["agent"] + (" (RAD's own code)" if e["sources"] == ["reference_implementation"] else "")
        lines.append(f"| {e['task']} | {agent} | {e['setting']} | {_pm(col['mean'], col['se'], col['n'])} ({col['n']}) | "
                     + (f"{_pm(d['mean'], d['se'], d['n'], sign=True)} ({d['ahead']} of {d['n']})" if d else "-") + " |")
    lines += ["", "s.e.: the sample standard deviation (n - 1) over the square root of n; every pair behind the "
              "paired column (both values, their precisions) is listed with the full tables."]
    short = [s for e in summary.values() for s in e["columns"][str(column)]["short_of_budget"]]
    if short:
        lines += ["", f"Not in these figures, stopped short of their budget: {'; '.join(short)}."]
    return lines


def runs_lines(runs: list[RunRecord]) -> list[str]:
    """Per ledger run: where its numbers come from, machine, date, the jobs that shared the machine,
    wall time, env steps/s over it and while learning (evaluations, pauses and interference left
    out, where recorded)."""
    from s2r_lightning import ledger

    lines = ["| task / agent / setting | seed | precision | source | env steps | date | commit | machine | jobs on the cores "
             "| wall min | env steps/s | learning env steps/s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    unpaused = False
    for r in runs:
        m = r.meta
        if not m:
            continue
        mach = m.get("machine", {})
        cpu = mach.get("cpu", {})
        flags = cpu.get("flags", [])
        native = " (AMX)" if "amx_bf16" in flags else " (AVX512-BF16)" if "avx512_bf16" in flags else ""
        where = mach.get("gpu") or f"{cpu.get('model', '?')}{native}" + (f", {mach['cores']} cores" if mach.get("cores") else "")
        if others := ledger.other_machines(m):  # resumed elsewhere: the wall time and rates mix them
            where += f" (+{others} other)"
        wall = f"{m['wall_s'] / 60:.0f}" if m.get("wall_s") else "-"
        rate = f"{m['env_steps_per_s']:.1f}" if m.get("env_steps_per_s") else "-"
        learning = f"{m['learning_env_steps_per_s']:.1f}" if m.get("learning_env_steps_per_s") else "-"
        if m.get("wall_s") and m.get("source") == "run" and "paused_s" not in m:
            wall, rate, unpaused = wall + " *", rate + " *", True
        lines.append(f"| {r.task} / {r.agent} / {r.setting} | {r.seed} | {r.precision} | {r.source} | {m.get('env_steps', '?')} | "
                     f"{r.date} | {commit_cell(m)} | {where} | {jobs_cell(m)} | {wall} | {rate} | {learning} |")
    if unpaused:
        lines += ["", "\\* recorded before the campaign counted its pauses: the wall time includes time the run "
                  "was paused (SIGSTOP), so it overstates the cost."]
    return lines


def commit_cell(meta: dict[str, Any]) -> str:
    """The code a run trained with: its last segment's commit (12 characters, `+dirty` kept), and
    `(+k)` when its segments ran k other commits; `-` unrecorded (a transcribed run)."""
    last = meta.get("git_commit")
    if not last:
        return "-"
    others = {c for c in meta.get("git_commits") or [] if c and c != last}
    short = last[:12] + ("+dirty" if str(last).endswith("+dirty") else "")
    return short + (f" (+{len(others)})" if others else "")


def jobs_cell(meta: dict[str, Any]) -> str:
    """How many campaign jobs shared the machine while a run trained: `1`, `2`, or `1-2` when its
    segments differed (`jobs_at_a_time_per_segment`, unknown segments left out); `-` unrecorded."""
    known = sorted({int(n) for n in meta.get("jobs_at_a_time_per_segment") or [] if n is not None})
    if not known and meta.get("jobs_at_a_time"):
        known = [int(meta["jobs_at_a_time"])]
    if not known:
        return "-"
    return str(known[0]) if len(known) == 1 else f"{known[0]}-{known[-1]}"


#: S2R's joint predictor on the next latent: its NLL, the NLL of predicting the targets' batch mean
#: in the predictor's own family (what ignoring z and a scores), explained variance, target variance
NEXT_LATENT = {"nll": "train/s2r/joint_nll_latent", "marginal": "train/s2r/joint_nll_latent_marginal",
               "r2": "train/s2r/joint_nll_latent_r2", "target_var": "train/s2r/target_var"}


def run_diagnostics(r: RunRecord) -> list[dict[str, float]]:
    """The run's diagnostics per evaluation interval: a ledger entry's diagnostics.csv, or computed
    from a run directory's metrics.csv ([] for transcribed entries, which have neither)."""
    from s2r_lightning import diagnostics, ledger

    if r.meta:
        return diagnostics.read(r.path / ledger.DIAGNOSTICS_CSV)
    edges = sorted({float(row["env_step"]) for row in ledger.eval_rows(r.path / "eval.csv")} | set(r.evals))
    return diagnostics.window_means(r.path / "metrics.csv", edges)


def next_latent_lines(runs: list[RunRecord]) -> list[str]:
    """Per run with S2R's next-latent diagnostics: the first and last evaluation interval's latent
    NLL, its marginal baseline and the gap (baseline minus NLL, nats per sample: above 0 the
    predictor beats predicting the batch mean), with R^2 and the target variance. [] when none."""
    rows = []
    for r in runs:
        wins = [w for w in run_diagnostics(r) if NEXT_LATENT["nll"] in w and NEXT_LATENT["marginal"] in w]
        if not wins:
            continue
        cells = []
        for w in (wins[0], wins[-1]):
            gap = w[NEXT_LATENT["marginal"]] - w[NEXT_LATENT["nll"]]
            r2 = f"{w[NEXT_LATENT['r2']]:.2f}" if NEXT_LATENT["r2"] in w else "-"
            var = f"{w[NEXT_LATENT['target_var']]:.3f}" if NEXT_LATENT["target_var"] in w else "-"
            cells.append(f"{int(w['env_step']) // 1000}k | {w[NEXT_LATENT['nll']]:.2f} | {w[NEXT_LATENT['marginal']]:.2f} | "
                         f"{gap:+.2f} | {r2} | {var}")
        rows.append(f"| {r.task} / {r.agent} / {r.setting} | {r.seed} | {cells[0]} | {cells[1]} |")
    if not rows:
        return []
    head = "interval | NLL | marginal | gap | R² | target var"
    return ["| run | seed | " + head + " (first) | " + head + " (last) |",
            "|---|---|" + "---|" * 12, *rows]


def generalisation_lines(runs: list[RunRecord]) -> list[str]:
    """Per task / agent / training setting with final-checkpoint evaluations in other settings: the
    last evaluation during training (in the training setting) and each evaluated setting, mean ±
    s.e. over seeds with the per-seed values. [] when no run has any."""
    groups = sorted({r.group for r in runs if r.generalisation})
    if not groups:
        return []
    order = ["default", "image", "video"]
    settings = sorted({s for r in runs for s in r.generalisation}, key=lambda s: (order.index(s) if s in order else 9, s))

    def cell(values: dict[int, float]) -> str:
        if not values:
            return "-"
        mean, se = mean_se(list(values.values()))
        per = ", ".join(f"s{k}: {v:.0f}" for k, v in sorted(values.items()))
        return f"{_pm(mean, se, len(values))} ({per})"

    lines = ["| task | agent | trained on | env steps | last evaluation in training | "
             + " | ".join(f"final checkpoint on {s}" for s in settings) + " |",
             "|---|---|---|---|---|" + "---|" * len(settings)]
    for group in groups:
        members = one_per_seed([r for r in runs if r.group == group and r.generalisation])
        last = {r.seed: r.evals[max(r.evals)] for r in members if r.evals}
        cols = [cell({r.seed: float(r.generalisation[s]["episode_return_mean"]) for r in members if s in r.generalisation})
                for s in settings]
        # each seed's final checkpoint is at its own last evaluation: name the steps where they differ
        steps = {r.seed: int(max(r.evals)) for r in members if r.evals}
        at = (f"{next(iter(set(steps.values()))):,}" if len(set(steps.values())) == 1
              else ", ".join(f"s{k}: {v:,}" for k, v in sorted(steps.items())) or "-")
        lines.append(f"| {group[0]} | {group[1]} | {group[2]} | {at} | {cell(last)} | " + " | ".join(cols) + " |")
    return lines


def write_block(path: Path, name: str, lines: list[str]) -> None:
    """Replace what stands between `<!-- name:begin -->` and `<!-- name:end -->` in `path`."""
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    text = path.read_text()
    if begin not in text or end not in text or text.index(begin) > text.index(end):
        raise ConfigError(f"{path} has no '{begin}' ... '{end}' block to write into; allowed: a Markdown file with that block")
    head, rest = text.split(begin, 1)
    tail = rest.split(end, 1)[1]
    # through a temporary file: a failed write (a full disk) leaves the document as it was
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(head + begin + "\n" + "\n".join(lines).strip("\n") + "\n" + end + tail)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


def common_curve(runs: list[RunRecord]) -> tuple[list[float], Any, Any]:
    """(xs, mean, s.e.) over `runs` at the evaluation steps every one of them has (steps within
    one policy step of each other are one point, named by the largest): a mean never changes the
    seeds it averages, and a group stops at its shortest run. One run: s.e. 0."""
    import numpy as np

    if not runs:
        return [], np.array([]), np.array([])
    repeat = max(r.stride for r in runs)
    points: list[float] = []
    for x in sorted({x for r in runs for x in r.evals}):
        if points and x - points[-1] < repeat:
            points[-1] = x
        else:
            points.append(x)
    xs = [x for x in points if all(r.at(x) is not None for r in runs)]
    ys = np.array([[r.at(x) for r in runs] for x in xs], dtype=float).reshape(len(xs), len(runs))
    mean = ys.mean(1)
    se = ys.std(1, ddof=1) / math.sqrt(len(runs)) if len(runs) > 1 else np.zeros(len(xs))
    return xs, mean, se


def plot_curves(ax: Any, runs: list[RunRecord], task: str, columns: list[int]) -> None:
    """One task's panel: mean +- s.e. over seeds per (agent, setting), published points marked."""
    pub = published()["scores"]
    groups = sorted({(r.agent, r.setting) for r in runs if r.task == task})
    starred = False
    for i, (agent, setting) in enumerate(groups):
        members = [r for r in runs if r.task == task and r.agent == agent and r.setting == setting and r.evals]
        xs, mean, se = common_curve(members)
        if not xs:
            continue
        label = agent if setting == "default" else f"{agent} ({setting})"
        ax.plot(xs, mean, color=f"C{i}", lw=2, marker="." if len(xs) < 3 else None,
                label=f"{label}, {len(members)} seed(s)")
        ax.fill_between(xs, mean - se, mean + se, color=f"C{i}", alpha=0.2, lw=0)
        for c in columns:
            p = pub.get(str(c), {}).get(task, {}).get(agent) if setting == "default" else None
            if p:
                starred = True
                ax.errorbar([c], [p[0]], yerr=[p[1]], color=f"C{i}", marker="*", ms=10, capsize=3, ls="none")
    if starred:  # one grey legend entry: the paper's step unit is not ours (the docs' Caution)
        ax.plot([], [], color="0.4", marker="*", ms=10, ls="none",
                label="published at its own '100k', in its agent's colour (step unit: see the docs)")
    ax.set_title(task)
    ax.set_xlabel("env steps")
    ax.set_ylabel("eval return")
    ax.set_ylim(0, DMC_MAX_RETURN)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=7)


def write_curves(runs: list[RunRecord], out: Path, columns: list[int]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({r.task for r in runs})
    paths = []
    for task in tasks:
        fig, ax = plt.subplots(figsize=(6, 4.2))
        plot_curves(ax, runs, task, columns)
        fig.tight_layout()
        paths.append(out / f"curves_{task}.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    if tasks:
        cols = min(3, len(tasks))
        rows = math.ceil(len(tasks) / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 3.9 * rows), squeeze=False)
        for ax, task in zip(axes.flat, tasks, strict=False):
            plot_curves(ax, runs, task, columns)
        for ax in list(axes.flat)[len(tasks):]:
            ax.axis("off")
        fig.tight_layout()
        paths.append(out / "curves_grid.png")
        fig.savefig(paths[-1], dpi=100)
        plt.close(fig)
    return paths


def performance_profiles(scores: dict[str, Any], thresholds: Any, reps: int = 2000, seed: int = 0) -> tuple[Any, Any]:
    """rliable's score distributions (runs x tasks scores -> the fraction above each threshold)
    with seeded stratified-bootstrap CIs (rly.create_performance_profile takes no seed)."""
    from rliable import library as rly

    return seeded_interval_estimates(scores, lambda x: rly.score_distributions(x, thresholds), reps=reps, seed=seed)


def aggregate_seeds(per_task: dict[str, dict[int, float]]) -> dict[str, list[int]]:
    """The seeds each task contributes to an aggregate over tasks ({task: {seed: value}} of one
    agent and column -> {task: seeds}; {} when a task has none). rliable's score matrix needs as
    many runs on every task, n = the fewest any task has: the seeds every task has where they are
    n (a row is then one seed on every task), else each task's n lowest seeds, so which runs count
    never depends on the order they were recorded in."""
    n = min((len(v) for v in per_task.values()), default=0)
    if n == 0:
        return {}
    common = sorted(set.intersection(*(set(v) for v in per_task.values())))
    if len(common) >= n:
        return {t: common[:n] for t in per_task}
    return {t: sorted(v)[:n] for t, v in per_task.items()}


def aggregate(runs: list[RunRecord], columns: list[int], out: Path, reps: int = 2000) -> dict[str, Any]:
    """rliable IQM (95 % stratified-bootstrap CI) per agent and column; performance profiles.

    `runs`: every run; per task and column each seed counts once, chosen as the table chooses
    (one_per_seed among the runs that reached the column). Each agent's bootstrap is seeded on its
    own, so one agent's intervals do not depend on which other agents are in the ledger."""
    import numpy as np
    from rliable import metrics, plot_utils

    tasks = sorted({r.task for r in runs if r.setting == "default"})
    result: dict[str, Any] = {"tasks": tasks, "columns": {}}
    if len(tasks) < 2:
        result["skipped"] = "fewer than two tasks"
        return result
    for c in columns:
        scores: dict[str, Any] = {}
        seeds_used: dict[str, dict[str, list[int]]] = {}
        for agent in sorted({r.agent for r in runs}):
            per_task: dict[str, dict[int, float]] = {}
            for t in tasks:
                members = [r for r in runs if r.agent == agent and r.task == t and r.setting == "default"]
                chosen = one_per_seed(members, among=[r for r in members if r.at(c) is not None])
                per_task[t] = {r.seed: v for r in chosen if (v := r.at(c)) is not None}
            picked = aggregate_seeds(per_task)
            if not picked:
                continue  # an agent without runs on every task at this column is left out
            seeds_used[agent] = picked
            scores[agent] = np.array([[per_task[t][s] for s in picked[t]] for t in tasks]).T / DMC_MAX_RETURN  # (runs, tasks)
        if not scores:
            continue
        iqm = lambda x: np.array([metrics.aggregate_iqm(x)])  # noqa: E731
        point, ci = {}, {}
        for a, s in scores.items():  # one seeded bootstrap per agent
            p_a, ci_a = seeded_interval_estimates({a: s}, iqm, reps=reps)
            point[a], ci[a] = p_a[a], ci_a[a]
        result["columns"][str(c)] = {
            a: {"iqm": float(point[a][0]), "ci95": [float(ci[a][0][0]), float(ci[a][1][0])], "runs_per_task": int(s.shape[0]),
                "seeds": seeds_used[a]}
            for a, s in scores.items()
        }
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        thresholds = np.linspace(0.0, 1.0, 41)
        dist, dist_ci = {}, {}
        for a, s in scores.items():
            d_a, ci_a = performance_profiles({a: s}, thresholds, reps=reps)
            dist[a], dist_ci[a] = d_a[a], ci_a[a]
        fig, ax = plt.subplots(figsize=(6, 4))
        plot_utils.plot_performance_profiles(dist, thresholds, performance_profile_cis=dist_ci,
                                             colors=dict(zip(scores, [f"C{i}" for i in range(len(scores))], strict=True)),
                                             xlabel=r"normalised return $\tau$ (return / 1000)", ax=ax)
        ax.set_title(f"performance profile at {c // 1000}k env steps ({len(tasks)} tasks)")
        ax.legend(list(scores), loc="upper right", fontsize=8)
        fig.tight_layout()
        fig.savefig(out / f"profiles_{c // 1000}k.png", dpi=100)
        plt.close(fig)
    return result


def seed_sets_cell(seeds: dict[str, list[int]]) -> str:
    """{task: seeds} in a table cell: one list where every task gives the same seeds."""
    lists = {tuple(v) for v in seeds.values()}
    if len(lists) == 1:
        return " ".join(map(str, next(iter(lists))))
    return "; ".join(f"{t}: {' '.join(map(str, v))}" for t, v in seeds.items())


def episodes_text(runs: list[RunRecord]) -> str:
    """How many episodes each evaluation of these runs played, in words."""
    counts = {r.episodes for r in runs}
    known = sorted(c for c in counts if c is not None)
    if not known:
        return "episodes per evaluation not recorded"
    text = f"{known[0]} episodes per evaluation" if len(known) == 1 else \
        f"{' or '.join(map(str, known))} episodes per evaluation (each run's in its eval.csv)"
    return text + (" where recorded" if None in counts else "")


#: what the tables' statistics are, said once above each generated table
STATS_TEXT = (
    "a run's value in a column is its one evaluation at that env step (within one policy step); "
    "mean ± s.e. over seeds (s.e. = the sample standard deviation, n - 1, over the square root of n; n seeds); "
    "per seed: f = 32-true, b = bf16-mixed, t = transcribed (a run recorded before the ledger, its directory gone); "
    "IQM: rliable's interquartile mean over seeds (scipy's trim_mean "
    f"at 0.25: floor(n/4) seeds cut at each end) with a 95 % percentile-bootstrap CI, from {MIN_IQM_SEEDS} seeds "
    "(with fewer it trims nothing; at 4 seeds its interval is still the seeds' range); paired: the agent minus RAD over the "
    "seeds both have (RAD's run in the agent's precision where it has one), mean ± s.e. of the differences "
    "(seeds where the agent is ahead), each pair listed below the tables."
)


def docs_lines(root: Path, runs: list[RunRecord], summary: dict[str, Any], columns: list[int], pngs: list[Path],
               docs: Path) -> list[str]:
    """The generated block of the docs: one table per column, the curves and the runs."""
    import os

    newest = max((r.date for r in runs if r.date), default="")
    lines = [f"Generated by `make results` (the report over the ledger `{root}`, {len(runs)} runs"
             f"{f', the newest recorded {newest}' if newest else ''}). Deterministic "
             f"evaluation return, {episodes_text(runs)}; {STATS_TEXT} "
             f"Published: the S2R paper's Table 1 (mean ± std, 10 seeds). {published()['step_unit']}", ""]
    for c in columns:
        lines += [f"**At {c // 1000}k env steps**", "", *table_lines(summary, [c], short="short_of_budget"), ""]
    lines += [f"![{p.stem}]({os.path.relpath(p, docs.parent)})" for p in pngs if p.stem != "curves_grid"]
    mixed = config_differences(runs)
    if mixed:
        lines += ["", "**Groups whose seeds ran different configurations** (each run's config.yaml in the ledger; "
                  "their figures above pool these)", "", *mixed]
    blind = unchecked_configs(runs)
    if blind:
        lines += ["", "Seeds without a recorded configuration, so not checked against the other seeds of their "
                  "group (the code of a transcribed or older run may differ in ways no file records): "
                  + "; ".join(blind) + "."]
    vs_rad = pair_lines(summary, columns, against="rad")
    if vs_rad:
        lines += ["", "**Against RAD, paired by seed** (the pairs behind the tables' paired column; f = 32-true, "
                  "b = bf16-mixed: RAD's run in the agent's precision where it has one)", "", *vs_rad]
    variants = variant_lines(summary, columns)
    if variants:
        lines += ["", "**Variants against their own agent** (the same seeds, each pair in one precision where "
                  "both have it; the variant's overrides are in the campaign plan's `variants`)", "", *variants]
    latent = next_latent_lines(runs)
    if latent:
        lines += ["", "**S2R's next-latent prediction** (joint predictor, mean over each evaluation interval "
                  "ending at the env step named: NLL of the next latent, the marginal baseline's NLL, "
                  "their gap in nats per sample, above 0 = better than predicting the batch mean)", "", *latent]
    general = generalisation_lines(runs)
    if general:
        lines += ["", "**Generalisation** (each run's final checkpoint, `python -m s2r_lightning.evaluate --setting S`: "
                  "deterministic episodes on the evaluation split of each setting's backgrounds, an env seed of its "
                  "own; mean ± s.e. over seeds (n) and per seed)", "", *general]
    lines += ["", "**Runs** (machine, date and cost of each; the command of each is in its run.json)", "", *runs_lines(runs)]
    return lines


def report(root: Path, out: Path, columns: list[int], reps: int = 2000, docs: Path | None = None,
           summary_into: Path | None = None) -> dict[str, Any]:
    runs = scan(root)
    if not runs:
        raise ConfigError(f"RUNS={root}: no run directories (config.yaml + metrics.csv) or ledger entries (run.json) under it; "
                          "allowed: a folder of run directories (e.g. runs) or a ledger (benchmarks/results)")
    out.mkdir(parents=True, exist_ok=True)
    summary = summarise(runs, columns, reps=reps)
    # curves and aggregates count each seed once, as the table does
    counted = [r for g in sorted({r.group for r in runs}) for r in one_per_seed([x for x in runs if x.group == g])]
    pngs = write_curves(counted, out, columns)
    agg = aggregate(runs, columns, out, reps=reps)
    lines = [f"# Report: {len(runs)} runs under {root}", "",
             f"Deterministic evaluation return ({episodes_text(runs)}); {STATS_TEXT} "
             "Published: the S2R paper's Table 1, mean ± std over 10 seeds.", "",
             f"Step unit of the published columns: {published()['step_unit']}", "",
             *table_lines(summary, columns), ""]  # fmt: skip
    if agg["columns"]:
        lines += ["## Aggregate (rliable)", "",
                  f"IQM of return / 1000 over {len(agg['tasks'])} tasks ({', '.join(agg['tasks'])}), 95 % stratified-bootstrap CI.", "",
                  "Each task gives as many seeds as the task with the fewest: the seeds every task has where they "
                  "suffice, else each task's lowest.", "",
                  "| env steps | agent | IQM | 95 % CI | runs per task | seeds |", "|---|---|---|---|---|---|"]  # fmt: skip
        for c, per in agg["columns"].items():
            for a, v in per.items():
                lines.append(f"| {int(c) // 1000}k | {a} | {v['iqm']:.3f} | {v['ci95'][0]:.3f} – {v['ci95'][1]:.3f} "
                             f"| {v['runs_per_task']} | {seed_sets_cell(v['seeds'])} |")
        lines += ["", *(f"![profile]({p.name})" for p in sorted(out.glob("profiles_*.png"))), ""]
    elif "skipped" in agg:
        lines += [f"Aggregate scores: skipped ({agg['skipped']}).", ""]
    mixed = config_differences(runs)
    if mixed:
        lines += ["## Groups whose seeds ran different configurations", "", "From each run's config.yaml; the "
                  "tables above pool these seeds.", "", *mixed, ""]
    blind = unchecked_configs(runs)
    if blind:
        lines += ["Seeds without a recorded configuration, so not checked against the other seeds of their group: "
                  + "; ".join(blind) + ".", ""]
    vs_rad = pair_lines(summary, columns, against="rad")
    if vs_rad:
        lines += ["## Against RAD, paired by seed", "", "The pairs behind the paired column; RAD's run in the "
                  "agent's precision where it has one.", "", *vs_rad, ""]
    variants = variant_lines(summary, columns)
    if variants:
        lines += ["## Variants against their own agent", "", "Paired by seed, each pair in one precision where both "
                  "have it.", "", *variants, ""]
    latent = next_latent_lines(runs)
    if latent:
        lines += ["## S2R's next-latent prediction", "",
                  "Joint predictor, mean over each evaluation interval: the next latent's NLL, the NLL of "
                  "predicting the batch mean of the targets in the predictor's own family (unit variance unless "
                  "the std is learned), and their gap (nats per sample; above 0 = the prediction beats the batch "
                  "mean).", "", *latent, ""]
    general = generalisation_lines(runs)
    if general:
        lines += ["## Generalisation", "", "Each run's final checkpoint evaluated on the evaluation split of other "
                  "background settings (mean ± s.e. over seeds, n, per seed).", "", *general, ""]
    lines += ["## Curves", "", *(f"![{p.stem}]({p.name})" for p in pngs), ""]
    (out / "report.md").write_text("\n".join(lines))
    if docs is not None:
        write_block(docs, "results", docs_lines(root, runs, summary, columns, pngs, docs))
    if summary_into is not None:
        write_block(summary_into, "results-summary", summary_lines(summary, max(columns)))
    return {"runs": len(runs), "summary": summary, "aggregate": agg, "config_differences": mixed, "report": str(out / "report.md"),
            "pngs": [str(p) for p in pngs]}


def _refuse(line: str) -> None:
    """A user's mistake: one line on stderr, exit 2 (a fault of the machine exits 1)."""
    import sys

    print(f"error: {line}", file=sys.stderr)
    raise SystemExit(2)


def main(argv: list[str] | None = None) -> None:
    p = OneLineParser(prog="python -m s2r_lightning.report", description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path, help="a folder holding run directories (searched recursively)")
    p.add_argument("--out", type=Path, default=None, help="where report.md and the PNGs go (default RUNS/report)")
    p.add_argument("--columns", type=int, nargs="+", default=[100000, 500000], help="env steps of the table's columns")
    p.add_argument("--reps", type=int, default=2000, help="bootstrap replications for the aggregate CIs")
    p.add_argument("--docs", type=Path, default=None, help="a Markdown file whose results block gets the tables")
    p.add_argument("--summary", type=Path, default=None, help="a Markdown file whose results-summary block gets a short table")
    a = p.parse_args(argv)
    from s2r_lightning.errors import check_writable_dir, os_error

    if not a.runs.is_dir():
        _refuse(f"RUNS={str(a.runs)!r} is not a directory; allowed: a folder of run directories (e.g. runs) or a ledger "
                "(benchmarks/results)")

    out = a.out or a.runs / "report"
    try:  # before the bootstrap: an output that cannot be written is said at once
        check_writable_dir(f"--out={str(out)!r}" if a.out else f"the report folder {str(out)!r} (no --out)", out)
        for flag, f in (("--docs", a.docs), ("--summary", a.summary)):
            if f is not None and not f.is_file():
                raise ConfigError(f"{flag}={str(f)!r} is not a file; allowed: a Markdown file with the block to fill")
            if f is not None:
                check_writable_dir(f"{flag}={str(f)!r}", f.parent)  # it is replaced through a temporary file
        result = report(a.runs, out, sorted(a.columns), reps=a.reps, docs=a.docs, summary_into=a.summary)
    except ConfigError as err:
        _refuse(str(err))
    except OSError as err:  # a full disk, or a folder that changed since the check
        raise SystemExit(f"error: {os_error('report', err)}") from None
    print("\n".join(table_lines(result["summary"], sorted(a.columns))))
    print(f"report: {result['report']}")
    print(json.dumps(result, default=str))


if __name__ == "__main__":
    main()
