"""The one record type an environment step returns (drqv2's ExtendedTimeStep, made explicit)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Step:
    """One policy step of an environment.

    obs:        uint8 (frame_stack * 3, H, W) stacked frames for pixels (newest frame last), or
                float32 (D,) proprioceptive state for state observations.
    reward:     reward summed over the action repeat (0.0 on the first step of an episode).
    terminated: a true terminal state (bootstrap with 0). Of the DMControl suite only lqr's tasks
                terminate, and those are refused (unbounded actions, envs.dmc.ActionMap); an env
                that terminates inside an action repeat still counts the whole repeat.
    truncated:  the episode hit its time limit: the episode ends but the value bootstraps.
    first:      this is the first step of an episode (returned by reset()).
    """

    obs: np.ndarray
    reward: float
    terminated: bool
    truncated: bool
    first: bool

    @property
    def last(self) -> bool:
        """The episode has ended (terminal or time limit)."""
        return self.terminated or self.truncated
