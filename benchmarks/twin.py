"""Twin runs: one training configuration against another on the same task, agent, seed and budget.

    python benchmarks/twin.py [--quick] [--task cartpole_swingup] [--agent rad] [--seed 1]
        [--steps 20000] [--eval-every 2500] [--eval-episodes 5] [--a OVERRIDE ...] --b OVERRIDE ...

Trains A (the defaults plus `--a` overrides) and then B (the defaults plus `--b`), one after the
other so each has every core, through the training CLI, and compares what they learned:

- the evaluation curves side by side (mean return per evaluation, env steps), the largest and the
  mean absolute gap, and the final gap;
- the training episodes: how many of the first episodes returned the same (to 1e-6), i.e. how long
  the twins stayed on one trajectory (a change of numerics shows as a later divergence than a
  change of the algorithm), and the mean absolute gap per episode after that;
- speed: each run's training wall time (`perf/elapsed_s`, first update to the end) and the ratio
  B / A measured in this one invocation.

It answers "does this switch change learning?" for switches that should not (`trainer.compile`,
`trainer.channels_last`, a precision, a logger): one seed cannot show a small effect, but a broken
switch shows as curves that part at the first updates. Units: env steps. Nothing else heavy may run
beside it (pause a campaign with `python benchmarks/campaign.py pause`). `--quick`: 800 env steps in
400-step episodes, 50 random policy steps, one-episode evaluations (the pipeline check). The last
printed line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from s2r_lightning.cli_runs import log_tail, start, train_command
from s2r_lightning.ledger import eval_rows, train_returns, training_wall
from s2r_lightning.machine import cpu_info

REPO = Path(__file__).resolve().parents[1]
SAME = 1e-6  # two episode returns closer than this are the same trajectory (returns print at 6 digits)


def curve(run_dir: Path) -> dict[float, float]:
    """{env step: mean evaluation return} of a run's eval.csv."""
    return {float(r["env_step"]): float(r["return_mean"]) for r in eval_rows(run_dir / "eval.csv")}


def compare(a_eval: dict[float, float], b_eval: dict[float, float], a_train: list[float],
            b_train: list[float]) -> dict[str, Any]:
    """The twins' gaps. a_eval / b_eval: {env step: mean return}; a_train / b_train: training episode
    returns in order. Evaluations compare where both have one; episodes up to the shorter run."""
    steps = sorted(set(a_eval) & set(b_eval))
    gaps = [b_eval[s] - a_eval[s] for s in steps]
    n = min(len(a_train), len(b_train))
    same = next((i for i in range(n) if abs(a_train[i] - b_train[i]) > SAME * max(1.0, abs(a_train[i]))), n)
    after = [abs(b_train[i] - a_train[i]) for i in range(same, n)]
    return {
        "eval_steps": steps,
        "a_eval": [a_eval[s] for s in steps],
        "b_eval": [b_eval[s] for s in steps],
        "eval_gap_max": max((abs(g) for g in gaps), default=None),
        "eval_gap_mean_abs": sum(abs(g) for g in gaps) / len(gaps) if gaps else None,
        "final_gap": gaps[-1] if gaps else None,
        "train_episodes": n,
        "train_episodes_identical": same,
        "train_gap_mean_abs_after": sum(after) / len(after) if after else 0.0,
    }


def run_overrides(overrides: list[str], a: argparse.Namespace, run_dir: Path) -> list[str]:
    return [f"task={a.task}", f"agent={a.agent}", f"seed={a.seed}", f"steps={a.steps}", f"eval.every={a.eval_every}",
            f"eval.episodes={a.eval_episodes}", "eval.video=false", "logger.progress=false", "logger.tensorboard=false",
            f"checkpoint.every={10 * a.steps}", f"run_dir={run_dir}", *a.extra, *overrides]


