"""Update speed: ms per SAC update of every agent (state_sac ... drq), beside the machine's ceiling.

Yardsticks measured in the same rounds: fp32 and bf16 GEMM rates, the bare encoder's forward +
backward per precision, and for every update: its encoder passes priced at the bare encoder's
times, its convolution FLOP rate as a fraction of the same-precision GEMM rate, and a profile of
where the rest goes (MLPs, crops, casts, Adam, EMA, Python). `--variants` times other layouts and
trainer.compile modes against the default. Every figure is specified in docs/benchmarks.md
("Update speed and precision").

    python benchmarks/update_speed.py [--quick] [--agents rad,s2r] [--rounds N] [--threads N]
        [--no-bf16] [--no-lightning] [--variants nhwc,compile=encoder,nhwc+compile=encoder,...]
        [--variant-agents rad,s2r]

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
from torch.utils.flop_counter import FlopCounterMode

from s2r_lightning import build, compilation, precision, update_profile
from s2r_lightning.config import CONF_DIR, preprocess_argv
from s2r_lightning.counters import Counters
from s2r_lightning.cpu_alloc import keep_freed_memory
from s2r_lightning.data.replay import ReplayBatch
from s2r_lightning.machine import cpu_info
from s2r_lightning.module import SACModule, align_state_layout
from s2r_lightning.nets.encoder import PixelEncoder, set_encoder_precision

AGENTS = ("state_sac", "pixel_sac", "rad", "s2r", "curl", "sac_ae", "dbc", "drq")
PRECISIONS = ("32-true", "bf16-mixed")
BATCH, STATE_DIM, ACTION_DIM, GEMM_N = 128, 24, 6, 2048
GOALS = {"rad_over_encoder": 1.9, "s2r_over_rad": 2.5, "lightning_overhead": 0.03,
         "bf16_over_fp32": 0.5, "grad_cosine": 0.99, "variant_grad_cosine": 0.999,
         "conv_fraction_of_gemm": 0.30, "rad_bf16_ms": 120.0, "s2r_bf16_ms": 230.0}
#: the fp32 agents' own settings, and --variants: the settings a variant changes
DEFAULT_SETTINGS: dict[str, Any] = {"channels_last": False, "compile_mode": "off"}
VARIANTS: dict[str, dict[str, Any]] = {
    "nhwc": {"channels_last": True},
    **{f"compile={m}": {"compile_mode": m} for m in compilation.COMPILE_MODES if m != "off"},
    **{f"nhwc+compile={m}": {"channels_last": True, "compile_mode": m} for m in compilation.COMPILE_MODES if m != "off"},
}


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


def build_agent(name: str, cfg: DictConfig, seed: int, precision: str = "32-true", **overrides: Any) -> Agent:
    """The agent of `cfg` with fresh weights from `seed`; overrides: SACModule keyword arguments
    (channels_last, compile_mode)."""
    frame_stack = int(cfg.env.frame_stack)
    if cfg.agent.obs == "state":
        obs_shape: tuple[int, ...] = (STATE_DIM,)
    else:
        size = build.render_size(cfg)
        obs_shape = (3 * frame_stack, size, size)
    torch.manual_seed(seed)
    module = build.module(cfg, obs_shape=obs_shape, action_dim=ACTION_DIM, counters=Counters(),
                          precision=precision, **overrides)
    batch = make_batch(obs_shape, frame_stack, seed)
    return Agent(name, cfg, obs_shape, batch, module, build.target_ema(cfg))


def configure(module: SACModule, *, channels_last: bool, compile_mode: str) -> None:
    """Switch a built fp32 module's encoder layout and trainer.compile in place: its weights,
    optimiser state and counters carry on, so a variant and the default are timed on the same
    memory (two modules built alike differ by up to ~10 % on a 2-core CPU from placement alone)."""
    set_encoder_precision(module, bf16=False, channels_last=channels_last)
    for opt in module._optimizers():
        align_state_layout(opt)
    module.set_compile_mode(compile_mode)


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


def gemm_seconds(reps: int, dtype: torch.dtype = torch.float32, n: int = GEMM_N) -> list[float]:
    """Seconds per `torch.mm` of two n x n matrices of `dtype` (2 n^3 FLOPs per call)."""
    a, b = torch.randn(n, n).to(dtype), torch.randn(n, n).to(dtype)
    torch.mm(a, b)  # warm-up (thread pool, allocation, oneDNN primitive)
    return _time_calls(lambda: torch.mm(a, b), reps)


def gemm_size(dtype: torch.dtype, budget_s: float = 0.25) -> int:
    """The largest n (256 .. GEMM_N, powers of 2) whose GEMM the budget allows: bf16 without native
    support runs ~60x slower than fp32 on the CPU (an n = 2048 call would take ~20 s)."""
    n = 256
    while n < GEMM_N and gemm_seconds(1, dtype, n)[0] * 8 < budget_s:  # the next n costs 8x
        n *= 2
    return n


def encoder_flops(encoder: nn.Module, obs_shape: tuple[int, ...], batch: int) -> dict[str, float]:
    """Forward and forward+backward FLOPs of `encoder` on `batch` samples: convs and linears
    ("forward", "fwd_bwd"), and the convs alone ("conv_forward", "conv_fwd_bwd")."""
    fwd: list[tuple[bool, float]] = []

    def hook(mod: nn.Module, inputs: tuple[torch.Tensor, ...], out: torch.Tensor) -> None:
        if isinstance(mod, nn.Conv2d):
            k = mod.kernel_size[0] * mod.kernel_size[1]
            cin = mod.in_channels // mod.groups
            fwd.append((True, 2.0 * cin * mod.out_channels * k * out.shape[-2] * out.shape[-1]))
        elif isinstance(mod, nn.Linear):
            fwd.append((False, 2.0 * mod.in_features * mod.out_features))

    handles = [
        m.register_forward_hook(hook)
        for m in encoder.modules()
        if isinstance(m, nn.Conv2d | nn.Linear)
    ]
    with torch.no_grad():
        encoder(torch.zeros(1, *obs_shape, dtype=torch.uint8))
    for h in handles:
        h.remove()
    out = {}
    for key, kept in (("", (True, False)), ("conv_", (True,))):
        f = [x for conv, x in fwd if conv in kept]
        # backward: input grad + weight grad (2x forward), but the first layer's input needs no grad
        out[key + "forward"] = sum(f) * batch
        out[key + "fwd_bwd"] = (sum(f) + 2.0 * sum(f) - f[0]) * batch
    return out


class EncoderBench:
    """The bare encoder at the RL view's shape: RAD's PixelEncoder, 9 x 84 x 84, batch 128, in
    `precision`'s policy and layout (NHWC with bf16, as the agents get them)."""

    def __init__(self, seed: int, precision_name: str = "32-true") -> None:
        torch.manual_seed(seed)
        self.shape = (9, 84, 84)
        self.encoder = PixelEncoder(self.shape)
        bf16 = precision_name == "bf16-mixed"
        set_encoder_precision(self.encoder, bf16=bf16, channels_last=bf16)
        g = torch.Generator().manual_seed(seed)
        self.x = torch.randint(0, 256, (BATCH, *self.shape), dtype=torch.uint8, generator=g)
        self.x2 = torch.cat([self.x, self.x])
        self.flops = encoder_flops(self.encoder, self.shape, BATCH)
        self.fwd_bwd()  # warm-up (oneDNN primitive creation)
        self.fwd()

    def fwd_bwd(self) -> None:
        self.encoder.zero_grad(set_to_none=True)
        self.encoder(self.x).sum().backward()

    def fwd(self) -> None:
        with torch.no_grad():
            self.encoder(self.x)

    def fwd_2x_batch(self) -> None:
        """The forward at batch 256: what one call for two passes of the same weights would cost."""
        with torch.no_grad():
            self.encoder(self.x2)


