"""SAC-AE's auxiliary loss (Yarats et al. 2019): reconstruct the observation from its feature.

    h      = encoder(s)                          online encoder, with gradient
    target = floor(s / 2^(8-bits)) / 2^bits + U(0, 1) / 2^bits - 0.5
    L      = mse(decoder(h), target) + latent_lambda * mean_b(0.5 * ||h||^2)

s is the RL view (batch.views[0]: SAC-AE renders at 84x84 and augments nothing, so it is the
stored stacked frames). The target is the same observation, dequantised to `bits` bits with
uniform noise; there is no next-frame target and no target network. The L2 penalty on h keeps
the features from growing to make the decoder's job easier (the encoder's tanh bounds them in
SAC-AE; the penalty also applies without it). The decoder's own weights get a coupled L2 decay
(Adam's `weight_decay`, `param_groups()`); the encoder, stepped by the same optimiser (see
losses.base), gets none.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from omegaconf import MISSING, DictConfig
from torch import nn

from s2r_lightning.checks import check, is_int, num
from s2r_lightning.losses.base import AuxBatch, AuxLoss
from s2r_lightning.losses.registry import register
from s2r_lightning.nets.decoder import PixelDecoder

#: SAC-AE's train.py values (its class defaults are 0.0 for both lambdas).
DEFAULT_LATENT_LAMBDA = 1e-6
DEFAULT_DECODER_WEIGHT_DECAY = 1e-7
DEFAULT_BITS = 5


@dataclass
class SacAeAuxSchema:
    """The types of agent.aux's keys for SAC-AE (values: conf/agent/sac_ae.yaml)."""

    name: str = MISSING
    lr: float = MISSING
    beta1: float = MISSING
    bits: int = MISSING
    latent_lambda: float = MISSING
    decoder_weight_decay: float = MISSING


def _check_bits(bits: int) -> None:
    if isinstance(bits, bool) or not isinstance(bits, int) or not 1 <= bits <= 8:
        raise ValueError(f"bits: must be an integer in 1..8, got {bits!r}")


def preprocess_obs(
    obs: torch.Tensor, bits: int = DEFAULT_BITS, noise: torch.Tensor | None = None
) -> torch.Tensor:
    """uint8 (...) in [0, 255] -> float32 (...) in [-0.5, 0.5): floor(x / 2^(8-bits)) / 2^bits
    + noise / 2^bits - 0.5, noise ~ U(0, 1) per element.

    noise: float tensor shaped like obs (tests); None draws it with torch.rand_like from the
    global RNG, so a resumed run redraws the same noise once the project restores its RNG state.
    Every step is exact in fp32 (powers of two); only the noise term rounds.
    """
    _check_bits(bits)
    if obs.dtype != torch.uint8:
        raise ValueError(f"obs: expected uint8 pixels in [0, 255], got {obs.dtype}")
    bins = 2**bits
    x = torch.floor(obs.to(torch.float32) / 2 ** (8 - bits)) / bins
    if noise is None:
        noise = torch.rand_like(x)
    elif noise.shape != x.shape:
        raise ValueError(f"noise: expected shape {tuple(x.shape)}, got {tuple(noise.shape)}")
    return x + noise / bins - 0.5


