"""The squashed-Gaussian actor's log-probability: exact, and RAD's capped form as an ablation."""

from __future__ import annotations

import math

import pytest
import torch

from s2r_lightning.nets.actor import Actor, squashed_gaussian_log_prob


def test_exact_correction_matches_the_change_of_variables() -> None:
    g = torch.Generator().manual_seed(0)
    noise, log_std = torch.randn(64, 3, generator=g), torch.randn(64, 3, generator=g) * 0.5
    pre = torch.randn(64, 3, generator=g) * 2
    base = torch.distributions.Normal(pre - noise * log_std.exp(), log_std.exp()).log_prob(pre).sum(-1, keepdim=True)
    expected = base - torch.log(1 - torch.tanh(pre.double()).pow(2)).sum(-1, keepdim=True).float()
    torch.testing.assert_close(squashed_gaussian_log_prob(noise, log_std, pre), expected, rtol=1e-4, atol=1e-4)


def test_rad_correction_is_capped_where_the_exact_one_is_not() -> None:
    noise, log_std = torch.zeros(1, 1), torch.zeros(1, 1)
    pre = torch.full((1, 1), 12.0)  # deeply saturated: 1 - tanh^2 ~ 1.5e-10
    exact = squashed_gaussian_log_prob(noise, log_std, pre, "exact")
    rad = squashed_gaussian_log_prob(noise, log_std, pre, "rad")
    gauss = -0.5 * math.log(2 * math.pi)
    assert rad.item() == pytest.approx(gauss - math.log(1e-6), rel=1e-3)  # the 13.8-nat cap
    assert exact.item() == pytest.approx(gauss - 2 * (math.log(2) - 12.0), rel=1e-4)
    mid = torch.full((1, 1), 0.3)  # away from saturation the two agree
    torch.testing.assert_close(squashed_gaussian_log_prob(noise, log_std, mid, "rad"),
                               squashed_gaussian_log_prob(noise, log_std, mid, "exact"), rtol=1e-4, atol=1e-4)


def test_actor_refuses_an_unknown_correction() -> None:
    with pytest.raises(ValueError, match="log_prob_correction='none' is invalid; allowed: exact, rad"):
        Actor(4, 2, hidden_dim=8, log_prob_correction="none")
    actor = Actor(4, 2, hidden_dim=8, log_prob_correction="rad")
    assert actor(torch.zeros(3, 4))[2].shape == (3, 1)
