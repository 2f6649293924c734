"""Update speed: ms per SAC update of every agent (state_sac ... drq), next to the bare encoder.

Everything is measured in one process, in rounds: each round times the GEMM, the bare encoder,
then every agent called directly and driven by Lightning, so load from other processes on the
shared CPU hits every figure alike. Figures are medians over all timed samples of all rounds.

- gemm_gflops: fp32 `torch.mm` of two 2048 x 2048 matrices (2 * 2048^3 FLOPs per call).
- encoder_fwd_bwd_ms: RAD's PixelEncoder (9 x 84 x 84 uint8, batch 128): forward, sum loss,
  backward (parameter grads set to None before each). encoder_fwd_ms: the forward under no_grad.
- achieved_fraction: encoder FLOPs of one forward + backward / encoder_fwd_bwd time / GEMM
  rate. FLOPs: 2 Cin Cout k^2 Hout Wout B per conv forward, 2 in out B per fc; the backward
  counts 2x that (input grad + weight grad) except the first layer (weight grad only).
- ms_per_update[agent]: `SACModule.update(batch)` + `TargetEMA.apply` after every 2nd update,
  called directly (no Trainer: the module's standalone Adam optimisers). Batch 128; one
  pre-built ReplayBatch laid out as the replay buffer returns it (obs and next_obs are views of
  one (B, stack + 1, ...) gather). Pixel agents: rad / s2r see 9 x 100 x 100 frames cropped to 84
  by the update (curl too: two crops); pixel_sac, sac_ae and dbc see 9 x 84 x 84 (no
  augmentation), drq 9 x 84 x 84 shifted (K = M = 2); state_sac a 24-d state. All have a 6-d
  action. Hyperparameters are the project's configs (conf/agent/*.yaml via build.py) except the
  batch: 128 for every agent, so over_rad[agent] = ms / RAD's ms compares the work per update
  (DrQ's config batch of 512 costs about 4x its figure).
  Updates are timed in pairs of consecutive updates (every pair holds two critic steps, one
  actor + alpha step, one target EMA and, for s2r, two aux steps); the figure is pair / 2.
- lightning_ms_per_update[agent]: the same module driven by `lightning.Trainer.fit` (manual
  optimisation, the module's `training_step(dataloader_iter)`, a DataLoader over an
  IterableDataset yielding the same batch, batch_size=None, TargetEMA as a callback). One update
  = the loop period between successive `on_train_batch_start` hooks, so it includes everything
  Lightning does per batch (hooks, optimiser wrappers, manual_backward, the EMA callback). The
  first pair of each fit is warm-up. lightning_overhead = lightning / direct (rad's; every
  agent's in lightning_overhead_by_agent).
  One module serves both paths: after each fit the Trainer is detached and the fit's own Adam
  optimisers become the module's standalone ones, so direct and Lightning updates run on the
  same parameter and optimiser-state memory (two separately built modules differ by up to ~10 %
  on this CPU from memory placement alone). The order (direct / Lightning) alternates by round.
- page_faults_per_update[agent] (lightning_page_faults_per_update, encoder_fwd_bwd_page_faults):
  minor page faults (getrusage) per update: fresh pages the allocator had to map, ~1 us each
  (glibc maps blocks over its mmap threshold, at most 32 MiB, afresh, and trims the heap top).
- passes[agent]: forward hooks on the online conv trunk (shared by critic and actor) and on the
  target encoder's trunk, over one pair of updates (untimed): every call as
  "<online|target> <grad|no_grad> <batch>", "+bwd" once a backward went through it. encoder_model_ms
  = the passes priced at the bare encoder's times (fwd+bwd, or fwd only, scaled by batch / 128),
  per update; encoder_share = encoder_model_ms / ms_per_update.

- ms_per_update_by_precision: {"32-true": ms_per_update, "bf16-mixed": {...}}: the pixel agents
  built again with trainer.precision=bf16-mixed (encoder-only bf16 autocast, channels_last; see
  s2r_lightning/precision.py), timed by direct calls in the same rounds, right after their fp32
  twins. bf16_over_fp32[agent] = bf16 / fp32 ms per update.
- grad_cosine_bf16_vs_fp32[agent]: one update from the same state (same weights, crops and noise)
  in both precisions; cosine of the gradients per "<loss>/<parameter group>" (untimed).
- cpu: the model, the bf16-relevant flags (amx_bf16, avx512_bf16, ...) and oneDNN's bf16 check.

Goals (reported, not enforced): rad_over_encoder <= 2.2, s2r_over_rad <= 2.5, Lightning within 3 %,
bf16_over_fp32 <= 0.5 for rad and s2r (with AMX), gradient cosine >= 0.99 per group.

    python benchmarks/update_speed.py [--quick] [--agents rad,s2r] [--rounds N] [--threads N]

The last printed line is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import os
import resource
import statistics
import time
import warnings
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import lightning as L
import torch
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig
from s2r_lightning.callbacks import TargetEMA
from torch import nn
from torch.utils.data import DataLoader, IterableDataset

from s2r_lightning import build
from s2r_lightning.config import CONF_DIR, preprocess_argv
from s2r_lightning.counters import Counters
from s2r_lightning.cpu_alloc import keep_freed_memory
from s2r_lightning.data.replay import ReplayBatch
from s2r_lightning.machine import cpu_info
from s2r_lightning.module import SACModule
from s2r_lightning.nets.encoder import PixelEncoder

AGENTS = ("state_sac", "pixel_sac", "rad", "s2r", "curl", "sac_ae", "dbc", "drq")
BATCH, STATE_DIM, ACTION_DIM, GEMM_N = 128, 24, 6, 2048
GOALS = {"rad_over_encoder": 2.2, "s2r_over_rad": 2.5, "lightning_overhead": 0.03,
         "bf16_over_fp32": 0.5, "grad_cosine": 0.99}


@dataclass(frozen=True)
class Plan:
    """Repetitions per round. pairs: timed update pairs per agent (direct and Lightning alike)."""

    rounds: int
    gemm_reps: int
    encoder_reps: int
    pairs: dict[str, int]


FULL = Plan(
    rounds=5,
    gemm_reps=2,
    encoder_reps=3,
    pairs={"state_sac": 20, "pixel_sac": 2, "rad": 2, "s2r": 2, "curl": 2, "sac_ae": 2, "dbc": 2, "drq": 1},
)
QUICK = Plan(
    rounds=1,
    gemm_reps=2,
    encoder_reps=3,
    pairs={"state_sac": 10, "pixel_sac": 1, "rad": 2, "s2r": 1, "curl": 1, "sac_ae": 1, "dbc": 1, "drq": 1},
)


# ----------------------------------------------------------------------------- agents
@dataclass
class Agent:
    """One agent as the project builds it: config, a batch, and two identical modules."""

    name: str
    cfg: DictConfig
    obs_shape: tuple[int, ...]
    batch: ReplayBatch
    module: SACModule  # driven directly and by Lightning (see lightning_updates)
    ema: TargetEMA  # for direct calls; every Trainer gets a copy (lightning_updates)


def make_batch(obs_shape: tuple[int, ...], frame_stack: int, seed: int) -> ReplayBatch:
    """A ReplayBatch shaped and laid out like FrameReplayBuffer's (n_step=1): obs and next_obs
    are overlapping views of one gathered (B, stack + 1, frame...) tensor."""
    g = torch.Generator().manual_seed(seed)
    if len(obs_shape) == 3:
        c, h, w = obs_shape[0] // frame_stack, obs_shape[1], obs_shape[2]
        frames = torch.randint(
            0, 256, (BATCH, frame_stack + 1, c, h, w), dtype=torch.uint8, generator=g
        )
    else:
        frame_stack = 1
        frames = torch.randn(BATCH, 2, obs_shape[0], generator=g)
    obs, next_obs = frames[:, :frame_stack], frames[:, 1:]
    return ReplayBatch(
        obs=obs.reshape(BATCH, *obs_shape),
        action=torch.rand(BATCH, ACTION_DIM, generator=g) * 2 - 1,
        reward=torch.rand(BATCH, 1, generator=g),
        next_obs=next_obs.reshape(BATCH, *obs_shape),
        not_done=torch.ones(BATCH, 1),
        discount=torch.full((BATCH, 1), 0.99),
    )


def build_agent(name: str, cfg: DictConfig, seed: int, precision: str = "32-true") -> Agent:
    frame_stack = int(cfg.env.frame_stack)
    if cfg.agent.obs == "state":
        obs_shape: tuple[int, ...] = (STATE_DIM,)
    else:
        size = build.render_size(cfg)
        obs_shape = (3 * frame_stack, size, size)
    torch.manual_seed(seed)
    module = build.module(cfg, obs_shape=obs_shape, action_dim=ACTION_DIM, counters=Counters(), precision=precision)
    batch = make_batch(obs_shape, frame_stack, seed)
    return Agent(name, cfg, obs_shape, batch, module, build.target_ema(cfg))


def compose_agents(names: list[str]) -> dict[str, DictConfig]:
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        return {
            n: compose(config_name="train", overrides=preprocess_argv([f"agent={n}"]))
            for n in names
        }


# ----------------------------------------------------------------------------- timing helpers
def _time_calls(fn: Callable[[], object], n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def _pairs(times: list[float]) -> list[float]:
    """Sums of non-overlapping consecutive pairs (any two consecutive updates hold one actor step
    and one EMA, whatever the parity)."""
    return [times[i] + times[i + 1] for i in range(0, len(times) - 1, 2)]


def gemm_seconds(reps: int) -> list[float]:
    a, b = torch.randn(GEMM_N, GEMM_N), torch.randn(GEMM_N, GEMM_N)
    torch.mm(a, b)  # warm-up (MKL thread pool, allocation)
    return _time_calls(lambda: torch.mm(a, b), reps)


def encoder_flops(encoder: nn.Module, obs_shape: tuple[int, ...], batch: int) -> dict[str, float]:
    """Forward and forward+backward FLOPs of `encoder` on `batch` samples (convs and linears)."""
    fwd: list[float] = []

    def hook(mod: nn.Module, inputs: tuple[torch.Tensor, ...], out: torch.Tensor) -> None:
        if isinstance(mod, nn.Conv2d):
            k = mod.kernel_size[0] * mod.kernel_size[1]
            cin = mod.in_channels // mod.groups
            fwd.append(2.0 * cin * mod.out_channels * k * out.shape[-2] * out.shape[-1])
        elif isinstance(mod, nn.Linear):
            fwd.append(2.0 * mod.in_features * mod.out_features)

    handles = [
        m.register_forward_hook(hook)
        for m in encoder.modules()
        if isinstance(m, nn.Conv2d | nn.Linear)
    ]
    with torch.no_grad():
        encoder(torch.zeros(1, *obs_shape, dtype=torch.uint8))
    for h in handles:
        h.remove()
    f = sum(fwd) * batch
    # backward: input grad + weight grad (2x forward), but the first layer's input needs no grad
    b = (2.0 * sum(fwd) - fwd[0]) * batch
    return {"forward": f, "fwd_bwd": f + b}


class EncoderBench:
    """The bare encoder at the RL view's shape: RAD's PixelEncoder, 9 x 84 x 84, batch 128."""

    def __init__(self, seed: int) -> None:
        torch.manual_seed(seed)
        self.shape = (9, 84, 84)
        self.encoder = PixelEncoder(self.shape)
        g = torch.Generator().manual_seed(seed)
        self.x = torch.randint(0, 256, (BATCH, *self.shape), dtype=torch.uint8, generator=g)
        self.flops = encoder_flops(self.encoder, self.shape, BATCH)
        self.fwd_bwd()  # warm-up (oneDNN primitive creation)
        self.fwd()

    def fwd_bwd(self) -> None:
        self.encoder.zero_grad(set_to_none=True)
        self.encoder(self.x).sum().backward()

    def fwd(self) -> None:
        with torch.no_grad():
            self.encoder(self.x)


# ----------------------------------------------------------------------------- direct updates
def direct_updates(agent: Agent, n: int) -> list[float]:
    """n updates called directly, each timed with its EMA (after every `every`-th update)."""
    m, ema, batch = agent.module, agent.ema, agent.batch
    assert m._trainer is None, "direct updates must not go through a Trainer"

    def one() -> None:
        m.update(batch)
        if (m.counters.updates - 1) % ema.every == 0:
            ema.apply(m)

    return _time_calls(one, n)


@dataclass
class PassRecorder:
    """Forward hooks on the online and target conv trunks: one event string per call."""

    updates: list[list[str]] = field(default_factory=list)

    def hook(self, name: str) -> Callable[..., None]:
        def fn(mod: nn.Module, inputs: tuple[torch.Tensor, ...], out: torch.Tensor) -> None:
            events = self.updates[-1]
            b = inputs[0].shape[0]
            if not out.requires_grad:
                events.append(f"{name} no_grad {b}")
                return
            i = len(events)
            events.append(f"{name} grad {b}")

            def on_grad(grad: torch.Tensor) -> None:
                events[i] += " +bwd"

            out.register_hook(on_grad)

        return fn


def record_passes(agent: Agent) -> dict[str, Any]:
    """Run one pair of direct updates (untimed) with hooks on both trunks; summarise."""
    m = agent.module
    if not m.pixels:
        direct_updates(agent, 2)
        return {"per_2_updates": {}, "sequence": []}
    rec = PassRecorder()
    handles = [
        m.critic.encoder.convs.register_forward_hook(rec.hook("online")),
        m.critic_target.encoder.convs.register_forward_hook(rec.hook("target")),
    ]
    for _ in range(2):
        rec.updates.append([])
        actor_step = m.counters.updates % m.hp.actor_update_freq == 0
        direct_updates(agent, 1)
        rec.updates[-1].insert(0, "actor step" if actor_step else "no actor step")
    for h in handles:
        h.remove()
    counts = Counter(e for u in rec.updates for e in u[1:])
    return {"per_2_updates": dict(sorted(counts.items())), "sequence": rec.updates}


def expected_s2r_extra(batch: int, n_views: int) -> dict[str, int]:
    """What S2R adds to RAD per 2 updates: all views in one online fwd+bwd, and a target pass
    over views 1..N-1 of next_obs (view 0's target features are the critic target's)."""
    return {f"online grad {n_views * batch} +bwd": 2, f"target no_grad {(n_views - 1) * batch}": 2}


def encoder_model_ms(per_2_updates: dict[str, int], fb_ms: float, fwd_ms: float) -> float:
    """The recorded trunk passes priced at the bare encoder's times, per update."""
    total = 0.0
    for event, k in per_2_updates.items():
        b = int(event.split()[2])
        total += k * b / BATCH * (fb_ms if event.endswith("+bwd") else fwd_ms)
    return total / 2


