"""SACModule: the learner. Owns actor, critics, temperature and the auxiliary loss; never steps envs.

One class for every agent: State SAC (identity encoder), pixel SAC (`augment.kind=identity`),
RAD (`augment.kind=crop|translate`) and S2R / other auxiliaries (`aux` set).
"""

from __future__ import annotations

import copy
import functools
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import lightning as L
import numpy as np
import torch
from torch import nn

from s2r_lightning.counters import Counters
from s2r_lightning.data.augment import eval_transform, make_views
from s2r_lightning.data.replay import ReplayBatch
from s2r_lightning.losses.base import AuxBatch, AuxLoss
from s2r_lightning.losses.sac import actor_loss, alpha_loss, critic_loss, soft_td_target
from s2r_lightning.metrics_log import MetricAccumulator, NonFiniteLossError
from s2r_lightning.nets.actor import Actor
from s2r_lightning.nets.critic import Critic
from s2r_lightning.nets.encoder import IdentityEncoder, PixelEncoder, set_encoder_precision
from s2r_lightning.precision import PRECISIONS


@dataclass(frozen=True)
class SACHyper:
    """SAC hyperparameters (defaults: RAD's, see shared/reference/hyperparameters.md)."""

    feature_dim: int = 50
    hidden_dim: int = 1024
    num_layers: int = 4
    num_filters: int = 32
    discount: float = 0.99
    init_temperature: float = 0.1
    actor_lr: float = 1e-3
    actor_beta: float = 0.9
    critic_lr: float = 1e-3
    critic_beta: float = 0.9
    alpha_lr: float = 1e-4
    alpha_beta: float = 0.5
    aux_lr: float = 1e-3
    aux_beta: float = 0.9
    actor_update_freq: int = 2
    log_std_min: float = -10.0
    log_std_max: float = 2.0
    augment: str = "crop"  # crop | translate | shift | identity
    crop_size: int = 84  # size the encoder sees (crop output, the translate canvas, the shift frame)
    share_next_crop: bool = False
    shift_pad: int = 4  # shift (DrQ): edge-replicated pad before the random crop back
    log_prob_correction: str = "exact"  # exact | rad (RAD's capped tanh correction, an ablation)
    feature_tanh: bool = False  # tanh on the encoder's LayerNorm output (SAC-AE, DrQ)
    critic_views: int = 1  # DrQ's M: critic loss averaged over this many augmented views of s
    target_views: int = 1  # DrQ's K: TD target averaged over this many augmented views of s'


def _tile(x: torch.Tensor, n: int) -> torch.Tensor:
    """x (B, ...) repeated n times along the batch, view-major (row v * B + i); x itself for n = 1."""
    return x if n == 1 else x.repeat(n, *([1] * (x.dim() - 1)))


