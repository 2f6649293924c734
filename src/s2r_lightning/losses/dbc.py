"""DBC (Deep Bisimulation for Control, Zhang et al. 2021) as an auxiliary loss of the SAC module.

    L = bisim_coef * L_bisim + L_trans + L_reward

with h = phi(s) the ONLINE critic encoder's feature (B, F) of the un-augmented 84x84 frames, a
random pairing j = perm(i) of the batch, and T a latent transition model (mu, sigma)(h, a):

    L_bisim  = mean_{i,d} (|h_i - h_j|_d - (|r_i - r_j| + gamma * W_d(T(h_i, a_i), T(h_j, a_j))))^2
    L_trans  = mean_{i,d} ( 0.5 ((mu_i - phi(s'_i)) / sigma_i)^2 + log sigma_i )     (Gaussian NLL)
    L_reward = mean_i ( r_hat(z'_i) - r_i )^2,  z'_i = mu_i + sigma_i * eps_i ~ T(h_i, a_i)

|.|_d is smooth_l1 per dimension (0.5 x^2 if |x| < 1 else |x| - 0.5); W_d is the 2-Wasserstein
distance of the two Gaussians taken PER DIMENSION, sqrt((mu_i - mu_j)^2 + (sigma_i - sigma_j)^2)
(the original's; not the norm summed over dimensions), or smooth_l1(mu_i, mu_j) for the
deterministic model. The r in the bisim target is the replay reward, not r_hat (the original's
reward-decoder line there is commented out).

What trains what (the original's routing):
- L_bisim: the encoder only, through BOTH h_i and h_j (h[perm] is not detached). The target
  r-distance + gamma * W is a label: T is evaluated without gradient there.
- L_trans: T and the encoder (through h); phi(s') is a detached label.
- L_reward: the reward decoder, T (through the reparameterised sample) and the encoder.
- The target encoder: never. DBC's target encoder serves only the critic's TD target; it is an
  argument only because the aux contract passes it.
- When: right after the critic step, before the actor / alpha step (`steps_before_actor`), as
  the original's update orders them; the actor then reads the encoder this step has moved.

Random draws (perm, then eps for the probabilistic model) come from the global torch RNG on the
features' device, so a resumed run repeats them exactly when the project restores its RNG state.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from omegaconf import MISSING, DictConfig
from torch import nn

from s2r_lightning.checks import check, choice, get, int_at_least, num
from s2r_lightning.errors import ConfigError
from s2r_lightning.losses.base import AuxBatch, AuxLoss
from s2r_lightning.losses.registry import register
from s2r_lightning.nets.transition import TRANSITIONS, RewardDecoder


@dataclass
class DbcAuxSchema:
    """The types of agent.aux's keys for DBC (values: conf/agent/dbc.yaml)."""

    name: str = MISSING
    lr: float = MISSING
    beta1: float = MISSING
    bisim_coef: float = MISSING
    transition: str = MISSING
    hidden_dim: int = MISSING
    decoder_weight_decay: float = MISSING


#: aux config keys from_config understands: its own, plus the aux keys the builder reads for the
#: optimiser (name, lr, beta1). Anything else is a typo (e.g. the original's
#: `transition_model_type`) that a config without the schema could otherwise carry unread.
CONFIG_KEYS = tuple(f.name for f in dataclasses.fields(DbcAuxSchema))


def transition_distance(
    mu: torch.Tensor,
    sigma: torch.Tensor,
    mu2: torch.Tensor,
    sigma2: torch.Tensor,
    *,
    transition: str,
) -> torch.Tensor:
    """Per-dimension distance of two predicted next-latent distributions. All (B, F) -> (B, F).

    probabilistic: W2 of N(mu_d, sigma_d^2) and N(mu2_d, sigma2_d^2) for each dimension d
    separately (the original's; the W2 of the diagonal Gaussians would be the root of the SUM
    over d). deterministic: smooth_l1(mu, mu2) per dimension (sigma unused).
    """
    if transition == "probabilistic":
        return torch.sqrt((mu - mu2).square() + (sigma - sigma2).square())
    if transition == "deterministic":
        return F.smooth_l1_loss(mu, mu2, reduction="none")
    raise ValueError(f"transition: must be one of {tuple(TRANSITIONS)}, got {transition!r}")


@dataclass(frozen=True)
class DBCTerms:
    """The three loss terms of one forward (scalars with grad) and what the metrics read."""

    bisim: torch.Tensor  # () mean squared bisimulation error
    transition: torch.Tensor  # () Gaussian NLL of phi(s') under T(h, a) (no log 2pi)
    reward: torch.Tensor  # () MSE of the reward decoded from the sampled next latent
    z_dist: torch.Tensor  # (B, F) smooth_l1(h, h[perm])
    bisim_target: torch.Tensor  # (B, F) r_dist + gamma * trans_dist, no grad
    sigma: torch.Tensor  # (B, F) T's sigma (ones for the deterministic model)


