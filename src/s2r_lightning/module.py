"""SACModule: the learner. Owns actor, critics, temperature and the auxiliary loss; never steps envs.

One class for every agent: State SAC (identity encoder), pixel SAC (`augment.kind=identity`),
RAD (`augment.kind=crop|translate`) and S2R / other auxiliaries (`aux` set).
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, NamedTuple

import lightning as L
import numpy as np
import torch
from torch import nn

from s2r_lightning import compilation
from s2r_lightning.clock import TrainClock
from s2r_lightning.counters import Counters
from s2r_lightning.data.augment import eval_transform, make_views
from s2r_lightning.data.replay import ReplayBatch
from s2r_lightning.errors import ConfigError
from s2r_lightning.hyper import SACHyper
from s2r_lightning.losses.base import AuxBatch, AuxLoss
from s2r_lightning.losses.sac import actor_loss, alpha_loss, critic_loss, soft_td_target
from s2r_lightning.metrics_log import MetricAccumulator, NonFiniteLossError
from s2r_lightning.nets.actor import Actor
from s2r_lightning.nets.critic import Critic
from s2r_lightning.nets.encoder import (
    ConvTrunk,
    IdentityEncoder,
    PixelEncoder,
    set_encoder_precision,
)
from s2r_lightning.precision import PRECISIONS

Metrics = dict[str, torch.Tensor]


class Optimizers(NamedTuple):
    """configure_optimizers' list by role: the critic's (with the encoder), the actor's, the
    temperature's, the aux loss's (None without one) and the aux's extra encoder optimisers."""

    critic: Any
    actor: Any
    alpha: Any
    aux: Any | None
    extra_encoder: list[Any]

    @classmethod
    def of(cls, opts: list[Any]) -> Optimizers:
        critic, actor, alpha, *aux = opts
        return cls(critic, actor, alpha, aux[0] if aux else None, aux[1:])


def _norm_of(tensors: Iterable[torch.Tensor]) -> torch.Tensor:
    """The L2 norm of the tensors taken as one vector (a device scalar)."""
    return torch.linalg.vector_norm(torch.stack(torch._foreach_norm(list(tensors))))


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


def align_state_layout(opt: torch.optim.Optimizer) -> None:
    """Give every state tensor of `opt` shaped like its parameter the parameter's strides
    (values kept). Fused Adam walks parameter, gradient and state memory in one order: a state
    tensor in another layout (NCHW moments of an NHWC conv weight) is silently misread."""
    for group in opt.param_groups:
        for p in group["params"]:
            for key, t in opt.state.get(p, {}).items():
                if isinstance(t, torch.Tensor) and t.shape == p.shape and t.stride() != p.stride():
                    opt.state[p][key] = torch.empty_like(p, dtype=t.dtype).copy_(t)


