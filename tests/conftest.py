"""Test tiers: the modules whose tests train (CLI subprocesses, in-process runs, sweeps) are marked
`integration`, so `make test-fast` (unit tests only) stays within minutes. A test elsewhere that
trains carries the marker itself.

Under pytest-xdist (`make test` runs one worker per core) each worker is one of several jobs on
the machine's cores: it gives torch cores // workers threads and tells the runs it starts through
S2R_JOBS_SHARING_CPUS, the variable `trainer.threads=auto` divides by, so the workers and their
subprocesses do not spin against each other."""

from __future__ import annotations

import os

import pytest

#: test modules where (nearly) every test trains an agent or drives the CLI
INTEGRATION_MODULES = {
    "test_campaign", "test_console", "test_ddp", "test_evaluate", "test_faults", "test_policy",
    "test_requeue_signal", "test_resume", "test_resume_baselines", "test_sweeps", "test_training",
    "test_wandb_logger", "test_threads", "test_smoke_slow", "test_eval_control",
}


def pytest_configure(config: pytest.Config) -> None:
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0") or 0)
    if workers > 1 and "PYTEST_XDIST_WORKER" in os.environ:
        import torch

        from s2r_lightning import threads

        os.environ.setdefault(threads.SHARING_ENV, str(workers))
        torch.set_num_threads(threads.resolve("auto"))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.module is not None and item.module.__name__.rsplit(".", 1)[-1] in INTEGRATION_MODULES:
            item.add_marker(pytest.mark.integration)
