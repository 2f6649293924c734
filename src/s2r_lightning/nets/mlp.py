"""A plain MLP builder (Linear-ReLU stacks), used by the actor, critics and auxiliary heads."""

from __future__ import annotations

from torch import nn

from s2r_lightning.nets.init import weight_init


def mlp(in_dim: int, hidden_dim: int, out_dim: int, *, depth: int = 2) -> nn.Sequential:
    """`depth` hidden layers of `hidden_dim` units with ReLU, then a linear output."""
    layers: list[nn.Module] = []
    d = in_dim
    for _ in range(depth):
        layers += [nn.Linear(d, hidden_dim), nn.ReLU()]
        d = hidden_dim
    layers.append(nn.Linear(d, out_dim))
    net = nn.Sequential(*layers)
    net.apply(weight_init)
    return net
