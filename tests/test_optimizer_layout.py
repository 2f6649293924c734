"""Adam state restored in another memory layout than its parameters (a checkpoint of an NHWC run
resumed in NCHW, e.g. `precision=auto` on another machine) steps as if the layouts matched."""

from __future__ import annotations

import copy

import torch
from helpers import random_batch

from s2r_lightning.hyper import SACHyper
from s2r_lightning.module import SACModule


def make_module(channels_last: bool) -> SACModule:
    torch.manual_seed(0)
    return SACModule(obs_shape=(9, 24, 24), action_dim=2, hp=SACHyper(hidden_dim=32, crop_size=20),
                     channels_last=channels_last)


def _conv_weights(m: SACModule) -> list[torch.Tensor]:
    return [c.weight.detach().contiguous() for c in m.modules() if isinstance(c, torch.nn.Conv2d)]


def _resumed_in_nchw(nhwc: SACModule, align: bool) -> SACModule:
    """An NCHW module holding the NHWC module's weights and its optimisers' state, started as
    a resumed fit starts (on_train_start, after the optimisers were restored) when `align`."""
    nchw = make_module(channels_last=False)
    nchw.load_state_dict(nhwc.state_dict())
    for mine, theirs in zip(nchw._optimizers(), nhwc._optimizers(), strict=True):
        mine.load_state_dict(copy.deepcopy(theirs.state_dict()))  # keeps the saved NHWC strides
    if align:
        nchw.on_train_start()
    return nchw


def test_aligned_adam_state_steps_as_in_the_layout_it_was_saved_in() -> None:
    batch = random_batch(action_dim=2)
    nhwc = make_module(channels_last=True)
    for _ in range(2):
        nhwc.update(batch)
    aligned, misread = _resumed_in_nchw(nhwc, align=True), _resumed_in_nchw(nhwc, align=False)
    state = next(iter(aligned._optimizers()[0].state.values()))
    assert all(t.is_contiguous() for t in state.values() if t.dim() == 4)
    for m in (nhwc, aligned, misread):
        torch.manual_seed(5)  # the same crops and policy noise for the three
        m.update(batch)
    for a, b in zip(_conv_weights(nhwc), _conv_weights(aligned), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
    # without the alignment fused Adam pairs the wrong moments with the weights
    assert any(not torch.allclose(a, b, rtol=1e-4, atol=1e-6)
               for a, b in zip(_conv_weights(nhwc), _conv_weights(misread), strict=True))
