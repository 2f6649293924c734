"""Collector: steps the environment with the learner's policy and writes frames into the buffer.

The learner never steps the environment; this object does, and owns the env-side counters.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from s2r_lightning import rng
from s2r_lightning.counters import Counters
from s2r_lightning.envs.types import Step

#: policy(obs (C, H, W) or (D,) numpy) -> action (A,) numpy in [-1, 1]
Policy = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class EpisodeRecord:
    """A finished training episode: return summed over its policy steps, length in env steps."""

    env_step: int
    episode_return: float
    length: int


class Collector:
    """Runs one environment on one rank. `step(explore)` advances exactly one policy step.

    The newest frame of each stacked observation is written once into the buffer; at episode
    start `add_first` records the reset frame (the buffer repeats it to rebuild the stack).
    """

    def __init__(self, env: Any, buffer: Any, counters: Counters, *, seed: int) -> None:
        self.env = env
        self.buffer = buffer
        self.counters = counters
        self.policy: Policy | None = None
        self._rng = rng.generator(seed, "random_actions")  # random actions during the init phase
        self._step: Step | None = None
        self._episode_return = 0.0
        self._episode_policy_steps = 0
        self.finished: list[EpisodeRecord] = []  # drained by the logger
        self._frame_channels = env.frame_shape[0] if len(env.frame_shape) == 3 else None

    def _newest_frame(self, obs: np.ndarray) -> np.ndarray:
        """The newest frame of a stacked pixel observation; the state vector itself otherwise."""
        return obs if self._frame_channels is None else obs[-self._frame_channels :]

    def _reset(self) -> None:
        self._step = self.env.reset()
        self.buffer.add_first(self._newest_frame(self._step.obs))
        self._episode_return = 0.0
        self._episode_policy_steps = 0

    @property
    def obs(self) -> np.ndarray:
        """The observation the next action will be taken from."""
        if self._step is None or self._step.last:
            self._reset()
        assert self._step is not None
        return self._step.obs

    def step(self, *, random_action: bool) -> None:
        """One policy step: act (uniform random in [-1, 1] or the policy), step, store."""
        obs = self.obs
        if random_action:
            action = self._rng.uniform(-1.0, 1.0, size=self.env.action_shape).astype(np.float32)
        else:
            if self.policy is None:
                raise RuntimeError("Collector.policy is unset: attach the module's act() first")
            action = self.policy(obs)
        step = self.env.step(action)
        self.buffer.add(
            action, step.reward, self._newest_frame(step.obs), step.terminated, step.truncated
        )
        self._step = step
        self.counters.policy_steps += 1
        self.counters.env_steps += self.env.action_repeat
        self._episode_return += step.reward
        self._episode_policy_steps += 1
        if step.last:
            self.counters.episodes += 1
            self.finished.append(
                EpisodeRecord(
                    env_step=self.counters.total_env_steps,
                    episode_return=self._episode_return,
                    length=self._episode_policy_steps * self.env.action_repeat,
                )
            )

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue mid-episode: env state, RNG, episode accumulators."""
        return {
            "env": self.env.state_dict(),
            "rng": self._rng.bit_generator.state,
            "step": None if self._step is None else vars(self._step).copy(),
            "episode_return": self._episode_return,
            "episode_policy_steps": self._episode_policy_steps,
            "finished": [vars(r).copy() for r in self.finished],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.env.load_state_dict(state["env"])
        self._rng.bit_generator.state = state["rng"]
        self._step = None if state["step"] is None else Step(**state["step"])
        self._episode_return = float(state["episode_return"])
        self._episode_policy_steps = int(state["episode_policy_steps"])
        self.finished = [EpisodeRecord(**r) for r in state["finished"]]
