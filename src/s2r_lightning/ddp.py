"""DDP checks: every rank of a data-parallel run must hold the same agent."""

from __future__ import annotations

import torch
from torch import nn


@torch.no_grad()  # a read-only probe of the weights: nothing here may join a graph
def assert_ranks_in_sync(module: nn.Module, *, env_step: int) -> None:
    """RuntimeError naming `env_step` unless every rank holds the same parameters, targets and
    temperature (three sums of the floating-point state, all-gathered). Without an initialised
    process group there is nothing to compare."""
    flat = torch.cat([t.float().flatten() for t in module.state_dict().values() if t.is_floating_point()])
    probe = torch.stack([flat.sum(), flat.square().sum(), flat[::97].sum()])
    if not torch.distributed.is_available() or not torch.distributed.is_initialized():
        return
    parts = [torch.zeros_like(probe) for _ in range(torch.distributed.get_world_size())]
    torch.distributed.all_gather(parts, probe)
    gathered = torch.stack(parts)  # (world, 3)
    if not torch.equal(gathered.min(0).values, gathered.max(0).values):
        raise RuntimeError(f"DDP ranks diverged at env step {env_step}: {gathered.tolist()}")


def earliest_across_ranks(steps: torch.Tensor) -> torch.Tensor:
    """Per entry, the smallest non-negative value over all ranks (-1 where every rank has -1):
    each loss's first non-finite env step, made the same on every rank so that all of them stop
    at the same point (a rank that stopped alone would leave the others waiting in a collective).
    Collective: every rank calls it at the same point. Identity without a process group."""
    if not torch.distributed.is_available() or not torch.distributed.is_initialized():
        return steps
    none = torch.iinfo(steps.dtype).max
    x = torch.where(steps < 0, torch.full_like(steps, none), steps)
    torch.distributed.all_reduce(x, op=torch.distributed.ReduceOp.MIN)
    return torch.where(x == none, torch.full_like(x, -1), x)
