"""benchmarks/update_speed.py: its FLOP count, batch layout, pass counting and the hand-over of
one module between Lightning and direct updates, on tiny modules."""

from __future__ import annotations

import pytest
import torch
from helpers import load_benchmark

from s2r_lightning.losses.s2r import MCEBLoss
from s2r_lightning.module import SACHyper, SACModule


@pytest.fixture(scope="module")
def us():
    return load_benchmark("update_speed")


def test_encoder_flops_match_the_hand_count(us) -> None:
    from s2r_lightning.nets.encoder import PixelEncoder

    b = 128
    convs = [2 * 9 * 32 * 9 * 41**2] + [2 * 32 * 32 * 9 * s**2 for s in (39, 37, 35)]
    fc = 2 * 32 * 35**2 * 50
    fwd = (sum(convs) + fc) * b
    fwd_bwd = fwd + (2 * (sum(convs) + fc) - convs[0]) * b  # layer 1: weight grad only
    flops = us.encoder_flops(PixelEncoder((9, 84, 84)), (9, 84, 84), b)
    assert flops["forward"] == pytest.approx(fwd)
    assert flops["fwd_bwd"] == pytest.approx(fwd_bwd)


def test_batch_is_laid_out_like_the_replay_buffer(us) -> None:
    batch = us.make_batch((9, 100, 100), 3, seed=0)
    assert batch.obs.shape == batch.next_obs.shape == (us.BATCH, 9, 100, 100)
    assert batch.obs.dtype == torch.uint8
    assert torch.equal(batch.obs[:, 3:], batch.next_obs[:, :6])  # overlapping frame stacks
    state = us.make_batch((24,), 3, seed=0)
    assert state.obs.shape == (us.BATCH, 24) and state.action.shape == (us.BATCH, us.ACTION_DIM)


def _tiny_agent(us, aux: bool):
    hp = SACHyper(hidden_dim=16, crop_size=20)
    loss = MCEBLoss(feature_dim=50, action_dim=2, hidden_dim=16, latent_dim=8) if aux else None
    module = SACModule(obs_shape=(9, 24, 24), action_dim=2, hp=hp, aux=loss)
    g = torch.Generator().manual_seed(0)
    frames = torch.randint(0, 256, (4, 4, 3, 24, 24), dtype=torch.uint8, generator=g)
    batch = us.ReplayBatch(
        obs=frames[:, :3].reshape(4, 9, 24, 24),
        action=torch.zeros(4, 2),
        reward=torch.zeros(4, 1),
        next_obs=frames[:, 1:].reshape(4, 9, 24, 24),
        not_done=torch.ones(4, 1),
        discount=torch.full((4, 1), 0.99),
    )
    return us.Agent("x", None, (9, 24, 24), batch, module, us.TargetEMA())


def test_pass_counts_of_rad_and_s2r(us) -> None:
    rad = us.record_passes(_tiny_agent(us, aux=False))["per_2_updates"]
    s2r = us.record_passes(_tiny_agent(us, aux=True))["per_2_updates"]
    # critic: online trunk on next_obs (actor's next action) + target on next_obs, no grad;
    # online fwd+bwd on obs. Actor step (1 of 2 updates): one online pass, no grad.
    assert rad == {"online grad 4 +bwd": 2, "online no_grad 4": 3, "target no_grad 4": 2}
    extra = {k: s2r.get(k, 0) - rad.get(k, 0) for k in s2r.keys() | rad.keys()}
    assert {k: v for k, v in extra.items() if v} == us.expected_s2r_extra(4, n_views=2)


def _adam_steps_in_lr(us, agent) -> torch.Tensor:
    """One direct update's change of each critic Q-head weight it moves, in units of the critic's
    learning rate."""
    q = list(agent.module.critic.q.parameters())
    before = [p.detach().clone() for p in q]
    us.direct_updates(agent, 1)
    moved = torch.cat([(p.detach() - b).abs().flatten() for p, b in zip(q, before, strict=True)])
    return moved[moved > 0] / agent.module.hp.critic_lr


def test_direct_updates_after_a_fit_continue_its_optimiser_state(us) -> None:
    import logging
    import warnings

    for name in ("lightning.pytorch", "lightning.fabric"):
        logging.getLogger(name).setLevel(logging.ERROR)
    # A new Adam's first step moves a weight by lr * |g| / (|g| + eps): exactly lr but for the few
    # gradients near eps. An Adam that has stepped before does not: the step sizes tell them apart.
    fresh = _adam_steps_in_lr(us, _tiny_agent(us, aux=True))
    assert (fresh - 1).abs().lt(0.01).float().mean() > 0.95

    agent = _tiny_agent(us, aux=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        periods, faults = us.lightning_updates(agent, warm=2, n=4)
    assert len(periods) == 4  # one period per timed update
    m = agent.module
    assert m.counters.updates == 6
    with pytest.raises(RuntimeError, match="not attached"):  # direct updates run without a Trainer
        _ = m.trainer
    continued = _adam_steps_in_lr(us, agent)  # the fit's six updates of Adam state carry on
    assert (continued - 1).abs().lt(0.01).float().mean() < 0.5
    assert len(us.direct_updates(agent, 2)) == 2 and m.counters.updates == 9


def _result(native_bf16: bool) -> dict:
    return {
        "rad_over_encoder": 1.5, "s2r_over_rad": 2.1, "lightning_overhead_by_agent": {"rad": 1.01},
        "cpu": {"mkldnn_bf16": native_bf16},
        "ms_per_update_by_precision": {"32-true": {"rad": 400.0, "s2r": 900.0},
                                       "bf16-mixed": {"rad": 100.0, "s2r": 300.0}},
        "bf16_over_fp32": {"rad": 0.25, "s2r": 0.33},
        "conv_fraction_of_gemm": {"32-true": {"rad": 0.6}, "bf16-mixed": {"rad": 0.2}},
        "grad_cosine_bf16_vs_fp32": {"rad": {"critic/encoder": 0.999}},
        "grad_cosine_variant_vs_default": {"compile=encoder": {"rad": {"critic/encoder": 0.998}}},
    }


def test_goals_judge_bf16_only_where_it_is_native(us) -> None:
    native = us.goals(_result(native_bf16=True))
    assert native["rad_bf16_ms<=120"] is True and native["s2r_bf16_ms<=230"] is False
    assert native["rad_conv_fraction_of_gemm_bf16-mixed>=0.3"] is False
    assert native["rad_conv_fraction_of_gemm_32-true>=0.3"] is True
    assert native["rad_compile=encoder_grad_cosine>=0.999"] is False  # 0.998 is below the floor
    emulated = us.goals(_result(native_bf16=False))
    assert emulated["rad_bf16_ms<=120"] is None and emulated["rad_conv_fraction_of_gemm_bf16-mixed>=0.3"] is None
    assert emulated["rad_over_encoder<=1.9"] is True and emulated["lightning_rad_within_3%"] is True
