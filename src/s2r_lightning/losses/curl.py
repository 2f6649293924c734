"""CURL's contrastive auxiliary loss (Laskin, Srinivas & Abbeel 2020) in the aux-loss slot.

    logits[i, j] = q_i . W k_j - max_j' (q_i . W k_j')      q = rho(s^0), k = rho_bar(s^1)
    L = mean_i( -log softmax_j(logits[i, :])[i] )             (InfoNCE, labels = arange(B))

s^0 = views[0], the very crop the critic trains on (the anchor); s^1 = views[1], an independent
crop of the same observation (the positive). The other B - 1 keys of the batch are the negatives.
The query encoder rho is the online critic encoder; the key ("momentum") encoder rho_bar is the
critic's target encoder, moved only by TargetEMA with the encoder tau: CURL keeps no EMA of its
own, so `ema_pairs()` is empty. W (F, F) is a bilinear similarity, the only parameter owned here.
No temperature and no projection head: the features are the encoder's LayerNorm output.

`encoder_double_step` records a quirk of the original code, which steps the encoder with two
Adam optimisers per CURL update. This module never steps anything: it sets the contract's
`extra_encoder_steps` to 1 and SACModule adds the second optimiser. Default False: one Adam step
per update.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from omegaconf import MISSING, DictConfig
from torch import nn

from s2r_lightning.checks import boolean, check, get, int_at_least
from s2r_lightning.errors import ConfigError
from s2r_lightning.losses.base import AuxBatch, AuxLoss
from s2r_lightning.losses.registry import register


@dataclass
class CurlAuxSchema:
    """The types of agent.aux's keys for CURL (values: conf/agent/curl.yaml)."""

    name: str = MISSING
    lr: float = MISSING
    beta1: float = MISSING
    encoder_double_step: bool = MISSING


def curl_logits(z_anchor: torch.Tensor, z_pos: torch.Tensor, W: torch.Tensor) -> torch.Tensor:
    """Bilinear similarities of every anchor with every key, each row shifted by its max.

    z_anchor (B, F) queries, z_pos (B, F) keys, W (F, F) -> logits (B, B), with
    logits[i, j] = z_anchor[i] . (W z_pos[j]) - max_j'(...). Row i's positive is column i.
    """
    logits = z_anchor @ (W @ z_pos.T)  # (B, F) @ (F, B): W applied to the B keys once
    # Softmax is invariant to a per-row shift, so the shift leaves the loss and its gradient
    # unchanged; it puts each row's largest logit at 0 (the original's convention), which keeps
    # logged logits comparable across training. Not detached, as in the original: the gradient
    # into the max is sum_j(softmax_ij) - 1 = 0 anyway.
    return logits - logits.amax(dim=1, keepdim=True)


