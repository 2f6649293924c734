"""The report over ledger entries: one run per seed, IQM, the paired column, generated docs blocks."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from s2r_lightning import ledger
from s2r_lightning.report import iqm_ci, one_per_seed, paired, scan, summarise, write_block


def entry(root: Path, agent: str, seed: int, curve: list[float], precision: str = "32-true", date: str = "2026-12-01",
          variant: str = "", source: str = "run") -> Path:
    key = ledger.Key("cartpole_swingup", agent, seed, "default", variant)
    d = key.folder(root, precision)
    d.mkdir(parents=True)
    with (d / "eval.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_step", "updates", "episodes", "return_mean", "return_std"])
        for i, v in enumerate(curve):
            w.writerow([i * 50000, "", "", v, ""])
    meta = {"source": source, "task": key.task, "agent": agent, "variant": variant, "setting": "default", "seed": seed,
            "precision": precision, "action_repeat": 8, "env_steps": (len(curve) - 1) * 50000, "date": date,
            "machine": {"cpu": {"model": "TestCPU", "flags": []}}, "wall_s": 600.0, "env_steps_per_s": 166.7}
    (d / "run.json").write_text(json.dumps(meta))
    return d


def test_paired_difference_and_one_run_per_seed(tmp_path: Path) -> None:
    for seed, (r, s) in enumerate([(300, 500), (400, 450), (500, 400)], start=1):
        entry(tmp_path, "rad", seed, [0, r / 2, r])
        entry(tmp_path, "s2r", seed, [0, s / 2, s])
    entry(tmp_path, "rad", 1, [0, 50, 999], precision="bf16-mixed")  # the odd precision out for seed 1
    entry(tmp_path, "s2r", 4, [0, 1, 2])  # no RAD partner: not in the paired column
    runs = scan(tmp_path)
    assert len(runs) == 8
    summary = summarise(runs, [100000], reps=200)
    rad = summary["cartpole_swingup/rad/default"]["columns"]["100000"]
    assert rad["values"] == {1: 300.0, 2: 400.0, 3: 500.0}  # the 32-true run of seed 1 (its group's precision)
    assert rad["mean"] == pytest.approx(400.0) and rad["se"] == pytest.approx(57.735, abs=1e-3)
    vs = summary["cartpole_swingup/s2r/default"]["columns"]["100000"]["vs_rad"]
    assert vs["seeds"] == [1, 2, 3] and vs["ahead"] == 2
    assert vs["mean"] == pytest.approx((200 + 50 - 100) / 3)
    assert summary["cartpole_swingup/rad/default"]["columns"]["100000"]["vs_rad"] is None


def test_one_per_seed_prefers_the_groups_precision_then_the_newest() -> None:
    from s2r_lightning.report import RunRecord

    def rec(seed: int, precision: str, date: str) -> RunRecord:
        return RunRecord(Path(f"{seed}{precision}{date}"), "t", "a", "default", seed, 1, {}, precision=precision, date=date)

    chosen = one_per_seed([rec(1, "b", "1"), rec(1, "f", "2"), rec(2, "f", "1"), rec(3, "f", "1"), rec(3, "f", "5")])
    assert [(r.seed, r.precision, r.date) for r in chosen] == [(1, "f", "2"), (2, "f", "1"), (3, "f", "5")]


def test_iqm_ci_and_paired_by_hand() -> None:
    point, lo, hi = iqm_ci([10.0, 20.0, 30.0, 40.0], reps=500)
    assert point == pytest.approx(25.0)  # the mean of the middle half
    assert (lo, hi) == (10.0, 40.0)  # 4 seeds: the 2.5 % tails hold a resample's extreme IQM
    point5, lo5, hi5 = iqm_ci([10.0, 20.0, 30.0, 40.0, 50.0], reps=2000)
    assert point5 == pytest.approx(30.0) and 10.0 < lo5 < point5 < hi5 < 50.0  # from 5 seeds: narrower
    assert iqm_ci([7.0]) == (7.0, None, None)  # one seed: no interval
    assert paired({1: 5.0}, {2: 3.0}) is None
    assert paired({1: 5.0, 2: 1.0}, {1: 3.0, 2: 2.0})["ahead"] == 1


def test_write_block_replaces_only_its_block(tmp_path: Path) -> None:
    doc = tmp_path / "d.md"
    doc.write_text("before\n<!-- results:begin -->\nold\n<!-- results:end -->\nafter\n")
    write_block(doc, "results", ["new", "lines"])
    assert doc.read_text() == "before\n<!-- results:begin -->\nnew\nlines\n<!-- results:end -->\nafter\n"
    from s2r_lightning.errors import ConfigError

    with pytest.raises(ConfigError, match="no '<!-- other:begin -->'"):
        write_block(doc, "other", ["x"])


def test_docs_block_from_the_ledger(tmp_path: Path) -> None:
    from s2r_lightning.report import report

    root = tmp_path / "results"
    entry(root, "rad", 1, [0, 100, 300])
    entry(root, "s2r", 1, [0, 200, 500], source="transcribed")
    docs, readme = tmp_path / "b.md", tmp_path / "R.md"
    docs.write_text("# B\n<!-- results:begin -->\n<!-- results:end -->\n")
    readme.write_text("# R\n<!-- results-summary:begin -->\n<!-- results-summary:end -->\n")
    report(root, tmp_path / "out", [100000], reps=50, docs=docs, summary_into=readme)
    text = docs.read_text()
    assert "| cartpole_swingup | s2r | default | 500 ± - (1) |" in text  # one seed: no s.e.
    assert "| 500ft |" in text and "| 300f |" in text  # per seed: precision, then t for a transcribed run
    assert "15 runs" not in text and "2 runs, the newest recorded 2026-12-01)" in text
    assert "100k published (its step unit: see Caution)" in text
    assert "+200" in text and "TestCPU" in text and "transcribed" in text
    assert "out/curves_cartpole_swingup.png" in text
    assert "| cartpole_swingup | s2r | default | 500 ± - (1) | +200 ± - (1 of 1) |" in readme.read_text()
    # neither entry recorded its config: the check of configurations says it could not look at them
    assert "Seeds without a recorded configuration" in text
    assert "cartpole_swingup / s2r / default: s1 (transcribed, 2026-12-01)" in text


def test_the_iqm_is_shown_from_four_seeds(tmp_path: Path) -> None:
    from s2r_lightning.report import MIN_IQM_SEEDS

    for seed, final in enumerate([100.0, 200.0, 300.0], start=1):
        entry(tmp_path, "rad", seed, [0, 50, final])
    col = summarise(scan(tmp_path), [100000], reps=200)["cartpole_swingup/rad/default"]["columns"]["100000"]
    # three seeds: trim_mean(0.25) would trim nothing and its interval would be the range
    assert MIN_IQM_SEEDS == 4 and col["n"] == 3 and col["iqm"] is None and col["iqm_lo"] is None
    entry(tmp_path, "rad", 4, [0, 50, 1000.0])
    col = summarise(scan(tmp_path), [100000], reps=200)["cartpole_swingup/rad/default"]["columns"]["100000"]
    assert col["iqm"] == pytest.approx(250.0)  # the middle two of 100, 200, 300, 1000
    assert (col["iqm_lo"], col["iqm_hi"]) == (100.0, 1000.0)  # at 4 seeds the interval is the range


def test_every_pair_against_rad_is_listed_with_its_precisions(tmp_path: Path) -> None:
    from s2r_lightning.report import report

    root = tmp_path / "results"
    entry(root, "rad", 1, [0, 100, 558])
    entry(root, "rad", 1, [0, 100, 502], precision="bf16-mixed", date="2026-11-01")
    entry(root, "rad", 2, [0, 100, 300])
    entry(root, "s2r", 1, [0, 100, 658], precision="bf16-mixed")
    entry(root, "s2r", 2, [0, 100, 400], precision="bf16-mixed")  # RAD has seed 2 in 32-true only
    docs = tmp_path / "b.md"
    docs.write_text("<!-- results:begin -->\n<!-- results:end -->\n")
    report(root, tmp_path / "out", [100000], reps=50, docs=docs)
    text = docs.read_text()
    assert "| cartpole_swingup | s2r | rad | default | 100k | s1: 658b vs 502b, s2: 400b vs 300f | +128 ± 28 (2 of 2) |" in text
    assert "s.e. = the sample standard deviation, n - 1" in text


def test_an_evaluation_just_past_a_column_is_the_columns() -> None:
    from s2r_lightning.report import RunRecord

    # action repeat 3: the evaluation of the 10k cadence fires at the first policy step past 10000
    r = RunRecord(Path("x"), "t", "rad", "default", 1, 3, {0.0: 1.0, 10002.0: 5.0, 19998.0: 7.0, 20001.0: 9.0})
    assert r.at(10000) == 5.0 and r.at(10005) is None and r.at(9995) is None
    assert r.at(20000) == 9.0  # two within one policy step: the nearer


def test_runs_table_marks_wall_times_that_include_pauses(tmp_path: Path) -> None:
    from s2r_lightning.report import runs_lines

    entry(tmp_path, "rad", 1, [0, 100, 300])  # a run recorded without paused_s
    counted = entry(tmp_path, "rad", 2, [0, 100, 300])
    meta = json.loads((counted / "run.json").read_text())
    (counted / "run.json").write_text(json.dumps({**meta, "paused_s": 0.0, "learning_env_steps_per_s": 180.25,
                                                  "machine": {"cpu": {"model": "AMD EPYC", "flags": ["avx512_bf16"]}, "cores": 2},
                                                  "jobs_at_a_time": 2, "jobs_at_a_time_per_segment": [None, 1, 2]}))
    entry(tmp_path, "s2r", 1, [0, 200, 500], source="transcribed")
    shared = entry(tmp_path, "s2r", 2, [0, 200, 500])
    meta = json.loads((shared / "run.json").read_text())
    (shared / "run.json").write_text(json.dumps({**meta, "paused_s": 0.0, "jobs_at_a_time": 2,  # no per-segment record
                                                 "git_commit": "0123456789abcdef",  # trained over 3 commits
                                                 "git_commits": ["aaaaaaaaaaaa", "bbbbbbbbbbbb", "0123456789abcdef"]}))
    lines = runs_lines(scan(tmp_path))
    rows = {(line.split(" | ")[0], line.split(" | ")[1]): line for line in lines if line.startswith("| cartpole")}
    assert rows[("| cartpole_swingup / rad / default", "1")].endswith("| - | 10 * | 166.7 * | - |")
    assert rows[("| cartpole_swingup / rad / default", "2")].endswith("| AMD EPYC (AVX512-BF16), 2 cores | 1-2 | 10 | 166.7 | 180.2 |")
    assert rows[("| cartpole_swingup / s2r / default", "1")].endswith("| - | 10 | 166.7 | - |")  # transcribed: no wall claim
    assert rows[("| cartpole_swingup / s2r / default", "2")].endswith("| 2 | 10 | 166.7 | - |")
    assert "| 2026-12-01 | 0123456789ab (+2) | TestCPU |" in rows[("| cartpole_swingup / s2r / default", "2")]
    assert "| 2026-12-01 | - | TestCPU |" in rows[("| cartpole_swingup / s2r / default", "1")]  # no commit recorded
    assert lines[-1].startswith("\\* recorded before the campaign counted its pauses")


def test_generalisation_table_from_the_entries(tmp_path: Path) -> None:
    from s2r_lightning.report import generalisation_lines

    for seed, (own, default) in enumerate([(300.0, 200.0), (500.0, 100.0)], start=1):
        d = entry(tmp_path, "rad", seed, [0, 100, own])
        meta = json.loads((d / "run.json").read_text())
        (d / "run.json").write_text(json.dumps({**meta, "setting": "image"}))
        (d / ledger.GENERALISATION_JSON).write_text(json.dumps(
            {"default": {"episode_return_mean": default}, "image": {"episode_return_mean": own - 10}}))
    entry(tmp_path, "s2r", 1, [0, 100, 300])  # no generalisation: not in the table
    runs = scan(tmp_path)
    assert [r.generalisation.keys() for r in runs if r.agent == "rad"] == [{"default", "image"}] * 2
    lines = generalisation_lines(runs)
    assert lines[0] == ("| task | agent | trained on | env steps | last evaluation in training | final checkpoint on default | "
                        "final checkpoint on image |")
    assert lines[2:] == ["| cartpole_swingup | rad | image | 100,000 | 400 ± 100 (s1: 300, s2: 500) | 150 ± 50 (s1: 200, s2: 100) "
                         "| 390 ± 100 (s1: 290, s2: 490) |"]
    assert generalisation_lines([r for r in runs if r.agent == "s2r"]) == []
    # seeds whose final checkpoints stand at different env steps: each seed's step is named
    d = tmp_path / "cartpole_swingup" / "rad" / "default" / "32-true" / "seed_2"
    (d / "eval.csv").write_text("env_step,updates,episodes,return_mean,return_std\n0,,,0,\n150000,,,500,\n")
    row = generalisation_lines(scan(tmp_path))[2]
    assert "| image | s1: 100,000, s2: 150,000 | 400 ± 100 (s1: 300, s2: 500) |" in row


def test_pairing_takes_rad_s_run_in_the_agent_s_precision(tmp_path: Path) -> None:
    entry(tmp_path, "rad", 1, [0, 100, 558])
    entry(tmp_path, "rad", 1, [0, 100, 502], precision="bf16-mixed", date="2026-11-01")
    entry(tmp_path, "rad", 2, [0, 100, 300])
    entry(tmp_path, "s2r", 1, [0, 100, 658], precision="bf16-mixed")
    entry(tmp_path, "s2r", 2, [0, 100, 400])
    summary = summarise(scan(tmp_path), [100000], reps=200)
    assert summary["cartpole_swingup/rad/default"]["columns"]["100000"]["values"] == {1: 558.0, 2: 300.0}
    vs = summary["cartpole_swingup/s2r/default"]["columns"]["100000"]["vs_rad"]
    assert vs["seeds"] == [1, 2] and vs["mean"] == pytest.approx(((658 - 502) + (400 - 300)) / 2)


def test_a_seed_counts_in_a_column_with_whichever_of_its_runs_reached_it(tmp_path: Path) -> None:
    entry(tmp_path, "rad", 1, [0, 100])  # 32-true, stopped at 50k
    entry(tmp_path, "rad", 1, [0, 90, 250], precision="bf16-mixed")
    entry(tmp_path, "rad", 2, [0, 100, 300])
    entry(tmp_path, "rad", 3, [0, 100, 350])
    col = summarise(scan(tmp_path), [50000, 100000], reps=200)["cartpole_swingup/rad/default"]["columns"]
    assert col["50000"]["values"] == {1: 100.0, 2: 100.0, 3: 100.0} and col["50000"]["precision"][1] == "32-true"
    assert col["100000"]["values"] == {1: 250.0, 2: 300.0, 3: 350.0} and col["100000"]["precision"][1] == "bf16-mixed"
    assert col["100000"]["not_reached"] == []


def test_episodes_per_evaluation_in_words() -> None:
    from s2r_lightning.report import RunRecord, episodes_text

    def rec(n: int | None) -> RunRecord:
        return RunRecord(Path("x"), "t", "a", "default", 1, 1, {}, episodes=n)

    assert episodes_text([rec(10), rec(10)]) == "10 episodes per evaluation"
    assert episodes_text([rec(10), rec(5)]) == "5 or 10 episodes per evaluation (each run's in its eval.csv)"
    assert episodes_text([rec(10), rec(None)]) == "10 episodes per evaluation where recorded"
    assert episodes_text([rec(None)]) == "episodes per evaluation not recorded"


def test_a_variant_is_paired_with_its_own_agent(tmp_path: Path) -> None:
    from s2r_lightning.report import report

    root = tmp_path / "results"
    for seed, (plain, shared) in enumerate([(600, 700), (700, 650), (500, 620)], start=1):
        entry(root, "rad", seed, [0, 100, 300])
        entry(root, "s2r", seed, [0, 100, plain], precision="bf16-mixed")
        entry(root, "s2r", seed, [0, 100, shared], precision="bf16-mixed", variant="shared_crop")
    entry(root, "s2r", 1, [0, 100, 999], date="2026-11-01")  # 32-true: not the partner of a bf16 run
    entry(root, "s2r", 4, [0, 100, 800], precision="bf16-mixed", variant="shared_crop")  # no partner
    summary = summarise(scan(root), [100000], reps=200)
    vs = summary["cartpole_swingup/s2r+shared_crop/default"]["columns"]["100000"]["vs_base"]
    assert vs["seeds"] == [1, 2, 3] and vs["ahead"] == 2
    assert vs["mean"] == pytest.approx((100 - 50 + 120) / 3)
    assert summary["cartpole_swingup/s2r/default"]["columns"]["100000"]["vs_base"] is None  # not a variant
    assert summary["cartpole_swingup/s2r+shared_crop/default"]["columns"]["100000"]["vs_rad"]["n"] == 3
    docs = tmp_path / "b.md"
    docs.write_text("<!-- results:begin -->\n<!-- results:end -->\n")
    report(root, tmp_path / "out", [100000], reps=50, docs=docs)
    row = next(ln for ln in docs.read_text().splitlines() if ln.startswith("| cartpole_swingup | s2r+shared_crop | s2r |"))
    assert "s1: 700b vs 600b, s2: 650b vs 700b, s3: 620b vs 500b" in row and "+57 ± 54 (2 of 3)" in row
    assert "Variants against their own agent" in (tmp_path / "out" / "report.md").read_text()


def test_an_entry_keeps_its_config_and_a_group_that_mixes_configs_is_named(tmp_path: Path) -> None:
    from s2r_lightning.report import config_differences, report

    root = tmp_path / "results"
    for seed, share in [(1, False), (2, False), (3, True)]:
        run = tmp_path / "runs" / f"seed_{seed}"
        run.mkdir(parents=True)
        trainer = "\ntrainer:\n  threads: 2" if seed == 1 else ""  # how it ran: not the experiment
        extra = "\n  schema_added_later: 1" if seed == 2 else ""  # a key only one config has
        (run / "config.yaml").write_text(f"steps: 100000\ntask:\n  name: cartpole_swingup\n  action_repeat: 8\n"
                                         f"agent:\n  name: s2r\n  share_next_crop: {str(share).lower()}{extra}\n"
                                         f"seed: {seed}{trainer}\n")
        (run / "eval.csv").write_text("env_step,updates,episodes,return_mean\n0,0,0,10\n100000,12000,100,600\n")
        (run / "metrics.csv").write_text("env_step,perf/elapsed_s\n100000,1000.0\n")
        dest = ledger.record(run, root, ledger.Key("cartpole_swingup", "s2r", seed), command=["train"], overrides=[],
                             repo=tmp_path, precision="bf16-mixed")
        assert (dest / "config.yaml").read_text() == (run / "config.yaml").read_text()
    entry(root, "s2r", 4, [0, 100, 500], precision="bf16-mixed", source="transcribed")  # no config: not compared
    runs = scan(root)
    assert len(runs) == 4  # the entries' config.yaml files are not taken for run directories
    lines = config_differences(runs)
    assert lines == ["- cartpole_swingup / s2r / default: `agent.share_next_crop`: false (s1, s2), true (s3)"]
    assert config_differences([r for r in runs if r.seed != 3]) == []
    docs = tmp_path / "b.md"
    docs.write_text("<!-- results:begin -->\n<!-- results:end -->\n")
    out = report(root, tmp_path / "out", [100000], reps=50, docs=docs)
    assert out["config_differences"] == lines and lines[0] in docs.read_text()
    assert lines[0] in (tmp_path / "out" / "report.md").read_text()


def test_a_replaced_entry_is_swapped_whole_and_its_leftovers_are_not_entries(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import shutil

    root, run = tmp_path / "results", tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text("steps: 100000\ntask:\n  name: cartpole_swingup\n  action_repeat: 8\nseed: 1\n")
    (run / "metrics.csv").write_text("env_step,perf/elapsed_s\n100000,1000.0\n")
    key = ledger.Key("cartpole_swingup", "rad", 1)
    finals = []
    for final in (400, 650):
        (run / "eval.csv").write_text(f"env_step,updates,episodes,return_mean\n100000,12000,100,{final}\n")
        dest = ledger.record(run, root, key, command=["train"], overrides=[], repo=tmp_path, precision="32-true")
        finals.append([e.meta["final_return"] for e in ledger.entries(root)])
    assert finals == [[400.0], [650.0]]
    assert sorted(p.name for p in dest.parent.iterdir()) == ["seed_1"]  # the replaced entry is gone
    # killed while deleting the entry it replaces (one file gone): the new entry is already whole
    def dies_halfway(path: Path, *args: object, **kwargs: object) -> None:
        if Path(path).is_dir() and not Path(path).name.endswith(".tmp"):
            (Path(path) / "eval.csv").unlink()
            raise KeyboardInterrupt
    (run / "eval.csv").write_text("env_step,updates,episodes,return_mean\n100000,12000,100,700\n")
    monkeypatch.setattr(ledger.shutil, "rmtree", dies_halfway)
    with pytest.raises(KeyboardInterrupt):
        ledger.record(run, root, key, command=["train"], overrides=[], repo=tmp_path, precision="32-true")
    monkeypatch.undo()
    [entry] = ledger.entries(root)
    assert entry.meta["final_return"] == 700.0 and entry.evals
    shutil.rmtree(dest.parent / "seed_1.old")
    # what a kill between the two renames (or inside a write) leaves is never read as an entry
    for leftover in ("seed_1.old", "seed_1.tmp"):
        (dest.parent / leftover).mkdir()
        (dest.parent / leftover / ledger.RUN_JSON).write_text((dest / ledger.RUN_JSON).read_text())
    assert [e.path for e in ledger.entries(root)] == [dest]


def test_a_ddp_entry_reaches_its_budget_at_its_own_stride(tmp_path: Path) -> None:
    """Two ranks in lockstep with action repeat 8 move 16 env steps per policy step: a budget of
    100008 ends at 100000, which satisfies the job and is the entry's 100k evaluation."""
    d = entry(tmp_path, "rad", 1, [0, 100])
    meta = json.loads((d / "run.json").read_text())
    (d / "eval.csv").write_text("env_step,updates,episodes,return_mean,return_std\n0,,,0,\n100000,,,250,\n")
    (d / "run.json").write_text(json.dumps({**meta, "env_steps": 100000}))
    (d / "config.yaml").write_text("trainer:\n  devices: 2\n  num_nodes: 1\n")
    key = ledger.Key("cartpole_swingup", "rad", 1)
    assert ledger.entries(tmp_path)[0].ranks == 2
    assert ledger.find(tmp_path, key, 100008) is not None  # one rank would end at 100008
    (run,) = scan(tmp_path)
    assert run.ranks == 2 and run.at(100008) == 250.0


