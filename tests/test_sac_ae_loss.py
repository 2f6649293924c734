"""SAC-AE reconstruction loss: decoder shapes, preprocessing by hand, the loss by hand, gradient
routing, the decoder's weight decay in Adam, bf16, argument errors."""

from __future__ import annotations

import copy

import pytest
import torch
from helpers import perturb as _perturb
from torch import nn

from s2r_lightning.losses.base import AuxBatch
from s2r_lightning.losses.sac_ae import SACAELoss, preprocess_obs
from s2r_lightning.nets.decoder import PixelDecoder
from s2r_lightning.nets.encoder import PixelEncoder, conv_out_size, set_encoder_precision

B, C, HW, F, NF = 3, 9, 24, 6, 8  # batch, 3x3 stack, image, feature, filters
LAMBDA = 0.3  # large enough that a wrong latent term moves the loss beyond assert_close's tolerance


def encoders() -> tuple[PixelEncoder, PixelEncoder]:
    torch.manual_seed(0)
    enc = PixelEncoder((C, HW, HW), feature_dim=F, num_filters=NF)
    tgt = copy.deepcopy(enc)  # keeps requires_grad=True: only the loss may keep it out
    _perturb(tgt, 10)
    return enc, tgt


def make_loss(**kw: object) -> SACAELoss:
    torch.manual_seed(1)
    kw.setdefault("latent_lambda", LAMBDA)
    return SACAELoss((C, HW, HW), feature_dim=F, num_filters=NF, **kw)


def make_batch(n_views: int = 1, seed: int = 2) -> AuxBatch:
    g = torch.Generator().manual_seed(seed)
    views = torch.randint(0, 256, (2, n_views, B, C, HW, HW), dtype=torch.uint8, generator=g)
    return AuxBatch(
        views=views[0],
        next_views=views[1],
        action=torch.rand(B, 2, generator=g) * 2 - 1,
        reward=torch.rand(B, 1, generator=g),
        not_done=torch.ones(B, 1),
        target_next_feat=None,
    )


def fixed_noise(seed: int = 3) -> torch.Tensor:
    return torch.rand(B, C, HW, HW, generator=torch.Generator().manual_seed(seed))