@contextmanager
def frozen(module: nn.Module) -> Iterator[None]:
    """Evaluate `module` as a constant: gradients flow through its inputs, never into its weights."""
    params = [p for p in module.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


class SACModule(L.LightningModule):
    """SAC with manual optimisation (Eqs. 1-4) and an optional auxiliary loss (Algorithm 1)."""

    def __init__(
        self,
        *,
        obs_shape: tuple[int, ...],
        action_dim: int,
        hp: SACHyper,
        aux: AuxLoss | None = None,
        counters: Counters | None = None,
        log_every: int = 100,
        precision: str = "32-true",
        channels_last: bool | None = None,
    ) -> None:
        """precision: the resolved policy, `32-true` or `bf16-mixed` (encoder-only bf16, see
        s2r_lightning.precision). channels_last: NHWC convolutions; None = with bf16 only (on
        Sapphire Rapids NHWC made bf16 updates 1.25x faster and fp32 ones no faster)."""
        super().__init__()
        if precision not in PRECISIONS[:2]:
            raise ValueError(f"precision={precision!r} is invalid; allowed: {', '.join(PRECISIONS[:2])}")
        self.automatic_optimization = False
        self.hp = hp
        self.counters = counters if counters is not None else Counters()
        self.pixels = len(obs_shape) == 3
        if self.pixels:
            enc_shape = (obs_shape[0], hp.crop_size, hp.crop_size)
            encoder: nn.Module = PixelEncoder(
                enc_shape, feature_dim=hp.feature_dim, num_layers=hp.num_layers, num_filters=hp.num_filters,
                feature_tanh=hp.feature_tanh,
            )
            # The actor ties its conv trunk to the critic's (RAD) and owns its fc + LayerNorm head.
            self.actor_encoder: nn.Module = PixelEncoder(
                enc_shape, feature_dim=hp.feature_dim, convs=encoder.convs, feature_tanh=hp.feature_tanh
            )
        else:
            encoder = IdentityEncoder(obs_shape)
            self.actor_encoder = IdentityEncoder(obs_shape)
        self.critic = Critic(encoder, action_dim, hidden_dim=hp.hidden_dim)
        self.critic_target = copy.deepcopy(self.critic)
        self.critic_target.requires_grad_(False)  # moved only by EMA (TargetEMA callback)
        self.actor = Actor(
            encoder.feature_dim, action_dim, hidden_dim=hp.hidden_dim,
            log_std_min=hp.log_std_min, log_std_max=hp.log_std_max,
            log_prob_correction=hp.log_prob_correction,
        )
        self.log_alpha = nn.Parameter(torch.tensor(float(np.log(hp.init_temperature))))
        self.target_entropy = -float(action_dim)
        if min(hp.critic_views, hp.target_views) < 1:
            raise ValueError(f"critic_views={hp.critic_views}, target_views={hp.target_views}: allowed: integers >= 1")
        if self.pixels and hp.augment == "identity":
            if aux is not None and aux.n_views > 1:
                raise ValueError(f"augment='identity' with a {aux.n_views}-view auxiliary loss: every view would be identical; allowed: crop, translate, shift")
            if max(hp.critic_views, hp.target_views) > 1:
                raise ValueError("augment='identity' with critic_views / target_views > 1: every view would be identical; allowed: crop, translate, shift")
        self.aux = aux
        self.precision = precision
        # After aux is attached: the policy reaches every encoder (online, target, aux).
        bf16 = precision == "bf16-mixed"
        set_encoder_precision(self, bf16=bf16, channels_last=bf16 if channels_last is None else channels_last)
        # Views drawn per sample: the aux's, and DrQ's M (of s) and K (of s') share them.
        self.n_views = max(aux.n_views if aux is not None else 1, hp.critic_views, hp.target_views)
        self.obs_shape, self.action_dim = tuple(int(d) for d in obs_shape), int(action_dim)
        self.log_every = log_every
        self.metrics = MetricAccumulator()
        self._standalone_opts: list[torch.optim.Optimizer] | None = None
        self._last_flush: tuple[float, int, int] | None = None  # (time, env steps, updates)
        self._elapsed_base = 0.0  # training wall seconds of earlier segments (from the checkpoint)
        self._segment_start: float | None = None  # perf_counter() when this process's fit began
        self.stop_requested = False  # set by GracefulStop (SIGINT / SIGTERM)
        #: the resolved run config, stored in checkpoints so a resume can say what changed
        self.run_config: dict[str, Any] | None = None

    # ----------------------------------------------------------------------------- optimisers
    def configure_optimizers(self) -> list[torch.optim.Optimizer]:
        hp = self.hp
        actor_params = list(self.actor.parameters()) + list(self.actor_encoder.head.parameters())
        # fused: one kernel per step instead of a loop over tensors (3-4x faster steps on the CPU)
        adam = functools.partial(torch.optim.Adam, fused=True)
        opts = [
            adam(self.critic.parameters(), lr=hp.critic_lr, betas=(hp.critic_beta, 0.999)),
            adam(actor_params, lr=hp.actor_lr, betas=(hp.actor_beta, 0.999)),
            adam([self.log_alpha], lr=hp.alpha_lr, betas=(hp.alpha_beta, 0.999)),
        ]
        if self.aux is not None:
            groups = self.aux.param_groups()  # its own parameters, never its EMA targets
            if self.aux.updates_encoder:
                # The encoder joins the aux's first group of default options (one group for S2R:
                # the optimiser layout of earlier checkpoints), else a group of its own.
                enc = list(self.critic.encoder.parameters())
                plain = next((g for g in groups if set(g) == {"params"}), None)
                if plain is not None:
                    plain["params"] = list(plain["params"]) + enc
                else:
                    groups.append({"params": enc})
            opts.append(adam(groups, lr=hp.aux_lr, betas=(hp.aux_beta, 0.999)))
            if getattr(self.aux, "encoder_double_step", False):
                # CURL's original code (issues #20, #28): a second Adam (default betas) over the
                # encoder steps on the same gradient, so the encoder moves twice per aux update.
                opts.append(adam(self.critic.encoder.parameters(), lr=hp.aux_lr))
        return opts

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()

    # ----------------------------------------------------------------------------- acting
    @torch.no_grad()
    def act(self, obs: np.ndarray | torch.Tensor, *, deterministic: bool) -> torch.Tensor:
        """Action(s) in [-1, 1] for one (C, H, W) / (D,) observation or a batch of them.

        Pixels are centre-cropped (or centre-placed for translate) to the encoder's size.
        """
        x = torch.as_tensor(obs, device=self.device)
        single = x.dim() == (3 if self.pixels else 1)
        if single:
            x = x.unsqueeze(0)
        if self.pixels:
            x = eval_transform(x, kind=self.hp.augment, size=self.hp.crop_size, pad=self.hp.shift_pad)
        mu, pi, _, _ = self.actor(self.actor_encoder(x), deterministic=deterministic)
        a = mu if deterministic else pi
        return a[0] if single else a

    def act_numpy(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Collector / evaluation entry point: the one host sync is the returned action."""
        action = self.act(obs, deterministic=deterministic).cpu().numpy()
        if not np.isfinite(action).all():  # free to check here: the action is on the host anyway
            self.check_finite()  # names the loss that went non-finite first, and its env step
            raise NonFiniteLossError(f"non-finite action at env step {self.counters.total_env_steps}")
        return action

    # ----------------------------------------------------------------------------- learning
    def training_step(self, dataloader_iter: Iterator[Any]) -> dict[str, torch.Tensor]:
        # Pull the batch here, not as an argument: Lightning then prefetches nothing, so the
        # policy that collects is the current one and checkpoints match the stream's state.
        batch = next(dataloader_iter)
        if isinstance(batch, tuple | list):  # Lightning's iterator wrapper yields (batch, idx, dl_idx)
            batch = batch[0]
        # A pulled batch is not moved by Lightning: ram / memmap storage on a GPU run lands here
        # on the host (the device storage is already on self.device: then this is a no-op).
        if batch.obs.device != self.device:
            batch = batch.to(self.device, non_blocking=True)
        metrics = self.update(batch)
        self.metrics.add(metrics)
        if self.counters.updates % self.log_every == 0:
            self.flush_metrics()
        return metrics

    def update(self, batch: ReplayBatch) -> dict[str, torch.Tensor]:
        """One update (Algorithm 1, lines 8-13): views, critic, actor + alpha, aux.

        batch.obs / next_obs: uint8 (B, S*C, H, W) (or float (B, D) for state), action (B, A),
        reward / not_done / discount (B, 1). Views: (V, B, S*C, crop, crop); view 0 feeds the RL
        losses. Returns detached scalar metrics (no host sync).
        """
        critic_opt, actor_opt, alpha_opt, *aux_opt = self._optimizers()
        hp = self.hp
        if self.pixels:
            views, next_views = make_views(
                batch.obs, batch.next_obs, n_views=self.n_views, kind=hp.augment,
                size=hp.crop_size, share_next=hp.share_next_crop, pad=hp.shift_pad,
            )
        else:
            views, next_views = batch.obs.unsqueeze(0), batch.next_obs.unsqueeze(0)
        obs = views[0]
        b, k, m = obs.shape[0], hp.target_views, hp.critic_views

        # --- critic (the only RL loss that trains the encoder) -----------------------------
        # K views of s' (DrQ; 1 otherwise) go through the target path as one (K*B) batch, view-major.
        next_obs = next_views[:k].flatten(0, 1)
        with torch.no_grad():  # the TD target is a label: nothing may learn from computing it
            next_h = self.critic.encoder.convs(next_obs)
            _, next_action, next_log_pi, _ = self.actor(self.actor_encoder.head(next_h))
            target_feat = self.critic_target.encoder(next_obs)
            tq1, tq2 = self.critic_target.q(target_feat, next_action)
            target = soft_td_target(
                reward=_tile(batch.reward, k), not_done=_tile(batch.not_done, k),
                discount=_tile(batch.discount, k), target_q1=tq1, target_q2=tq2,
                next_log_pi=next_log_pi, alpha=self.alpha,
            )
            target = target.view(k, b, 1).mean(0)  # DrQ: the target averaged over K views of s'
            target_next_feat = target_feat[:b]  # view 0's, for the aux loss
        # M views of s (DrQ; 1 otherwise): the mean squared error over the (M*B) rows is the
        # critic loss averaged over the M views.
        q1, q2 = self.critic(views[:m].flatten(0, 1), _tile(batch.action, m))
        loss, metrics = critic_loss(q1, q2, _tile(target, m))
        enc_norm = self._step(critic_opt, loss, "critic_loss", norm_of=self.critic.encoder)
        if enc_norm is not None:
            metrics["train/encoder_grad_norm"] = enc_norm

        # --- actor and temperature, every actor_update_freq updates ------------------------
        if self.counters.updates % hp.actor_update_freq == 0:
            with torch.no_grad():  # the actor loss must not train the shared encoder (RAD, SAC-AE)
                h = self.critic.encoder.convs(obs)
                critic_feat = self.critic.encoder.head(h)
            _, pi, log_pi, log_std = self.actor(self.actor_encoder.head(h))
            with frozen(self.critic.q):  # dQ/da only: the actor step must not move the critic
                aq1, aq2 = self.critic.q(critic_feat, pi)
            a_loss, a_metrics = actor_loss(log_pi, aq1, aq2, self.alpha)
            self._step(actor_opt, a_loss, "actor_loss")
            t_loss, t_metrics = alpha_loss(self.log_alpha, log_pi, self.target_entropy)
            self._step(alpha_opt, t_loss, "alpha_loss")
            metrics.update(a_metrics)
            metrics.update(t_metrics)
            metrics["train/log_std"] = log_std.detach().mean()

        # --- auxiliary representation loss (S2R MCEB, ...) with its own optimiser ---------
        if self.aux is not None:
            aux_batch = AuxBatch(
                views=views, next_views=next_views, action=batch.action, reward=batch.reward,
                not_done=batch.not_done, target_next_feat=target_next_feat,
            )
            x_loss, x_metrics = self.aux(aux_batch, self.critic.encoder, self.critic_target.encoder)
            aux_norm = self._step(aux_opt[0], x_loss, "aux_loss", norm_of=self.critic.encoder)
            for extra in aux_opt[1:]:  # CURL's original double encoder step: the same gradient again
                extra.step()
            metrics.update(x_metrics)
            if aux_norm is not None:
                metrics["train/aux_encoder_grad_norm"] = aux_norm

        self.counters.updates += 1
        return metrics

    def _optimizers(self) -> list[Any]:
        """The Trainer's optimisers, or (called without a Trainer: tests, benchmarks) our own."""
        if self._trainer is not None:
            opts = self.optimizers()
            return list(opts) if isinstance(opts, list | tuple) else [opts]
        if self._standalone_opts is None:
            self._standalone_opts = self.configure_optimizers()
        return self._standalone_opts

    def _backward(self, loss: torch.Tensor) -> None:
        if self._trainer is not None:
            self.manual_backward(loss)  # the strategy's backward (DDP gradient sync, precision)
        else:
            loss.backward()

    def _step(self, opt: Any, loss: torch.Tensor, name: str, norm_of: nn.Module | None = None) -> torch.Tensor | None:
        """zero_grad -> backward -> step, and remember (on the device) if the loss went non-finite.

        norm_of: a module whose gradient L2 norm from this loss is returned (a device scalar, no
        sync; None when it has no gradient, e.g. State SAC's identity encoder)."""
        self.metrics.watch(name, loss, env_step=self.counters.total_env_steps)
        opt.zero_grad(set_to_none=True)
        self._backward(loss)
        norm = None
        if norm_of is not None:
            grads = [p.grad for p in norm_of.parameters() if p.grad is not None]
            if grads:
                norm = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
        opt.step()
        return norm

    # ----------------------------------------------------------------------------- logging
    def on_train_start(self) -> None:
        self._segment_start = time.perf_counter()

    def elapsed_s(self) -> float:
        """Wall seconds of training so far, over every segment of a resumed run (time between a
        segment's last checkpoint and its interruption is not counted: it was redone)."""
        now = time.perf_counter()
        return self._elapsed_base + (now - self._segment_start if self._segment_start is not None else 0.0)

    def flush_metrics(self) -> None:
        """Write the averaged metrics since the last flush (one host sync) and check finiteness."""
        row = self.metrics.flush()  # raises NonFiniteLossError naming the loss and env step
        if row is None:
            return
        env_step = self.counters.total_env_steps
        now = time.perf_counter()
        if self._last_flush is not None:
            t0, steps0, updates0 = self._last_flush
            dt = max(now - t0, 1e-9)
            row["perf/env_steps_per_s"] = (env_step - steps0) / dt
            row["perf/updates_per_s"] = (self.counters.updates - updates0) / dt
        self._last_flush = (now, env_step, self.counters.updates)
        row["perf/elapsed_s"] = self.elapsed_s()
        row["env_step"] = float(env_step)
        row["updates"] = float(self.counters.updates)
        for logger in self.loggers:
            logger.log_metrics(row, step=env_step)

    def check_finite(self) -> None:
        """Raise NonFiniteLossError if any loss was ever non-finite (one host sync)."""
        self.metrics.check()

    # ----------------------------------------------------------------------------- checkpoint
    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint["counters"] = self.counters.state_dict()
        checkpoint["run_config"] = self.run_config
        checkpoint["metric_sums"] = self.metrics.state_dict()
        checkpoint["elapsed_s"] = self.elapsed_s()
        checkpoint["module_shapes"] = {"obs_shape": list(self.obs_shape), "action_dim": self.action_dim}

    @torch.no_grad()
    def assert_ranks_in_sync(self) -> None:
        """DDP: every rank must hold the same parameters, targets and temperature."""
        flat = torch.cat([t.detach().float().flatten() for t in self.state_dict().values() if t.is_floating_point()])
        probe = torch.stack([flat.sum(), flat.square().sum(), flat[::97].sum()])
        if not torch.distributed.is_available() or not torch.distributed.is_initialized():
            return
        parts = [torch.zeros_like(probe) for _ in range(torch.distributed.get_world_size())]
        torch.distributed.all_gather(parts, probe)
        gathered = torch.stack(parts)  # (world, 3)
        if not torch.equal(gathered.min(0).values, gathered.max(0).values):
            raise RuntimeError(f"DDP ranks diverged at env step {self.counters.total_env_steps}: {gathered.tolist()}")

    @classmethod
    def load_from_checkpoint(  # type: ignore[override]
        cls, checkpoint_path: str | Any, map_location: Any = "cpu", **overrides: Any
    ) -> SACModule:
        """The agent saved in `checkpoint_path`, rebuilt from the run config stored in it (networks,
        temperature, aux loss, counters; no optimiser, env or buffer). `overrides` are SACModule
        keyword arguments (e.g. precision="bf16-mixed")."""
        from omegaconf import OmegaConf

        from s2r_lightning import build

        ckpt = torch.load(checkpoint_path, map_location=map_location, weights_only=False, mmap=True)
        if not isinstance(ckpt, dict) or "run_config" not in ckpt or "module_shapes" not in ckpt:
            raise ValueError(f"not a checkpoint of this project (or one from before module_shapes): {checkpoint_path}")
        cfg = OmegaConf.create(ckpt["run_config"])
        shapes = ckpt["module_shapes"]
        action_dim = int(shapes["action_dim"])
        kwargs: dict[str, Any] = {
            "obs_shape": tuple(shapes["obs_shape"]), "action_dim": action_dim, "hp": build.hyper(cfg),
            "aux": build.aux_loss(cfg, feature_dim=int(cfg.agent.feature_dim), action_dim=action_dim,
                                  obs_shape=tuple(shapes["obs_shape"])),
            "log_every": int(cfg.logger.log_every),
        }
        kwargs.update(overrides)
        module = cls(**kwargs)
        module.load_state_dict(ckpt["state_dict"])
        module.on_load_checkpoint(ckpt)
        module.run_config = ckpt["run_config"]
        return module

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        if "counters" in checkpoint:
            self.counters.load_state_dict(checkpoint["counters"])
        if "metric_sums" in checkpoint:
            self.metrics.load_state_dict(checkpoint["metric_sums"], self.device)
        self._elapsed_base = float(checkpoint.get("elapsed_s", 0.0))


__all__ = ["SACHyper", "SACModule", "NonFiniteLossError", "frozen"]
