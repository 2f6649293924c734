"""CURL loss: InfoNCE by hand, gradient routing, labels and accuracy, view roles, argument errors,
bf16 encoders, the config entry and one SACModule update through the aux slot."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch
from helpers import compose_cfg, random_batch
from helpers import perturb as _perturb
from torch import nn

from s2r_lightning.config import ConfigError, validate
from s2r_lightning.hyper import SACHyper
from s2r_lightning.losses import registry
from s2r_lightning.losses.base import AuxBatch
from s2r_lightning.losses.curl import CURLLoss, curl_logits, info_nce, logit_gap
from s2r_lightning.module import SACModule
from s2r_lightning.nets.encoder import PixelEncoder, set_encoder_precision

B, F, C, HW, A = 5, 6, 9, 24, 2  # batch, feature, 3x3 frame stack, crop 24, action
P = "train/curl/"


def encoders() -> tuple[PixelEncoder, PixelEncoder]:
    """(online, target): the target starts as a copy (as in SACModule) and is then perturbed.
    The target keeps requires_grad=True: only the loss's no_grad may protect it."""
    torch.manual_seed(0)
    enc = PixelEncoder((C, HW, HW), feature_dim=F, num_filters=8)
    tgt = copy.deepcopy(enc)
    _perturb(tgt, 10)
    return enc, tgt


def make_loss(**kw: object) -> CURLLoss:
    torch.manual_seed(1)
    return CURLLoss(F, **kw)  # type: ignore[arg-type]


def make_batch(views: torch.Tensor | None = None, seed: int = 2) -> AuxBatch:
    g = torch.Generator().manual_seed(seed)
    if views is None:
        views = torch.randint(0, 256, (2, B, C, HW, HW), dtype=torch.uint8, generator=g)
    n, b = views.shape[:2]
    return AuxBatch(
        views=views,
        next_views=torch.randint(0, 256, (n, b, C, HW, HW), dtype=torch.uint8, generator=g),
        action=torch.rand(b, A, generator=g) * 2 - 1,
        reward=torch.rand(b, 1, generator=g),
        not_done=torch.ones(b, 1),
        target_next_feat=None,
    )


def hand_info_nce(z_a: torch.Tensor, z_pos: torch.Tensor, W: torch.Tensor) -> tuple[float, float, float]:
    """(loss, accuracy, logit gap) by explicit float64 loops: bilinear logits, the row-max shift,
    a log-softmax per row written out, the positive on the diagonal."""
    za, zp, w = (t.detach().double().numpy() for t in (z_a, z_pos, W))
    b, f = za.shape
    logits = [
        [sum(za[i, k] * w[k, m] * zp[j, m] for k in range(f) for m in range(f)) for j in range(b)]
        for i in range(b)
    ]
    loss, correct, diag, off = 0.0, 0, 0.0, 0.0
    for i, row in enumerate(logits):
        top = max(row)
        shifted = [v - top for v in row]
        log_z = math.log(sum(math.exp(v) for v in shifted))
        loss += -(shifted[i] - log_z)
        correct += int(max(range(b), key=lambda j: shifted[j]) == i)
        diag += shifted[i]
        off += sum(v for j, v in enumerate(shifted) if j != i)
    return loss / b, correct / b, diag / b - off / (b * (b - 1))


def features(enc: nn.Module, tgt: nn.Module, batch: AuxBatch) -> tuple[torch.Tensor, torch.Tensor]:
    with torch.no_grad():  # reference features only
        return enc(batch.views[0]), tgt(batch.views[1])


