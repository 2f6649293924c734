"""Batched crop / translate: shapes, exact placement, shared offsets across frames, coverage."""

from __future__ import annotations

import pytest
import torch

from s2r_lightning.data import (
    center_crop,
    eval_transform,
    make_views,
    random_crop,
    random_translate,
)


def images(b: int = 6, c: int = 9, h: int = 12, seed: int = 0) -> torch.Tensor:
    # Values >= 1 so that the zero canvas of translate is distinguishable from the image.
    gen = torch.Generator().manual_seed(seed)
    return torch.randint(1, 256, (b, c, h, h), generator=gen, dtype=torch.uint8)


def find_crop(view: torch.Tensor, image: torch.Tensor) -> tuple[int, int]:
    """The unique (top, left) at which `view` (C, s, s) is a crop of `image` (C, H, W)."""
    s, h = view.shape[-1], image.shape[-1]
    hits = [
        (i, j)
        for i in range(h - s + 1)
        for j in range(h - s + 1)
        if torch.equal(image[:, i : i + s, j : j + s], view)
    ]
    assert len(hits) == 1, hits
    return hits[0]


def test_random_crop_slices_at_offsets() -> None:
    x = images()
    out, off = random_crop(x, 8, generator=torch.Generator().manual_seed(1))
    assert out.shape == (6, 9, 8, 8) and out.dtype == torch.uint8 and off.shape == (6, 2)
    for b, (top, left) in enumerate(off.tolist()):
        # All 9 channels (3 stacked frames) of a sample come from the same window.
        assert torch.equal(out[b], x[b, :, top : top + 8, left : left + 8])
    again, _ = random_crop(x, 8, offsets=off)
    assert torch.equal(again, out)


def test_crop_of_strided_views() -> None:
    # Replay batches are views (obs and next_obs share one gathered tensor): no copy needed.
    big = images(b=6, c=12, h=15)
    for x in (
        big[:, 3:, 2:14, 1:13],
        big[:, ::2, :12, :12],
        big[:1, :, :12, :12].expand(4, -1, -1, -1),
        big[:, :9, :12, :12].transpose(2, 3),
    ):
        out, off = random_crop(x, 8, generator=torch.Generator().manual_seed(0))
        for b, (top, left) in enumerate(off.tolist()):
            assert torch.equal(out[b], x[b, :, top : top + 8, left : left + 8])


def test_crop_offsets_cover_both_ends() -> None:
    x = torch.zeros(4000, 1, 10, 10, dtype=torch.uint8)
    _, off = random_crop(x, 7, generator=torch.Generator().manual_seed(0))
    assert off.min().item() == 0 and off.max().item() == 3
    for d in range(2):
        assert set(off[:, d].tolist()) == {0, 1, 2, 3}


def test_crop_float_and_full_size() -> None:
    x = images().float()
    out, off = random_crop(x, 12)
    assert torch.equal(out, x) and off.abs().sum() == 0
    with pytest.raises(ValueError, match="crop size 13 exceeds image 12x12"):
        random_crop(x, 13)
    with pytest.raises(ValueError, match="offsets"):
        random_crop(x, 8, offsets=torch.tensor([[0, 5]] * 6))


def test_random_translate_places_image_exactly() -> None:
    x = images(h=10)
    out, off = random_translate(x, 14, generator=torch.Generator().manual_seed(2))
    assert out.shape == (6, 9, 14, 14) and out.dtype == torch.uint8
    assert off.min() >= 0 and off.max() <= 4
    for b, (top, left) in enumerate(off.tolist()):
        assert torch.equal(out[b, :, top : top + 10, left : left + 10], x[b])
        assert out[b].sum() == x[b].sum()  # nothing else on the canvas
    _, many = random_translate(
        torch.zeros(3000, 1, 10, 10), 14, generator=torch.Generator().manual_seed(0)
    )
    assert set(many.flatten().tolist()) == {0, 1, 2, 3, 4}
    with pytest.raises(ValueError, match="translate canvas 9 is smaller than image 10x10"):
        random_translate(x, 9)