def cast_seconds(x: torch.Tensor, reps: int) -> dict[str, float]:
    """Median seconds of the trunk's uint8 -> fp32 / 255 on x, as a copy then a division (two
    fp32 buffers) and as one copy divided in place (one)."""
    ways = {
        "copy_then_divide": lambda: x.to(torch.float32) / 255.0,
        "divide_in_place": lambda: x.to(torch.float32, copy=True).div_(255.0),
    }
    for fn in ways.values():
        fn()
    return {k: statistics.median(_time_calls(fn, reps)) for k, fn in ways.items()}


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
    """Run one pair of direct updates (untimed) with hooks on both trunks and a FLOP counter;
    summarise: passes per 2 updates, their sequence, and FLOPs per update (conv, gemm)."""
    m = agent.module
    rec = PassRecorder()
    handles = [] if not m.pixels else [
        m.critic.encoder.convs.register_forward_hook(rec.hook("online")),
        m.critic_target.encoder.convs.register_forward_hook(rec.hook("target")),
    ]
    with FlopCounterMode(display=False) as counter:
        for _ in range(2):
            rec.updates.append([])
            actor_step = m.counters.updates % m.hp.actor_update_freq == 0
            direct_updates(agent, 1)
            rec.updates[-1].insert(0, "actor step" if actor_step else "no actor step")
    for h in handles:
        h.remove()
    flops = {k: v / 2 for k, v in update_profile.flops_by_kind(counter).items()}
    if not m.pixels:
        return {"per_2_updates": {}, "sequence": [], "flops_per_update": flops}
    counts = Counter(e for u in rec.updates for e in u[1:])
    return {"per_2_updates": dict(sorted(counts.items())), "sequence": rec.updates, "flops_per_update": flops}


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
    a = build_agent(name, cfg, seed, "32-true")
    b = build_agent(name, cfg, seed, "bf16-mixed")
    return precision.gradient_cosines(
        precision.update_gradients(a.module, a.batch, seed=seed),
        precision.update_gradients(b.module, b.batch, seed=seed),
    )


