"""S2R's multi-view Conditional Entropy Bottleneck (MCEB) auxiliary loss (paper Eqs. 12-14).

    L = mean_b( sum_j beta_j [ KL(p(z_j|s_j) || N(0, I)) - log g_wj(z'_j, r | z_j, a) ]
                - log g_w(z', r | z, a) )

z_j ~ p(z_j|s_j) = psi_j(rho(s_j)) and z ~ f_theta(z_1..z_N) are reparameterised samples (Eq. 11);
the targets z'_j, z' and r carry no gradient. Two readings of the targets (`targets`):

- "encoder" (default, paper-literal): Algorithm 1 initialises rho_bar as the only S2R target
  network (line 1) and moves only it (line 15), and Sec. 4.3 writes the target as rho_bar(s'_j).
  So z'_j = rho_bar(s'_j) (the target encoder's F-dim feature), and z' = mean_j rho_bar(s'_j):
  the paper never defines a target fusion, and the mean over views is the fusion-free
  counterpart that keeps z' in the same space as the z'_j.
- "ema_heads" (ablation): z'_j = mean psi_bar_j(rho_bar(s'_j)), z' = mean f_bar(z'_1..z'_N) with
  EMA copies psi_bar, f_bar of the heads and fusion owned here (moved by tau_rho).

The batch variance of the targets is logged (`target_var*`): the KL pulls psi_j towards N(0, I),
and with EMA-head targets a collapse of the targets to a constant would make the prediction
terms trivially small; a variance falling towards 0 shows it.

Ablations (paper Sec. 5.3), constructor arguments only. predict "both" | "latent" | "reward":
which of [z', r] every predictor models. objective "mceb": Eq. 14, N >= 2. "ceb" (PI-SAC-like):
Eq. 14 at N = 1 literally, fusion of one sample kept: beta_1 [KL_1 - log g_w1] - log g_w, i.e.
CEB's beta I(X;Z|Y) - I(Y;Z) (dropping the fused term would leave beta_1 (KL_1 - log g_w1), a
VIB weighting compression and prediction equally). "mib": beta_j KL_j per view (IB term), no
view predictors, the multi-view prediction term kept.
"""

from __future__ import annotations

import copy
import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
from omegaconf import MISSING, DictConfig, OmegaConf
from torch import nn

from s2r_lightning.checks import boolean, check, choice, get, int_at_least, is_int, pos_float
from s2r_lightning.errors import ConfigError
from s2r_lightning.losses.base import AuxBatch, AuxLoss, BetaSchema, beta_views
from s2r_lightning.losses.registry import register
from s2r_lightning.nets.s2r import apply_per_view, fuse, fusion_net, predictor_net, view_head

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
OBJECTIVES = ("mceb", "ceb", "mib")
TARGETS = ("encoder", "ema_heads")
PREDICTS = ("both", "latent", "reward")
MAX_VIEWS = 4


#: beta_j before any schedule update. The schedule itself (start -> end over env steps) is the
#: BetaSchedule callback's, configured in conf/agent/s2r.yaml: 1e-4 -> 1e-2 (PI-SAC's ceb_beta).
#: Early on rho_bar is random and z'_j carry little task information: a strong bottleneck then
#: would compress away what the predictors cannot explain yet.
DEFAULT_BETA_START = 1e-4


@dataclass
class S2RAuxSchema:
    """The types of agent.aux's keys for S2R (values: conf/agent/s2r.yaml)."""

    name: str = MISSING
    n_views: int = MISSING
    objective: str = MISSING
    predict: str = MISSING
    latent_dim: int = MISSING
    hidden_dim: int = MISSING
    targets: str = MISSING
    learn_predictor_std: bool = MISSING
    lr: float = MISSING
    beta1: float = MISSING
    beta: BetaSchema = field(default_factory=BetaSchema)


