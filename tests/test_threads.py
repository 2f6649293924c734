"""trainer.threads and trainer.matmul_precision: the values reach torch; threads=auto divides the
process's cores by the jobs sharing them."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch
from helpers import TINY, compose_cfg

from s2r_lightning import threads
from s2r_lightning.config import ConfigError, validate
from s2r_lightning.train import train


@pytest.fixture
def keep_threads():
    n, mp = torch.get_num_threads(), torch.get_float32_matmul_precision()
    yield
    torch.set_num_threads(n)
    torch.set_float32_matmul_precision(mp)


def test_auto_is_affinity_cores_over_jobs_sharing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(threads, "affinity_cores", lambda: 8)
    monkeypatch.delenv(threads.SHARING_ENV, raising=False)
    assert threads.resolve("auto") == 8
    monkeypatch.setenv(threads.SHARING_ENV, "3")
    assert threads.resolve("auto") == 2
    assert threads.resolve("auto", local_ranks=2) == 1
    monkeypatch.setenv(threads.SHARING_ENV, "16")
    assert threads.resolve("auto") == 1  # never 0
    assert threads.resolve(5) == 5  # an explicit count is taken as it is
    monkeypatch.setenv(threads.SHARING_ENV, "two")
    with pytest.raises(ValueError, match=threads.SHARING_ENV):
        threads.resolve("auto")


@pytest.mark.parametrize("value", [0, -1, "many", 1.5])
def test_bad_values_name_the_field(value: object) -> None:
    cfg = compose_cfg([*TINY, "agent=state_sac"])
    cfg.trainer.threads = value
    with pytest.raises(ConfigError, match="trainer.threads"):
        validate(cfg)


@pytest.mark.parametrize(("value", "sharing", "want", "matmul"), [(1, None, 1, "high"), ("auto", "2", None, "medium")])
def test_the_value_reaches_torch(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, keep_threads: None,
                                 value: object, sharing: str | None, want: int | None, matmul: str) -> None:
    if sharing is not None:
        monkeypatch.setenv(threads.SHARING_ENV, sharing)
    torch.set_num_threads(3)  # anything else than what the run should set
    monkeypatch.setenv("OMP_NUM_THREADS", "7")  # put back after the test
    cfg = compose_cfg([*TINY, "agent=state_sac", f"run_dir={tmp_path / 'run'}", "steps=80", "eval.episodes=1",
                       f"trainer.threads={value}", f"trainer.matmul_precision={matmul}"])
    torch.set_float32_matmul_precision("highest")
    train(cfg)
    expected = want if want is not None else max(1, threads.affinity_cores() // 2)
    assert torch.get_num_threads() == expected and torch.get_float32_matmul_precision() == matmul
    # what Lightning's DDP launcher reads before it would reset rank 0 to cores // ranks
    assert os.environ["OMP_NUM_THREADS"] == str(expected)


@pytest.mark.parametrize("value", ["low", "tf32", 1])
def test_a_bad_matmul_precision_names_the_field(value: object) -> None:
    cfg = compose_cfg([*TINY, "agent=state_sac"])
    cfg.trainer.matmul_precision = value
    with pytest.raises(ConfigError, match="trainer.matmul_precision.*highest, high, medium"):
        validate(cfg)


def test_each_test_worker_leaves_the_other_cores_to_the_other_workers() -> None:
    """Under pytest-xdist (`make test`), a worker and the runs it starts take cores // workers
    threads: with torch's default each of them would spin on every core."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0") or 0)
    if workers <= 1:
        pytest.skip("checks the pytest-xdist workers of `make test`; this session runs in one process")
    assert os.environ[threads.SHARING_ENV] == str(workers)
    assert threads.resolve("auto") == max(1, threads.affinity_cores() // workers)
    assert torch.get_num_threads() == threads.resolve("auto")