# ------------------------------------------------------------------------------ 1. hand value
def test_loss_equals_hand_computed_info_nce_with_target_keys() -> None:
    enc, tgt = encoders()
    m, batch = make_loss(), make_batch()
    loss, metrics = m(batch, enc, tgt)
    z_a, z_pos = features(enc, tgt, batch)
    hand_loss, hand_acc, hand_gap = hand_info_nce(z_a, z_pos, m.W)
    assert loss.dtype == torch.float32 and loss.dim() == 0 and loss.requires_grad
    assert loss.item() == pytest.approx(hand_loss, rel=1e-5, abs=1e-5)
    assert metrics[P + "accuracy"].item() == pytest.approx(hand_acc)
    assert metrics[P + "logit_gap"].item() == pytest.approx(hand_gap, rel=1e-4, abs=1e-4)
    torch.testing.assert_close(metrics[P + "loss"], loss.detach())
    torch.testing.assert_close(metrics[P + "key_var"], z_pos.var(0).mean())  # over the batch
    # The mutant that encodes the keys with the online encoder lands materially elsewhere, so the
    # match above pins the target encoder as the key encoder.
    online_keys = hand_info_nce(z_a, features(enc, enc, batch)[1], m.W)[0]
    assert abs(online_keys - hand_loss) > 0.05
    assert not torch.allclose(m(batch, enc, enc)[0], loss)


def test_curl_logits_and_info_nce_by_hand() -> None:
    g = torch.Generator().manual_seed(4)
    z_a, z_pos = torch.randn(B, F, generator=g), torch.randn(B, F, generator=g)
    W = torch.rand(F, F, generator=g)
    logits = curl_logits(z_a, z_pos, W)
    raw = torch.tensor(
        [[float(sum(z_a[i, k] * W[k, m] * z_pos[j, m] for k in range(F) for m in range(F)))
          for j in range(B)] for i in range(B)]
    )
    torch.testing.assert_close(logits, raw - raw.max(1, keepdim=True).values)
    assert torch.all(logits.max(1).values == 0)  # the shift puts each row's best at 0
    loss, acc = info_nce(logits)
    hand_loss, hand_acc, hand_gap = hand_info_nce(z_a, z_pos, W)
    assert loss.item() == pytest.approx(hand_loss, rel=1e-5, abs=1e-5)
    assert acc.item() == pytest.approx(hand_acc) and not acc.requires_grad
    assert logit_gap(logits).item() == pytest.approx(hand_gap, rel=1e-5, abs=1e-5)
    # Softmax and the gap ignore a per-row shift: the unshifted logits give the same values.
    torch.testing.assert_close(info_nce(raw)[0], loss)
    torch.testing.assert_close(logit_gap(raw), logit_gap(logits))


# --------------------------------------------------------------------------- 2. grad routing
def test_gradients_reach_w_and_the_online_encoder_only() -> None:
    enc, tgt = encoders()
    m, batch = make_loss(), make_batch()
    before = copy.deepcopy(tgt.state_dict())
    key_requires_grad: list[bool] = []
    tgt.register_forward_hook(lambda _m, _i, out: key_requires_grad.append(out.requires_grad))
    loss, metrics = m(batch, enc, tgt)
    loss.backward()
    assert m.W.grad is not None and m.W.grad.abs().sum() > 0
    for module in (enc.convs, enc.head):
        for name, p in module.named_parameters():
            assert p.grad is not None and p.grad.abs().sum() > 0, name
    assert key_requires_grad == [False]  # one target pass, outside the graph
    assert all(p.grad is None for p in tgt.parameters())
    for name, value in tgt.state_dict().items():
        assert torch.equal(value, before[name]), name
    assert all(v.dim() == 0 and not v.requires_grad for v in metrics.values())


def test_key_path_carries_no_gradient_even_through_shared_weights() -> None:
    """With target_encoder = the online encoder (the weights CURL starts from), a key that kept
    its graph would add a second gradient path into the encoder: the grads must equal those of a
    hand-built loss whose keys are detached."""
    enc, _ = encoders()
    m, batch = make_loss(), make_batch()

    def grads() -> dict[str, torch.Tensor]:
        out = {"W": m.W.grad.clone()}
        out.update({n: p.grad.clone() for n, p in enc.named_parameters()})
        m.zero_grad(set_to_none=True)
        enc.zero_grad(set_to_none=True)
        return out

    m(batch, enc, enc)[0].backward()
    got = grads()
    z_a = enc(batch.views[0])
    z_pos = enc(batch.views[1]).detach()  # the reference: keys as constants
    info_nce(curl_logits(z_a, z_pos, m.W))[0].backward()
    want = grads()
    assert got.keys() == want.keys()
    for name in got:
        torch.testing.assert_close(got[name], want[name], msg=name)
    # Gradient through the keys too (the mutant) would change the encoder's gradient.
    info_nce(curl_logits(enc(batch.views[0]), enc(batch.views[1]), m.W))[0].backward()
    mutant = grads()
    assert not torch.allclose(mutant["head.fc.weight"], got["head.fc.weight"])


