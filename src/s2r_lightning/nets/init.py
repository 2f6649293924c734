"""Weight initialisation shared by every network (RAD: orthogonal linears, delta-orthogonal convs)."""

from __future__ import annotations

import torch
from torch import nn


def weight_init(m: nn.Module) -> None:
    """Orthogonal init for linear layers; delta-orthogonal for convolutions (RAD / SAC-AE)."""
    if isinstance(m, nn.Linear):
        nn.init.orthogonal_(m.weight.data)
        if m.bias is not None:
            m.bias.data.fill_(0.0)
    elif isinstance(m, nn.Conv2d | nn.ConvTranspose2d):
        # Delta-orthogonal: only the kernel centre carries an orthogonal matrix.
        assert m.weight.size(2) == m.weight.size(3)
        m.weight.data.fill_(0.0)
        if m.bias is not None:
            m.bias.data.fill_(0.0)
        mid = m.weight.size(2) // 2
        gain = nn.init.calculate_gain("relu")
        with torch.no_grad():
            nn.init.orthogonal_(m.weight.data[:, :, mid, mid], gain)
