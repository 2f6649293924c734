"""make report: run directories -> Table 1, curves, rliable aggregates; short runs are listed."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from s2r_lightning.report import aggregate_seeds, published, published_score, report, scan


def fake_run(root: Path, task: str, agent: str, seed: int, curve: dict[int, float], setting: str = "default",
             repeat: int = 8, budget: int | None = None) -> Path:
    d = root / task / agent / setting / f"seed_{seed}"
    d.mkdir(parents=True)
    (d / "config.yaml").write_text(
        f"seed: {seed}\ntask:\n  name: {task}\n  action_repeat: {repeat}\nagent:\n  name: {agent}\nsetting:\n  name: {setting}\n"
        + (f"steps: {budget}\n" if budget is not None else "")
    )
    with (d / "metrics.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["env_step", "train/critic_loss", "eval/episode_return"])
        w.writeheader()
        for step, ret in curve.items():
            w.writerow({"env_step": step, "train/critic_loss": 1.0, "eval/episode_return": ""})
            w.writerow({"env_step": step, "train/critic_loss": "", "eval/episode_return": ret})
    return d


def test_table_values_not_reached_and_published(tmp_path: Path) -> None:
    for seed, final in ((1, 800.0), (2, 900.0)):
        # action repeat 3: a 100k budget ends at 99999, which counts as the 100k column
        fake_run(tmp_path, "cartpole_swingup", "rad", seed, {0: 10.0, 50001: 400.0, 99999: final}, repeat=3)
    short = fake_run(tmp_path, "cartpole_swingup", "rad", 3, {0: 10.0, 50000: 300.0})
    result = report(tmp_path, tmp_path / "out", [100000, 500000], reps=100)
    col = result["summary"]["cartpole_swingup/rad/default"]["columns"]["100000"]
    assert col["values"] == {1: 800.0, 2: 900.0} and col["n"] == 2
    assert col["mean"] == pytest.approx(850.0) and col["se"] == pytest.approx(50.0)
    assert col["published"] == [828, 27]
    assert any(str(short) in s and "at 50000" in s for s in col["not_reached"])
    text = (tmp_path / "out" / "report.md").read_text()
    assert "850 ± 50 (2)" in text and "828 ± 27" in text and str(short) in text
    assert "policy steps" in text  # the published columns' step unit is stated beside them
    assert (tmp_path / "out" / "curves_cartpole_swingup.png").is_file() and (tmp_path / "out" / "curves_grid.png").is_file()
    assert result["aggregate"].get("skipped") == "fewer than two tasks"


def test_aggregate_iqm_over_two_tasks(tmp_path: Path) -> None:
    for task in ("cartpole_swingup", "cup_catch"):
        for seed in (1, 2, 3):
            fake_run(tmp_path, task, "s2r", seed, {100000: 900.0 + seed})
            fake_run(tmp_path, task, "rad", seed, {100000: 500.0 + 10 * seed})
    result = report(tmp_path, tmp_path / "out", [100000], reps=200)
    agg = result["aggregate"]["columns"]["100000"]
    assert agg["s2r"]["iqm"] == pytest.approx(0.902, abs=1e-6)  # IQM of {901, 902, 903} x 2 tasks / 1000
    lo, hi = agg["rad"]["ci95"]
    assert agg["rad"]["iqm"] == pytest.approx(0.52) and agg["rad"]["runs_per_task"] == 3
    assert 0.51 <= lo < 0.52 < hi <= 0.53  # a stratified bootstrap of 510-530: within the runs' range, not a point
    assert agg["rad"]["seeds"] == {"cartpole_swingup": [1, 2, 3], "cup_catch": [1, 2, 3]}
    assert (tmp_path / "out" / "profiles_100k.png").is_file()
    assert "| 100k | s2r | 0.902 |" in (tmp_path / "out" / "report.md").read_text()


def test_aggregate_counts_the_seeds_every_task_has(tmp_path: Path) -> None:
    # cartpole has seeds 1-4, cup_catch 3-5: rows pair seeds 3 and 4 across tasks, not cartpole's 1-2
    for seed in (1, 2, 3, 4):
        fake_run(tmp_path, "cartpole_swingup", "rad", seed, {100000: 100.0 * seed})
    for seed in (3, 4):
        fake_run(tmp_path, "cup_catch", "rad", seed, {100000: 500.0})
    col = report(tmp_path, tmp_path / "out", [100000], reps=100)["aggregate"]["columns"]["100000"]["rad"]
    assert col["seeds"] == {"cartpole_swingup": [3, 4], "cup_catch": [3, 4]} and col["runs_per_task"] == 2
    assert col["iqm"] == pytest.approx(0.45)  # {0.3, 0.4, 0.5, 0.5} less one at each end (seeds 1-2 would give 0.35)
    assert "| 2 | 3 4 |" in (tmp_path / "out" / "report.md").read_text()


def test_aggregate_seeds_without_enough_common_seeds_take_each_tasks_lowest() -> None:
    assert aggregate_seeds({"a": {5: 1.0, 1: 1.0, 3: 1.0}, "b": {2: 1.0, 4: 1.0}}) == {"a": [1, 3], "b": [2, 4]}
    # two common seeds of the three needed: each task's three lowest
    assert aggregate_seeds({"a": {1: 1.0, 2: 1.0, 3: 1.0}, "b": {2: 1.0, 3: 1.0, 9: 1.0}}) == {"a": [1, 2, 3], "b": [2, 3, 9]}
    assert aggregate_seeds({"a": {4: 1.0, 2: 1.0}, "b": {4: 1.0, 2: 1.0, 7: 1.0}}) == {"a": [2, 4], "b": [2, 4]}
    assert aggregate_seeds({"a": {1: 1.0}, "b": {}}) == {}


def test_published_scores_ship_with_the_package() -> None:
    pub = published()["scores"]
    assert pub["100000"]["cartpole_swingup"]["s2r"] == [868, 9]
    assert pub["500000"]["cup_catch"]["rad"] == [974, 12]
    assert published_score("cartpole_swingup", "rad") == (828.0, 27.0)
    assert published_score("cup_catch", "state_sac", 500000) == (974.0, 33.0)
    assert published_score("cartpole_swingup", "drq") is None  # not in the S2R paper's table
    assert published_score("no_such_task", "rad") is None


def test_cli_and_empty_dir(tmp_path: Path) -> None:
    fake_run(tmp_path / "runs", "cup_catch", "rad", 1, {100000: 700.0}, repeat=4)
    proc = subprocess.run([sys.executable, "-m", "s2r_lightning.report", str(tmp_path / "runs"), "--reps", "50"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout.strip().splitlines()[-1])["runs"] == 1
    (tmp_path / "empty").mkdir()
    proc = subprocess.run([sys.executable, "-m", "s2r_lightning.report", str(tmp_path / "empty")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "no run directories" in proc.stderr and "allowed:" in proc.stderr
    assert "Traceback" not in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "s2r_lightning.report", str(tmp_path / "typo")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and proc.stderr.strip().splitlines() == [
        f"error: RUNS={str(tmp_path / 'typo')!r} is not a directory; allowed: a folder of run directories (e.g. runs) "
        "or a ledger (benchmarks/results)"]


def test_a_run_under_an_agent_plus_variant_folder_is_its_own_group(tmp_path: Path) -> None:
    plain = fake_run(tmp_path, "cartpole_swingup", "s2r", 1, {0: 1.0, 100000: 600.0})
    other = fake_run(tmp_path / "tmp", "cartpole_swingup", "s2r", 1, {0: 1.0, 100000: 700.0})
    variant = tmp_path / "cartpole_swingup" / "s2r+shared_crop" / "default" / "32-true" / "seed_1"
    variant.parent.mkdir(parents=True)
    other.rename(variant)
    runs = {r.path: r.group for r in scan(tmp_path)}
    assert runs == {plain: ("cartpole_swingup", "s2r", "default"),
                    variant: ("cartpole_swingup", "s2r+shared_crop", "default")}


def test_runs_short_of_their_budget_are_named_in_the_docs_and_readme(tmp_path: Path) -> None:
    root = tmp_path / "runs"
    for seed in (1, 2):
        fake_run(root, "cartpole_swingup", "rad", seed, {0: 1.0, 100000: 300.0 + seed}, budget=100000)
    stopped = fake_run(root, "cartpole_swingup", "rad", 3, {0: 1.0, 50000: 900.0}, budget=100000)
    planned = fake_run(root, "cartpole_swingup", "rad", 4, {0: 1.0, 20000: 900.0}, budget=20000)
    docs, readme = tmp_path / "b.md", tmp_path / "R.md"
    docs.write_text("<!-- results:begin -->\n<!-- results:end -->\n")
    readme.write_text("<!-- results-summary:begin -->\n<!-- results-summary:end -->\n")
    result = report(root, tmp_path / "out", [20000, 100000], reps=50, docs=docs, summary_into=readme)
    col = result["summary"]["cartpole_swingup/rad/default"]["columns"]["100000"]
    assert col["n"] == 2 and col["short_of_budget"] == [f"{stopped} (at 50000 of 100000)"]
    assert f"{planned} (at 20000 of 20000)" in col["not_reached"]  # planned shorter: listed in report.md only
    text, summary = docs.read_text(), readme.read_text()
    assert f"- 100k, cartpole_swingup / rad / default: {stopped} (at 50000 of 100000)" in text
    assert str(planned) not in text and str(planned) in (tmp_path / "out" / "report.md").read_text()
    assert f"stopped short of their budget: {stopped} (at 50000 of 100000)." in summary


def test_non_finite_returns_are_no_score_and_one_seed_has_no_interval(tmp_path: Path) -> None:
    fake_run(tmp_path, "cartpole_swingup", "rad", 1, {0: 1.0, 50000: 200.0, 100000: float("nan")})
    fake_run(tmp_path, "cartpole_swingup", "s2r", 1, {0: 1.0, 100000: 700.0})
    result = report(tmp_path, tmp_path / "out", [100000], reps=50)
    rad = result["summary"]["cartpole_swingup/rad/default"]["columns"]["100000"]
    assert rad["n"] == 0 and any("(at 50000)" in s for s in rad["not_reached"])
    s2r = result["summary"]["cartpole_swingup/s2r/default"]["columns"]["100000"]
    assert s2r["se"] is None and s2r["iqm_lo"] is None
    assert "| 700 ± - (1) | - (n < 4) |" in (tmp_path / "out" / "report.md").read_text()
    assert "nan" not in (tmp_path / "out" / "report.md").read_text()


def test_curves_average_only_the_steps_every_seed_has() -> None:
    from s2r_lightning.report import RunRecord, common_curve

    def run(seed: int, evals: dict[float, float]) -> RunRecord:
        return RunRecord(Path(f"s{seed}"), "t", "rad", "default", seed, 3, evals)

    a = run(1, {0.0: 0.0, 10000.0: 100.0, 20000.0: 200.0, 99999.0: 500.0})  # action repeat 3: a 100k budget ends at 99999
    b = run(2, {0.0: 10.0, 10000.0: 300.0, 20000.0: 400.0, 100000.0: 700.0})
    c = run(3, {0.0: 20.0, 8000.0: 50.0, 10000.0: 200.0})  # another grid, stopped at 10k
    xs, mean, se = common_curve([a, b])
    assert xs == [0.0, 10000.0, 20000.0, 100000.0] and list(mean) == [5.0, 200.0, 300.0, 600.0]
    assert se[1] == pytest.approx(100.0)  # std(100, 300) / sqrt(2)
    xs, mean, _ = common_curve([a, b, c])
    assert xs == [0.0, 10000.0] and list(mean) == [10.0, 200.0]  # never a mean over fewer seeds
    xs, _, se = common_curve([c])
    assert xs == [0.0, 8000.0, 10000.0] and list(se) == [0.0, 0.0, 0.0]


def test_an_agents_aggregate_interval_does_not_depend_on_the_other_agents(tmp_path: Path) -> None:
    for task in ("cartpole_swingup", "cup_catch"):
        for seed in (1, 2, 3):
            fake_run(tmp_path / "one", task, "rad", seed, {100000: 400.0 + 37 * seed * (task == "cup_catch")})
            fake_run(tmp_path / "two", task, "rad", seed, {100000: 400.0 + 37 * seed * (task == "cup_catch")})
            fake_run(tmp_path / "two", task, "curl", seed, {100000: 100.0 * seed})  # sorts before rad
    alone = report(tmp_path / "one", tmp_path / "a", [100000], reps=100)["aggregate"]["columns"]["100000"]
    beside = report(tmp_path / "two", tmp_path / "b", [100000], reps=100)["aggregate"]["columns"]["100000"]
    assert set(beside) == {"curl", "rad"} and beside["rad"] == alone["rad"]
    assert alone["rad"]["ci95"][0] < alone["rad"]["ci95"][1]  # a real interval, not a point


def test_the_aggregate_and_its_profiles_are_reproducible(tmp_path: Path) -> None:
    for task in ("cartpole_swingup", "cup_catch"):
        for seed in (1, 2, 3):
            fake_run(tmp_path, task, "rad", seed, {100000: 400.0 + 37 * seed})
    first = report(tmp_path, tmp_path / "a", [100000], reps=100)["aggregate"]
    again = report(tmp_path, tmp_path / "b", [100000], reps=100)["aggregate"]
    assert first == again and first["columns"]["100000"]["rad"]["ci95"][0] < first["columns"]["100000"]["rad"]["ci95"][1]
    import numpy as np

    from s2r_lightning.report import performance_profiles

    scores = {"rad": np.array([[0.4, 0.5], [0.6, 0.2], [0.9, 0.7]])}  # (runs, tasks)
    thresholds = np.linspace(0.0, 1.0, 11)
    (dist, ci), (dist2, ci2) = (performance_profiles(scores, thresholds, reps=100) for _ in range(2))
    assert np.array_equal(ci["rad"], ci2["rad"]) and np.array_equal(dist["rad"], dist2["rad"])
    assert dist["rad"][5] == pytest.approx(3 / 6)  # the fraction of the 6 scores above 0.5
    np.random.seed(5)
    expected = np.random.random()
    np.random.seed(5)
    performance_profiles(scores, thresholds, reps=10)
    assert np.random.random() == expected  # the caller's global numpy stream is put back


def test_a_multi_gpu_run_counts_at_its_columns(tmp_path: Path) -> None:
    # cup_catch on 3 ranks: the total moves by 12 env steps; it evaluates at 10008 and ends at 99996
    d = fake_run(tmp_path, "cup_catch", "rad", 1, {0: 1.0, 10008: 100.0, 99996: 800.0}, repeat=4, budget=100000)
    with (d / "config.yaml").open("a") as f:
        f.write("trainer:\n  devices: 3\n  num_nodes: 1\n")
    (run,) = scan(tmp_path)
    assert run.ranks == 3 and run.at(10000) == 100.0 and run.at(100000) == 800.0
