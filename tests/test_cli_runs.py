"""s2r_lightning.cli_runs: a training subprocess's command and its log beside the run directory."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from s2r_lightning.cli_runs import log_path, log_tail, start, train_command


def test_the_command_is_the_training_cli_under_this_interpreter() -> None:
    assert train_command(["agent=rad", "seed=2"]) == [sys.executable, "-m", "s2r_lightning.train", "agent=rad",
                                                      "seed=2"]


def _say(stdout: str, stderr: str, code: int = 0) -> list[str]:
    """A stand-in for the CLI: prints to stdout, then to stderr, and exits with `code`."""
    return [sys.executable, "-c", f"import sys; print({stdout!r}, flush=True); print({stderr!r}, file=sys.stderr); "
            f"sys.exit({code})"]


def test_output_goes_to_the_log_beside_the_run_directory(tmp_path: Path) -> None:
    run_dir = tmp_path / "task" / "seed_1"
    assert log_path(run_dir) == tmp_path / "task" / "seed_1.log"
    proc = start(_say("one\ntwo", "three", code=3), run_dir, cwd=tmp_path, env=os.environ)
    assert proc.wait(timeout=60) == 3
    assert log_path(run_dir).read_text().splitlines() == ["one", "two", "three"]  # stdout, then stderr
    assert log_tail(run_dir, 2) == "    two\n    three"
    assert not run_dir.exists()  # the run directory is the run's to make


def test_a_resumed_run_appends_to_its_log_and_a_new_one_starts_afresh(tmp_path: Path) -> None:
    run_dir = tmp_path / "seed_1"
    for lines, append in ((("first", "a"), False), (("second", "b"), True)):
        assert start(_say(*lines), run_dir, cwd=tmp_path, env=os.environ, append=append).wait(timeout=60) == 0
    assert log_path(run_dir).read_text().split() == ["first", "a", "second", "b"]
    assert start(_say("third", "c"), run_dir, cwd=tmp_path, env=os.environ).wait(timeout=60) == 0
    assert log_path(run_dir).read_text().split() == ["third", "c"]
