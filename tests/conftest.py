"""Test tiers: the modules whose tests train (CLI subprocesses, in-process runs, sweeps) are marked
`integration`, so `make test-fast` (unit tests only) stays within minutes. A test elsewhere that
trains carries the marker itself."""

from __future__ import annotations

import pytest

#: test modules where (nearly) every test trains an agent or drives the CLI
INTEGRATION_MODULES = {
    "test_campaign", "test_console", "test_ddp", "test_evaluate", "test_faults", "test_policy",
    "test_requeue_signal", "test_resume", "test_resume_baselines", "test_sweeps", "test_training",
    "test_wandb_logger", "test_threads", "test_smoke_slow", "test_eval_control",
}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.module is not None and item.module.__name__.rsplit(".", 1)[-1] in INTEGRATION_MODULES:
            item.add_marker(pytest.mark.integration)
