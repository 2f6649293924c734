"""Global random-generator state (python, numpy, torch CPU and CUDA): capture and restore.

The env (task randomness, backgrounds), the replay sampler and the collector's random actions
keep their own generators; these are the process-wide ones (augmentation crops, policy noise,
S2R's reparameterisation noise) that an exact resume must also continue from.
"""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import torch

#: the numpy streams that components own, each derived from the run seed and its own tag: two
#: default_rng(seed) would be the same stream (the collector's warm-up actions and the replay's
#: first batch indices were the same bits)
STREAMS = {"random_actions": 0xAC, "replay_sampler": 0x5A}


def generator(seed: int, stream: str) -> np.random.Generator:
    """The numpy Generator of component `stream` (a key of STREAMS) for `seed`."""
    return np.random.default_rng(np.random.SeedSequence([seed, STREAMS[stream]]))


def capture() -> dict[str, Any]:
    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
