"""benchmarks/state_sac.py's bookkeeping: the final at the budget against the shipped published
score, and which run directories it reuses or reruns."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from helpers import load_benchmark


@pytest.fixture(scope="module")
def ss():
    return load_benchmark("state_sac")


def _run(ss, tmp_path: Path, seed: int, evals: dict[float, float], repeat: int = 8, steps: int = 100000):
    return ss.Run(tmp_path / f"seed_{seed}", "cartpole_swingup", "state_sac", "default", seed, repeat, evals,
                  args=[f"seed={seed}"], steps=steps)


def test_pass_is_judged_against_the_published_state_sac_score(ss, tmp_path: Path) -> None:
    # cartpole_swingup, action repeat 8: the last evaluation is at 100000 (a whole number of policy steps)
    good = [_run(ss, tmp_path, 1, {50000.0: 400.0, 100000.0: 850.0}), _run(ss, tmp_path, 2, {100000.0: 830.0})]
    out = ss.summarise("cartpole_swingup", good, 100000)
    assert out["published"] == 835.0  # State SAC's 835 +- 22, from published_scores.json
    assert out["finals"] == {1: 850.0, 2: 830.0}
    assert out["final_mean"] == pytest.approx(840.0) and out["final_std"] == pytest.approx(14.142, abs=1e-3)
    assert out["passed"] is True
    short = [_run(ss, tmp_path, 1, {100000.0: 850.0}), _run(ss, tmp_path, 2, {50000.0: 900.0})]
    out = ss.summarise("cartpole_swingup", short, 100000)
    assert out["complete"] is False and out["passed"] is False  # a seed short of the budget fails the task


def test_the_final_of_a_budget_off_the_action_repeat_is_its_last_whole_policy_step(ss, tmp_path: Path) -> None:
    runs = [_run(ss, tmp_path, 1, {99996.0: 700.0, 99999.0: 900.0}, repeat=3)]  # 100000 // 3 * 3 = 99999
    assert ss.summarise("cartpole_swingup", runs, 100000)["finals"] == {1: 900.0}


def _write_run(run, final_step: float, sidecar: dict | None) -> None:
    run.path.mkdir(parents=True)
    (run.path / "metrics.csv").write_text(f"env_step,eval/episode_return\n{final_step},500.0\n")
    run.path.with_name(run.path.name + ".log").write_text("log\n")
    if sidecar is not None:
        run.sidecar.write_text(json.dumps(sidecar))


def test_a_finished_run_is_reused_and_an_unfinished_one_rerun(ss, tmp_path: Path) -> None:
    done, short = (_run(ss, tmp_path, s, {}, repeat=3, steps=100) for s in (1, 2))  # a budget of 100 ends at 99
    _write_run(done, 99, {"args": done.args, "returncode": 0, "wall_s": 60.0, "cpu_s": 50.0})
    _write_run(short, 96, {"args": short.args, "returncode": 0, "wall_s": 60.0, "cpu_s": 50.0})
    assert ss.prepare([done, short], overwrite=False) == [short]
    assert done.reused and (done.wall_s, done.cpu_s) == (60.0, 50.0) and (done.path / "metrics.csv").is_file()
    assert not short.reused and not short.path.exists() and not short.sidecar.exists()
    assert not short.path.with_name("seed_2.log").exists()


def test_a_finished_run_with_other_settings_stops_the_benchmark(ss, tmp_path: Path) -> None:
    run = _run(ss, tmp_path, 1, {}, repeat=4, steps=100)
    _write_run(run, 100, {"args": ["seed=9"], "returncode": 0, "wall_s": 60.0})
    with pytest.raises(SystemExit, match="other settings"):
        ss.prepare([run], overwrite=False)
    assert ss.prepare([run], overwrite=True) == [run] and not run.path.exists()