def test_regroup_swaps_a_default_and_its_variant_and_keeps_what_was_recorded(tmp_path: Path) -> None:
    root = tmp_path / "results"
    for seed, (plain, shared) in enumerate([(600, 700), (700, 650)], start=1):
        entry(root, "s2r", seed, [0, 100, plain], precision="bf16-mixed")
        entry(root, "s2r", seed, [0, 100, shared], precision="bf16-mixed", variant="shared_crop")
    old = {e.key: e.path.joinpath("eval.csv").read_text() for e in ledger.entries(root)}
    shared = [e for e in ledger.entries(root) if e.key.variant == "shared_crop"]
    with pytest.raises(ValueError, match="is there already"):  # the default's seeds still hold the place
        ledger.regroup(shared[0], root, variant="", overrides=[], why="x")
    assert [e.key.variant for e in ledger.entries(root)].count("shared_crop") == 2  # nothing moved
    for e in [e for e in ledger.entries(root) if e.key.variant == ""]:
        ledger.regroup(e, root, variant="independent_crop", overrides=["agent.share_next_crop=false"], why="old default")
    for e in shared:
        ledger.regroup(e, root, variant="", overrides=[], why="the new default")
    assert not (root / "cartpole_swingup" / "s2r+shared_crop").exists()  # emptied group folders go
    moved = {e.key: e for e in ledger.entries(root)}
    assert set(moved) == {ledger.Key("cartpole_swingup", "s2r", s, "default", v) for s in (1, 2) for v in ("", "independent_crop")}
    first = moved[ledger.Key("cartpole_swingup", "s2r", 1)]
    assert first.path == root / "cartpole_swingup" / "s2r" / "default" / "bf16-mixed" / "seed_1"
    assert first.path.joinpath("eval.csv").read_text() == old[ledger.Key("cartpole_swingup", "s2r", 1, "default", "shared_crop")]
    assert first.meta["regrouped"][0]["from"] == {"variant": "shared_crop", "overrides": []}
    assert first.meta["regrouped"][0]["why"] == "the new default" and first.meta["overrides"] == []
    summary = summarise(scan(root), [100000], reps=100)
    vs = summary["cartpole_swingup/s2r+independent_crop/default"]["columns"]["100000"]["vs_base"]
    assert vs["seeds"] == [1, 2] and vs["mean"] == pytest.approx((-100 + 50) / 2)
