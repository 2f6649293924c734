"""Precision policy: what runs in bf16 and what stays fp32, `auto`, and gradient agreement."""

from __future__ import annotations

import pytest
import torch
from helpers import random_batch

from s2r_lightning import precision
from s2r_lightning.hyper import SACHyper
from s2r_lightning.losses.s2r import MCEBLoss
from s2r_lightning.module import SACModule
from s2r_lightning.nets.encoder import ConvTrunk, FeatureHead


def make_module(prec: str, aux: bool = True, seed: int = 0, **kw) -> SACModule:
    torch.manual_seed(seed)
    a = MCEBLoss(feature_dim=50, action_dim=2, hidden_dim=32, latent_dim=16) if aux else None
    return SACModule(obs_shape=(9, 24, 24), action_dim=2, hp=SACHyper(hidden_dim=32, crop_size=20),
                     aux=a, precision=prec, **kw)


def test_resolve_names_and_auto(monkeypatch: pytest.MonkeyPatch) -> None:
    cpu = torch.device("cpu")
    assert precision.resolve("32-true", cpu) == "32-true"
    assert precision.resolve("bf16-mixed", cpu) == "bf16-mixed"
    for native, expected in ((True, "bf16-mixed"), (False, "32-true")):
        monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda native=native: native)
        assert precision.bf16_fast(cpu) is native
        assert precision.resolve("auto", cpu) == expected
    monkeypatch.undo()
    with pytest.raises(ValueError, match="trainer.precision='16-mixed' is invalid; allowed: 32-true"):
        precision.resolve("16-mixed", cpu)
    with pytest.raises(ValueError, match="precision='auto' is invalid"):
        SACModule(obs_shape=(5,), action_dim=2, hp=SACHyper(augment="identity"), precision="auto")


def _record_dtypes(m: SACModule) -> dict[str, set[torch.dtype]]:
    """Output dtypes of every conv / linear / LayerNorm / encoder / Q / actor call in one update."""
    seen: dict[str, set[torch.dtype]] = {}

    def hook(name: str):
        def fn(_mod, _inp, out):
            outs = out if isinstance(out, tuple) else (out,)
            seen.setdefault(name, set()).update(o.dtype for o in outs if isinstance(o, torch.Tensor))
        return fn

    for name, mod in m.named_modules():
        kind = type(mod).__name__
        if kind in ("Conv2d", "Linear", "LayerNorm", "ConvTrunk", "FeatureHead", "PixelEncoder", "TwinQ", "Actor", "GaussianMLP"):
            top = name.split(".")[0]
            inner = "encoder" if ".encoder." in f".{name}." or name.startswith("actor_encoder") else top
            mod.register_forward_hook(hook(f"{inner}:{kind}"))
    return seen


def test_bf16_mixed_runs_only_the_encoders_convs_and_fc_in_bf16() -> None:
    m = make_module("bf16-mixed")
    seen = _record_dtypes(m)
    losses: dict[str, torch.Tensor] = {}
    m.on_loss = losses.__setitem__
    m.update(random_batch(action_dim=2))
    bf16, fp32 = {torch.bfloat16}, {torch.float32}
    assert seen["encoder:Conv2d"] == bf16 and seen["encoder:ConvTrunk"] == bf16
    assert seen["encoder:FeatureHead"] == fp32 and seen["encoder:LayerNorm"] == fp32
    assert seen["encoder:PixelEncoder"] == fp32  # what every MLP sees
    for key in ("critic:TwinQ", "actor:Actor", "aux:GaussianMLP"):
        assert seen[key] == fp32, key
    # the Q / actor / S2R MLPs' own linears stay fp32 (only the encoders' fc is bf16)
    assert seen["critic:Linear"] == fp32 and seen["actor:Linear"] == fp32 and seen["aux:Linear"] == fp32
    assert set(losses) == {"critic_loss", "actor_loss", "alpha_loss", "aux_loss"}
    assert all(v.dtype == torch.float32 for v in losses.values())
    # master weights, Adam state, targets and the temperature stay fp32
    assert all(p.dtype == torch.float32 for p in m.parameters())
    assert all(p.dtype == torch.float32 for p in m.critic_target.parameters()) and m.log_alpha.dtype == torch.float32
    for opt in m._standalone_opts:
        for state in opt.state.values():
            assert all(v.dtype == torch.float32 for v in state.values() if v.is_floating_point())


def test_mceb_terms_and_td_target_are_fp32_in_bf16() -> None:
    from s2r_lightning.losses.base import AuxBatch
    from s2r_lightning.losses.sac import soft_td_target

    m = make_module("bf16-mixed")
    b = random_batch(action_dim=2)
    views = b.obs[:, :, :20, :20].unsqueeze(0).expand(2, *b.obs[:, :, :20, :20].shape)
    batch = AuxBatch(views=views, next_views=views, action=b.action, reward=b.reward, not_done=b.not_done,
                     target_next_feat=None)
    terms = m.aux.compute_terms(batch, m.critic.encoder, m.critic_target.encoder)
    for t in (terms.kl, terms.view_nll, terms.joint_nll, terms.std, terms.target):
        assert t.dtype == torch.float32
    feat = m.critic_target.encoder(views[0])
    tq1, tq2 = m.critic_target.q(feat, b.action)
    target = soft_td_target(reward=b.reward, not_done=b.not_done, discount=b.discount, target_q1=tq1,
                            target_q2=tq2, next_log_pi=torch.zeros_like(tq1), alpha=m.alpha)
    assert feat.dtype == tq1.dtype == target.dtype == torch.float32