def hand_loss(
    m: SACAELoss, obs: torch.Tensor, enc: nn.Module, noise: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(loss, rec_loss, latent_loss) written out element by element from the formulas."""
    h = enc(obs)
    target = torch.floor(obs.double() / 8.0) / 32.0 + noise.double() / 32.0 - 0.5  # bits = 5
    rec = m.decoder(h)
    rec_loss = ((rec.double() - target) ** 2).sum() / rec.numel()
    latent = sum(0.5 * (h[i].double() ** 2).sum() for i in range(B)) / B
    return (rec_loss + m.latent_lambda * latent).float(), rec_loss.float(), latent.float()


# ---------------------------------------------------------------------------------- decoder
@pytest.mark.parametrize("num_layers", [2, 4])
@pytest.mark.parametrize("size", [24, 28, 64, 83, 84])
def test_decoder_output_is_the_input_size(size: int, num_layers: int) -> None:
    d = PixelDecoder(C, size, feature_dim=F, num_layers=num_layers, num_filters=NF)
    out = d(torch.randn(B, F))
    assert out.shape == (B, C, size, size) and out.dtype == torch.float32
    # The fc restores the encoder trunk's last map; the last deconv alone upsamples.
    s = conv_out_size(size, num_layers)
    assert d.fc.out_features == NF * s * s
    deconvs = [m for m in d.deconvs if isinstance(m, nn.ConvTranspose2d)]
    assert len(deconvs) == num_layers
    assert [m.stride[0] for m in deconvs] == [1] * (num_layers - 1) + [2]
    assert deconvs[-1].output_padding[0] == (1 if size % 2 == 0 else 0)
    assert isinstance(d.deconvs[-1], nn.ConvTranspose2d)  # linear output: no ReLU after it


def test_decoder_matches_sac_ae_at_84() -> None:
    """SAC-AE's numbers: fc 50 -> 32 * 35 * 35, last deconv output_padding 1."""
    d = PixelDecoder(9, 84)
    assert d.fc.in_features == 50 and d.fc.out_features == 32 * 35 * 35
    assert d.deconvs[-1].output_padding == (1, 1) and d.deconvs[-1].out_channels == 9


def test_decoder_init_is_delta_orthogonal() -> None:
    d = PixelDecoder(C, HW, feature_dim=F, num_filters=NF)
    for m in d.deconvs:
        if isinstance(m, nn.ConvTranspose2d):
            off_centre = m.weight.detach().clone()
            off_centre[:, :, 1, 1] = 0.0
            assert torch.count_nonzero(off_centre) == 0 and torch.count_nonzero(m.bias) == 0
            assert torch.count_nonzero(m.weight[:, :, 1, 1]) > 0
    assert torch.count_nonzero(d.fc.bias) == 0


@pytest.mark.parametrize(("size", "num_layers"), [(9, 4), (4, 2), (2, 1), (24, 0)])
def test_decoder_rejects_sizes_the_encoder_cannot_take(size: int, num_layers: int) -> None:
    with pytest.raises(ValueError, match="size|num_layers"):
        PixelDecoder(C, size, feature_dim=F, num_layers=num_layers, num_filters=NF)


# ---------------------------------------------------------------------------------- preprocess
def test_preprocess_obs_by_hand() -> None:
    x = torch.tensor([0, 7, 8, 15, 16, 128, 254, 255], dtype=torch.uint8)
    bins = torch.tensor([0, 0, 1, 1, 2, 16, 31, 31], dtype=torch.float32)  # floor(x / 8)
    torch.testing.assert_close(
        preprocess_obs(x, noise=torch.zeros(8)), bins / 32 - 0.5, rtol=0, atol=0
    )
    # noise just below 1 fills a bin up to (not onto) the next bin's start; 255 stays below 0.5
    # (2^-10 short of 1: fp32 can still tell 1 - 2^-15 from 1 after the additions).
    almost_one = torch.full((8,), 1.0 - 2**-10)
    top = preprocess_obs(x, noise=almost_one)
    torch.testing.assert_close(top, (bins + 1.0 - 2**-10) / 32 - 0.5, rtol=0, atol=0)
    assert top[-1] == 0.5 - 2**-15 and top[2] == 2 / 32 - 0.5 - 2**-15
    # bits = 8 keeps every value; bits = 1 keeps only the top bit.
    torch.testing.assert_close(
        preprocess_obs(x, bits=8, noise=torch.zeros(8)), x.float() / 256 - 0.5, rtol=0, atol=0
    )
    torch.testing.assert_close(
        preprocess_obs(x, bits=1, noise=torch.zeros(8)),
        torch.tensor([0, 0, 0, 0, 0, 1, 1, 1], dtype=torch.float32) / 2 - 0.5,
        rtol=0, atol=0,
    )


def test_preprocess_noise_comes_from_the_global_rng() -> None:
    x = torch.randint(0, 256, (B, C, 5, 5), dtype=torch.uint8, generator=torch.Generator().manual_seed(5))
    torch.manual_seed(7)
    drawn = preprocess_obs(x)
    torch.manual_seed(7)
    expected = preprocess_obs(x, noise=torch.rand(x.shape))
    assert torch.equal(drawn, expected)
    base = preprocess_obs(x, noise=torch.zeros(x.shape))
    assert torch.all(drawn >= base) and torch.all(drawn <= base + 1 / 32)  # <=: fp32 rounding
    assert not torch.equal(drawn, preprocess_obs(x))  # fresh noise on every call


def test_preprocess_rejects_bad_inputs() -> None:
    x = torch.zeros(2, 3, dtype=torch.uint8)
    with pytest.raises(ValueError, match="obs"):
        preprocess_obs(x.float())
    with pytest.raises(ValueError, match="noise"):
        preprocess_obs(x, noise=torch.zeros(3, 2))
    for bits in (0, 9, 2.5):
        with pytest.raises(ValueError, match="bits"):
            preprocess_obs(x, bits=bits)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------- the loss
def test_loss_equals_hand_computation_and_ignores_the_target_encoder() -> None:
    enc, tgt = encoders()
    m, batch, noise = make_loss(), make_batch(), fixed_noise()
    loss, metrics = m(batch, enc, tgt, noise=noise)
    ref, ref_rec, ref_latent = hand_loss(m, batch.views[0], enc, noise)
    torch.testing.assert_close(loss, ref)
    torch.testing.assert_close(metrics["train/sac_ae/rec_loss"], ref_rec)
    torch.testing.assert_close(metrics["train/sac_ae/latent_loss"], ref_latent)
    torch.testing.assert_close(metrics["train/sac_ae/loss"], loss.detach())
    assert loss.dtype == torch.float32 and loss.dim() == 0
    # No target network in SAC-AE: any target encoder, or the online one, gives the same loss.
    other = copy.deepcopy(tgt)
    _perturb(other, 20)
    assert torch.equal(loss, m(batch, enc, other, noise=noise)[0])
    assert torch.equal(loss, m(batch, enc, enc, noise=noise)[0])


def test_loss_draws_its_noise_from_the_global_rng() -> None:
    enc, tgt = encoders()
    m, batch = make_loss(), make_batch()
    torch.manual_seed(11)
    loss = m(batch, enc, tgt)[0]
    torch.manual_seed(11)  # the encoder and decoder draw nothing: the noise is the first draw
    noise = torch.rand(B, C, HW, HW)
    torch.testing.assert_close(loss, hand_loss(m, batch.views[0], enc, noise)[0])


def test_only_view_0_of_obs_is_reconstructed() -> None:
    """The target is the observation itself: other views and next_obs play no part."""
    enc, tgt = encoders()
    m, noise = make_loss(), fixed_noise()
    one, two = make_batch(1), make_batch(2, seed=4)
    two = AuxBatch(
        views=torch.cat([one.views, two.views[1:]]), next_views=two.next_views,
        action=one.action, reward=one.reward, not_done=one.not_done, target_next_feat=None,
    )
    assert torch.equal(m(one, enc, tgt, noise=noise)[0], m(two, enc, tgt, noise=noise)[0])


def test_latent_lambda_weights_the_feature_penalty() -> None:
    enc, tgt = encoders()
    batch, noise = make_batch(), fixed_noise()
    zero = make_loss(latent_lambda=0.0)
    loss0, metrics = zero(batch, enc, tgt, noise=noise)
    torch.testing.assert_close(loss0, metrics["train/sac_ae/rec_loss"])
    with torch.no_grad():
        h = enc(batch.views[0])
    torch.testing.assert_close(metrics["train/sac_ae/latent_loss"], 0.5 * h.square().sum(1).mean())
    loss1 = make_loss(latent_lambda=2.0)(batch, enc, tgt, noise=noise)[0]
    torch.testing.assert_close(loss1, loss0 + 2.0 * metrics["train/sac_ae/latent_loss"])


def test_metrics_are_detached_scalars() -> None:
    enc, tgt = encoders()
    _, metrics = make_loss()(make_batch(), enc, tgt)
    assert set(metrics) == {
        "train/sac_ae/loss", "train/sac_ae/rec_loss", "train/sac_ae/latent_loss",
    }
    assert all(v.dim() == 0 and not v.requires_grad for v in metrics.values())
    assert SACAELoss.n_views == 1 and SACAELoss.updates_encoder
    assert make_loss().ema_pairs() == []


# ---------------------------------------------------------------------------------- gradients
def test_gradient_routing() -> None:
    enc, tgt = encoders()
    # latent_lambda 0: the encoder's gradients must come from the reconstruction alone (the
    # latent penalty would reach the encoder even through a detached decoder input).
    m, batch, noise = make_loss(latent_lambda=0.0), make_batch(), fixed_noise()
    captured: dict[str, torch.Tensor] = {}

    def keep_rec(_mod: nn.Module, _inp: object, out: torch.Tensor) -> None:
        out.retain_grad()
        captured["rec"] = out

    m.decoder.register_forward_hook(keep_rec)
    tgt_calls: list[int] = []
    tgt.register_forward_hook(lambda *_: tgt_calls.append(1))
    loss, _ = m(batch, enc, tgt, noise=noise)
    loss.backward()
    for name, p in [*m.decoder.named_parameters(), *enc.named_parameters()]:
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    assert tgt_calls == [] and all(p.grad is None for p in tgt.parameters())
    # The target is data: d loss / d rec is exactly 2 (rec - target) / N, so no gradient goes
    # through the target (a target built from the graph would add its own term here).
    rec = captured["rec"]
    target = preprocess_obs(batch.views[0], noise=noise)
    torch.testing.assert_close(rec.grad, 2.0 * (rec.detach() - target) / rec.numel())


# ---------------------------------------------------------------------------------- optimiser
@pytest.mark.parametrize("fused", [False, True])
def test_adam_decays_the_decoder_only(fused: bool) -> None:
    """With zero loss gradients an Adam step moves only by the coupled L2 of the decoder group:
    g = wd * p, and Adam's first step is p -= lr * g / (|g| + eps) (bias corrections cancel)."""
    enc, _ = encoders()
    m = make_loss()
    groups = m.param_groups()
    assert len(groups) == 1 and groups[0]["weight_decay"] == 1e-7
    assert {id(p) for p in groups[0]["params"]} == {id(p) for p in m.decoder.parameters()}
    lr, eps, wd = 1e-3, 1e-8, 1e-7
    opt = torch.optim.Adam(groups + [{"params": list(enc.parameters())}], lr=lr, fused=fused)
    assert opt.param_groups[1]["weight_decay"] == 0.0  # the encoder is not decayed
    before_dec = [p.detach().clone() for p in m.decoder.parameters()]
    before_enc = [p.detach().clone() for p in enc.parameters()]
    for p in [*m.decoder.parameters(), *enc.parameters()]:
        p.grad = torch.zeros_like(p)
    opt.step()
    moved = 0
    for p0, p in zip(before_dec, m.decoder.parameters(), strict=True):
        g = wd * p0
        torch.testing.assert_close(p.detach(), p0 - lr * g / (g.abs() + eps), rtol=1e-5, atol=1e-9)
        assert torch.all(p.abs() <= p0.abs()) and torch.all(torch.sign(p) * torch.sign(p0) >= 0)
        moved += int(torch.count_nonzero(p.detach() != p0))
    assert moved > 0
    for p0, p in zip(before_enc, enc.parameters(), strict=True):
        assert torch.equal(p.detach(), p0)


def test_module_builds_one_aux_optimiser_with_a_decayed_decoder_group() -> None:
    """SACModule wiring: the decoder group keeps its decay, the encoder joins undecayed, and one
    update trains both."""
    from helpers import random_batch

    from s2r_lightning.hyper import SACHyper
    from s2r_lightning.module import SACModule

    hp = SACHyper(hidden_dim=16, augment="identity", crop_size=HW, feature_dim=F, num_filters=NF)
    aux = SACAELoss((C, HW, HW), feature_dim=F, num_filters=NF)
    module = SACModule(obs_shape=(C, HW, HW), action_dim=2, hp=hp, aux=aux)
    aux_opt = module.configure_optimizers()[-1]
    dec, enc = aux_opt.param_groups
    assert dec["weight_decay"] == 1e-7 and enc["weight_decay"] == 0.0
    assert {id(p) for p in enc["params"]} == {id(p) for p in module.critic.encoder.parameters()}
    before = [p.detach().clone() for p in aux.decoder.parameters()]
    metrics = module.update(random_batch(B, channels=C, size=HW))
    assert {"train/sac_ae/loss", "train/sac_ae/rec_loss", "train/sac_ae/latent_loss"} <= set(metrics)
    assert any(not torch.equal(p0, p) for p0, p in zip(before, aux.decoder.parameters(), strict=True))


# ---------------------------------------------------------------------------------- precision
@pytest.mark.parametrize("bf16", [False, True])
def test_decoder_follows_the_encoder_precision(bf16: bool) -> None:
    enc, tgt = encoders()
    m, batch, noise = make_loss(), make_batch(), fixed_noise()
    root = nn.ModuleDict({"encoder": enc, "aux": m})
    set_encoder_precision(root, bf16=bf16, channels_last=bf16)
    want = torch.bfloat16 if bf16 else None
    assert m.decoder.compute_dtype == want and m.decoder.channels_last == bf16
    dtypes: list[torch.dtype] = []
    layouts: list[bool] = []
    for mod in [m.decoder.fc, *m.decoder.deconvs]:
        if isinstance(mod, nn.Linear | nn.ConvTranspose2d):
            mod.register_forward_hook(lambda _m, _i, out: dtypes.append(out.dtype))
    first = m.decoder.deconvs[0]
    first.register_forward_hook(
        lambda _m, inp, _o: layouts.append(inp[0].is_contiguous(memory_format=torch.channels_last))
    )
    loss, metrics = m(batch, enc, tgt, noise=noise)
    layer_dtype = torch.bfloat16 if bf16 else torch.float32
    assert dtypes == [layer_dtype] * (1 + 4) and layouts == [bf16]
    rec = m.decoder(enc(batch.views[0]))
    assert rec.dtype == torch.float32 and rec.is_contiguous()
    assert loss.dtype == torch.float32 and all(v.dtype == torch.float32 for v in metrics.values())
    assert all(p.dtype == torch.float32 for p in m.parameters())  # fp32 master weights
    loss.backward()
    assert all(p.grad is not None and p.grad.dtype == torch.float32 for p in m.parameters())
    if bf16:  # bf16 layers, same loss to bf16 accuracy
        set_encoder_precision(root, bf16=False, channels_last=False)
        torch.testing.assert_close(loss, m(batch, enc, tgt, noise=noise)[0], rtol=0.05, atol=1e-3)


# ---------------------------------------------------------------------------------- arguments
@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"obs_shape": (9, 24, 28)}, "obs_shape"),
        ({"obs_shape": (24, 24)}, "obs_shape"),
        ({"obs_shape": (0, 24, 24)}, "obs_shape"),
        ({"bits": 0}, "bits"),
        ({"bits": 9}, "bits"),
        ({"bits": 4.0}, "bits"),
        ({"latent_lambda": -1e-6}, "latent_lambda"),
        ({"latent_lambda": float("inf")}, "latent_lambda"),
        ({"latent_lambda": float("nan")}, "latent_lambda"),
        ({"decoder_weight_decay": -1.0}, "decoder_weight_decay"),
        ({"decoder_weight_decay": float("nan")}, "decoder_weight_decay"),
        ({"feature_dim": 0}, "feature_dim"),
        ({"num_filters": 0}, "num_filters"),
        ({"num_layers": 0}, "num_layers"),
        ({"obs_shape": (9, 7, 7)}, "size"),
    ],
)
def test_bad_arguments_name_the_field(kwargs: dict, field: str) -> None:
    obs_shape = kwargs.pop("obs_shape", (C, HW, HW))
    with pytest.raises(ValueError, match=field):
        SACAELoss(obs_shape, **kwargs)


