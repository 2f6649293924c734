"""Numeric precision policy: which parts of an update run in bf16, and how `auto` resolves.

`trainer.precision` takes Lightning's names. `bf16-mixed` here means *encoder-only* autocast:
the conv trunk and the fc of every pixel encoder (online, actor head, target, aux passes) run
their matmuls / convolutions in bf16 with fp32 master weights; the LayerNorm, every MLP (Q, actor,
S2R heads and predictors), tanh / log-prob / log-std, TD targets, every loss, the MCEB KL and
log-likelihoods, Adam state, target EMA and log_alpha stay fp32. Why: the convolutions are ~80 %
of an update's FLOPs and bf16 makes them 3x faster on AMX / tensor cores, while the MLPs gain
little and in bf16 moved the TD target by ~3.5 % (8 mantissa bits on Q values of order 100).
Lightning's own `bf16-mixed` plugin would autocast the whole training_step, MLPs included, so the
Trainer always runs `32-true` and the encoders apply the narrower policy themselves.
"""

from __future__ import annotations

from contextlib import AbstractContextManager, nullcontext
from typing import Any

import torch

PRECISIONS = ("32-true", "bf16-mixed", "auto")


def bf16_fast(device: torch.device) -> bool:
    """Whether bf16 convolutions are native (not emulated) on `device`.

    CUDA: compute capability >= 8 (Ampere+). CPU: AVX512-BF16 or AMX-BF16 (oneDNN runs bf16
    convs on them; elsewhere it converts in software and bf16 is slower than fp32).
    """
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.get_device_capability(device)[0] >= 8
    if device.type == "cpu":
        return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())
    return False


def resolve(name: str, device: torch.device) -> str:
    """`32-true` | `bf16-mixed` | `auto` -> the concrete policy for `device`."""
    if name not in PRECISIONS:
        raise ValueError(f"trainer.precision={name!r} is invalid; allowed: {', '.join(PRECISIONS)}")
    if name == "auto":
        return "bf16-mixed" if bf16_fast(device) else "32-true"
    return name


def encoder_autocast(device: torch.device, dtype: torch.dtype | None) -> AbstractContextManager[object]:
    """bf16 autocast for an encoder's convs / fc when `dtype` is set, else nothing."""
    if dtype is None:
        return nullcontext()
    return torch.autocast(device_type=device.type, dtype=dtype)


#: parameter-name prefix -> group name, for per-group gradient comparisons
PARAM_GROUPS = (
    ("critic.encoder.convs.", "convs"),
    ("actor_encoder.convs.", "convs"),  # the same tensors (tied): named where first registered
    ("critic.encoder.head.", "critic_head"),
    ("critic.q.", "critic_q"),
    ("actor_encoder.head.", "actor_head"),
    ("actor.", "actor"),
    ("log_alpha", "log_alpha"),
    ("aux.", "aux"),
)


def _group(name: str) -> str | None:
    return next((g for prefix, g in PARAM_GROUPS if name.startswith(prefix)), None)


def update_gradients(module: Any, batch: Any, *, seed: int) -> dict[str, torch.Tensor]:
    """The gradients one `module.update(batch)` would apply, without applying them.

    Returns {"<loss>/<group>": flat fp32 gradient} for every loss of the update (critic_loss,
    actor_loss, alpha_loss, aux_loss) and every parameter group it reaches. Crops and policy
    noise are drawn after `torch.manual_seed(seed)`, so two modules built alike (one per
    precision) see the same views and noise. The module's parameters, counters and metric state
    are as before.
    """
    names = {id(p): n for n, p in module.named_parameters()}
    grads: dict[str, torch.Tensor] = {}

    def capture(name: str, loss: torch.Tensor) -> None:
        module.zero_grad(set_to_none=True)
        loss.backward()
        parts: dict[str, list[torch.Tensor]] = {}
        for p in module.parameters():
            group = _group(names[id(p)])
            if group is not None and p.grad is not None:
                # a copy in fp32: the gradients are cleared below and compared across precisions
                parts.setdefault(group, []).append(p.grad.detach().float().flatten())
        for group, gs in parts.items():
            grads[f"{name}/{group}"] = torch.cat(gs)
        module.zero_grad(set_to_none=True)

    updates, watched = module.counters.updates, module.metrics.state_dict()
    observer, apply_steps = module.on_loss, module.apply_steps
    module.on_loss, module.apply_steps = capture, False  # every loss seen, none stepped
    try:
        torch.manual_seed(seed)
        module.update(batch)
    finally:
        module.on_loss, module.apply_steps = observer, apply_steps
        module.counters.updates = updates
        module.metrics.load_state_dict(watched, module.device)  # the probe's losses are not the run's
    return grads


def gradient_cosines(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> dict[str, float]:
    """Cosine similarity per key of two `update_gradients` results (keys where both are non-zero)."""
    out = {}
    for key in sorted(set(a) & set(b)):
        if a[key].norm() > 0 and b[key].norm() > 0:
            cos = torch.nn.functional.cosine_similarity(a[key].double(), b[key].double(), dim=0)
            out[key] = float(cos.clamp(-1.0, 1.0))
    return out
