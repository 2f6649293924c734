"""EnvDataModule + ReplayStream: the env-interaction side of training.

The stream collects `collect_steps` policy steps, then yields `updates_per_step` batches; it ends
when this rank's share of the env-step budget is spent, which ends `fit()`. Each rank (DDP) owns
its environment, seed offset and buffer; all ranks yield the same number of batches.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import lightning as L
import torch
from torch.utils.data import DataLoader, IterableDataset

from s2r_lightning import rng
from s2r_lightning.data.collector import Collector
from s2r_lightning.rundir import rank_sidecar


@dataclass(frozen=True)
class StreamConfig:
    """budget_env_steps: total env steps over all ranks (the paper's 100k / 500k).
    init_steps: policy steps of uniform random actions before the first update (per rank).
    updates_per_step: gradient updates per policy step after init_steps.
    batch_size: transitions per update (per rank: the effective batch is world_size x this).
    """

    budget_env_steps: int
    init_steps: int = 1000
    updates_per_step: int = 1
    batch_size: int = 128


class ReplayStream(IterableDataset):
    """Yields ReplayBatch objects (already on the buffer's device) until the budget is spent."""

    def __init__(self, collector: Collector, cfg: StreamConfig) -> None:
        super().__init__()
        self.collector = collector
        self.cfg = cfg
        #: global RNG state to restore when iteration (re)starts: set by a checkpoint restore
        self.pending_rng: dict[str, Any] | None = None
        self._final = False  # see spent()

    def budget_policy_steps(self) -> int:
        """This rank's policy-step budget: budget / (world_size x action_repeat), rounded down."""
        c = self.collector
        return self.cfg.budget_env_steps // (c.counters.world_size * c.env.action_repeat)

    def owed_updates(self) -> int:
        """Updates the policy steps taken so far call for and the counters have not made: 0
        except on a resume from a checkpoint written between the updates of one step. Only the
        rest of one step is owed: a larger gap means the counts came from another schedule
        (a resume with allow_config_change), which is not made up for."""
        counters = self.collector.counters
        due = max(0, counters.policy_steps - self.cfg.init_steps + 1) * self.cfg.updates_per_step
        gap = due - counters.updates
        return gap if 0 < gap < self.cfg.updates_per_step else 0

    def spent(self) -> bool:
        """The batch yielded last is the stream's final one: the budget's last policy step is
        taken and this is the last of its updates (the run ends after training on it)."""
        return self._final

    def __iter__(self) -> Iterator[Any]:
        # Restore the RNG here, at the first next(): Lightning and the DataLoader have finished
        # drawing from the global generators by then, so the run continues bit for bit.
        if self.pending_rng is not None:
            rng.restore(self.pending_rng)
            self.pending_rng = None
        c = self.collector
        budget = self.budget_policy_steps()
        # A checkpoint may fall between the updates of one policy step (updates_per_step > 1:
        # evaluations and checkpoints fire on the update that crosses their env step): a resume
        # first makes the updates that step still owes, as the uninterrupted run did.
        owed = self.owed_updates()
        for i in range(owed):
            self._final = c.counters.policy_steps >= budget and i == owed - 1
            yield c.buffer.sample(self.cfg.batch_size)
        while c.counters.policy_steps < budget:
            c.step(random_action=c.counters.policy_steps < self.cfg.init_steps)
            if c.counters.policy_steps >= self.cfg.init_steps:
                last = self.cfg.updates_per_step - 1
                for i in range(self.cfg.updates_per_step):
                    self._final = c.counters.policy_steps >= budget and i == last
                    yield c.buffer.sample(self.cfg.batch_size)


class EnvDataModule(L.LightningDataModule):
    """Builds this rank's collector in setup() (after DDP has started the process)."""

    def __init__(
        self, make_collector: Callable[[int, int, torch.device], Collector], cfg: StreamConfig
    ) -> None:
        """make_collector(rank, world_size, device) -> this rank's Collector (buffer on device)."""
        super().__init__()
        self._make_collector = make_collector
        self.cfg = cfg
        self.collector: Collector | None = None
        self._pending_state: dict[str, Any] | None = None
        self._pending_rng: dict[str, Any] | None = None
        self._stream: ReplayStream | None = None

    def budget_spent(self) -> bool:
        """The stream has yielded its last batch (see ReplayStream.spent); False before it exists."""
        return self._stream is not None and self._stream.spent()

    def setup(self, stage: str) -> None:
        if self.collector is None:
            trainer = self.trainer
            rank = trainer.global_rank if trainer is not None else 0
            world = trainer.world_size if trainer is not None else 1
            device = trainer.strategy.root_device if trainer is not None else torch.device("cpu")
            self.collector = self._make_collector(rank, world, device)
            if trainer is not None:
                # The stream acts with the learner's current policy; the learner never steps envs.
                self.collector.policy = trainer.lightning_module.act_numpy
        if self._pending_state is not None:
            self._apply_state(self._pending_state)
            self._pending_state = None

    def train_dataloader(self) -> DataLoader:
        assert self.collector is not None, "setup() builds the collector"
        stream = ReplayStream(self.collector, self.cfg)
        stream.pending_rng = self._pending_rng
        self._pending_rng = None
        self._stream = stream
        # batch_size=None: the stream yields whole batches; num_workers=0: the env, buffer and
        # policy live in this process (the policy runs on the module's device).
        return DataLoader(stream, batch_size=None, num_workers=0)

    # The datamodule's state (this rank's env, buffer, sampler and RNG) is saved in and restored
    # from checkpoints; ranks > 0 keep theirs in a sidecar file (see EnvStepCheckpoint).
    def state_dict(self) -> dict[str, Any]:
        """What Lightning puts in the checkpoint: rank 0's state. Lightning builds the checkpoint on
        every rank and only rank 0 writes it, so ranks > 0 give nothing here (a device replay would
        be copied to the host for nothing); their state goes to their sidecar (`rank_state`)."""
        trainer = self.trainer
        if trainer is not None and trainer.global_rank > 0:
            return {}
        return self.rank_state()

    def rank_state(self) -> dict[str, Any]:
        """This rank's env, buffer, sampler and RNG state."""
        assert self.collector is not None
        self.collector.buffer.flush()  # memmap: the bytes the checkpoint's prefix trusts are on disk
        return {
            "collector": self.collector.state_dict(),
            "buffer": self.collector.buffer.state_dict(),
            "rng": rng.capture(),
            "env_steps": self.collector.counters.env_steps,  # this rank's: a resume checks its sidecar
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if self.collector is None:
            self._pending_state = state
        else:
            self._apply_state(state)

    def _apply_state(self, state: dict[str, Any]) -> None:
        assert self.collector is not None
        trainer = self.trainer
        if trainer is not None and trainer.global_rank > 0:
            # Lightning hands every rank rank 0's state; this rank's own lies beside the checkpoint.
            side = rank_sidecar(trainer.ckpt_path, trainer.global_rank)
            if not side.is_file():
                raise FileNotFoundError(f"resume: rank {trainer.global_rank} state {side} is missing")
            state = torch.load(side, map_location="cpu", weights_only=False)
        self.collector.buffer.load_state_dict(state["buffer"])
        self.collector.load_state_dict(state["collector"])
        self._pending_rng = state["rng"]