def test_bad_batch_shape_raises() -> None:
    enc, tgt = encoders()
    m = make_loss()
    bad = make_batch()
    bad = AuxBatch(
        views=bad.views[:, :, :, :20, :20], next_views=bad.next_views, action=bad.action,
        reward=bad.reward, not_done=bad.not_done, target_next_feat=None,
    )
    with pytest.raises(ValueError, match="batch.views"):
        m(bad, enc, tgt)
    with pytest.raises(ValueError, match="noise"):
        m(make_batch(), enc, tgt, noise=torch.zeros(B, C, HW, HW + 1))


def test_from_config_reads_the_aux_keys() -> None:
    from helpers import compose_cfg
    from omegaconf import OmegaConf

    sizes = {"obs_shape": (C, HW, HW), "feature_dim": F, "action_dim": 2}
    d = SACAELoss.from_config(compose_cfg(["agent=sac_ae"]).agent, **sizes)  # conf/agent/sac_ae.yaml
    assert (d.latent_lambda, d.decoder_weight_decay, d.bits) == (1e-6, 1e-7, 5)
    agent = compose_cfg(["agent=sac_ae", "agent.num_layers=2", f"agent.num_filters={NF}", "agent.aux.latent_lambda=1e-3",
                         "agent.aux.bits=8"]).agent
    untyped = OmegaConf.create(OmegaConf.to_container(agent))  # values the schema would type
    untyped.aux.decoder_weight_decay = "2e-7"
    m = SACAELoss.from_config(untyped, **sizes)
    assert (m.latent_lambda, m.decoder_weight_decay, m.bits) == (1e-3, 2e-7, 8)
    assert m.param_groups()[0]["weight_decay"] == 2e-7
    assert m.decoder.fc.in_features == F
    assert len([x for x in m.decoder.deconvs if isinstance(x, nn.ConvTranspose2d)]) == 2
    untyped.aux.bits = 6.0
    assert SACAELoss.from_config(untyped, **sizes).bits == 6  # what config.py accepts
    for bits in (9, 4.5):
        untyped.aux.bits = bits
        with pytest.raises(ValueError, match="bits"):
            SACAELoss.from_config(untyped, **sizes)
