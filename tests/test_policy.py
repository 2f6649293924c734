"""Export and load_policy: an exported policy acts exactly like its checkpoint; the CLI's errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import TINY, compose_cfg

from s2r_lightning import build, load_policy
from s2r_lightning.export import main as export_main
from s2r_lightning.policy import PolicyError
from s2r_lightning.train import train


@pytest.fixture(scope="module", params=["rad", "state_sac"])
def checkpoint(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    run_dir = tmp_path_factory.mktemp(request.param) / "run"
    train(compose_cfg([*TINY, f"agent={request.param}", f"run_dir={run_dir}", "steps=80", "eval.episodes=1"]))
    return run_dir / "checkpoints" / "last.ckpt"


def test_export_acts_like_the_checkpoint(checkpoint: Path, tmp_path: Path) -> None:
    out = tmp_path / "policy.pt"
    result = export_main([str(checkpoint), "--out", str(out)])
    assert out.is_file() and result["bytes"] == out.stat().st_size
    assert out.stat().st_size < checkpoint.stat().st_size / 2  # no replay, optimisers or RNG state
    exported, full = load_policy(out), load_policy(checkpoint)
    assert exported.obs_spec == full.obs_spec and exported.action_spec == full.action_spec
    assert not exported.has_critic and full.has_critic
    env = exported.make_env(seed=3)
    assert tuple(env.observation_shape) == exported.obs_spec.shape
    step = env.reset()
    obs = [step.obs]
    for _ in range(5):
        a = exported.act(step.obs)
        assert a.shape == exported.action_spec.shape and isinstance(a, np.ndarray)
        np.testing.assert_array_equal(a, full.act(step.obs))
        step = env.step(a)
        obs.append(step.obs)
    batch = np.stack(obs)  # a batch of uint8 frames as the env returns them, and a torch batch
    np.testing.assert_array_equal(exported.act(batch), full.act(batch))
    t = exported.act(torch.as_tensor(batch))
    assert isinstance(t, torch.Tensor) and t.shape == (len(obs), *exported.action_spec.shape)
    # the module rebuilt by build.load_module acts the same as well
    module = build.load_module(checkpoint).eval()
    np.testing.assert_array_equal(module.act_numpy(obs[0], deterministic=True), exported.act(obs[0]))


def test_with_critic_and_refusals(checkpoint: Path, tmp_path: Path) -> None:
    out = tmp_path / "p.pt"
    export_main([str(checkpoint), "--out", str(out), "--with-critic"])
    policy = load_policy(out)
    assert policy.has_critic
    ref = build.load_module(checkpoint)
    for k, v in ref.critic.state_dict().items():
        torch.testing.assert_close(policy.module.critic.state_dict()[k], v)
    before = out.read_bytes()
    cli = [sys.executable, "-m", "s2r_lightning.export"]
    again = subprocess.run([*cli, str(checkpoint), "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert again.returncode == 2 and "exists" in again.stderr and len(again.stderr.strip().splitlines()) == 1
    assert out.read_bytes() == before  # nothing overwritten
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(b"not a checkpoint")
    refused = subprocess.run([*cli, str(bad), "--out", str(tmp_path / "x.pt")], capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2 and "is not a checkpoint" in refused.stderr and "Traceback" not in refused.stderr
    assert not (tmp_path / "x.pt").exists()
    with pytest.raises(PolicyError, match="not a torch file"):
        load_policy(bad)
    with pytest.raises(ValueError, match="obs: expected"):
        policy.act(np.zeros((1, 2, 3), dtype=np.uint8))
