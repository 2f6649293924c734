"""The tests' shared builders: the project's config composed in-process, tiny batches, benchmark
scripts as modules and interrupted CLI runs (tiny shapes so everything runs fast on 2 CPU cores)."""

from __future__ import annotations

import importlib.util
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import DictConfig

from s2r_lightning.config import CONF_DIR, preprocess_argv
from s2r_lightning.data.replay import ReplayBatch
from s2r_lightning.schema import composition_error

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"

#: a tiny but complete pipeline: small frames, short episodes, small nets (seconds on 2 cores)
TINY = [
    "preset=smoke",
    "steps=160",
    "env.image_size=32",
    "env.episode_length=80",
    "agent.crop_size=28",
    "agent.hidden_dim=32",
    "agent.batch_size=8",
    "agent.init_steps=10",
    "eval.every=80",
    "eval.episodes=1",
    "checkpoint.every=80",
    "logger.log_every=5",
    "logger.progress=false",
]


def compose_cfg(overrides: list[str]) -> DictConfig:
    """The config as the CLI composes it: a value the schema refuses is the CLI's one-line
    ConfigError."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        try:
            return compose(config_name="train", overrides=preprocess_argv(overrides))
        except ConfigCompositionException as err:
            config_err = composition_error(err)
            if config_err is None:
                raise
            raise config_err from None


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


def killed_and_resumed(cli: Callable[..., list[str]], tmp_path: Path, timeout: float = 300) -> tuple[Path, Path]:
    """(ref, run): `cli(run_dir, *extra)` run once uninterrupted into tmp_path/ref, and once into
    tmp_path/run killed (SIGKILL) after its first periodic checkpoint, then resumed to the end."""
    ref, run = tmp_path / "ref", tmp_path / "run"
    subprocess.run(cli(ref), cwd=tmp_path, check=True, capture_output=True, timeout=timeout)
    code, _, _ = interrupt_after_first_checkpoint(cli(run), run, tmp_path, signal.SIGKILL)
    assert code == -signal.SIGKILL
    done = subprocess.run(cli(run, "resume=last"), cwd=tmp_path, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, done.stderr[-3000:]
    return ref, run