def _real(name: str, value: Any, *, lo: float, hi: float | None = None) -> float:
    """A finite real in [lo, hi) (hi None: [lo, inf)), else ValueError naming the argument."""
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and value >= lo and (hi is None or value < hi)
    if not ok:
        allowed = f"a finite float >= {lo}" + ("" if hi is None else f" and < {hi}")
        raise ValueError(f"{name}: must be {allowed}, got {value!r}")
    return float(value)


@register("dbc", schema=DbcAuxSchema)
class DBCLoss(AuxLoss):
    """The DBC auxiliary loss. Owns the transition model T and the reward decoder; the encoder it
    trains is the SAC module's online critic encoder (one Adam step per update, via the module's
    aux optimiser). param_groups(): T + reward decoder with coupled L2 `decoder_weight_decay`
    (the original's decoder_optimizer); the module adds the encoder as its own group (no decay).
    """

    n_views = 1
    updates_encoder = True
    steps_before_actor = True

    def __init__(
        self,
        feature_dim: int,
        action_dim: int,
        *,
        discount: float = 0.99,
        bisim_coef: float = 0.5,
        transition: str = "probabilistic",
        hidden_dim: int = 512,
        decoder_weight_decay: float = 1e-7,
    ) -> None:
        super().__init__()
        for name, dim in {
            "feature_dim": feature_dim, "action_dim": action_dim, "hidden_dim": hidden_dim,
        }.items():
            if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
                raise ValueError(f"{name}: must be an int >= 1, got {dim!r}")
        if transition not in TRANSITIONS:
            raise ValueError(f"transition: must be one of {tuple(TRANSITIONS)}, got {transition!r}")
        # gamma < 1: the bisimulation metric is the fixed point of a gamma-contraction; at 1 it
        # need not exist and the regression target can grow without bound.
        self.discount = _real("discount", discount, lo=0.0, hi=1.0)
        self.bisim_coef = _real("bisim_coef", bisim_coef, lo=0.0)
        self.decoder_weight_decay = _real("decoder_weight_decay", decoder_weight_decay, lo=0.0)
        self.transition_kind = transition
        self.feature_dim = feature_dim
        self.transition = TRANSITIONS[transition](feature_dim, action_dim, hidden_dim=hidden_dim)
        self.reward_decoder = RewardDecoder(feature_dim, hidden_dim=hidden_dim)

    @classmethod
    def from_config(
        cls, agent: DictConfig, *, feature_dim: int, action_dim: int, obs_shape: tuple[int, ...]
    ) -> DBCLoss:
        """Reads agent.aux's bisim_coef, transition, hidden_dim, decoder_weight_decay, and the
        agent's SAC discount: DBC's gamma is the RL one."""
        aux = agent.aux
        unknown = sorted(set(aux.keys()) - set(CONFIG_KEYS))
        if unknown:
            raise ValueError(f"aux config: unknown key(s) {unknown}; allowed: {list(CONFIG_KEYS)}")
        return cls(
            int(feature_dim),
            int(action_dim),
            discount=float(agent.discount),
            # float(): YAML 1.1 reads "1e-7" (no dot) as a string.
            bisim_coef=float(aux.bisim_coef),
            transition=str(aux.transition),
            hidden_dim=aux.hidden_dim,  # no int(): 512.5 must not pass as 512
            decoder_weight_decay=float(aux.decoder_weight_decay),
        )

    @classmethod
    def check_config(cls, cfg: DictConfig) -> None:
        a = "agent.aux."
        check(cfg, a + "bisim_coef", lambda v: num(v) and v >= 0, "a finite float >= 0")
        check(cfg, a + "transition", choice("probabilistic", "deterministic"), "probabilistic, deterministic")
        check(cfg, a + "hidden_dim", int_at_least(1), "an integer >= 1")
        check(cfg, a + "decoder_weight_decay", lambda v: num(v) and v >= 0, "a finite float >= 0")
        # DBC's gamma is the RL one, and its bisimulation metric needs a gamma-contraction
        check(cfg, "agent.discount", lambda v: num(v) and 0 <= v < 1,
              "a float >= 0 and < 1 with agent.aux.name='dbc' (the bisimulation metric needs gamma < 1)")
        n_step = get(cfg, "replay.n_step")
        if n_step != 1:  # the bisimulation metric and the transition model are one-step quantities
            raise ConfigError(f"replay.n_step={n_step} is invalid with agent.aux.name='dbc'; allowed: 1")

    def param_groups(self) -> list[dict]:
        params = [*self.transition.parameters(), *self.reward_decoder.parameters()]
        # Coupled L2 (Adam's weight_decay, not AdamW): the original's decoder_optimizer. Its own
        # key keeps the module from joining the encoder to this group: the encoder is not decayed.
        return [{"params": params, "weight_decay": self.decoder_weight_decay}]

    def forward(  # type: ignore[override]
        self,
        batch: AuxBatch,
        encoder: nn.Module,
        target_encoder: nn.Module,
        *,
        perm: torch.Tensor | None = None,
        eps: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """bisim_coef * L_bisim + L_trans + L_reward on one batch. perm (B,) int64 / eps (B, F)
        fix the pairing and the sampling noise (tests); None draws them. Returns (scalar loss,
        detached scalar metrics)."""
        terms = self.compute_terms(batch, encoder, target_encoder, perm=perm, eps=eps)
        loss = self.bisim_coef * terms.bisim + terms.transition + terms.reward
        return loss, self._metrics(loss, terms)

    def compute_terms(
        self,
        batch: AuxBatch,
        encoder: nn.Module,
        target_encoder: nn.Module,
        *,
        perm: torch.Tensor | None = None,
        eps: torch.Tensor | None = None,
    ) -> DBCTerms:
        """The three terms, unweighted. batch.views / next_views: uint8 (V, B, C, H, W), view 0
        used. Two online-encoder passes of B samples (obs with grad, next_obs without), one T
        pass; `target_encoder` is not used (see the module docstring)."""
        del target_encoder  # the critic target's only: DBC's aux never reads it
        b = batch.action.shape[0]
        for name, views in (("views", batch.views), ("next_views", batch.next_views)):
            # V > 1 happens when the agent draws more views for its critic (DrQ's M, K): DBC
            # reads view 0 only, the one the RL losses train on.
            if views.dim() != 5 or views.shape[0] < 1 or views.shape[1] != b:
                shape = tuple(views.shape)
                raise ValueError(f"batch.{name}: expected (V>=1, B={b}, C, H, W), got {shape}")
        h = encoder(batch.views[0]).float()  # (B, F), with grad; fp32 even under bf16 autocast
        if perm is None:
            perm = torch.randperm(b, device=h.device)
        elif perm.shape != (b,):
            raise ValueError(f"perm: expected shape ({b},), got {tuple(perm.shape)}")
        # One T pass serves all three terms: the bisim target uses its detached values, which is
        # what the original's separate no_grad pass computes (same weights, same inputs).
        mu, sigma = self.transition(h, batch.action)  # (B, F) each, with grad

        # --- bisimulation ---------------------------------------------------------------------
        h2 = h[perm]  # NOT detached: the metric pulls both members of each pair (the original)
        r, r2 = batch.reward, batch.reward[perm]  # (B, 1): the replay reward, not r_hat
        # The target r-distance + gamma * W is a label, like a TD target: if the bisim loss could
        # move T, T would shrink or stretch its predictions to match the current z-distances
        # instead of modelling the dynamics (T learns from L_trans and L_reward only).
        mu_t, sigma_t = mu.detach(), sigma.detach()
        trans_dist = transition_distance(
            mu_t, sigma_t, mu_t[perm], sigma_t[perm], transition=self.transition_kind
        )  # (B, F)
        r_dist = F.smooth_l1_loss(r, r2, reduction="none")  # (B, 1), broadcast over F
        bisim_target = r_dist + self.discount * trans_dist  # (B, F)
        z_dist = F.smooth_l1_loss(h, h2, reduction="none")  # (B, F)
        bisim = (z_dist - bisim_target).square().mean()

        # --- transition NLL -------------------------------------------------------------------
        # phi(s') is the regression label (the original detaches it): the prediction moves
        # towards phi(s'), not phi(s') towards the prediction (a gradient on both sides makes a
        # constant phi the easy minimum). no_grad = the original's detach, without the graph.
        with torch.no_grad():
            next_h = encoder(batch.next_views[0]).float()  # (B, F)
        transition = (0.5 * ((mu - next_h) / sigma).square() + sigma.log()).mean()

        # --- reward from the sampled next latent ------------------------------------------------
        z_next = self.transition.draw(mu, sigma, eps)  # (B, F), reparameterised
        reward = F.mse_loss(self.reward_decoder(z_next), r)

        return DBCTerms(
            bisim=bisim, transition=transition, reward=reward,
            z_dist=z_dist, bisim_target=bisim_target, sigma=sigma,
        )

    def _metrics(self, loss: torch.Tensor, terms: DBCTerms) -> dict[str, torch.Tensor]:
        p = "train/dbc/"
        # Metrics are for logging only: keep them out of the graph.
        with torch.no_grad():
            return {
                p + "loss": loss.detach(),  # a logged copy; the returned loss keeps its graph
                p + "bisim_loss": terms.bisim.detach(),
                p + "transition_loss": terms.transition.detach(),
                p + "reward_loss": terms.reward.detach(),
                # The two sides of the bisim regression: do the z-distances track the target?
                p + "z_dist": terms.z_dist.mean(),
                p + "bisim_target": terms.bisim_target.mean(),
                # Near min_sigma or max_sigma (1e-4 / 10) = a saturated transition model.
                p + "sigma_mean": terms.sigma.mean(),
            }