# ----------------------------------------------------------------------------- Lightning
class _SameBatch(IterableDataset):
    def __init__(self, batch: ReplayBatch, n: int) -> None:
        super().__init__()
        self.batch, self.n = batch, n

    def __iter__(self) -> Iterator[ReplayBatch]:
        for _ in range(self.n):
            yield self.batch


class _LoopTimer(L.Callback):
    """perf_counter at every on_train_batch_start: successive differences = loop periods."""

    def __init__(self) -> None:
        self.starts: list[float] = []
        self.faults: list[int] = []

    def on_train_batch_start(
        self, trainer: L.Trainer, pl_module: Any, batch: Any, batch_idx: int
    ) -> None:
        self.starts.append(time.perf_counter())
        self.faults.append(_minor_faults())

    def on_train_end(self, trainer: L.Trainer, pl_module: Any) -> None:
        self.starts.append(time.perf_counter())
        self.faults.append(_minor_faults())


def lightning_updates(agent: Agent, warm: int, n: int) -> tuple[list[float], float]:
    """One Trainer.fit over warm + n batches: the n timed loop periods (seconds) and the minor
    page faults per timed update.

    Afterwards the Trainer is detached and the fit's optimisers (configure_optimizers makes new
    ones per fit) become the module's standalone optimisers, so the next direct updates run on
    the very same optimiser state.
    """
    timer = _LoopTimer()
    trainer = L.Trainer(
        accelerator="cpu",
        devices=1,
        max_epochs=1,
        logger=False,
        callbacks=[copy.copy(agent.ema), timer],  # a TargetEMA of the same taus
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        limit_val_batches=0,
    )
    loader = DataLoader(_SameBatch(agent.batch, warm + n), batch_size=None, num_workers=0)
    module = agent.module
    trainer.fit(module, train_dataloaders=loader)
    module.trainer = None  # type: ignore[assignment]  # direct calls: no Trainer attached
    module._standalone_opts = list(trainer.optimizers)
    # After the last batch the loop starts one more iteration (its hook fires, then
    # training_step's next() ends the epoch), so every real update has a clean period.
    periods = [b - a for a, b in zip(timer.starts, timer.starts[1:], strict=False)]
    if len(periods) < warm + n:
        raise RuntimeError(f"Lightning ran {len(periods)} updates, expected {warm + n}")
    return periods[warm : warm + n], (timer.faults[warm + n] - timer.faults[warm]) / n


