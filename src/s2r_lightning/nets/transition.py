"""Latent transition models and the reward decoder of DBC (Deep Bisimulation for Control).

Both transition models share one trunk, fc(F + A -> hidden) -> LayerNorm -> ReLU, and predict the
next encoder feature from (z, a) as a diagonal Gaussian (mu, sigma), each (B, F):

- ProbabilisticTransition: sigma = min_sigma + (max_sigma - min_sigma) * sigmoid(fc_sigma(x)),
  i.e. bounded in (min_sigma, max_sigma): the floor keeps log sigma and 1 / sigma finite in the
  NLL, the ceiling keeps a model that cannot fit yet from explaining everything away as noise.
- DeterministicTransition: a mean only; sigma is reported as ones (the NLL then is 0.5 * MSE) and
  sampling returns the mean (a deterministic model draws nothing).

`draw(mu, sigma, eps)` is the reparameterised sample from an already computed (mu, sigma), so a
loss that needs both the distribution and a sample pays for one forward pass.

Initialisation: PyTorch's default for nn.Linear (not the orthogonal `nets.init.weight_init` of
the actor, critic and encoder), as DBC's original transition model and reward decoder keep it.
"""

from __future__ import annotations

import math

import torch
from torch import nn


def _check_dims(**dims: int) -> None:
    for name, dim in dims.items():
        if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
            raise ValueError(f"{name}: must be an int >= 1, got {dim!r}")


class _TransitionTrunk(nn.Module):
    """fc(F + A -> hidden) -> LayerNorm -> ReLU. (B, F), (B, A) -> (B, hidden)."""

    def __init__(self, feature_dim: int, action_dim: int, hidden_dim: int) -> None:
        super().__init__()
        self.fc = nn.Linear(feature_dim + action_dim, hidden_dim)
        self.ln = nn.LayerNorm(hidden_dim)

    def forward(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.ln(self.fc(torch.cat([z, a], dim=-1))))


class ProbabilisticTransition(nn.Module):
    """p(z' | z, a) = N(mu, diag(sigma^2)), sigma in (min_sigma, max_sigma).

    forward: z (B, F), a (B, A) -> (mu, sigma), each (B, F).
    """

    #: whether `sample` / `draw` use the noise (the deterministic model ignores it)
    stochastic = True

    def __init__(
        self,
        feature_dim: int,
        action_dim: int,
        *,
        hidden_dim: int = 512,
        min_sigma: float = 1e-4,
        max_sigma: float = 10.0,
    ) -> None:
        super().__init__()
        _check_dims(feature_dim=feature_dim, action_dim=action_dim, hidden_dim=hidden_dim)
        if not (math.isfinite(min_sigma) and min_sigma > 0.0):
            raise ValueError(f"min_sigma: must be a finite float > 0, got {min_sigma!r}")
        if not (math.isfinite(max_sigma) and max_sigma > min_sigma):
            raise ValueError(
                f"max_sigma: must be finite and > min_sigma={min_sigma!r}, got {max_sigma!r}"
            )
        self.feature_dim, self.action_dim = feature_dim, action_dim
        self.min_sigma, self.max_sigma = float(min_sigma), float(max_sigma)
        self.trunk = _TransitionTrunk(feature_dim, action_dim, hidden_dim)
        self.fc_mu = nn.Linear(hidden_dim, feature_dim)
        self.fc_sigma = nn.Linear(hidden_dim, feature_dim)

    def forward(self, z: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.trunk(z, a)
        sigma = self.min_sigma + (self.max_sigma - self.min_sigma) * torch.sigmoid(self.fc_sigma(x))
        return self.fc_mu(x), sigma

    def draw(
        self, mu: torch.Tensor, sigma: torch.Tensor, eps: torch.Tensor | None = None
    ) -> torch.Tensor:
        """mu + sigma * eps (B, F); eps (B, F) standard normal, drawn from the global RNG if None.
        Reparameterised: gradients reach mu and sigma."""
        if eps is None:
            eps = torch.randn_like(mu)
        elif eps.shape != mu.shape:
            raise ValueError(f"eps: expected shape {tuple(mu.shape)}, got {tuple(eps.shape)}")
        return mu + sigma * eps

    def sample(
        self, z: torch.Tensor, a: torch.Tensor, eps: torch.Tensor | None = None
    ) -> torch.Tensor:
        """A reparameterised sample of the next latent. (B, F), (B, A) -> (B, F)."""
        mu, sigma = self(z, a)
        return self.draw(mu, sigma, eps)


class DeterministicTransition(nn.Module):
    """z' = mu(z, a), reported as N(mu, I): sigma is ones, the sample is mu.

    forward: z (B, F), a (B, A) -> (mu, sigma = 1), each (B, F).
    """

    stochastic = False

    def __init__(self, feature_dim: int, action_dim: int, *, hidden_dim: int = 512) -> None:
        super().__init__()
        _check_dims(feature_dim=feature_dim, action_dim=action_dim, hidden_dim=hidden_dim)
        self.feature_dim, self.action_dim = feature_dim, action_dim
        self.trunk = _TransitionTrunk(feature_dim, action_dim, hidden_dim)
        self.fc_mu = nn.Linear(hidden_dim, feature_dim)

    def forward(self, z: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu = self.fc_mu(self.trunk(z, a))
        return mu, torch.ones_like(mu)

    def draw(
        self, mu: torch.Tensor, sigma: torch.Tensor, eps: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The mean: a deterministic model has nothing to sample (sigma and eps are unused)."""
        return mu

    def sample(
        self, z: torch.Tensor, a: torch.Tensor, eps: torch.Tensor | None = None
    ) -> torch.Tensor:
        return self(z, a)[0]


class RewardDecoder(nn.Module):
    """r_hat(z): F -> hidden -> LayerNorm -> ReLU -> 1. (B, F) -> (B, 1)."""

    def __init__(self, feature_dim: int, hidden_dim: int = 512) -> None:
        super().__init__()
        _check_dims(feature_dim=feature_dim, hidden_dim=hidden_dim)
        self.net = nn.Sequential(
            nn.Linear(feature_dim, hidden_dim),
            nn.LayerNorm(hidden_dim),
            nn.ReLU(),
            nn.Linear(hidden_dim, 1),
        )

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z)


TRANSITIONS: dict[str, type[ProbabilisticTransition] | type[DeterministicTransition]] = {
    "probabilistic": ProbabilisticTransition,
    "deterministic": DeterministicTransition,
}
