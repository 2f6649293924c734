"""A trained agent to act with, outside training: `load_policy(path)`.

    from s2r_lightning import load_policy
    policy = load_policy("policy.pt")            # an export (make export) or a full checkpoint
    env = policy.make_env(seed=0)                # the env it was trained on (stack, repeat, size, camera)
    step = env.reset()
    while not step.last:
        step = env.step(policy.act(step.obs))    # uint8 (C, H, W) frames as the env returns them

An export holds only what acting needs: the actor and its encoder (optionally the critic), the
resolved run config and the observation / action specs; no replay, optimisers or RNG state.
It acts exactly like the checkpoint it came from (same networks, same crop of the frame).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

EXPORT_FORMAT = "s2r-lightning-policy/1"
#: state_dict prefixes an export keeps (the critic only with --with-critic)
ACTING = ("actor.", "actor_encoder.")
CRITIC = ("critic.",)


class PolicyError(ValueError):
    """A file that is neither an export nor a checkpoint of this project (one line)."""


@dataclass(frozen=True)
class Spec:
    """shape, dtype and bounds of an observation or an action."""

    shape: tuple[int, ...]
    dtype: str
    low: float | None = None
    high: float | None = None


class Policy:
    """Acts with a trained agent. `act(obs)` takes one observation or a batch."""

    def __init__(self, module: Any, run_config: dict[str, Any], *, has_critic: bool) -> None:
        self.module = module.eval()
        self.run_config = run_config
        self.has_critic = has_critic
        shape = tuple(int(d) for d in module.obs_shape)
        self.obs_spec = Spec(shape, "uint8" if len(shape) == 3 else "float32")
        self.action_spec = Spec((int(module.action_dim),), "float32", -1.0, 1.0)

    @property
    def device(self) -> torch.device:
        return self.module.device

    def to(self, device: str | torch.device) -> Policy:
        self.module.to(device)
        return self

    def act(self, obs: np.ndarray | torch.Tensor, deterministic: bool = True) -> np.ndarray | torch.Tensor:
        """Action(s) in [-1, 1]: obs (C, H, W) / (D,) -> (A,), or a batch (B, ...) -> (B, A).
        numpy in, numpy out; a tensor in, a tensor (on `device`) out."""
        x = torch.as_tensor(obs)
        if tuple(x.shape[-len(self.obs_spec.shape):]) != self.obs_spec.shape or x.dim() > len(self.obs_spec.shape) + 1:
            raise ValueError(f"obs: expected {self.obs_spec.shape} or (B, *{self.obs_spec.shape}), got {tuple(x.shape)}")
        a = self.module.act(x, deterministic=deterministic)
        return a if isinstance(obs, torch.Tensor) else a.cpu().numpy()

    def make_env(self, setting: str | None = None, seed: int = 0, split: str = "eval") -> Any:
        """The env the agent was trained on (task, frame size, stack, action repeat, camera, episode
        length), with `setting`'s background (default: the run's) from the `split` sources."""
        from s2r_lightning import build
        from s2r_lightning.evaluate import evaluation_config

        cfg = evaluation_config(self.run_config, setting)
        build.verify_backgrounds(cfg, splits=(split,))
        return build.make_env(cfg, seed=seed, split=split)


def _load(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise PolicyError(f"{path}: no such file; allowed: an export (make export) or a checkpoint of s2r-lightning")
    import pickle
    import zipfile

    try:
        obj = torch.load(path, map_location="cpu", weights_only=False, mmap=True)
    except (RuntimeError, EOFError, OSError, ValueError, pickle.UnpicklingError, zipfile.BadZipFile):
        raise PolicyError(f"{path}: not a torch file; allowed: an export (make export) or a checkpoint of s2r-lightning") from None
    if not isinstance(obj, dict) or not ({"format"} <= set(obj) or {"run_config", "module_shapes", "state_dict"} <= set(obj)):
        raise PolicyError(f"{path}: not an export or a checkpoint of s2r-lightning")
    return obj


def export_dict(module: Any, *, with_critic: bool = False) -> dict[str, Any]:
    """What an export file holds, from a loaded module."""
    keep = ACTING + (CRITIC if with_critic else ())
    state = {k: v.detach().cpu().clone() for k, v in module.state_dict().items() if k.startswith(keep)}
    return {"format": EXPORT_FORMAT, "run_config": module.run_config, "with_critic": with_critic,
            "module_shapes": {"obs_shape": list(module.obs_shape), "action_dim": int(module.action_dim)},
            "precision": module.precision, "counters": module.counters.state_dict(), "state_dict": state}


def load_policy(path: str | Path, device: str | torch.device = "cpu") -> Policy:
    """A Policy from an export or a full training checkpoint, on `device`."""
    from omegaconf import OmegaConf

    from s2r_lightning import build

    path = Path(path)
    obj = _load(path)
    if obj.get("format") is None:  # a full checkpoint
        module = build.load_module(path)
        return Policy(module, module.run_config, has_critic=True).to(device)
    if obj["format"] != EXPORT_FORMAT:
        raise PolicyError(f"{path}: export format {obj['format']!r}; allowed: {EXPORT_FORMAT!r}")
    cfg = OmegaConf.create(obj["run_config"])
    shapes = obj["module_shapes"]
    module = build.module(cfg, obs_shape=tuple(shapes["obs_shape"]), action_dim=int(shapes["action_dim"]),
                          precision=obj["precision"])
    missing, unexpected = module.load_state_dict(obj["state_dict"], strict=False)
    needed = [k for k in missing if k.startswith(ACTING + (CRITIC if obj["with_critic"] else ()))]
    if needed or unexpected:
        raise PolicyError(f"{path}: the export does not match its config (missing {needed[:3]}, unexpected {unexpected[:3]})")
    module.counters.load_state_dict(obj["counters"])
    module.run_config = obj["run_config"]
    return Policy(module, obj["run_config"], has_critic=bool(obj["with_critic"])).to(device)