def gaussian_kl_std_normal(mu: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, std) || N(0, I)) summed over the last dim. (..., L) -> (...)."""
    return 0.5 * (mu.square() + std.square() - 1.0).sum(-1) - std.log().sum(-1)


def gaussian_log_prob(x: torch.Tensor, mu: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """log N(x; mu, std) summed over the last dim. (..., D) -> (...)."""
    return (-0.5 * ((x - mu) / std).square() - std.log() - _HALF_LOG_2PI).sum(-1)


def mceb_objective(
    *,
    kl: torch.Tensor,
    joint_nll: torch.Tensor,
    beta: torch.Tensor,
    view_nll: torch.Tensor | None = None,
) -> torch.Tensor:
    """Eq. 14: mean_b(sum_j beta_j [kl_j + view_nll_j] + joint_nll). kl, view_nll (N, B);
    joint_nll (B,); beta (N,). view_nll None = the MIB variant (no view-specific term)."""
    per_view = kl if view_nll is None else kl + view_nll
    return ((beta[:, None] * per_view).sum(0) + joint_nll).mean()


@dataclass(frozen=True)
class MCEBTerms:
    """Per-sample terms of one forward. N views, batch B, latent L.

    *_nll_parts: {"latent", "reward"} -> (N, B) / (B,), only the predicted parts; the view
    entries are empty / None for MIB (no view predictors).
    """

    kl: torch.Tensor  # (N, B)
    std: torch.Tensor  # (N, B, L) of p(z_j | s_j)
    fused_std: torch.Tensor  # (B, L) of p(z | z_1..z_N)
    target: torch.Tensor | None  # (B, T) joint latent target z' (None: predict="reward")
    view_targets: torch.Tensor | None  # (N, B, T) view latent targets z'_j
    view_nll: torch.Tensor | None  # (N, B): -log g_wj(y_j | z_j, a)
    joint_nll: torch.Tensor  # (B,): -log g_w(y | z, a)
    view_nll_parts: dict[str, torch.Tensor]
    joint_nll_parts: dict[str, torch.Tensor]
    # Detached diagnostics per predicted part k: "<k>_marginal" (B,) / (N, B), the NLL of the best
    # prediction that ignores z and a (see marginal_nll); "<k>_r2" () / (N,), explained variance.
    view_baselines: dict[str, torch.Tensor] = field(default_factory=dict)
    joint_baselines: dict[str, torch.Tensor] = field(default_factory=dict)


def marginal_nll(y: torch.Tensor, std: torch.Tensor, learned_std: bool) -> torch.Tensor:
    """-log N(y; batch mean of y, s) summed over the last dim: what a predictor that ignores its
    input scores, in the predictor's own family (s = its std when fixed, the batch std of y when
    it learns its std). A prediction NLL near this one learns nothing. y, std (B, D) -> (B,)."""
    mu = y.mean(0, keepdim=True).expand_as(y)
    s = y.std(0, correction=0, keepdim=True).clamp_min(1e-6).expand_as(y) if learned_std else std
    return -gaussian_log_prob(y, mu, s)


def explained_variance(y: torch.Tensor, pred: torch.Tensor) -> torch.Tensor:
    """1 - SSE(pred) / SSE(batch mean): 0 = no better than the mean, 1 = exact. (B, D) -> ().

    0 for a batch whose targets do not vary (a sparse reward's all-zero batch): R² is undefined
    there, and dividing by ~0 would put a -1e10 into the logged mean of the interval."""
    total = (y - y.mean(0, keepdim=True)).square().sum()
    r2 = 1.0 - (y - pred).square().sum() / total.clamp_min(1e-12)
    # where, not an `if`: no host sync; "does not vary" relative to the targets' own scale
    flat = total <= 1e-10 * y.square().sum().clamp_min(1e-12)
    return torch.where(flat, torch.zeros_like(r2), r2)


def _beta_values(values: float | Sequence[float], n: int, name: str) -> list[float]:
    vals = [float(values)] * n if isinstance(values, numbers.Real) else [float(v) for v in values]
    if len(vals) != n or not all(math.isfinite(v) and v >= 0.0 for v in vals):
        raise ValueError(f"{name}: expected one or {n} finite values >= 0, got {values!r}")
    return vals


@register("s2r", schema=S2RAuxSchema)
class MCEBLoss(AuxLoss):
    """The S2R auxiliary loss. Owns psi_j, f_theta, g_wj, g_w (and, for targets="ema_heads",
    the EMA targets psi_bar, f_bar). With targets="encoder" the latent targets are F-dim
    (the encoder's feature size), else latent_dim.

    `learn_predictor_std` (default False, unit std): see `nets.s2r.predictor_net` for why.
    """

    updates_encoder = True

    def __init__(
        self,
        *,
        feature_dim: int,
        action_dim: int,
        latent_dim: int = 50,
        hidden_dim: int = 256,
        n_views: int = 2,
        objective: str = "mceb",
        predict: str = "both",
        beta_init: float | Sequence[float] = DEFAULT_BETA_START,
        learn_predictor_std: bool = False,
        min_std: float = 1e-4,
        targets: str = "encoder",
    ) -> None:
        super().__init__()
        dims = {"feature_dim": feature_dim, "action_dim": action_dim, "latent_dim": latent_dim}
        for name, dim in {**dims, "hidden_dim": hidden_dim}.items():
            if dim < 1:
                raise ValueError(f"{name}: must be >= 1, got {dim}")
        choices = {
            "objective": (objective, OBJECTIVES), "predict": (predict, PREDICTS), "targets": (targets, TARGETS),
        }
        for name, (value, allowed) in choices.items():
            if value not in allowed:
                raise ValueError(f"{name}: must be one of {allowed}, got {value!r}")
        need = "== 1" if objective == "ceb" else f"in 2..{MAX_VIEWS}"
        if not (n_views == 1 if objective == "ceb" else 2 <= n_views <= MAX_VIEWS):
            raise ValueError(f"n_views: objective {objective!r} needs {need}, got {n_views}")
        if not min_std > 0.0:
            raise ValueError(f"min_std: must be > 0, got {min_std}")
        beta = _beta_values(beta_init, n_views, "beta_init")
        self.n_views, self.objective, self.predict = n_views, objective, predict
        self.latent_dim, self.targets = latent_dim, targets
        z_target_dim = feature_dim if targets == "encoder" else latent_dim
        target_dim = (z_target_dim if predict != "reward" else 0) + (1 if predict != "latent" else 0)
        self.heads = nn.ModuleList(
            view_head(feature_dim, latent_dim, hidden_dim=hidden_dim, min_std=min_std)
            for _ in range(n_views)
        )
        self.fusion = fusion_net(n_views, latent_dim, hidden_dim=hidden_dim, min_std=min_std)
        self.learn_predictor_std = bool(learn_predictor_std)  # which marginal baseline is fair
        pred_kw = {"hidden_dim": hidden_dim, "learn_std": learn_predictor_std, "min_std": min_std}
        # MIB has no view-specific prediction term: build no view predictors (unused parameters
        # would only sit in the optimiser and trip DDP's unused-parameter check).
        self.view_predictors = nn.ModuleList(
            predictor_net(latent_dim, action_dim, target_dim, **pred_kw)
            for _ in range(0 if objective == "mib" else n_views)
        )
        self.joint_predictor = predictor_net(latent_dim, action_dim, target_dim, **pred_kw)
        # EMA targets psi_bar, f_bar (ablation only): moved only by TargetEMA (tau_rho), never by
        # gradients. The paper-literal targets need none: rho_bar is the SAC module's.
        self.target_heads: nn.ModuleList | None = None
        self.target_fusion: nn.Module | None = None
        if targets == "ema_heads":
            self.target_heads = copy.deepcopy(self.heads).requires_grad_(False)
            self.target_fusion = copy.deepcopy(self.fusion).requires_grad_(False)
        self.beta: torch.Tensor
        self.register_buffer("beta", torch.tensor(beta, dtype=torch.float32))

    @classmethod
    def from_config(
        cls, agent: DictConfig, *, feature_dim: int, action_dim: int, obs_shape: tuple[int, ...]
    ) -> MCEBLoss:
        """Reads agent.aux; beta_j starts at its schedule's value at env step 0 (its start)."""
        aux = agent.aux
        return cls(
            feature_dim=feature_dim, action_dim=action_dim, latent_dim=aux.latent_dim,
            hidden_dim=aux.hidden_dim, n_views=aux.n_views, objective=aux.objective,
            predict=aux.predict, beta_init=[start for start, _ in beta_views(aux)],
            learn_predictor_std=aux.learn_predictor_std, targets=aux.targets,
        )

    @classmethod
    def check_config(cls, cfg: DictConfig) -> None:
        a = "agent.aux."
        n = check(cfg, a + "n_views", lambda v: is_int(v) and 1 <= v <= 4, "an integer in 1..4")
        if n > 1 and get(cfg, "agent.augment") == "identity":  # one view (ceb) needs no augmentation
            raise ConfigError(f"agent.augment='identity' is invalid with agent.aux.name='s2r' and {n} views: every view would be identical; allowed: crop, translate, shift")
        n_step = get(cfg, "replay.n_step")
        if n_step != 1:  # Eq. 14 predicts the one-step next latent and reward from (z_j, a)
            raise ConfigError(f"replay.n_step={n_step} is invalid with agent.aux.name='s2r'; allowed: 1")
        obj = check(cfg, a + "objective", choice("mceb", "ceb", "mib"), "mceb, ceb, mib")
        check(cfg, a + "predict", choice("both", "latent", "reward"), "both, latent, reward")
        check(cfg, a + "targets", choice("encoder", "ema_heads"), "encoder, ema_heads")
        if obj == "ceb" and n != 1:
            raise ConfigError(f"agent.aux.n_views={n} is invalid for objective ceb; allowed: 1")
        if obj in ("mceb", "mib") and n < 2:
            raise ConfigError(f"agent.aux.n_views={n} is invalid for objective {obj}; allowed: 2..4 (ceb for 1)")
        for k in ("latent_dim", "hidden_dim"):
            check(cfg, a + k, int_at_least(1), "an integer >= 1")
        check(cfg, a + "learn_predictor_std", boolean, "true or false")
        for k in ("start", "end"):
            check(cfg, a + f"beta.{k}", pos_float, "a finite float > 0")
        check(cfg, a + "beta.length", int_at_least(1), "an integer >= 1 (env steps)")
        check(cfg, a + "beta.update_every", int_at_least(1), "an integer >= 1 (env steps)")
        per_view = get(cfg, a + "beta.per_view")
        if per_view is not None:
            if not OmegaConf.is_list(per_view) or len(per_view) != n:
                raise ConfigError(f"agent.aux.beta.per_view={per_view!r} is invalid; allowed: null or a list of one {{start, end}} per view ({n})")
            for j in range(n):
                for k in ("start", "end"):
                    check(cfg, a + f"beta.per_view.{j}.{k}", pos_float, "a finite float > 0")

    def set_beta(self, values: torch.Tensor | Sequence[float] | float) -> None:
        """Write beta_j (one value = all views) into the (N,) buffer in place. Floats go in by
        fill_ (no host-to-device copy, no sync); a tensor is copied (keep it on this device)."""
        if isinstance(values, torch.Tensor):
            if values.numel() not in (1, self.n_views):
                raise ValueError(f"beta: expected 1 or {self.n_views} values, got {values.shape}")
            with torch.no_grad():  # a weight set from outside, never a node of the graph
                self.beta.copy_(values.reshape(-1).expand(self.n_views))
            return
        for j, v in enumerate(_beta_values(values, self.n_views, "beta")):
            self.beta[j].fill_(v)

    def ema_pairs(self) -> list[tuple[nn.Module, nn.Module]]:
        if self.target_heads is None or self.target_fusion is None:
            return []
        return [(self.heads, self.target_heads), (self.fusion, self.target_fusion)]

    def forward(  # type: ignore[override]
        self,
        batch: AuxBatch,
        encoder: nn.Module,
        target_encoder: nn.Module,
        *,
        view_eps: torch.Tensor | None = None,
        joint_eps: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Eq. 14 on one batch. view_eps (N, B, L) / joint_eps (B, L) fix the reparameterisation
        noise (tests); None draws it. Returns (scalar loss, detached scalar metrics)."""
        terms = self.compute_terms(
            batch, encoder, target_encoder, view_eps=view_eps, joint_eps=joint_eps
        )
        loss = mceb_objective(
            kl=terms.kl, view_nll=terms.view_nll, joint_nll=terms.joint_nll, beta=self.beta
        )
        return loss, self._metrics(loss, terms)

    def compute_terms(
        self,
        batch: AuxBatch,
        encoder: nn.Module,
        target_encoder: nn.Module,
        *,
        view_eps: torch.Tensor | None = None,
        joint_eps: torch.Tensor | None = None,
    ) -> MCEBTerms:
        """Per-sample KL and NLL terms. One online-encoder pass over N*B samples; one target
        pass over (N-1)*B (N*B without batch.target_next_feat; none when predict="reward")."""
        n, b = self.n_views, batch.action.shape[0]
        for name, views in (("views", batch.views), ("next_views", batch.next_views)):
            if views.shape[:2] != (n, b):
                raise ValueError(f"batch.{name}: expected (V={n}, B={b}, ...), got {views.shape}")
        feats = encoder(batch.views.flatten(0, 1)).unflatten(0, (n, b))  # (N, B, F)
        mu, std = apply_per_view(self.heads, feats)  # (N, B, L) each
        z = mu + std * _noise(view_eps, mu, "view_eps")  # (N, B, L), Eq. 11
        fused_mu, fused_std = fuse(self.fusion, z)  # (B, L) each
        z_joint = fused_mu + fused_std * _noise(joint_eps, fused_mu, "joint_eps")  # (B, L)
        z_next, z_next_joint = [None] * n, None  # predict="reward": no latent targets needed
        if self.predict != "reward":
            # Targets are labels: no gradient may reach rho_bar, psi_bar or f_bar.
            with torch.no_grad():
                z_next, z_next_joint = self._targets(batch, target_encoder)
        view_out = [
            self._nll_parts(pred, z[j], z_next[j], batch)
            for j, pred in enumerate(self.view_predictors)
        ]
        joint_parts, joint_base = self._nll_parts(self.joint_predictor, z_joint, z_next_joint, batch)
        parts = (
            {k: torch.stack([p[k] for p, _ in view_out]) for k in joint_parts} if view_out else {}
        )
        view_base = (
            {k: torch.stack([d[k] for _, d in view_out]) for k in joint_base} if view_out else {}
        )
        return MCEBTerms(
            kl=gaussian_kl_std_normal(mu, std),
            std=std,
            fused_std=fused_std,
            target=z_next_joint,
            view_targets=None if z_next_joint is None else z_next,  # type: ignore[arg-type]
            view_nll=sum(parts.values()) if parts else None,  # type: ignore[arg-type]
            joint_nll=sum(joint_parts.values()),  # type: ignore[arg-type]
            view_nll_parts=parts,
            joint_nll_parts=joint_parts,
            view_baselines=view_base,
            joint_baselines=joint_base,
        )

    def _targets(
        self, batch: AuxBatch, target_encoder: nn.Module
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(z'_j (N, B, T), z' (B, T)). "encoder": z'_j = rho_bar(s'_j), z' = mean_j z'_j (T = F).
        "ema_heads": z'_j = mean psi_bar_j(rho_bar(s'_j)), z' = mean f_bar(z'_1..z'_N) (T = L)."""
        n, b = self.n_views, batch.action.shape[0]
        if batch.target_next_feat is None:
            feats = target_encoder(batch.next_views.flatten(0, 1)).unflatten(0, (n, b))
        else:
            # The critic target already encoded next_views[0] with this rho_bar (it moves only
            # by EMA after the update), so only views 1..N-1 need a pass.
            feats = batch.target_next_feat.unsqueeze(0)
            if n > 1:
                rest = target_encoder(batch.next_views[1:].flatten(0, 1)).unflatten(0, (n - 1, b))
                feats = torch.cat([feats, rest])
        if self.target_heads is None or self.target_fusion is None:
            return feats, feats.mean(0)
        z_next = apply_per_view(self.target_heads, feats)[0]
        return z_next, fuse(self.target_fusion, z_next)[0]

    def _nll_parts(
        self, predictor: nn.Module, z: torch.Tensor, z_next: torch.Tensor | None, batch: AuxBatch
    ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        """-log g(y | z, a) split into its latent and reward dims: {"latent", "reward"} -> (B,),
        and the detached baselines of each part (MCEBTerms.*_baselines)."""
        mean, std = predictor(torch.cat([z, batch.action], -1))  # (B, D) each
        parts, base, lat = {}, {}, 0
        targets = {}
        if z_next is not None:
            lat = z_next.shape[-1]
            targets["latent"] = (z_next, slice(0, lat))
        if self.predict != "latent":
            targets["reward"] = (batch.reward, slice(lat, None))
        for k, (y, cols) in targets.items():
            parts[k] = -gaussian_log_prob(y, mean[:, cols], std[:, cols])
            with torch.no_grad():  # diagnostics only
                base[k + "_marginal"] = marginal_nll(y, std[:, cols], self.learn_predictor_std)
                base[k + "_r2"] = explained_variance(y, mean[:, cols])
        return parts, base

    def _metrics(self, loss: torch.Tensor, terms: MCEBTerms) -> dict[str, torch.Tensor]:
        p = "train/s2r/"
        # Metrics are for logging only: keep them out of the graph.
        with torch.no_grad():
            m = {
                p + "loss": loss.detach(),  # a logged copy; the returned loss keeps its graph
                p + "joint_nll": terms.joint_nll.mean(),
                p + "sigma_mean": terms.std.mean(),
                p + "fused_sigma_mean": terms.fused_std.mean(),
            }
            m.update({p + f"joint_nll_{k}": v.mean() for k, v in terms.joint_nll_parts.items()})
            # beside each NLL: what ignoring the input scores, and the explained variance
            m.update({p + f"joint_nll_{k}": v.mean() for k, v in terms.joint_baselines.items()})
            if terms.target is not None and terms.view_targets is not None:
                # Batch variance per target dim, averaged: ~0 means the targets collapsed.
                m[p + "target_var"] = terms.target.var(0).mean()
                m[p + "view_target_var"] = terms.view_targets.var(1).mean()
            # beta is cloned: set_beta writes the buffer in place before the bulk log reads it.
            per_view = {"kl": terms.kl.mean(1), "beta": self.beta.clone()}
            if terms.view_nll is not None:
                per_view["view_nll"] = terms.view_nll.mean(1)
            per_view.update({f"view_nll_{k}": v.mean(1) for k, v in terms.view_nll_parts.items()})
            per_view.update({f"view_nll_{k}": v if v.dim() == 1 else v.mean(1) for k, v in terms.view_baselines.items()})
            for name, values in per_view.items():
                m.update({p + f"{name}_v{j}": values[j] for j in range(self.n_views)})
        return m


def _noise(eps: torch.Tensor | None, like: torch.Tensor, name: str) -> torch.Tensor:
    """Standard-normal reparameterisation noise shaped like `like`, or the given one checked."""
    if eps is None:
        return torch.randn_like(like)
    if eps.shape != like.shape:
        raise ValueError(f"{name}: expected shape {tuple(like.shape)}, got {tuple(eps.shape)}")
    return eps