@pytest.mark.parametrize("share_next", [False, True])
def test_make_views_crop(share_next: bool) -> None:
    obs, nxt = images(seed=0), images(seed=1)
    views, nviews = make_views(
        obs,
        nxt,
        n_views=3,
        kind="crop",
        size=8,
        share_next=share_next,
        generator=torch.Generator().manual_seed(3),
    )
    assert views.shape == nviews.shape == (3, 6, 9, 8, 8) and views.dtype == torch.uint8
    same_next, per_view = [], {}
    for v in range(3):
        for b in range(6):
            o, n = find_crop(views[v, b], obs[b]), find_crop(nviews[v, b], nxt[b])
            same_next.append(o == n)
            per_view.setdefault(b, set()).add(o)
    assert all(same_next) if share_next else not all(same_next)
    assert any(len(offs) > 1 for offs in per_view.values())  # views differ from each other


def test_make_views_translate_and_identity() -> None:
    obs, nxt = images(h=10), images(h=10, seed=1)
    views, nviews = make_views(obs, nxt, n_views=2, kind="translate", size=14, share_next=True)
    assert views.shape == (2, 6, 9, 14, 14)
    for v in range(2):
        for b in range(6):
            hit = (views[v, b] > 0).nonzero().min(0).values[1:].tolist()
            top, left = hit
            assert torch.equal(views[v, b, :, top : top + 10, left : left + 10], obs[b])
            assert torch.equal(nviews[v, b, :, top : top + 10, left : left + 10], nxt[b])
    same, same_next = make_views(obs, nxt, n_views=3, kind="identity")
    assert same.shape == (3, 6, 9, 10, 10) and torch.equal(same[2], obs)
    assert same.data_ptr() == obs.data_ptr() and torch.equal(same_next[1], nxt)


def test_translate_pastes_the_centre_of_a_larger_render() -> None:
    # RAD's translate: a 14x14 render, its centre 10x10 pasted into a 14x14 zero canvas; the
    # frame's border never reaches the encoder, in training or at evaluation.
    obs, nxt = images(h=14), images(h=14, seed=1)
    views, nviews = make_views(obs, nxt, n_views=2, kind="translate", size=14, share_next=True, paste=10,
                               generator=torch.Generator().manual_seed(2))
    assert views.shape == nviews.shape == (2, 6, 9, 14, 14)
    offsets = set()
    for v in range(2):
        for b in range(6):
            top, left = (views[v, b] > 0).nonzero().min(0).values[1:].tolist()
            offsets.add((top, left))
            assert 0 <= top <= 4 and 0 <= left <= 4
            assert torch.equal(views[v, b, :, top : top + 10, left : left + 10], obs[b, :, 2:12, 2:12])
            assert torch.equal(nviews[v, b, :, top : top + 10, left : left + 10], nxt[b, :, 2:12, 2:12])
            assert views[v, b].sum() == obs[b, :, 2:12, 2:12].sum()  # zeros everywhere else
    assert len(offsets) > 1
    centred = eval_transform(obs, kind="translate", size=14, paste=10)
    assert centred.shape == (6, 9, 14, 14)
    assert torch.equal(centred[:, :, 2:12, 2:12], obs[:, :, 2:12, 2:12]) and centred.sum() == obs[:, :, 2:12, 2:12].sum()
    with pytest.raises(ValueError, match="exceeds"):
        make_views(obs, nxt, n_views=1, kind="translate", size=16, paste=15)


def test_unknown_kind_and_eval_transform() -> None:
    x = images(h=10)
    with pytest.raises(ValueError, match="augment.kind"):
        make_views(x, x, n_views=2, kind="cutout")
    with pytest.raises(ValueError, match="augment.kind"):
        eval_transform(x, kind="cutout", size=8)
    assert torch.equal(eval_transform(x, kind="crop", size=8), x[:, :, 1:9, 1:9])
    assert torch.equal(center_crop(x, 8), x[:, :, 1:9, 1:9])
    centred = eval_transform(x, kind="translate", size=14)
    assert torch.equal(centred[:, :, 2:12, 2:12], x) and centred.sum() == x.sum()
    assert eval_transform(x, kind="identity", size=8) is x


def test_generator_makes_crops_reproducible() -> None:
    x = images()
    a = make_views(x, x, n_views=2, generator=torch.Generator().manual_seed(5), size=8)
    b = make_views(x, x, n_views=2, generator=torch.Generator().manual_seed(5), size=8)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
