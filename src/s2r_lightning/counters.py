"""The project's own step counters (never Lightning's step counter: it counts optimiser steps)."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass
class Counters:
    """Progress of one run, as seen by this process (rank).

    env_steps:    simulator steps on this rank (policy steps x action repeat): the paper's unit.
    policy_steps: agent decisions on this rank.
    updates:      gradient updates (one critic step each; actor/alpha every few).
    episodes:     finished episodes on this rank.
    world_size:   ranks stepping in lockstep; totals across ranks are world_size x the local values.
    """

    env_steps: int = 0
    policy_steps: int = 0
    updates: int = 0
    episodes: int = 0
    world_size: int = 1

    @property
    def total_env_steps(self) -> int:
        """Env steps summed over all ranks: the x-axis of every logged row and the budget's unit."""
        return self.env_steps * self.world_size

    def state_dict(self) -> dict[str, int]:
        return asdict(self)

    def load_state_dict(self, state: dict[str, int]) -> None:
        """All counts, the ranks included: a module rebuilt to evaluate or act (no Trainer) then
        counts a multi-GPU checkpoint's env steps over all its ranks; a training resume has
        checked that its own number of ranks is the checkpoint's."""
        for key in ("env_steps", "policy_steps", "updates", "episodes"):
            setattr(self, key, int(state[key]))
        self.world_size = int(state.get("world_size", 1))


def crossed(env_step: int, last: int, every: int) -> bool:
    """Has `env_step` passed a multiple of `every` since `last` (-1: never)? Periodic callbacks
    (evaluation, checkpoints) fire once per crossing, whatever the action repeat."""
    return env_step // every > max(last, 0) // every and env_step != last