def _aux_graph(
    aux: AuxLoss, batch: AuxBatch, encoder: nn.Module, target_encoder: nn.Module
) -> tuple[torch.Tensor, Metrics]:
    """The aux loss's forward (through nn.Module's call: its hooks run), compilable as one graph."""
    return aux(batch, encoder, target_encoder)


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
        compile_mode: str = "off",
    ) -> None:
        """precision: the resolved policy, `32-true` or `bf16-mixed` (encoder-only bf16, see
        s2r_lightning.precision). channels_last: NHWC convolutions; None = with bf16 only (on
        Sapphire Rapids NHWC made bf16 updates 1.25x faster and fp32 ones no faster; on an AVX2
        EPYC fp32 neither, beyond the run-to-run noise; see docs/benchmarks.md). compile_mode: trainer.compile,
        `off` | `encoder` | `update` (s2r_lightning.compilation)."""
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
        self.set_compile_mode(compile_mode)
        # Views drawn per sample: the aux's, and DrQ's M (of s) and K (of s') share them.
        self.n_views = max(aux.n_views if aux is not None else 1, hp.critic_views, hp.target_views)
        self.obs_shape, self.action_dim = tuple(int(d) for d in obs_shape), int(action_dim)
        self.log_every = log_every
        self.metrics = MetricAccumulator()
        self.clock = TrainClock()
        self._standalone_opts: list[torch.optim.Optimizer] | None = None
        self.stop_requested = False  # set by GracefulStop (SIGINT / SIGTERM)
        #: the resolved run config, stored in checkpoints so a resume can say what changed
        self.run_config: dict[str, Any] | None = None
        #: an observer of every loss an update steps on: on_loss(name, loss), called after the
        #: non-finite watch and before the backward (tests; precision.update_gradients)
        self.on_loss: Callable[[str, torch.Tensor], None] | None = None
        #: False: an update computes its losses (and calls on_loss) but neither backpropagates
        #: nor steps them: the weights and optimiser state stay as they are
        self.apply_steps = True

    def set_compile_mode(self, mode: str) -> None:
        """trainer.compile from the next call on (s2r_lightning.compilation): `off`, `encoder`
        (every conv trunk: the online one, tied to the actor's, the target's, an aux's) or
        `update` (the trunks and each loss's forward as one graph)."""
        self.compile_mode = compilation.check_mode(mode)
        for trunk in self.modules():
            if isinstance(trunk, ConvTrunk):
                trunk.compiled = mode != "off"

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
            # CURL's original code: a second Adam (default betas) over the encoder steps on the
            # same gradient, so the encoder moves twice per aux update.
            for _ in range(self.aux.extra_encoder_steps):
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
            x = eval_transform(x, kind=self.hp.augment, size=self.hp.crop_size, pad=self.hp.shift_pad,
                               paste=self.hp.translate_size)
        mu, pi, _, _ = self.actor(self.actor_encoder(x), deterministic=deterministic)
        a = mu if deterministic else pi
        return a[0] if single else a

    def act_numpy(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Collector / evaluation entry point: the one host sync is the returned action."""
        action = self.act(obs, deterministic=deterministic).cpu().numpy()
        if not np.isfinite(action).all():  # free to check here: the action is on the host anyway
            self.check_finite(local=True)  # names the loss that went non-finite first, and its env step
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

    def update(self, batch: ReplayBatch) -> Metrics:
        """One update (Algorithm 1, lines 8-13): views, critic, actor + alpha, aux.

        batch.obs / next_obs: uint8 (B, S*C, H, W) (or float (B, D) for state), action (B, A),
        reward / not_done / discount (B, 1). Views: (V, B, S*C, crop, crop); view 0 feeds the RL
        losses. Returns detached scalar metrics (no host sync).
        """
        opt = Optimizers.of(self._optimizers())
        views, next_views = self._views(batch)
        target, target_next_feat = self._td_target(batch, next_views)
        metrics = self._critic_step(opt, batch, views, target)
        aux_first = self.aux is not None and self.aux.steps_before_actor  # DBC's order
        if aux_first:
            metrics.update(self._aux_step(opt, batch, views, next_views, target_next_feat))
        if self.counters.updates % self.hp.actor_update_freq == 0:
            metrics.update(self._actor_step(opt, views[0]))
        if self.aux is not None and not aux_first:
            metrics.update(self._aux_step(opt, batch, views, next_views, target_next_feat))
        self.counters.updates += 1
        return metrics

    def _views(self, batch: ReplayBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """(views, next_views), each (V, B, S*C, crop, crop): n_views augmented views of obs and
        next_obs (state: the observations themselves, V = 1)."""
        if not self.pixels:
            return batch.obs.unsqueeze(0), batch.next_obs.unsqueeze(0)
        hp = self.hp
        return make_views(
            batch.obs, batch.next_obs, n_views=self.n_views, kind=hp.augment,
            size=hp.crop_size, share_next=hp.share_next_crop, pad=hp.shift_pad, paste=hp.translate_size,
        )

    @property
    def _compile_losses(self) -> bool:
        """Whether each loss's forward runs as one compiled graph (trainer.compile=update)."""
        return self.compile_mode == "update"

    def _td_target(self, batch: ReplayBatch, next_views: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(target (B, 1), the target encoder's features (B, F) of next_views[0], for the aux)."""
        return compilation.call(
            SACModule._td_target_graph, self._compile_losses, self,
            batch.reward, batch.not_done, batch.discount, next_views,
        )

    @torch.no_grad()  # the TD target is a label: nothing may learn from computing it
    def _td_target_graph(
        self, reward: torch.Tensor, not_done: torch.Tensor, discount: torch.Tensor, next_views: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """reward / not_done / discount (B, 1), next_views (V, B, S*C, crop, crop) -> (target
        (B, 1), target features (B, F) of next_views[0]).

        K views of s' (DrQ; 1 otherwise) go through the target path as one (K*B) batch,
        view-major; the target is averaged over them (DrQ)."""
        k, b = self.hp.target_views, reward.shape[0]
        next_obs = next_views[:k].flatten(0, 1)
        next_h = self.critic.encoder.convs(next_obs)
        _, next_action, next_log_pi, _ = self.actor(self.actor_encoder.head(next_h))
        target_feat = self.critic_target.encoder(next_obs)
        tq1, tq2 = self.critic_target.q(target_feat, next_action)
        target = soft_td_target(
            reward=_tile(reward, k), not_done=_tile(not_done, k),
            discount=_tile(discount, k), target_q1=tq1, target_q2=tq2,
            next_log_pi=next_log_pi, alpha=self.alpha,
        )
        return target.view(k, b, 1).mean(0), target_feat[:b]

    def _critic_step(self, opt: Optimizers, batch: ReplayBatch, views: torch.Tensor, target: torch.Tensor) -> Metrics:
        """The critic loss, the only RL loss that trains the encoder. M views of s (DrQ; 1
        otherwise): the mean squared error over the (M*B) rows is the loss averaged over them."""
        m = self.hp.critic_views
        loss, metrics = compilation.call(
            SACModule._critic_graph, self._compile_losses, self,
            views[:m].flatten(0, 1), _tile(batch.action, m), _tile(target, m),
        )
        norms = self._step(opt.critic, loss, "critic_loss", norm_of=self.critic.encoder)
        if norms is not None:
            metrics["train/encoder_grad_norm"], metrics["train/encoder_update_norm"] = norms
        return metrics

    def _critic_graph(
        self, obs: torch.Tensor, action: torch.Tensor, target: torch.Tensor,
    ) -> tuple[torch.Tensor, Metrics]:
        """obs uint8 (N, S*C, crop, crop), action (N, A), target (N, 1) -> (critic loss, metrics)."""
        q1, q2 = self.critic(obs, action)
        return critic_loss(q1, q2, target)

    def _actor_step(self, opt: Optimizers, obs: torch.Tensor) -> Metrics:
        """The actor loss on view 0 through the critic's Q (frozen), then the temperature."""
        with frozen(self.critic.q):  # dQ/da only: the actor step must not move the critic
            a_loss, metrics, log_pi, log_std = compilation.call(
                SACModule._actor_graph, self._compile_losses, self, obs
            )
        self._step(opt.actor, a_loss, "actor_loss")
        t_loss, t_metrics = alpha_loss(self.log_alpha, log_pi, self.target_entropy)
        self._step(opt.alpha, t_loss, "alpha_loss")
        metrics.update(t_metrics)
        metrics["train/log_std"] = log_std.detach().mean()  # a logged value, outside the graph
        return metrics

    def _actor_graph(self, obs: torch.Tensor) -> tuple[torch.Tensor, Metrics, torch.Tensor, torch.Tensor]:
        """obs uint8 (B, S*C, crop, crop) -> (actor loss, metrics, log_pi (B, 1), log_std (B, A)).
        Called with critic.q frozen."""
        with torch.no_grad():  # the actor loss must not train the shared encoder (RAD, SAC-AE)
            h = self.critic.encoder.convs(obs)
            critic_feat = self.critic.encoder.head(h)
        _, pi, log_pi, log_std = self.actor(self.actor_encoder.head(h))
        aq1, aq2 = self.critic.q(critic_feat, pi)
        a_loss, metrics = actor_loss(log_pi, aq1, aq2, self.alpha)
        return a_loss, metrics, log_pi, log_std

    def _aux_step(
        self, opt: Optimizers, batch: ReplayBatch, views: torch.Tensor, next_views: torch.Tensor,
        target_next_feat: torch.Tensor,
    ) -> Metrics:
        """The auxiliary representation loss (S2R's MCEB, ...) with its own optimiser: its
        targets come from the critic's target encoder."""
        assert self.aux is not None and opt.aux is not None
        # The aux's own views: DrQ's M / K may draw more per sample than the aux has (S2R x DrQ)
        n = self.aux.n_views
        aux_batch = AuxBatch(
            views=views[:n], next_views=next_views[:n], action=batch.action, reward=batch.reward,
            not_done=batch.not_done, target_next_feat=target_next_feat,
        )
        loss, metrics = compilation.call(
            _aux_graph, self._compile_losses, self.aux, aux_batch, self.critic.encoder, self.critic_target.encoder
        )
        norms = self._step(opt.aux, loss, "aux_loss", norm_of=self.critic.encoder, extra=opt.extra_encoder)
        if norms is not None:
            metrics["train/aux_encoder_grad_norm"], metrics["train/aux_encoder_update_norm"] = norms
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

    def _step(
        self, opt: Any, loss: torch.Tensor, name: str, norm_of: nn.Module | None = None,
        extra: Sequence[Any] = (),
    ) -> tuple[torch.Tensor, torch.Tensor] | None:
        """zero_grad -> backward -> step, and remember (on the device) if the loss went non-finite.

        norm_of: a module for which (the L2 norm of this loss's gradient, the L2 norm of the
        parameter change its steps made) are returned (device scalars, no sync; None when it has
        no gradient, e.g. State SAC's identity encoder). Adam divides each gradient by its own
        running scale, so two losses with very different gradient norms can move the shared
        encoder by the same amount: the update norm is what compares them. extra: optimisers
        that step again on the same gradients after `opt` (CURL's double encoder step); the
        update norm counts their steps too."""
        self.metrics.watch(name, loss, env_step=self.counters.total_env_steps)
        if self.on_loss is not None:
            self.on_loss(name, loss)
        if not self.apply_steps:
            return None
        opt.zero_grad(set_to_none=True)
        self._backward(loss)
        moved = [p for p in norm_of.parameters() if p.grad is not None] if norm_of is not None else []
        if moved:
            grad_norm = _norm_of(p.grad for p in moved)
            before = [p.detach().clone() for p in moved]
        opt.step()
        for again in extra:
            again.step()
        if not moved:
            return None
        return grad_norm, _norm_of(torch._foreach_sub([p.detach() for p in moved], before))

    # ----------------------------------------------------------------------------- logging
    def on_train_start(self) -> None:
        self.clock.start_segment()
        # A checkpoint is restored before the module moves to its device: the restored partial
        # sums are on the CPU, the losses that join them on self.device.
        self.metrics.to(self.device)
        self.metrics.across_ranks = self.counters.world_size > 1  # a NaN on one rank stops them all
        # After Lightning restored the optimisers: a checkpoint written in another layout (NHWC
        # with bf16-mixed, NCHW in fp32: `precision=auto` resumed on another machine) left Adam
        # state strided unlike its parameters.
        for opt in self._optimizers():
            align_state_layout(opt)

    def elapsed_s(self) -> float:
        """Wall seconds of training so far, over every segment of a resumed run."""
        return self.clock.elapsed_s()

    def flush_metrics(self) -> None:
        """Write the averaged metrics since the last flush (one host sync) and check finiteness."""
        row = self.metrics.flush()  # raises NonFiniteLossError naming the loss and env step
        if row is None:
            return
        env_step = self.counters.total_env_steps
        row.update(self.clock.perf_row(env_step, self.counters.updates))
        row["env_step"] = float(env_step)
        row["updates"] = float(self.counters.updates)
        for logger in self.loggers:
            logger.log_metrics(row, step=env_step)

    def check_finite(self, local: bool = False) -> None:
        """Raise NonFiniteLossError if any loss was ever non-finite (one host sync). Under DDP
        collective (every rank raises together) unless `local`: this rank's losses alone."""
        self.metrics.check(local=local)

    # ----------------------------------------------------------------------------- checkpoint
    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint["counters"] = self.counters.state_dict()
        checkpoint["run_config"] = self.run_config
        checkpoint["metric_sums"] = self.metrics.state_dict()
        checkpoint["elapsed_s"] = self.elapsed_s()
        checkpoint["module_shapes"] = {"obs_shape": list(self.obs_shape), "action_dim": self.action_dim,
                                       "precision": self.precision}  # evaluation rebuilds it in the same numerics

    @classmethod
    def load_from_checkpoint(cls, *args: Any, **kwargs: Any) -> SACModule:  # type: ignore[override]
        """Not Lightning's: the agent is rebuilt from the run config stored in the checkpoint,
        which is the config layer's job (s2r_lightning.build.load_module(path, **overrides))."""
        raise NotImplementedError("SACModule.load_from_checkpoint: use s2r_lightning.build.load_module(path)")

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        if "counters" in checkpoint:
            saved = int(checkpoint["counters"].get("world_size", 1))
            if self._trainer is not None and self._trainer.world_size != saved:
                # the counters, the replay and the env of each rank are per rank: another number of
                # ranks would count the budget wrong and drop (or lack) ranks' states
                raise ConfigError(
                    f"resume: the checkpoint was written by {saved} process(es) and this run has "
                    f"{self._trainer.world_size}; allowed: trainer.devices x trainer.num_nodes giving {saved}"
                )
            self.counters.load_state_dict(checkpoint["counters"])
        if "metric_sums" in checkpoint:
            self.metrics.load_state_dict(checkpoint["metric_sums"], self.device)
        self.clock.base_s = float(checkpoint.get("elapsed_s", 0.0))


__all__ = ["SACHyper", "SACModule", "NonFiniteLossError", "align_state_layout", "frozen"]