def check_config(name: str, overrides: list[str]) -> None:
    """Compose and validate a twin's config as the CLI would, so a mistyped override of B is said
    before A trains (one line, exit 2)."""
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from s2r_lightning.config import CONF_DIR, preprocess_argv, validate
    from s2r_lightning.schema import composition_error

    try:
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
            try:
                cfg = compose(config_name="train", overrides=preprocess_argv(overrides))
            except HydraException as err:
                raise composition_error(err) or ValueError(str(err).strip().splitlines()[0]) from None
        validate(cfg)
    except (ValueError, HydraException, OmegaConfBaseException) as err:
        print(f"error: run {name}: {err}", file=sys.stderr)
        raise SystemExit(2) from None


def train(name: str, overrides: list[str], a: argparse.Namespace, root: Path) -> Path:
    run_dir = root / name
    cmd = train_command(run_overrides(overrides, a, run_dir))
    print(f"[{name}] {' '.join(cmd[3:])}", flush=True)
    proc = start(cmd, run_dir, cwd=REPO, env=os.environ)
    if proc.wait() != 0:
        raise SystemExit(f"error: run {name} failed (exit {proc.returncode}); its log ends:\n{log_tail(run_dir, 15)}")
    return run_dir


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--task", default="cartpole_swingup")
    p.add_argument("--agent", default="rad")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--steps", type=int, default=20000, help="env steps per run")
    p.add_argument("--eval-every", type=int, default=2500, help="env steps between evaluations")
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--a", nargs="*", default=[], metavar="OVERRIDE", help="run A's overrides (default: none)")
    p.add_argument("--b", nargs="+", required=True, metavar="OVERRIDE", help="run B's overrides")
    p.add_argument("--keep", type=Path, default=None, help="keep both run directories under this folder")
    a = p.parse_args(argv)
    a.extra = []
    if a.quick:
        a.steps, a.eval_every, a.eval_episodes = 800, 400, 1
        a.extra = ["agent.init_steps=50", "env.episode_length=400"]
    for flag, value in (("--steps", a.steps), ("--eval-every", a.eval_every), ("--eval-episodes", a.eval_episodes)):
        if value < 1:
            raise SystemExit(f"error: {flag}={value} is invalid; allowed: an integer >= 1")
    if a.keep is not None and a.keep.exists() and any(a.keep.iterdir()):
        raise SystemExit(f"error: --keep={str(a.keep)!r} is not empty; allowed: a new or empty folder")
    for name, overrides in (("a", a.a), ("b", a.b)):
        check_config(name, run_overrides(overrides, a, Path(tempfile.gettempdir()) / "s2r_twin_check" / name))
    root = a.keep or Path(tempfile.mkdtemp(prefix="s2r_twin_"))
    try:
        t0 = time.perf_counter()
        dirs = {"a": train("a", a.a, a, root), "b": train("b", a.b, a, root)}
        wall = time.perf_counter() - t0
        walls = {k: training_wall(d)[0] for k, d in dirs.items()}
        out = compare(curve(dirs["a"]), curve(dirs["b"]), [r for _, r in train_returns(dirs["a"] / "metrics.csv")],
                      [r for _, r in train_returns(dirs["b"] / "metrics.csv")])
    finally:
        if a.keep is None:
            shutil.rmtree(root, ignore_errors=True)
    print("| env step | A | B | B - A |")
    print("|---|---|---|---|")
    for s, x, y in zip(out["eval_steps"], out["a_eval"], out["b_eval"], strict=True):
        print(f"| {s:.0f} | {x:.1f} | {y:.1f} | {y - x:+.1f} |")
    print(f"training episodes identical: {out['train_episodes_identical']} of {out['train_episodes']}; "
          f"training wall A {walls['a'] or 0:.0f} s, B {walls['b'] or 0:.0f} s")
    ratio = walls["b"] / walls["a"] if walls["a"] and walls["b"] else None
    print(json.dumps({"task": a.task, "agent": a.agent, "seed": a.seed, "steps": a.steps, "a": a.a, "b": a.b,
                      "quick": a.quick, **out, "train_wall_s": walls, "b_over_a_wall": ratio,
                      "process_wall_s": wall, "cpu": cpu_info(), "date": time.strftime("%Y-%m-%d")}))


if __name__ == "__main__":
    main()
