"""trainer.compile: which parts of an update run through torch.compile (inductor), and how.

- `off`: eager.
- `encoder`: every conv trunk (the online one shared by critic and actor, the target's, an aux
  loss's own): uint8 -> fp32 / 255, the convs and ReLUs as one graph, its backward compiled with it.
- `update`: the trunks, and each loss's forward as one graph: the TD target (online trunk, actor,
  target encoder, target Q: no grad), the critic loss, the actor loss (trunk pass, actor, frozen
  Q) and the aux loss, each with its backward. Between them the optimiser steps (fused Adam:
  one kernel each already), the temperature loss and the target EMA stay eager: a weight step
  between two losses is what keeps them separate graphs.

Graphs are compiled at their first call and cached per process by code, not by module instance:
a module built again in the same process (a resume, a second copy in a benchmark) reuses them, so
the compile cost is paid once per process. Module state (state_dict keys, deepcopy, pickling) is
unchanged: instances only carry a flag. Random draws inside a graph (policy noise, S2R's
reparameterisation noise) come from torch's global generator as in eager mode
(`fallback_random`), so compiling changes rounding, never which samples are drawn.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import torch

COMPILE_MODES = ("off", "encoder", "update")

F = TypeVar("F", bound=Callable[..., Any])

#: eager function -> its compiled twin, one per process
_TWINS: dict[Callable[..., Any], Callable[..., Any]] = {}


def check_mode(mode: str) -> str:
    if mode not in COMPILE_MODES:
        raise ValueError(f"trainer.compile={mode!r} is invalid; allowed: {', '.join(COMPILE_MODES)}")
    return mode


def twin(fn: F) -> F:
    """The process-wide compiled twin of `fn` (built lazily; compiled at its first call)."""
    if fn not in _TWINS:
        import torch._inductor.config as inductor_config

        # Random ops in a graph draw from the global generator as eager does: the same seed gives
        # the same noise with or without compile (exact resume and determinism hold across both).
        inductor_config.fallback_random = True
        # dynamic=False: one graph per batch shape (a handful per agent) beats shape-generic code.
        _TWINS[fn] = torch.compile(fn, dynamic=False)
    return _TWINS[fn]  # type: ignore[return-value]


def call(fn: Callable[..., Any], compiled: bool, *args: Any, **kwargs: Any) -> Any:
    """fn(*args, **kwargs), through its compiled twin when `compiled`. Inside a graph being traced
    (an enclosing twin) fn runs as is: the enclosing graph inlines it."""
    if compiled and not torch.compiler.is_compiling():
        return twin(fn)(*args, **kwargs)
    return fn(*args, **kwargs)


def graphs_compiled() -> int:
    """Graphs dynamo has compiled in this process so far (each costs a compile)."""
    from torch._dynamo.utils import counters

    return int(counters["stats"]["unique_graphs"])
