"""benchmarks/twin.py: the twins' comparison, and the script end to end on tiny runs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import BENCHMARKS, TINY, load_benchmark


@pytest.fixture(scope="module")
def twin():
    return load_benchmark("twin")


def test_compare_counts_the_shared_trajectory_and_the_gaps(twin) -> None:
    a_eval, b_eval = {0.0: 10.0, 100.0: 50.0, 200.0: 90.0}, {0.0: 10.0, 100.0: 40.0, 200.0: 100.0, 300.0: 7.0}
    out = twin.compare(a_eval, b_eval, [1.0, 2.0, 3.0, 4.0], [1.0, 2.0, 3.5, 6.0, 9.0])
    assert out["eval_steps"] == [0.0, 100.0, 200.0]  # only where both evaluated
    assert out["eval_gap_max"] == 10.0 and out["eval_gap_mean_abs"] == pytest.approx(20.0 / 3)
    assert out["final_gap"] == 10.0  # B - A at the last shared evaluation
    assert out["train_episodes"] == 4 and out["train_episodes_identical"] == 2  # episode 3 parts
    assert out["train_gap_mean_abs_after"] == pytest.approx((0.5 + 2.0) / 2)
    same = twin.compare(a_eval, a_eval, [5.0, 6.0], [5.0 + 1e-9, 6.0])
    assert same["eval_gap_max"] == 0.0 and same["train_episodes_identical"] == 2
    assert same["train_gap_mean_abs_after"] == 0.0


def _tiny() -> list[str]:
    # the twin script sets the budget and the evaluations itself
    return [o for o in TINY if not o.startswith(("steps=", "eval.every=", "eval.episodes=", "checkpoint.every="))]


@pytest.mark.integration  # trains two tiny runs
def test_twins_with_the_same_config_learn_the_same(tmp_path: Path) -> None:
    cmd = [sys.executable, str(BENCHMARKS / "twin.py"), "--steps", "160", "--eval-every", "80", "--eval-episodes", "1",
           "--agent", "rad", "--a", *_tiny(), "--b", *_tiny(), "logger.csv=true", "--keep", str(tmp_path / "twins")]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["eval_steps"] == [0.0, 80.0, 160.0]
    assert out["eval_gap_max"] == 0.0  # a deterministic pipeline: one seed, one trajectory
    assert out["train_episodes"] == 2 and out["train_episodes_identical"] == 2
    assert set(out["train_wall_s"]) == {"a", "b"} and "b_over_a_wall" in out  # the cost of each twin is reported
    assert (tmp_path / "twins" / "a" / "eval.csv").is_file()  # --keep keeps both runs
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert again.returncode != 0 and "--keep" in again.stderr and "Traceback" not in again.stderr


def test_a_bad_override_of_either_twin_is_said_before_anything_trains(twin, tmp_path: Path, capsys) -> None:
    keep = tmp_path / "twins"
    with pytest.raises(SystemExit) as exit_info:
        twin.main(["--b", "agent.batch_size=0", "--keep", str(keep)])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.strip() == "error: run b: agent.batch_size=0 is invalid; allowed: an integer >= 1"
    with pytest.raises(SystemExit):
        twin.main(["--a", "agent.no_such_key=1", "--b", "trainer.compile=update", "--keep", str(keep)])
    assert capsys.readouterr().err.startswith("error: run a: agent.no_such_key is not a config key")
    assert not keep.exists()  # nothing trained, nothing written