# ----------------------------------------------------------------------------- main
def _cpu_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _minor_faults() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def _ms(xs: list[float]) -> float:
    return statistics.median(xs) * 1e3


def grad_cosines(name: str, cfg: DictConfig, seed: int) -> dict[str, float]:
    """One update from the same state in both precisions: cosine per (loss, parameter group)."""
    from s2r_lightning import precision

    a = build_agent(name, cfg, seed, "32-true")
    b = build_agent(name, cfg, seed, "bf16-mixed")
    return precision.gradient_cosines(
        precision.update_gradients(a.module, a.batch, seed=seed),
        precision.update_gradients(b.module, b.batch, seed=seed),
    )


def run(names: list[str], plan: Plan, quick: bool, threads: int, seed: int, bf16: bool = True) -> dict[str, Any]:
    load_start = os.getloadavg()[0]
    t_setup = time.perf_counter()
    cfgs = compose_agents(names)
    agents = {n: build_agent(n, cfgs[n], seed) for n in names}
    # The same agents in bf16-mixed (encoder-only bf16 + channels_last), timed in the same rounds.
    pixel = [n for n in names if cfgs[n].agent.obs == "pixels"]
    agents_bf16 = {n: build_agent(n, cfgs[n], seed, "bf16-mixed") for n in pixel} if bf16 else {}
    direct_bf16: dict[str, list[float]] = {n: [] for n in agents_bf16}
    enc = EncoderBench(seed)
    gemm_s: list[float] = []
    fb_s: list[float] = []
    fwd_s: list[float] = []
    direct: dict[str, list[float]] = {n: [] for n in names}
    light: dict[str, list[float]] = {n: [] for n in names}
    faults: dict[str, list[float]] = {n: [] for n in names}
    light_faults: dict[str, list[float]] = {n: [] for n in names}
    enc_faults: list[float] = []
    passes: dict[str, dict[str, Any]] = {}
    t_start, cpu_start = time.perf_counter(), _cpu_seconds()
    setup_s = t_start - t_setup
    for r in range(plan.rounds):
        gemm_s += gemm_seconds(plan.gemm_reps)
        f0 = _minor_faults()
        fb_s += _time_calls(enc.fwd_bwd, plan.encoder_reps)
        enc_faults.append((_minor_faults() - f0) / plan.encoder_reps)
        fwd_s += _time_calls(enc.fwd, plan.encoder_reps)
        for n, agent in agents.items():
            k = 2 * plan.pairs[n]
            if r == 0:  # warm-up pair of direct updates, with the pass-counting hooks
                passes[n] = record_passes(agent)
            for path in ("direct", "lightning") if r % 2 == 0 else ("lightning", "direct"):
                if path == "lightning":
                    periods, lf = lightning_updates(agent, warm=2, n=k)
                    light[n] += _pairs(periods)
                    light_faults[n].append(lf)
                    continue
                f0 = _minor_faults()
                direct[n] += _pairs(direct_updates(agent, k))
                faults[n].append((_minor_faults() - f0) / k)
            if n in agents_bf16:
                if r == 0:
                    direct_updates(agents_bf16[n], 2)  # warm-up (oneDNN bf16 primitives)
                direct_bf16[n] += _pairs(direct_updates(agents_bf16[n], k))
        print(
            f"round {r + 1}/{plan.rounds} done ({time.perf_counter() - t_start:.1f} s)", flush=True
        )

    gemm_gflops = 2.0 * GEMM_N**3 / statistics.median(gemm_s) / 1e9
    fb_ms, fwd_ms = _ms(fb_s), _ms(fwd_s)
    ms = {n: _ms(direct[n]) / 2 for n in names}
    lms = {n: _ms(light[n]) / 2 for n in names}
    for n in names:
        p = passes[n]
        p["encoder_model_ms"] = encoder_model_ms(p["per_2_updates"], fb_ms, fwd_ms)
        p["encoder_share"] = p["encoder_model_ms"] / ms[n]
    lo = {n: lms[n] / ms[n] for n in names}
    ms_bf16 = {n: _ms(direct_bf16[n]) / 2 for n in agents_bf16}
    result: dict[str, Any] = {
        "ms_per_update": ms,
        "ms_per_update_by_precision": {"32-true": ms, **({"bf16-mixed": ms_bf16} if ms_bf16 else {})},
        "bf16_over_fp32": {n: ms_bf16[n] / ms[n] for n in ms_bf16},
        "grad_cosine_bf16_vs_fp32": {n: grad_cosines(n, cfgs[n], seed) for n in agents_bf16},
        "cpu": cpu_info(),  # s2r_lightning.machine
        "lightning_ms_per_update": lms,
        "encoder_fwd_bwd_ms": fb_ms,
        "encoder_fwd_ms": fwd_ms,
        "encoder_gflop_fwd_bwd": enc.flops["fwd_bwd"] / 1e9,
        "gemm_gflops": gemm_gflops,
        "encoder_gflops": enc.flops["fwd_bwd"] / (fb_ms / 1e3) / 1e9,
        "achieved_fraction": enc.flops["fwd_bwd"] / (fb_ms / 1e3) / (gemm_gflops * 1e9),
        # every agent's update against RAD's, at the same batch (128) and in the same rounds
        "over_rad": {n: ms[n] / ms["rad"] for n in names} if "rad" in ms else None,
        "over_rad_bf16": {n: ms_bf16[n] / ms_bf16["rad"] for n in ms_bf16} if "rad" in ms_bf16 else None,
        "rad_over_encoder": ms["rad"] / fb_ms if "rad" in ms else None,
        "s2r_over_rad": ms["s2r"] / ms["rad"] if {"rad", "s2r"} <= ms.keys() else None,
        "lightning_overhead": lo.get("rad", lo[names[-1]]),
        "lightning_overhead_agent": "rad" if "rad" in lo else names[-1],
        "lightning_overhead_by_agent": lo,
        "passes": passes,
        "page_faults_per_update": {n: statistics.median(faults[n]) for n in names},
        "lightning_page_faults_per_update": {n: statistics.median(light_faults[n]) for n in names},
        "encoder_fwd_bwd_page_faults": statistics.median(enc_faults),
    }
    if {"rad", "s2r"} <= passes.keys():
        diff = Counter(passes["s2r"]["per_2_updates"])
        diff.subtract(passes["rad"]["per_2_updates"])
        extra = {k: v for k, v in sorted(diff.items()) if v}
        result["s2r_minus_rad_passes_per_2_updates"] = extra
        result["s2r_passes_as_expected"] = extra == expected_s2r_extra(
            BATCH, agents["s2r"].module.n_views
        )
    goals: dict[str, bool | None] = {
        "rad_over_encoder<=2.2": None
        if result["rad_over_encoder"] is None
        else result["rad_over_encoder"] <= GOALS["rad_over_encoder"],
        "s2r_over_rad<=2.5": None
        if result["s2r_over_rad"] is None
        else result["s2r_over_rad"] <= GOALS["s2r_over_rad"],
    }
    for n, v in lo.items():
        goals[f"lightning_{n}_within_3%"] = abs(v - 1.0) < GOALS["lightning_overhead"]
    for n in ("rad", "s2r"):
        if n in result["bf16_over_fp32"]:
            goals[f"{n}_bf16_over_fp32<=0.5"] = result["bf16_over_fp32"][n] <= GOALS["bf16_over_fp32"]
    for n, cos in result["grad_cosine_bf16_vs_fp32"].items():
        goals[f"{n}_grad_cosine>=0.99"] = bool(cos) and min(cos.values()) >= GOALS["grad_cosine"]
    result.update(
        {
            "goals": goals,
            "samples": {
                "rounds": plan.rounds,
                "pairs_per_round": {n: plan.pairs[n] for n in names},
                "encoder_reps": plan.rounds * plan.encoder_reps,
                "gemm_reps": plan.rounds * plan.gemm_reps,
            },
            "batch": BATCH,
            "torch_threads": torch.get_num_threads(),
            "threads_requested": threads,
            "cpu_count": os.cpu_count(),
            "torch": torch.__version__,
            "lightning": L.__version__,
            "setup_s": setup_s,
            "timed_s": time.perf_counter() - t_start,
            # CPU seconds this process got per wall second while timing: ~torch_threads on an
            # idle machine; well below it, other processes took the cores (figures inflated)
            "cpu_per_wall": (_cpu_seconds() - cpu_start) / (time.perf_counter() - t_start),
            # 1-min load average before / after: above ~1 other processes share the 2 cores
            "load_avg_1min": [round(load_start, 2), round(os.getloadavg()[0], 2)],
            "quick": quick,
        }
    )
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one round, fewer pairs (< 1 min)")
    parser.add_argument(
        "--agents", default=",".join(AGENTS), help=f"comma-separated subset of {','.join(AGENTS)}"
    )
    parser.add_argument("--rounds", type=int, default=None, help="override the plan's rounds")
    parser.add_argument(
        "--threads",
        type=int,
        default=2,
        help="torch.set_num_threads (0: leave the machine default)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-bf16", action="store_true", help="time 32-true only (no bf16-mixed agents)")
    parser.add_argument(
        "--default-malloc",
        action="store_true",
        help="leave glibc's mmap/trim thresholds alone (training raises them: cpu_alloc.py)",
    )
    args = parser.parse_args()
    # Measure the process as training runs it: train() keeps freed memory (cpu_alloc.py).
    malloc_tuned = False if args.default_malloc else keep_freed_memory()
    names = [a for a in AGENTS if a in {s.strip() for s in args.agents.split(",")}]
    unknown = {s.strip() for s in args.agents.split(",")} - set(AGENTS)
    if unknown or not names:
        parser.error(f"--agents: unknown {sorted(unknown)}; allowed: {','.join(AGENTS)}")
    plan = QUICK if args.quick else FULL
    if args.rounds is not None:
        plan = Plan(args.rounds, plan.gemm_reps, plan.encoder_reps, plan.pairs)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    for name in ("lightning.pytorch", "lightning.fabric"):  # no Trainer banners per fit
        logging.getLogger(name).setLevel(logging.ERROR)
    warnings.filterwarnings("ignore", message=".*does not have many workers.*")
    warnings.filterwarnings("ignore", message=".*dataloader_iter.*")
    warnings.filterwarnings("ignore", message=".*LeafSpec.*")
    result = run(names, plan, args.quick, args.threads, args.seed, bf16=not args.no_bf16)
    result["malloc_tuned"] = malloc_tuned
    print(json.dumps(result))


if __name__ == "__main__":
    main()
