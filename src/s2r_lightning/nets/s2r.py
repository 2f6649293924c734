"""S2R networks (paper Sec. 4.1, Eqs. 10-11): Gaussian heads psi_j, fusion f_theta, predictors g_w.

All three kinds are one class, `GaussianMLP`: an MLP whose output is the mean and standard
deviation of a diagonal Gaussian.

- view head psi_j:      feature (B, F)               -> p(z_j | s_j)     over (B, L)
- fusion f_theta:       [z_1, ..., z_N] (B, N*L)     -> p(z | z_1..z_N)  over (B, L)
- predictor g_wj / g_w: [z_j or z, a] (B, L + A)     -> g(y | z, a)      over (B, D), where
  y = [z', r] (D = L + 1), z' only (D = L) or r only (D = 1).

sigma parameterisation: `std = softplus(raw) + min_std`. softplus grows linearly (exp would
overflow when the raw output drifts up, and an exp-parameterised std makes KL gradients
exponential in the raw value), it never saturates (a clamped or tanh-bounded log-std has ~zero
gradient at its bounds, so a std stuck there cannot recover), and `min_std` keeps `log std` and
`1 / std` finite even where softplus underflows to 0 in float32.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from s2r_lightning.nets.mlp import mlp


class GaussianMLP(nn.Module):
    """MLP -> diagonal Gaussian N(mean, std). (B, in_dim) -> ((B, out_dim), (B, out_dim)).

    With `learn_std=False` the std is fixed at 1 (the MLP only outputs the mean), which turns
    `-log N(y; mean, 1)` into `0.5 * ||y - mean||^2` plus a constant.
    """

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        *,
        hidden_dim: int,
        depth: int,
        learn_std: bool = True,
        min_std: float = 1e-4,
    ) -> None:
        super().__init__()
        self.out_dim = out_dim
        self.learn_std = learn_std
        self.min_std = min_std
        self.net = mlp(in_dim, hidden_dim, 2 * out_dim if learn_std else out_dim, depth=depth)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.net(x)
        if not self.learn_std:
            return out, torch.ones_like(out)
        mean, raw_std = out.chunk(2, dim=-1)
        return mean, F.softplus(raw_std) + self.min_std


def view_head(feature_dim: int, latent_dim: int, *, hidden_dim: int, min_std: float) -> GaussianMLP:
    """psi_j: encoder feature (B, F) -> p(z_j | s_j) over (B, L). One hidden layer."""
    return GaussianMLP(feature_dim, latent_dim, hidden_dim=hidden_dim, depth=1, min_std=min_std)


def fusion_net(n_views: int, latent_dim: int, *, hidden_dim: int, min_std: float) -> GaussianMLP:
    """f_theta: concatenated samples (B, N*L) -> p(z | z_1..z_N) over (B, L)."""
    return GaussianMLP(
        n_views * latent_dim, latent_dim, hidden_dim=hidden_dim, depth=1, min_std=min_std
    )


def predictor_net(
    latent_dim: int,
    action_dim: int,
    target_dim: int,
    *,
    hidden_dim: int,
    learn_std: bool,
    min_std: float,
) -> GaussianMLP:
    """g_w: [z, a] (B, L + A) -> g(y | z, a) over (B, target_dim). Two hidden layers: it is a
    latent dynamics + reward model, the part of S2R that needs the most capacity.

    Variance: `learn_std=False` (MCEBLoss's default) fixes std = 1, so -log g is
    0.5 ||y - mean||^2 + const, a scaled MSE. A learned std would let the loss rebalance the L
    latent dims against the single reward dim, but it can be gamed: z' is the EMA of the
    encoder being trained, so shrinking std on a target the encoder made trivially predictable
    (collapsed) pays without bound down to min_std, and inflating it on a hard target (the
    reward, early on) silently switches that target off. With unit std neither happens, each
    target keeps a fixed weight, and loss values compare across runs and ablations.
    """
    return GaussianMLP(
        latent_dim + action_dim,
        target_dim,
        hidden_dim=hidden_dim,
        depth=2,
        learn_std=learn_std,
        min_std=min_std,
    )


def apply_per_view(modules: nn.ModuleList, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Gaussian module j on x[j]: (N, B, in) -> mean, std, each (N, B, out)."""
    outs = [module(x[j]) for j, module in enumerate(modules)]
    return torch.stack([o[0] for o in outs]), torch.stack([o[1] for o in outs])


def fuse(fusion: GaussianMLP, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """f_theta on the per-sample concatenation [z_1 | ... | z_N]: (N, B, L) -> mean, std (B, L)."""
    return fusion(z.transpose(0, 1).flatten(1))
