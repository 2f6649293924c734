"""Where an update's time goes: its FLOPs by kind, a profile of its ops by part, and the rates.

Used by benchmarks/update_speed.py. The parts (PARTS) split one update's wall time by the ops'
self time: convolutions, GEMMs, augmentation gathers, casts and layout copies, other elementwise
ops on conv maps, fused Adam, the target EMA, the remaining ops, and the Python between ops.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

from torch.utils.flop_counter import FlopCounterMode

PARTS = ("conv", "gemm", "augment", "cast_copy", "conv_map_elementwise", "adam", "ema", "other_ops", "python")
_GEMM_OPS = {"aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm", "aten::_addmm_activation"}
_CAST_OPS = {"aten::to", "aten::_to_copy", "aten::copy_", "aten::clone", "aten::contiguous"}


def flops_by_kind(counter: FlopCounterMode) -> dict[str, float]:
    """FLOPs `counter` saw: convolutions (forward and backward, any conv module: trunks,
    decoders) and GEMMs (the encoders' fc, every MLP)."""
    ops = {str(op): float(v) for op, v in counter.get_flop_counts().get("Global", {}).items()}
    return {
        "conv": sum(v for op, v in ops.items() if "convolution" in op),
        "gemm": sum(v for op, v in ops.items() if op.split(".")[-1] in {"mm", "addmm", "bmm", "baddbmm"}),
    }


def op_part(name: str, shapes: Sequence[Any]) -> str:
    """The part of one profiled op (`name` as torch.profiler writes it, `shapes` its inputs').

    conv: convolutions, forward and backward (oneDNN's, cuDNN's or the im2col fallback). gemm: matmuls (fc, MLPs). augment: the crop / shift
    gathers (index_select). cast_copy: dtype casts and layout copies (uint8 -> fp32 images, bf16
    weight copies, NHWC -> NCHW flattens). conv_map_elementwise: other ops on 4-D or 5-D tensors
    (ReLU and its backward on conv maps, /255). adam: fused Adam steps. ema: the target EMA's
    lerp. other_ops: the rest (MLP ReLUs, tanh, LayerNorm, losses, reductions, zero_grad).
    """
    # "conv2d": the im2col fallback (`_slow_conv2d_forward` / `_backward`) torch takes where oneDNN
    # has no kernel, e.g. bf16 on a CPU without native bf16
    if "convolution" in name or "conv2d" in name:
        return "conv"
    if name in _GEMM_OPS:
        return "gemm"
    if name == "aten::index_select":
        return "augment"
    if name in _CAST_OPS:
        return "cast_copy"
    if "_fused_adam" in name:
        return "adam"
    if "lerp" in name:
        return "ema"
    if shapes and isinstance(shapes[0], list | tuple) and len(shapes[0]) >= 4:
        return "conv_map_elementwise"
    return "other_ops"


def shares(run: Callable[[], object]) -> dict[str, float]:
    """run() once under torch.profiler: the fraction of its wall time in each part (python: the
    wall time no op accounts for). The profiler's own overhead lands in `python`."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        t0 = time.perf_counter()
        run()
        wall_us = (time.perf_counter() - t0) * 1e6
    spent = dict.fromkeys(PARTS, 0.0)
    for e in prof.events():
        spent[op_part(e.name, e.input_shapes or [])] += e.self_cpu_time_total
    spent["python"] = max(0.0, wall_us - sum(spent.values()))
    return {k: v / wall_us for k, v in spent.items()}


def breakdown(ms: float, part_shares: dict[str, float], flops: dict[str, float], gemm_gflops: float,
              encoder_model_ms: float) -> dict[str, Any]:
    """Where one update's `ms` goes, in one precision.

    part_shares: `shares` of that update; flops: its FLOPs per update by kind (`flops_by_kind`);
    gemm_gflops: the same-precision GEMM rate; encoder_model_ms: its encoder passes priced at the
    bare encoder's times. Rates: conv FLOPs over the time inside convolution ops (conv_gflops) and
    over the whole update (update_fraction_of_gemm), GEMM FLOPs over the time inside GEMMs.
    """
    parts = {k: ms * v for k, v in part_shares.items()}

    def rate(f: float, part_ms: float) -> float | None:
        return f / (part_ms / 1e3) / 1e9 if part_ms > 0 and f > 0 else None

    conv_rate = rate(flops["conv"], parts["conv"])
    return {
        "ms_per_update": ms,
        "encoder_model_ms": encoder_model_ms,
        "encoder_share": encoder_model_ms / ms,
        "rest_ms": ms - encoder_model_ms,
        "profile_ms": parts,
        "conv_gflop_per_update": flops["conv"] / 1e9,
        "gemm_gflop_per_update": flops["gemm"] / 1e9,
        "conv_gflops": conv_rate,
        "conv_fraction_of_gemm": None if conv_rate is None else conv_rate / gemm_gflops,
        "update_fraction_of_gemm": flops["conv"] / (ms / 1e3) / 1e9 / gemm_gflops,
        "gemm_gflops_in_update": rate(flops["gemm"], parts["gemm"]),
    }
