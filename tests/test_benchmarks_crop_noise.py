"""benchmarks/crop_target_noise.py: the crop noise of the next-latent target, on fake encoders
whose answer is known and on a tiny run's checkpoint."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from helpers import BENCHMARKS, TINY, compose_cfg, load_benchmark

from s2r_lightning.train import train


@pytest.fixture(scope="module")
def noise():
    return load_benchmark("crop_target_noise")


def images(b: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (b, 3, 12, 12), dtype=torch.uint8, generator=g)


class Mean(torch.nn.Module):
    """Per-channel mean of a constant-per-channel image: the same for every crop."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.float().mean((2, 3))


class Corner(torch.nn.Module):
    """The top-left pixels: moves with the crop offset."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x[:, :, 0, :4].float().flatten(1) / 255


def test_a_crop_invariant_encoder_has_no_crop_noise_and_a_positional_one_has(noise) -> None:
    flat_s = images(64, 0)[:, :, :1, :1].expand(64, 3, 12, 12).contiguous()  # one colour per image
    flat_next = images(64, 1)[:, :, :1, :1].expand(64, 3, 12, 12).contiguous()
    gen = torch.Generator().manual_seed(0)
    inv = noise.measure(Mean(), flat_s, flat_next, kind="crop", size=8, pad=0, generator=gen)
    assert inv["crop_noise_var"] == 0.0 and inv["noise_fraction"] == 0.0 and inv["target_var"] > 0
    expected_step = float((Mean()(flat_next) - Mean()(flat_s)).square().mean() / 2)
    assert inv["step_var"] == pytest.approx(expected_step)
    pos = noise.measure(Corner(), images(64, 2), images(64, 3), kind="crop", size=8, pad=0, generator=gen)
    # i.i.d. random pixels: two crops share their offset with probability 1/25 (5 x 5 offsets), so the
    # crop noise is ~24/25 of the feature variance (0.97-1.06 over generator seeds 0-2 at 64 samples)
    assert 0.85 < pos["noise_fraction"] < 1.15
    same = noise.measure(Corner(), images(64, 2), images(64, 3), kind="identity", size=8, pad=0, generator=gen)
    assert same["crop_noise_var"] == 0.0  # no augmentation, no crop noise


@pytest.mark.integration  # trains a tiny run for its checkpoint
def test_the_script_on_a_checkpoint_prints_its_figures(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    train(compose_cfg([*TINY, "agent=rad", f"run_dir={run_dir}", "eval.video=false"]))
    script = str(BENCHMARKS / "crop_target_noise.py")
    proc = subprocess.run([sys.executable, script, str(run_dir / "checkpoints" / "last.ckpt"), "--quick"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["agent"] == "rad" and result["batch"] == 64 and result["share_next_crop"] is False
    assert result["crop_noise_var"] > 0 and 0 < result["noise_fraction"] < 1.5 and result["target_var"] > 0
    (tmp_path / "junk.ckpt").write_text("not a checkpoint")
    bad = subprocess.run([sys.executable, script, str(tmp_path / "junk.ckpt")], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and bad.stderr.startswith("error: not a checkpoint") and "Traceback" not in bad.stderr
