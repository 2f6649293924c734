"""A resume whose config builds other shapes than its checkpoint's is refused in one line, before
anything is written (allow_config_change lets hyperparameters change, never shapes)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from helpers import TINY, compose_cfg
from torch import nn

from s2r_lightning import build
from s2r_lightning.config import ConfigError
from s2r_lightning.fit import _check_resume_layout


def test_other_parameter_shapes_or_replay_layout_are_refused(tmp_path: Path) -> None:
    net = nn.Linear(3, 2)
    layout = {"capacity": 100, "frame_shape": [3, 8, 8], "frame_dtype": "|u1", "action_dim": 2}
    ckpt = tmp_path / "last.ckpt"
    torch.save({"state_dict": net.state_dict(), "EnvDataModule": {"buffer": {"config": layout}}}, ckpt)
    _check_resume_layout(ckpt, nn.Linear(3, 2), dict(layout))  # the same shapes: it loads
    with pytest.raises(ConfigError, match=r"^resume: this config builds networks of other shapes than the "
                                          r"checkpoint's \(weight: \(2, 3\) -> \(2, 4\)\); allowed: "):
        _check_resume_layout(ckpt, nn.Linear(4, 2), layout)
    with pytest.raises(ConfigError, match=r"bias: \(2,\) -> absent"):
        _check_resume_layout(ckpt, nn.Linear(3, 2, bias=False), layout)
    with pytest.raises(ConfigError, match=r"^resume: the checkpoint's replay has another layout \(capacity: 100 -> 200\)"):
        _check_resume_layout(ckpt, net, {**layout, "capacity": 200})


@pytest.mark.parametrize("obs", ["pixels", "state"])
def test_the_expected_layout_is_the_buffers_own(obs: str) -> None:
    agent = ["agent=rad"] if obs == "pixels" else ["agent=state_sac"]
    cfg = compose_cfg([*TINY, *agent, "task=cartpole_swingup", "replay.capacity=500"])
    env = build.make_env(cfg, seed=1, split="train")
    buf = build.buffer(cfg, env, device=torch.device("cpu"), rank=0, seed=1)
    assert build.replay_layout(cfg, env) == buf.state_dict()["config"]