def variant_cosines(agent: Agent, settings: dict[str, Any], seed: int) -> dict[str, float]:
    """One update from the agent's current state by its default settings and by `settings`
    (same weights, crops and noise): cosine per (loss, parameter group)."""
    m = agent.module
    default = precision.update_gradients(m, agent.batch, seed=seed)
    configure(m, **{**DEFAULT_SETTINGS, **settings})
    try:
        changed = precision.update_gradients(m, agent.batch, seed=seed)
    finally:
        configure(m, **DEFAULT_SETTINGS)
    return precision.gradient_cosines(default, changed)


def _min_ok(cos: dict[str, float], floor: float) -> bool:
    return bool(cos) and min(cos.values()) >= floor


def run(names: list[str], plan: Plan, quick: bool, threads: int, seed: int, bf16: bool = True,
        variants: tuple[str, ...] = (), variant_agents: tuple[str, ...] = ("rad", "s2r"),
        lightning: bool = True) -> dict[str, Any]:
    load_start = os.getloadavg()[0]
    t_setup = time.perf_counter()
    cfgs = compose_agents(names)
    agents = {n: build_agent(n, cfgs[n], seed) for n in names}
    # The same agents in bf16-mixed (encoder-only bf16 + channels_last), timed in the same rounds.
    pixel = [n for n in names if cfgs[n].agent.obs == "pixels"]
    agents_bf16 = {n: build_agent(n, cfgs[n], seed, "bf16-mixed") for n in pixel} if bf16 else {}
    direct_bf16: dict[str, list[float]] = {n: [] for n in agents_bf16}
    # Variants (a layout, a trainer.compile mode) of some fp32 agents: switched on in the agent's
    # own module for their timed updates, then off again, in the same rounds.
    var = {v: [n for n in names if n in variant_agents and cfgs[n].agent.obs == "pixels"] for v in variants}
    direct_var: dict[str, dict[str, list[float]]] = {v: {n: [] for n in var[v]} for v in var}
    # the default's own pairs, timed alternately with each variant's
    direct_var_base: dict[str, dict[str, list[float]]] = {v: {n: [] for n in var[v]} for v in var}
    first_pair_s: dict[str, dict[str, float]] = {v: {} for v in var}
    benches = {"32-true": EncoderBench(seed)}
    if bf16:
        benches["bf16-mixed"] = EncoderBench(seed, "bf16-mixed")
    bf16_n = gemm_size(torch.bfloat16)
    gemm_s: dict[str, list[float]] = {p: [] for p in PRECISIONS}
    fb_s: dict[str, list[float]] = {p: [] for p in benches}
    fwd_s: dict[str, list[float]] = {p: [] for p in benches}
    fwd2_s: list[float] = []
    direct: dict[str, list[float]] = {n: [] for n in names}
    light: dict[str, list[float]] = {n: [] for n in names}
    faults: dict[str, list[float]] = {n: [] for n in names}
    light_faults: dict[str, list[float]] = {n: [] for n in names}
    enc_faults: list[float] = []
    passes: dict[str, dict[str, Any]] = {}
    shares: dict[str, dict[str, dict[str, float]]] = {p: {} for p in PRECISIONS}
    t_start, cpu_start = time.perf_counter(), _cpu_seconds()
    setup_s = t_start - t_setup
    for r in range(plan.rounds):
        gemm_s["32-true"] += gemm_seconds(plan.gemm_reps)
        gemm_s["bf16-mixed"] += gemm_seconds(plan.gemm_reps, torch.bfloat16, bf16_n)
        for p, enc in benches.items():
            f0 = _minor_faults()
            fb_s[p] += _time_calls(enc.fwd_bwd, plan.encoder_reps)
            if p == "32-true":
                enc_faults.append((_minor_faults() - f0) / plan.encoder_reps)
                fwd2_s += _time_calls(enc.fwd_2x_batch, plan.encoder_reps)
            fwd_s[p] += _time_calls(enc.fwd, plan.encoder_reps)
        for n, agent in agents.items():
            k = 2 * plan.pairs[n]
            if r == 0:  # warm-up pair of direct updates, with the pass-counting hooks
                passes[n] = record_passes(agent)
            paths = ("direct", "lightning") if lightning else ("direct",)
            for path in paths if r % 2 == 0 else paths[::-1]:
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
            for v in var:
                if n not in var[v]:
                    continue
                configure(agent.module, **{**DEFAULT_SETTINGS, **VARIANTS[v]})
                if r == 0:  # warm-up; for compile variants the pair that compiles its graphs
                    first_pair_s[v][n] = sum(direct_updates(agent, 2))
                # Default and variant pair by pair, so a slow drift of the shared CPU's speed
                # (10-15 % between runs minutes apart) hits both sides of the ratio alike.
                for _ in range(plan.pairs[n]):
                    configure(agent.module, **DEFAULT_SETTINGS)
                    direct_var_base[v][n] += _pairs(direct_updates(agent, 2))
                    configure(agent.module, **{**DEFAULT_SETTINGS, **VARIANTS[v]})
                    direct_var[v][n] += _pairs(direct_updates(agent, 2))
                configure(agent.module, **DEFAULT_SETTINGS)
            if r == plan.rounds - 1 and n in pixel:  # profiles last: every agent is warm
                shares["32-true"][n] = update_profile.shares(lambda a=agent: direct_updates(a, 2))
                if n in agents_bf16:
                    shares["bf16-mixed"][n] = update_profile.shares(lambda a=agents_bf16[n]: direct_updates(a, 2))
        print(
            f"round {r + 1}/{plan.rounds} done ({time.perf_counter() - t_start:.1f} s)", flush=True
        )

    gemm = {p: 2.0 * (GEMM_N if p == "32-true" else bf16_n) ** 3 / statistics.median(gemm_s[p]) / 1e9
            for p in PRECISIONS}
    gemm_gflops = gemm["32-true"]
    fb = {p: _ms(fb_s[p]) for p in benches}
    fw = {p: _ms(fwd_s[p]) for p in benches}
    fb_ms, fwd_ms = fb["32-true"], fw["32-true"]
    enc = benches["32-true"]
    ms = {n: _ms(direct[n]) / 2 for n in names}
    lms = {n: _ms(light[n]) / 2 for n in names if light[n]}
    for n in names:
        p = passes[n]
        p["encoder_model_ms"] = encoder_model_ms(p["per_2_updates"], fb_ms, fwd_ms)
        p["encoder_share"] = p["encoder_model_ms"] / ms[n]
    lo = {n: lms[n] / ms[n] for n in lms}
    ms_bf16 = {n: _ms(direct_bf16[n]) / 2 for n in agents_bf16}
    ms_prec = {"32-true": ms, **({"bf16-mixed": ms_bf16} if ms_bf16 else {})}
    by_prec = {
        prec: {n: update_profile.breakdown(
            ms_prec[prec][n], shares[prec][n], passes[n]["flops_per_update"], gemm[prec],
            encoder_model_ms(passes[n]["per_2_updates"], fb[prec], fw[prec]))
            for n in shares[prec]}
        for prec in ms_prec
    }
    encoder_by_prec = {
        prec: {"fwd_bwd_ms": fb[prec], "fwd_ms": fw[prec],
               "gflops": benches[prec].flops["fwd_bwd"] / (fb[prec] / 1e3) / 1e9,
               "fraction_of_gemm": benches[prec].flops["fwd_bwd"] / (fb[prec] / 1e3) / 1e9 / gemm[prec]}
        for prec in benches
    }
    ms_var = {v: {n: _ms(direct_var[v][n]) / 2 for n in var[v]} for v in var}
    cos_var = {v: {n: variant_cosines(agents[n], VARIANTS[v], seed) for n in var[v]} for v in var}
    graphs_before = compilation.graphs_compiled()
    for v in var:  # a second module of each compiled agent (as a resume builds one) compiles nothing
        if "compile_mode" in VARIANTS[v]:
            for n in var[v]:
                direct_updates(build_agent(n, cfgs[n], seed, **VARIANTS[v]), 2)
    result: dict[str, Any] = {
        "ms_per_update": ms,
        "ms_per_update_by_precision": ms_prec,
        "bf16_over_fp32": {n: ms_bf16[n] / ms[n] for n in ms_bf16},
        "grad_cosine_bf16_vs_fp32": {n: grad_cosines(n, cfgs[n], seed) for n in agents_bf16},
        "cpu": cpu_info(),  # s2r_lightning.machine
        "lightning_ms_per_update": lms,
        "encoder_fwd_bwd_ms": fb_ms,
        "encoder_fwd_ms": fwd_ms,
        "encoder_gflop_fwd_bwd": enc.flops["fwd_bwd"] / 1e9,
        "gemm_gflops": gemm_gflops,
        "gemm_gflops_bf16": gemm["bf16-mixed"],
        "gemm_n_bf16": bf16_n,
        "encoder_gflops": enc.flops["fwd_bwd"] / (fb_ms / 1e3) / 1e9,
        "achieved_fraction": enc.flops["fwd_bwd"] / (fb_ms / 1e3) / (gemm_gflops * 1e9),
        "encoder_by_precision": encoder_by_prec,
        # one conv call for two passes of the same weights: the per-row cost at batch 256 / at 128
        "encoder_fwd_2x_batch_ratio": _ms(fwd2_s) / (2 * fwd_ms),
        "cast_ms": {k: v * 1e3 for k, v in cast_seconds(enc.x, plan.encoder_reps).items()},
        "breakdown_by_precision": by_prec,
        "conv_fraction_of_gemm": {prec: {n: b["conv_fraction_of_gemm"] for n, b in d.items()}
                                  for prec, d in by_prec.items()},
        "ms_per_update_by_variant": ms_var,
        # against the default's pairs alternated with the variant's (not ms_per_update)
        "variant_over_default": {v: {n: _ms(direct_var[v][n]) / _ms(direct_var_base[v][n]) for n in var[v]}
                                 for v in var},
        "variant_first_pair_s": first_pair_s,
        "grad_cosine_variant_vs_default": cos_var,
        # dynamo graphs compiled in this process: after timing, and after 2 updates of a second
        # module of each compiled agent (equal: the second build compiled nothing)
        "graphs_compiled": {"after_timing": graphs_before,
                            "after_second_builds": compilation.graphs_compiled()},
        # every agent's update against RAD's, at the same batch (128) and in the same rounds
        "over_rad": {n: ms[n] / ms["rad"] for n in names} if "rad" in ms else None,
        "over_rad_bf16": {n: ms_bf16[n] / ms_bf16["rad"] for n in ms_bf16} if "rad" in ms_bf16 else None,
        "rad_over_encoder": ms["rad"] / fb_ms if "rad" in ms else None,
        "rad_over_encoder_by_precision": {p: ms_prec[p]["rad"] / fb[p] for p in ms_prec if "rad" in ms_prec[p]},
        "s2r_over_rad": ms["s2r"] / ms["rad"] if {"rad", "s2r"} <= ms.keys() else None,
        "lightning_overhead": lo.get("rad", lo[names[-1]]) if lo else None,
        "lightning_overhead_agent": ("rad" if "rad" in lo else names[-1]) if lo else None,
        "lightning_overhead_by_agent": lo,
        "passes": passes,
        "page_faults_per_update": {n: statistics.median(faults[n]) for n in names},
        "lightning_page_faults_per_update": {n: statistics.median(light_faults[n]) for n in lms},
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
    result["goals"] = goals(result)
    result.update(
        {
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


def goals(result: dict[str, Any]) -> dict[str, bool | None]:
    """Each goal met or not (None: not measured). The bf16 ms goals count only where bf16 is
    native (oneDNN's check): elsewhere bf16 is emulated and its figures say nothing of them."""
    g: dict[str, bool | None] = {}

    def at_most(key: str, value: float | None, limit: float) -> None:
        g[key] = None if value is None else value <= limit

    at_most(f"rad_over_encoder<={GOALS['rad_over_encoder']}", result["rad_over_encoder"], GOALS["rad_over_encoder"])
    at_most(f"s2r_over_rad<={GOALS['s2r_over_rad']}", result["s2r_over_rad"], GOALS["s2r_over_rad"])
    for n, v in result["lightning_overhead_by_agent"].items():
        g[f"lightning_{n}_within_3%"] = abs(v - 1.0) < GOALS["lightning_overhead"]
    native = result["cpu"]["mkldnn_bf16"]
    bf16_ms = result["ms_per_update_by_precision"].get("bf16-mixed", {})
    for n in ("rad", "s2r"):
        if n in result["bf16_over_fp32"]:
            g[f"{n}_bf16_over_fp32<=0.5"] = result["bf16_over_fp32"][n] <= GOALS["bf16_over_fp32"]
        limit = GOALS[f"{n}_bf16_ms"]
        at_most(f"{n}_bf16_ms<={limit:g}", bf16_ms.get(n) if native else None, limit)
    for prec, fractions in result["conv_fraction_of_gemm"].items():
        key = f"rad_conv_fraction_of_gemm_{prec}>=0.3"
        if prec == "bf16-mixed" and not native:  # emulated bf16: the fraction says nothing
            g[key] = None
        elif fractions.get("rad") is not None:
            g[key] = fractions["rad"] >= GOALS["conv_fraction_of_gemm"]
    for n, cos in result["grad_cosine_bf16_vs_fp32"].items():
        g[f"{n}_grad_cosine>=0.99"] = _min_ok(cos, GOALS["grad_cosine"])
    for v, per_agent in result["grad_cosine_variant_vs_default"].items():
        for n, cos in per_agent.items():
            g[f"{n}_{v}_grad_cosine>=0.999"] = _min_ok(cos, GOALS["variant_grad_cosine"])
    return g


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one round, fewer pairs")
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
    parser.add_argument("--no-lightning", action="store_true", help="direct calls only (no Trainer.fit timing)")
    parser.add_argument("--variants", default="", help=f"comma-separated builds timed against the default: {','.join(VARIANTS)}")
    parser.add_argument("--variant-agents", default="rad,s2r", help="the agents (of --agents) the variants are built for")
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
    variants = tuple(v.strip() for v in args.variants.split(",") if v.strip())
    if set(variants) - VARIANTS.keys():
        parser.error(f"--variants: unknown {sorted(set(variants) - VARIANTS.keys())}; allowed: {','.join(VARIANTS)}")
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
    result = run(names, plan, args.quick, args.threads, args.seed, bf16=not args.no_bf16,
                 variants=variants, variant_agents=tuple(s.strip() for s in args.variant_agents.split(",")),
                 lightning=not args.no_lightning)
    result["malloc_tuned"] = malloc_tuned
    print(json.dumps(result))


if __name__ == "__main__":
    main()