def info_nce(logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """InfoNCE over a (B, B) logit matrix whose diagonal holds the positives.

    Returns (loss, accuracy): loss = mean cross-entropy with labels arange(B) (fp32 scalar, with
    grad); accuracy = fraction of rows whose argmax is the diagonal (detached scalar).
    """
    labels = torch.arange(logits.shape[0], device=logits.device)
    loss = F.cross_entropy(logits, labels)
    with torch.no_grad():  # a logged count: the argmax has no gradient and must not hold the graph
        accuracy = (logits.argmax(dim=1) == labels).float().mean()
    return loss, accuracy


def logit_gap(logits: torch.Tensor) -> torch.Tensor:
    """Mean diagonal (positive) logit minus mean off-diagonal (negative) logit. (B, B) -> ().

    Invariant to the per-row shift of `curl_logits`. Near 0 means the encoder no longer tells the
    positive crop from other observations (collapse, or W gone to 0); B >= 2.
    """
    b = logits.shape[0]
    diag = logits.diagonal()
    off_mean = (logits.sum() - diag.sum()) / (b * (b - 1))
    return diag.mean() - off_mean


def _check_feature_dim(feature_dim: Any) -> int:
    if isinstance(feature_dim, bool) or not isinstance(feature_dim, numbers.Integral) or feature_dim < 1:
        raise ValueError(f"feature_dim: must be an integer >= 1, got {feature_dim!r}")
    return int(feature_dim)


@register("curl", schema=CurlAuxSchema)
class CURLLoss(AuxLoss):
    """CURL: InfoNCE between online-encoder anchors (views[0]) and target-encoder keys (views[1]).

    Owns W (F, F) only. forward returns (fp32 scalar loss with grad, metrics) with metrics
    "train/curl/loss", "train/curl/accuracy" (top-1 of the positive among the B keys; chance is
    1/B), "train/curl/logit_gap" (see `logit_gap`) and "train/curl/key_var" (batch variance of the
    key features averaged over dims: ~0 means the target encoder maps every crop to one point).
    """

    n_views = 2
    updates_encoder = True

    def __init__(self, feature_dim: int, *, encoder_double_step: bool = False) -> None:
        super().__init__()
        self.feature_dim = _check_feature_dim(feature_dim)
        if not isinstance(encoder_double_step, bool):
            raise ValueError(
                f"encoder_double_step: must be a bool (true | false), got {encoder_double_step!r}"
            )
        #: the contract's: True = a second Adam over the critic encoder steps on the same CURL
        #: gradients after the aux optimiser (the original code's two steps per update).
        self.extra_encoder_steps = int(encoder_double_step)
        # torch.rand (uniform [0, 1)) as the original initialises W; it stays fp32 whatever the
        # encoder precision (no `follows_encoder_precision`: the loss is fp32 by policy).
        self.W = nn.Parameter(torch.rand(self.feature_dim, self.feature_dim))

    @property
    def encoder_double_step(self) -> bool:
        return self.extra_encoder_steps == 1

    @classmethod
    def from_config(
        cls, agent: DictConfig, *, feature_dim: int, action_dim: int, obs_shape: tuple[int, ...]
    ) -> CURLLoss:
        """Reads agent.aux.encoder_double_step; the optimiser keys (lr, beta1) are the module's,
        and `name` is the registry's."""
        return cls(feature_dim, encoder_double_step=agent.aux.encoder_double_step)

    @classmethod
    def check_config(cls, cfg: DictConfig) -> None:
        if get(cfg, "agent.augment") == "identity":
            raise ConfigError("agent.augment='identity' is invalid with agent.aux.name='curl': anchor and positive would be identical; allowed: crop, translate, shift")
        check(cfg, "agent.aux.encoder_double_step", boolean, "true or false")
        # the other samples of a batch are each anchor's negatives: one sample has none
        check(cfg, "agent.batch_size", int_at_least(2), "an integer >= 2 with agent.aux.name='curl' (the negatives are the batch)")

    def forward(  # type: ignore[override]
        self, batch: AuxBatch, encoder: nn.Module, target_encoder: nn.Module
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """One online pass over views[0] (B samples, with grad) and one target pass over
        views[1] (B samples, no grad). batch.views: uint8 (2, B, C, h, w), B >= 2."""
        views = batch.views
        if views.dim() != 5 or views.shape[0] != self.n_views or views.shape[1] < 2:
            # V = 1 is what a state (non-pixel) agent hands over; B = 1 leaves no negatives.
            raise ValueError(
                f"batch.views: CURL needs (V=2, B>=2, C, h, w) pixel views, got {tuple(views.shape)}"
            )
        # PixelEncoder features are already fp32 (its LayerNorm runs in fp32 under bf16 too);
        # .float() is a no-op then and keeps the loss fp32 for any other encoder.
        z_anchor = encoder(views[0]).float()  # (B, F), the query: trains rho through this loss
        # The key is a label of the contrast: rho_bar moves only by EMA, never by this gradient,
        # and no graph of the target pass is kept.
        with torch.no_grad():
            z_pos = target_encoder(views[1]).float()  # (B, F)
        for name, z in (("encoder", z_anchor), ("target_encoder", z_pos)):
            if z.shape[-1] != self.feature_dim:
                raise ValueError(
                    f"feature_dim: W is {self.feature_dim}x{self.feature_dim} but the {name} "
                    f"returns {z.shape[-1]} features"
                )
        logits = curl_logits(z_anchor, z_pos, self.W)  # (B, B)
        loss, accuracy = info_nce(logits)
        p = "train/curl/"
        # Metrics are for logging only: keep them out of the graph.
        with torch.no_grad():
            metrics = {
                p + "loss": loss.detach(),  # a logged copy; the returned loss keeps its graph
                p + "accuracy": accuracy,
                p + "logit_gap": logit_gap(logits),
                p + "key_var": z_pos.var(dim=0).mean(),
            }
        return loss, metrics