# ------------------------------------------------------------------------------- 3. labels
class Scaled(nn.Module):
    def __init__(self, inner: nn.Module, scale: float) -> None:
        super().__init__()
        self.inner, self.scale = inner, scale

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.scale * self.inner(x)


def test_identical_keys_with_identity_w_are_all_classified() -> None:
    """z_pos = 2 z_a and W = I: logits[i, j] = 2 z_a[i].z_a[j], and LayerNorm features share one
    norm, so by Cauchy-Schwarz each row peaks at its diagonal: accuracy 1, loss below log B."""
    enc, _ = encoders()
    m = make_loss()
    with torch.no_grad():  # a hand-set weight for this case
        m.W.copy_(torch.eye(F))
    v0 = make_batch().views[0]
    loss, metrics = m(make_batch(torch.stack([v0, v0])), enc, Scaled(enc, 2.0))
    assert metrics[P + "accuracy"].item() == 1.0
    assert loss.item() < math.log(B)
    assert metrics[P + "logit_gap"].item() > 0


def test_accuracy_is_the_count_of_rows_peaking_on_the_diagonal() -> None:
    logits = torch.zeros(B, B)
    logits[0, 0] = logits[2, 2] = 3.0  # rows 0 and 2 right
    logits[1, 4] = logits[3, 0] = logits[4, 1] = 3.0  # rows 1, 3, 4 wrong
    loss, acc = info_nce(logits)
    assert acc.item() == pytest.approx(2 / B)
    lse = math.log(math.exp(3.0) + B - 1)
    assert loss.item() == pytest.approx((2 * (lse - 3.0) + 3 * lse) / B, rel=1e-6)
    # The module's metric on real features equals a count over argmax rows.
    enc, tgt = encoders()
    m, batch = make_loss(), make_batch()
    _, metrics = m(batch, enc, tgt)
    z_a, z_pos = features(enc, tgt, batch)
    with torch.no_grad():
        rows = (z_a @ m.W @ z_pos.T).argmax(1).tolist()
    assert metrics[P + "accuracy"].item() == pytest.approx(sum(r == i for i, r in enumerate(rows)) / B)


# ------------------------------------------------------------------------- 4. view roles
def test_anchor_is_view_0_and_keys_come_from_view_1() -> None:
    enc, tgt = encoders()
    m, batch = make_loss(), make_batch()
    seen: dict[str, list[torch.Tensor]] = {"enc": [], "tgt": []}
    enc.register_forward_hook(lambda _m, i, _o: seen["enc"].append(i[0]))
    tgt.register_forward_hook(lambda _m, i, _o: seen["tgt"].append(i[0]))
    loss = m(batch, enc, tgt)[0]
    assert len(seen["enc"]) == len(seen["tgt"]) == 1
    assert torch.equal(seen["enc"][0], batch.views[0]) and torch.equal(seen["tgt"][0], batch.views[1])
    swapped = m(make_batch(batch.views.flip(0)), enc, tgt)[0]
    assert not torch.allclose(loss, swapped)
    z_a, _ = features(enc, tgt, batch)
    with torch.no_grad():
        z_pos_of_view0 = tgt(batch.views[0])
    wrong = hand_info_nce(z_a, z_pos_of_view0, m.W)[0]  # keys from the anchor crop (mutant)
    assert abs(wrong - loss.item()) > 0.05


