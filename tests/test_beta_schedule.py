"""The beta_j schedule: exponential in env steps, pushed into the S2R loss, survives checkpoints."""

from __future__ import annotations

import math

import pytest
import torch
from s2r_lightning.callbacks import BetaSchedule, ExponentialSchedule

from s2r_lightning.counters import Counters
from s2r_lightning.losses.s2r import MCEBLoss


def test_exponential_schedule_values() -> None:
    s = ExponentialSchedule(start=1e-4, end=1e-2, length=1000)
    assert s(0) == pytest.approx(1e-4) and s(1000) == pytest.approx(1e-2) and s(5000) == pytest.approx(1e-2)
    assert s(500) == pytest.approx(math.sqrt(1e-4 * 1e-2))  # log-linear: the geometric mean halfway
    assert ExponentialSchedule(start=3e-3, end=3e-3, length=10)(7) == pytest.approx(3e-3)  # fixed
    with pytest.raises(ValueError, match="start/end"):
        ExponentialSchedule(start=0.0, end=1e-2, length=10)


class _Module:
    def __init__(self, world_size: int = 1) -> None:
        self.aux = MCEBLoss(feature_dim=8, action_dim=2, latent_dim=4, hidden_dim=8, n_views=2)
        self.counters = Counters(world_size=world_size)


def test_callback_follows_env_steps_per_view() -> None:
    m = _Module(world_size=2)
    cb = BetaSchedule(
        [ExponentialSchedule(1e-4, 1e-2, 1000), ExponentialSchedule(1e-3, 1e-3, 1000)], update_every=100
    )
    cb.on_train_start(None, m)
    torch.testing.assert_close(m.aux.beta, torch.tensor([1e-4, 1e-3]))
    m.counters.env_steps = 250  # x 2 ranks = 500 total env steps: the budget's unit
    cb.on_train_batch_start(None, m, None, 0)
    torch.testing.assert_close(m.aux.beta, torch.tensor([1e-3, 1e-3]))
    m.counters.env_steps = 260  # 520: same 100-step bucket, beta is not rewritten
    m.aux.beta.fill_(7.0)
    cb.on_train_batch_start(None, m, None, 0)
    assert torch.all(m.aux.beta == 7.0)


def test_beta_state_survives_a_checkpoint() -> None:
    m = _Module()
    cb = BetaSchedule([ExponentialSchedule(1e-4, 1e-2, 1000)] * 2)
    m.counters.env_steps = 700
    cb.on_train_start(None, m)
    saved = {"aux": m.aux.state_dict(), "counters": m.counters.state_dict()}
    fresh = _Module()
    fresh.aux.load_state_dict(saved["aux"])
    fresh.counters.load_state_dict(saved["counters"])
    torch.testing.assert_close(fresh.aux.beta, m.aux.beta)
    cb2 = BetaSchedule([ExponentialSchedule(1e-4, 1e-2, 1000)] * 2)
    cb2.on_train_start(None, fresh)  # the schedule is a function of the restored counter
    torch.testing.assert_close(fresh.aux.beta, m.aux.beta)


def test_wrong_number_of_schedules_is_refused() -> None:
    with pytest.raises(ValueError, match="agent.beta has 3 schedules but aux has 2 views"):
        BetaSchedule([ExponentialSchedule(1e-4, 1e-2, 10)] * 3).on_train_start(None, _Module())
