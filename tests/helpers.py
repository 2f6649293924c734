"""Small shared builders for the tests (tiny shapes so everything runs fast on 2 CPU cores)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import time
from pathlib import Path
from types import ModuleType

import torch

from s2r_lightning.data.replay import ReplayBatch

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def load_benchmark(name: str) -> ModuleType:
    """benchmarks/<name>.py as a module (the scripts are not a package), registered in sys.modules
    under `bench_<name>` so their dataclasses resolve annotations through it."""
    spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCHMARKS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def random_batch(
    batch: int = 8, *, channels: int = 9, size: int = 24, action_dim: int = 2, seed: int = 0
) -> ReplayBatch:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randint(0, 256, (batch, channels, size, size), dtype=torch.uint8, generator=g)
    next_obs = torch.randint(0, 256, (batch, channels, size, size), dtype=torch.uint8, generator=g)
    return ReplayBatch(
        obs=obs,
        action=torch.rand(batch, action_dim, generator=g) * 2 - 1,
        reward=torch.rand(batch, 1, generator=g),
        next_obs=next_obs,
        not_done=torch.ones(batch, 1),
        discount=torch.full((batch, 1), 0.99),
    )


def perturb(module: torch.nn.Module, seed: int) -> None:
    """Move a network away from its online copy (or its initialisation) by noise of ~30 % of each
    parameter's scale, so that a loss using the wrong network gives other values than the hand
    computation."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=g) * (p.abs().mean() + 0.05))


def interrupt_after_first_checkpoint(cmd: list[str], run_dir: Path, cwd: Path, sig: int,
                                     delay_s: float = 0.0) -> tuple[int, str, str]:
    """Start a training CLI run, send `sig` `delay_s` seconds after its first periodic checkpoint
    (env step 80) is written and named last.ckpt; (exit code, stdout, stderr)."""
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    target = run_dir / "checkpoints" / "step_000000080.ckpt"
    last = target.with_name("last.ckpt")  # the step file is named last.ckpt just after it is written
    deadline = time.time() + 240
    while not last.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    assert target.exists(), "no periodic checkpoint was written"
    time.sleep(delay_s)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    return proc.returncode, out.decode(), err.decode()
