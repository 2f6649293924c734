"""The datamodule's checkpoint state: rank 0's goes into Lightning's checkpoint; ranks > 0 give
Lightning nothing (it builds the checkpoint on every rank and only rank 0 writes it) and write
their own state to their sidecar file."""

from __future__ import annotations

from types import SimpleNamespace

from s2r_lightning.data.datamodule import EnvDataModule, StreamConfig


class FakeBuffer:
    def __init__(self) -> None:
        self.flushed = 0

    def flush(self) -> None:
        self.flushed += 1

    def state_dict(self) -> dict:
        return {"frames": "all of them"}


def module_with(rank: int) -> tuple[EnvDataModule, FakeBuffer]:
    dm = EnvDataModule(lambda *a: None, StreamConfig(budget_env_steps=10))  # type: ignore[arg-type,return-value]
    buf = FakeBuffer()
    dm.collector = SimpleNamespace(buffer=buf, state_dict=lambda: {"env": "state"},  # type: ignore[assignment]
                                   counters=SimpleNamespace(env_steps=40))
    dm.trainer = SimpleNamespace(global_rank=rank)  # type: ignore[assignment]
    return dm, buf


def test_rank_zero_puts_its_state_in_lightning_s_checkpoint() -> None:
    dm, buf = module_with(0)
    state = dm.state_dict()
    assert state["collector"] == {"env": "state"} and state["buffer"] == {"frames": "all of them"} and "rng" in state
    assert buf.flushed == 1


def test_other_ranks_give_lightning_nothing_and_their_sidecar_everything() -> None:
    dm, buf = module_with(3)
    assert dm.state_dict() == {} and buf.flushed == 0  # no copy of the replay for a discarded dict
    side = dm.rank_state()
    assert side["buffer"] == {"frames": "all of them"} and buf.flushed == 1
    assert side["env_steps"] == 40  # this rank's env steps: a resume checks its sidecar against the checkpoint
