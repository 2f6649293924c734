"""Batched image augmentation on the input's device: random crop / translate / shift, eval forms.

Everything is index arithmetic on views: the image memory is viewed as overlapping rows
(as_strided, no copy) and one index_select gathers every output row of every sample and view,
so a crop is a single kernel (works for uint8 and on CUDA, no Python loop over the batch).
All channels of a sample (i.e. all stacked frames of one observation) share its offset.
Random offsets come from `torch.randint(..., generator=generator, device=x.device)`, so a
generator must live on the same device as the images. uint8 stays uint8 (the encoder divides).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

AUG_KINDS = ("crop", "translate", "shift", "identity")


def _check_kind(kind: str) -> None:
    if kind not in AUG_KINDS:
        raise ValueError(f"augment.kind must be one of {AUG_KINDS}, got {kind!r}")


def _random_offsets(
    n: int, max_top: int, max_left: int, generator: torch.Generator | None, device: torch.device
) -> Tensor:
    """(n, 2) int64 (top, left), each uniform on [0, max] *inclusive* (CURL's randint missed max)."""
    top = torch.randint(0, max_top + 1, (n,), generator=generator, device=device)
    left = torch.randint(0, max_left + 1, (n,), generator=generator, device=device)
    return torch.stack([top, left], 1)


def _windows(x: Tensor, size: int, offsets: Tensor, batch_index: Tensor) -> Tensor:
    """(N, C, size, size): window of x[batch_index[i]] at offsets[i] (offsets (N, 2) in range).

    Each output row is `size` elements at x's column stride from one start offset, so x's memory
    is viewed as overlapping runs (L, size) (as_strided, no copy, any strides) and N * C * size
    runs are gathered by one index_select: a row memcpy on CPU (~7x faster than indexing an
    unfold view element by element), one gather kernel on CUDA.
    """
    b, c, h, w = x.shape
    sb, sc, sh, sw = x.stride()
    n_runs = (b - 1) * sb + (c - 1) * sc + (h - 1) * sh + (w - size) * sw + 1
    runs = x.as_strided((n_runs, size), (1, sw))
    rows = offsets[:, 0, None] + torch.arange(size, device=x.device)  # (N, size)
    start = (batch_index * sb + offsets[:, 1] * sw)[:, None, None]
    start = start + (torch.arange(c, device=x.device) * sc)[None, :, None] + (rows * sh)[:, None]
    return runs.index_select(0, start.reshape(-1)).view(len(offsets), c, size, size)


def _check_offsets(offsets: Tensor, n: int, max_top: int, max_left: int) -> None:
    # Caller-given offsets only (costs one device sync): out of range would read a wrong window.
    if offsets.shape != (n, 2):
        raise ValueError(f"offsets: expected shape ({n}, 2), got {tuple(offsets.shape)}")
    top, left = offsets[:, 0], offsets[:, 1]
    if bool(((top < 0) | (top > max_top) | (left < 0) | (left > max_left)).any()):
        raise ValueError(f"offsets must lie in [0, {max_top}] x [0, {max_left}]")


def random_crop(
    x: Tensor, size: int, *, generator: torch.Generator | None = None, offsets: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """Random size x size crop of x (B, C, H, W), one offset per sample shared by its C channels.

    Returns the crop (B, C, size, size) and the (B, 2) int64 (top, left) offsets used, each in
    [0, H - size] / [0, W - size] inclusive. Pass `offsets` to reproduce a crop.
    """
    b, _, h, w = x.shape
    if size > h or size > w:
        raise ValueError(f"crop size {size} exceeds image {h}x{w}")
    if offsets is None:
        offsets = _random_offsets(b, h - size, w - size, generator, x.device)
    else:
        _check_offsets(offsets, b, h - size, w - size)
    return _windows(x, size, offsets, torch.arange(b, device=x.device)), offsets


def center_crop(x: Tensor, size: int) -> Tensor:
    """Centre size x size crop of x (B, C, H, W) (RAD's eval crop: top = (H - size) // 2)."""
    h, w = x.shape[-2:]
    if size > h or size > w:
        raise ValueError(f"crop size {size} exceeds image {h}x{w}")
    top, left = (h - size) // 2, (w - size) // 2
    return x[..., top : top + size, left : left + size]


def _pad_for_translate(x: Tensor, size: int) -> tuple[Tensor, int, int]:
    # Pasting at (top, left) on a zero canvas == cropping the image zero-padded by (size - H)
    # on every side at (size - H - top, size - W - left): translate reuses the crop gather.
    h, w = x.shape[-2:]
    if size < h or size < w:
        raise ValueError(f"translate canvas {size} is smaller than image {h}x{w}")
    ph, pw = size - h, size - w
    return F.pad(x, (pw, pw, ph, ph)), ph, pw


def replicate_pad(x: Tensor, pad: int) -> Tensor:
    """x (..., H, W) padded by `pad` on every side with its edge pixels (DrQ's ReplicationPad2d).

    Two index_selects of clamped rows / columns: works for uint8 (torch's replicate pad does not)
    and on any device."""
    if pad < 0:
        raise ValueError(f"shift pad must be >= 0, got {pad}")
    if pad == 0:
        return x
    h, w = x.shape[-2:]
    rows = torch.arange(-pad, h + pad, device=x.device).clamp_(0, h - 1)
    cols = torch.arange(-pad, w + pad, device=x.device).clamp_(0, w - 1)
    return x.index_select(-2, rows).index_select(-1, cols)


def _paste_to_crop(offsets: Tensor, ph: int, pw: int) -> Tensor:
    # Python-scalar arithmetic: no small host tensor has to travel to the device.
    return torch.stack((ph - offsets[:, 0], pw - offsets[:, 1]), 1)


def random_translate(
    x: Tensor, size: int, *, generator: torch.Generator | None = None, offsets: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """RAD translate: paste x (B, C, H, W) at a random offset into a zero (size, size) canvas.

    Returns the canvas (B, C, size, size) and the (B, 2) (top, left) paste offsets, each in
    [0, size - H] / [0, size - W] inclusive.
    """
    b, _, h, w = x.shape
    padded, ph, pw = _pad_for_translate(x, size)
    if offsets is None:
        offsets = _random_offsets(b, ph, pw, generator, x.device)
    else:
        _check_offsets(offsets, b, ph, pw)
    crop_at = _paste_to_crop(offsets, ph, pw)
    return _windows(padded, size, crop_at, torch.arange(b, device=x.device)), offsets


def make_views(
    obs: Tensor,
    next_obs: Tensor,
    *,
    n_views: int,
    kind: str = "crop",
    size: int = 84,
    share_next: bool = False,
    pad: int = 4,
    paste: int | None = None,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor]:
    """n_views augmented views of obs and next_obs (B, C, H, W) -> two (V, B, C, size, size).

    kind "shift" (DrQ): edge-replicate pad by `pad`, then a random size x size crop (size = H:
    every sample moves by up to +-pad pixels); `pad` is used by shift only.

    kind "translate" (RAD): paste the frame at a random offset into a zero size x size canvas;
    with `paste`, only the frame's centre paste x paste (RAD renders at the canvas size, 108, and
    pastes its centre 100); `paste` is used by translate only.

    Every sample and every view gets its own offset. next_obs gets independent offsets too
    (RAD's default for crop) unless share_next=True, which reuses view v's obs offsets for view v
    of next_obs (RAD's translate uses one offset for both: the caller picks that per config).
    kind "identity" ignores size and returns obs / next_obs expanded to V copies sharing memory
    (no copy: do not modify in place). All views are drawn in one gather per tensor.
    """
    _check_kind(kind)
    if n_views < 1:
        raise ValueError(f"n_views must be >= 1, got {n_views}")
    if kind == "identity":
        return (
            obs.unsqueeze(0).expand(n_views, *obs.shape),
            next_obs.unsqueeze(0).expand(n_views, *next_obs.shape),
        )
    b, _, h, w = obs.shape
    if kind == "crop":
        if size > h or size > w:
            raise ValueError(f"crop size {size} exceeds image {h}x{w}")
        src, nsrc, max_top, max_left = obs, next_obs, h - size, w - size
    elif kind == "shift":
        src, nsrc = replicate_pad(obs, pad), replicate_pad(next_obs, pad)
        if size > h + 2 * pad or size > w + 2 * pad:
            raise ValueError(f"shift crop size {size} exceeds the padded image {h + 2 * pad}x{w + 2 * pad}")
        max_top, max_left = h + 2 * pad - size, w + 2 * pad - size
    else:
        if paste is not None:
            obs, next_obs = center_crop(obs, paste), center_crop(next_obs, paste)
        src, max_top, max_left = _pad_for_translate(obs, size)
        nsrc = _pad_for_translate(next_obs, size)[0]
    index = torch.arange(b, device=obs.device).repeat(n_views)  # view-major: row v * B + i
    off = _random_offsets(n_views * b, max_top, max_left, generator, obs.device)
    noff = (
        off
        if share_next
        else _random_offsets(n_views * b, max_top, max_left, generator, obs.device)
    )
    if kind == "translate":  # paste offsets -> crop offsets of the padded image
        off, noff = _paste_to_crop(off, max_top, max_left), _paste_to_crop(noff, max_top, max_left)
    views = _windows(src, size, off, index).view(n_views, b, -1, size, size)
    nviews = _windows(nsrc, size, noff, index).view(n_views, b, -1, size, size)
    return views, nviews


def eval_transform(obs: Tensor, *, kind: str, size: int, pad: int = 4, paste: int | None = None) -> Tensor:
    """What acting / evaluation sees: centre crop ("crop"), centred paste ("translate"; with
    `paste`, of the frame's centre paste x paste, as in make_views), the centre of the padded
    image ("shift": obs itself when size = H, as DrQ evaluates), or obs."""
    _check_kind(kind)
    if kind == "crop":
        return center_crop(obs, size)
    if kind == "shift":
        h = obs.shape[-2]
        return obs if size == h else center_crop(replicate_pad(obs, pad), size)
    if kind == "translate":
        if paste is not None:
            obs = center_crop(obs, paste)
        h, w = obs.shape[-2:]
        if size < h or size < w:
            raise ValueError(f"translate canvas {size} is smaller than image {h}x{w}")
        top, left = (size - h) // 2, (size - w) // 2  # the paste offset a centred crop would use
        return F.pad(obs, (left, size - w - left, top, size - h - top))
    return obs