@register("sac_ae", schema=SacAeAuxSchema)
class SACAELoss(AuxLoss):
    """SAC-AE's reconstruction loss. Owns the pixel decoder; trains it and the online encoder.

    obs_shape: (C, H, W) of what the encoder sees (batch.views[0]), H == W.
    feature_dim / num_layers / num_filters: the encoder's, mirrored by the decoder.
    latent_lambda: weight of the feature L2 penalty mean_b(0.5 * ||h||^2).
    decoder_weight_decay: coupled L2 (Adam weight_decay) on the decoder's parameters only.
    bits: colour depth of the reconstruction target (1..8).
    """

    n_views = 1
    updates_encoder = True

    def __init__(
        self,
        obs_shape: tuple[int, int, int],
        *,
        feature_dim: int = 50,
        num_layers: int = 4,
        num_filters: int = 32,
        latent_lambda: float = DEFAULT_LATENT_LAMBDA,
        decoder_weight_decay: float = DEFAULT_DECODER_WEIGHT_DECAY,
        bits: int = DEFAULT_BITS,
    ) -> None:
        super().__init__()
        shape = tuple(obs_shape)
        if len(shape) != 3 or shape[1] != shape[2] or not all(d >= 1 for d in shape):
            raise ValueError(f"obs_shape: expected a square (C, H, W) with H == W, got {obs_shape}")
        for name, value in (
            ("latent_lambda", latent_lambda), ("decoder_weight_decay", decoder_weight_decay),
        ):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name}: must be finite and >= 0, got {value}")
        _check_bits(bits)
        self.obs_shape = (int(shape[0]), int(shape[1]), int(shape[2]))
        self.latent_lambda = float(latent_lambda)
        self.decoder_weight_decay = float(decoder_weight_decay)
        self.bits = bits
        # PixelDecoder validates feature_dim / num_layers / num_filters and the image size.
        self.decoder = PixelDecoder(
            self.obs_shape[0], self.obs_shape[1],
            feature_dim=feature_dim, num_layers=num_layers, num_filters=num_filters,
        )

    @classmethod
    def from_config(
        cls, agent: DictConfig, *, feature_dim: int, action_dim: int, obs_shape: tuple[int, ...]
    ) -> SACAELoss:
        """Reads agent.aux's latent_lambda, decoder_weight_decay, bits. The network sizes are the
        agent's (the encoder's), not the aux config's; obs_shape is what the decoder rebuilds."""
        aux = agent.aux
        bits = aux.bits
        if isinstance(bits, float) and bits.is_integer():  # 5.0 passes config validation
            bits = int(bits)
        return cls(
            (int(obs_shape[0]), int(obs_shape[1]), int(obs_shape[2])),
            feature_dim=int(feature_dim), num_layers=int(agent.num_layers), num_filters=int(agent.num_filters),
            # float(): a config may write 0 (an int) or pass a string override.
            latent_lambda=float(aux.latent_lambda),
            decoder_weight_decay=float(aux.decoder_weight_decay),
            bits=bits,  # no int(): 4.5 must fail, not pass as 4
        )

    @classmethod
    def check_config(cls, cfg: DictConfig) -> None:
        a = "agent.aux."
        check(cfg, a + "bits", lambda v: is_int(v) and 1 <= v <= 8, "an integer in 1..8")
        for k in ("latent_lambda", "decoder_weight_decay"):
            check(cfg, a + k, lambda v: num(v) and v >= 0, "a finite float >= 0")

    def param_groups(self) -> list[dict]:
        """One group: the decoder with its L2 decay. The module adds the encoder as a group of
        its own (this group has options), so the encoder is not decayed."""
        params = [p for p in self.decoder.parameters() if p.requires_grad]
        return [{"params": params, "weight_decay": self.decoder_weight_decay}]

    def forward(  # type: ignore[override]
        self,
        batch: AuxBatch,
        encoder: nn.Module,
        target_encoder: nn.Module,
        *,
        noise: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The loss on batch.views[0] (B, C, H, W) uint8. target_encoder is unused: SAC-AE has
        no target representation (the contract passes it to every aux). noise (B, C, H, W) fixes
        the dequantisation noise (tests); None draws it. Returns (scalar loss, detached metrics)."""
        if batch.views.shape[0] < 1 or tuple(batch.views.shape[2:]) != self.obs_shape:
            raise ValueError(
                f"batch.views: expected (V>=1, B, {', '.join(map(str, self.obs_shape))}), "
                f"got {tuple(batch.views.shape)}"
            )
        obs = batch.views[0]  # (B, C, H, W) uint8
        h = encoder(obs)  # (B, F): no detach, the reconstruction trains the encoder
        # The target is data (pixels and noise): nothing upstream of it has parameters.
        target = preprocess_obs(obs, self.bits, noise)  # (B, C, H, W) float32
        rec = self.decoder(h)  # (B, C, H, W) float32 whatever the encoder precision
        rec_loss = F.mse_loss(rec, target)
        latent_loss = (0.5 * h.float().square().sum(-1)).mean()  # fp32 whatever h arrives in
        loss = rec_loss + self.latent_lambda * latent_loss
        p = "train/sac_ae/"
        # Logged copies only: the returned loss keeps its graph.
        metrics = {
            p + "loss": loss.detach(),
            p + "rec_loss": rec_loss.detach(),
            p + "latent_loss": latent_loss.detach(),
        }
        return loss, metrics