# ------------------------------------------------------------------------ 5. argument errors
@pytest.mark.parametrize(
    ("args", "kwargs", "field"),
    [
        ((0,), {}, "feature_dim"),
        ((-3,), {}, "feature_dim"),
        ((2.5,), {}, "feature_dim"),
        ((True,), {}, "feature_dim"),
        ((F,), {"encoder_double_step": "true"}, "encoder_double_step"),
        ((F,), {"encoder_double_step": 1}, "encoder_double_step"),
    ],
)
def test_bad_arguments_name_the_field(args: tuple, kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        CURLLoss(*args, **kwargs)


def test_bad_batches_and_feature_sizes_raise() -> None:
    enc, tgt = encoders()
    m = make_loss()
    views = make_batch().views
    for bad in (views[:1], views[:, :1]):  # one view (a state agent), one sample (no negatives)
        with pytest.raises(ValueError, match="batch.views"):
            m(make_batch(bad), enc, tgt)
    with pytest.raises(ValueError, match="feature_dim"):
        CURLLoss(F + 1)(make_batch(), enc, tgt)


def test_from_config_and_contract_attributes() -> None:
    assert registry.entry("curl").loss is CURLLoss
    dims = {"feature_dim": F, "action_dim": A, "obs_shape": (C, HW, HW)}
    agent = compose_cfg(["agent=curl"]).agent
    d = CURLLoss.from_config(agent, **dims)  # conf/agent/curl.yaml: the single encoder step
    assert d.encoder_double_step is False and d.extra_encoder_steps == 0 and d.W.shape == (F, F)
    agent.aux.encoder_double_step = True
    m = CURLLoss.from_config(agent, **dims)
    assert m.encoder_double_step is True and m.extra_encoder_steps == 1
    with pytest.raises(ValueError, match="encoder_double_step"):
        CURLLoss(F, encoder_double_step="yes")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="agent.augment='identity' is invalid with agent.aux.name='curl'"):
        validate(compose_cfg(["agent=curl", "agent.augment=identity"]))
    m = make_loss()
    assert m.n_views == 2 and m.updates_encoder and m.ema_pairs() == []
    assert not m.steps_before_actor
    groups = m.param_groups()
    assert len(groups) == 1 and groups[0]["params"] == [m.W]  # W only: the encoder is the module's
    torch.manual_seed(1)
    torch.testing.assert_close(m.W.detach(), torch.rand(F, F))  # torch.rand, as the original


# ------------------------------------------------------------------------------- 6. bf16
def test_bf16_encoders_give_a_finite_fp32_loss() -> None:
    enc, tgt = encoders()
    m, batch = make_loss(), make_batch()
    ref = m(batch, enc, tgt)[0].detach()
    for module in (enc, tgt, m):
        set_encoder_precision(module, bf16=True, channels_last=True)
    loss, metrics = m(batch, enc, tgt)
    assert loss.dtype == torch.float32 and torch.isfinite(loss)
    assert all(v.dtype == torch.float32 and torch.isfinite(v) for v in metrics.values())
    # bf16 convs move it a little (0.4 % on an AVX512-BF16 EPYC); the mutants above move it by more than 0.05
    assert loss.item() == pytest.approx(ref.item(), rel=2e-2)
    loss.backward()
    assert m.W.dtype == m.W.grad.dtype == torch.float32 and torch.isfinite(m.W.grad).all()
    assert all(p.grad is None for p in tgt.parameters())


# ----------------------------------------------------------------- the slot in SACModule
def test_one_sac_update_steps_w_and_the_encoder_not_the_target() -> None:
    torch.manual_seed(5)
    hp = SACHyper(hidden_dim=32, crop_size=20)
    m = SACModule(obs_shape=(9, 24, 24), action_dim=2, hp=hp, aux=CURLLoss(50))
    aux_opt = m.configure_optimizers()[3]
    in_opt = {id(p) for g in aux_opt.param_groups for p in g["params"]}
    assert id(m.aux.W) in in_opt and all(id(p) in in_opt for p in m.critic.encoder.parameters())
    w0, tgt0 = m.aux.W.detach().clone(), copy.deepcopy(m.critic_target.state_dict())
    metrics = m.update(random_batch(8))
    assert not torch.equal(m.aux.W, w0)
    assert all(torch.equal(v, tgt0[k]) for k, v in m.critic_target.state_dict().items())
    assert {P + "loss", P + "accuracy", P + "logit_gap", P + "key_var"} <= set(metrics)
    assert np.isfinite(metrics[P + "loss"].item())