def test_32_true_runs_everything_in_fp32_and_nchw() -> None:
    m = make_module("32-true")
    seen = _record_dtypes(m)
    m.update(random_batch(action_dim=2))
    assert all(d == {torch.float32} for d in seen.values()), seen
    convs = [c for c in m.modules() if isinstance(c, torch.nn.Conv2d)]
    assert all(c.weight.is_contiguous() for c in convs)


def test_channels_last_follows_bf16_and_reaches_every_encoder() -> None:
    m = make_module("bf16-mixed")
    trunks = [t for t in m.modules() if isinstance(t, ConvTrunk)]
    assert len(trunks) == 2  # online (tied with the actor's) and target
    for t in trunks:
        assert t.channels_last and t.compute_dtype == torch.bfloat16
        assert all(c.weight.is_contiguous(memory_format=torch.channels_last) for c in t.net if isinstance(c, torch.nn.Conv2d))
    assert all(h.compute_dtype == torch.bfloat16 for h in m.modules() if isinstance(h, FeatureHead))
    forced = make_module("32-true", channels_last=True)
    assert all(t.channels_last for t in forced.modules() if isinstance(t, ConvTrunk))


def test_channels_last_changes_layout_not_values() -> None:
    a, b = make_module("32-true", aux=False), make_module("32-true", aux=False, channels_last=True)
    x = random_batch(action_dim=2).obs[:, :, :20, :20]
    torch.testing.assert_close(a.critic.encoder(x), b.critic.encoder(x), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("channels_last", [True, False], ids=["nhwc", "nchw"])
def test_bf16_input_scaling_is_bitwise_the_fp32_division_then_the_cast(channels_last: bool) -> None:
    trunk = ConvTrunk(3, 16)
    trunk.compute_dtype, trunk.channels_last = torch.bfloat16, channels_last
    obs = torch.arange(256, dtype=torch.uint8).repeat(9).view(3, 3, 16, 16)  # every uint8 value
    x = trunk.scaled_input(obs)
    assert x.dtype == torch.bfloat16
    assert x.is_contiguous(memory_format=torch.channels_last) == channels_last
    assert torch.equal(x, (obs.float() / 255.0).to(torch.bfloat16))
    assert obs.max() == 255 and obs.dtype == torch.uint8  # the caller's tensor is untouched
    # a float input is divided in fp32 (a bf16 cast first would round 200.3 to 200)
    f = torch.full((1, 3, 16, 16), 200.3)
    assert trunk.scaled_input(f).dtype == torch.float32
    torch.testing.assert_close(trunk.scaled_input(f), f / 255.0)
    assert float(f[0, 0, 0, 0]) == pytest.approx(200.3)


@pytest.mark.parametrize("prec", ["32-true", "bf16-mixed"])
def test_in_place_relus_change_no_bit_of_an_update(prec: str) -> None:
    batch = random_batch(action_dim=2)
    m = make_module(prec)
    relus = [r for t in m.modules() if isinstance(t, ConvTrunk) for r in t.net if isinstance(r, torch.nn.ReLU)]
    assert relus and all(r.inplace for r in relus)
    in_place = precision.update_gradients(m, batch, seed=3)
    for r in relus:
        r.inplace = False
    copied = precision.update_gradients(m, batch, seed=3)
    assert set(in_place) == set(copied) and all(torch.equal(in_place[k], copied[k]) for k in copied)

@pytest.mark.parametrize("aux", [False, True], ids=["rad", "s2r"])
def test_bf16_gradients_agree_with_fp32_per_parameter_group(aux: bool) -> None:
    batch = random_batch(action_dim=2)
    ga = precision.update_gradients(make_module("32-true", aux=aux), batch, seed=3)
    gb = precision.update_gradients(make_module("bf16-mixed", aux=aux), batch, seed=3)
    cos = precision.gradient_cosines(ga, gb)
    expected = {"critic_loss/convs", "critic_loss/critic_head", "critic_loss/critic_q", "actor_loss/actor",
                "actor_loss/actor_head", "alpha_loss/log_alpha"} | ({"aux_loss/convs", "aux_loss/aux"} if aux else set())
    assert expected <= set(cos)
    # Tiny nets on uniform-noise frames are bf16's worst case (0.989 seen); at the paper's sizes
    # every group is >= 0.999 (benchmarks/update_speed.py reports those figures).
    assert min(cos.values()) >= 0.98, cos
    # and bf16 is really in use: the encoder gradients are not bit-identical to fp32
    assert not torch.equal(ga["critic_loss/convs"], gb["critic_loss/convs"])


def test_update_gradients_restores_the_module() -> None:
    m = make_module("32-true")
    before = {k: v.clone() for k, v in m.state_dict().items()}
    precision.update_gradients(m, random_batch(action_dim=2), seed=0)
    assert m.counters.updates == 0
    assert all(torch.equal(before[k], v) for k, v in m.state_dict().items())
