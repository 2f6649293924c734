"""DBC loss: the three terms by hand, per-dimension W2, gradient routing per term, the deterministic
model, the decoder weight decay, bf16 encoders, the SAC-module wiring and argument errors."""

from __future__ import annotations

import copy
import math

import pytest
import torch
from helpers import compose_cfg, random_batch
from helpers import perturb as _perturb
from omegaconf import OmegaConf
from torch import nn

from s2r_lightning.losses.base import AuxBatch
from s2r_lightning.losses.dbc import DBCLoss, transition_distance
from s2r_lightning.nets.encoder import PixelEncoder, set_encoder_precision
from s2r_lightning.nets.transition import (
    DeterministicTransition,
    ProbabilisticTransition,
    RewardDecoder,
)

B, A, F, C, HW, H = 5, 2, 6, 9, 24, 16  # batch, action, feature, 3x3 stack, frame, hidden
GAMMA, COEF = 0.9, 0.7  # not the defaults: a loss that ignored its arguments would differ
PERM = torch.tensor([3, 0, 4, 1, 2])  # no fixed point: every pair has two distinct members
# Rewards with differences both below and above 1: both branches of smooth_l1 are hit.
REWARD = torch.tensor([[0.1], [2.5], [0.7], [-1.0], [0.3]])
TRANSITIONS = ("probabilistic", "deterministic")


def encoders() -> tuple[PixelEncoder, PixelEncoder]:
    torch.manual_seed(0)
    enc = PixelEncoder((C, HW, HW), feature_dim=F, num_filters=8)
    tgt = copy.deepcopy(enc)
    _perturb(tgt, 10)
    return enc, tgt


def make_loss(transition: str = "probabilistic", **kw: object) -> DBCLoss:
    torch.manual_seed(1)
    kw = {"discount": GAMMA, "bisim_coef": COEF, "hidden_dim": H, **kw}
    m = DBCLoss(F, A, transition=transition, **kw)
    _perturb(m, 12)  # LayerNorm gains / zero biases away from 1 / 0: every parameter matters
    return m


def make_batch() -> AuxBatch:
    g = torch.Generator().manual_seed(2)
    frames = torch.randint(0, 256, (2, 1, B, C, HW, HW), dtype=torch.uint8, generator=g)
    return AuxBatch(
        views=frames[0],
        next_views=frames[1],
        action=torch.rand(B, A, generator=g) * 2 - 1,
        reward=REWARD.clone(),
        not_done=torch.ones(B, 1),
        target_next_feat=None,
    )


def noise() -> torch.Tensor:
    return torch.randn(B, F, generator=torch.Generator().manual_seed(3))


def sl1(x: torch.Tensor) -> torch.Tensor:
    """smooth_l1 with beta 1, elementwise."""
    return torch.where(x.abs() < 1.0, 0.5 * x * x, x.abs() - 0.5)


def hand_terms(
    m: DBCLoss, batch: AuxBatch, enc: PixelEncoder, eps: torch.Tensor, *, summed_w2: bool = False
) -> dict[str, torch.Tensor]:
    """The three terms pair by pair from the elementwise formulas (T and the reward decoder as
    networks: their forward passes are checked by hand in test_networks_by_hand).
    summed_w2: the W2 of the diagonal Gaussians (the root of the sum over dims), for test 2."""
    a, r = batch.action, batch.reward
    h = enc(batch.views[0])
    mu, sigma = m.transition(h, a)
    next_h = enc(batch.next_views[0]).detach()
    prob = m.transition_kind == "probabilistic"
    mu_t, sigma_t = mu.detach(), (sigma if prob else torch.ones_like(mu)).detach()
    sq, zs, targets = [], [], []
    for i in range(B):
        j = int(PERM[i])
        z = sl1(h[i] - h[j])  # (F,)
        rd = sl1(r[i] - r[j])  # (1,)
        if not prob:
            td = sl1(mu_t[i] - mu_t[j])
        elif summed_w2:
            td = ((mu_t[i] - mu_t[j]).square() + (sigma_t[i] - sigma_t[j]).square()).sum().sqrt()
        else:
            td = ((mu_t[i] - mu_t[j]) ** 2 + (sigma_t[i] - sigma_t[j]) ** 2).sqrt()
        target = rd + GAMMA * td
        zs.append(z)
        targets.append(target.expand(F))
        sq.append((z - target) ** 2)
    if prob:
        trans = (0.5 * ((mu - next_h) / sigma) ** 2 + torch.log(sigma)).mean()
        z_next = mu + sigma * eps
    else:  # unit sigma: log 1 = 0, and the "sample" is the mean
        trans = (0.5 * (mu - next_h) ** 2).mean()
        z_next = mu
    reward = ((m.reward_decoder(z_next) - r) ** 2).mean()
    bisim = torch.stack(sq).mean()
    return {
        "bisim": bisim, "transition": trans, "reward": reward,
        "loss": COEF * bisim + trans + reward,
        "z_dist": torch.stack(zs).mean(), "bisim_target": torch.stack(targets).mean(),
        "h": h, "mu": mu,
    }


def _calls(module: torch.nn.Module) -> list[tuple[int, bool]]:
    """Record (input data_ptr, output requires_grad) of every forward of `module`."""
    calls: list[tuple[int, bool]] = []
    module.register_forward_hook(
        lambda _m, inputs, out: calls.append((inputs[0].data_ptr(), out.requires_grad))
    )
    return calls


# ------------------------------------------------------------------------------------- networks
def _ln(x: torch.Tensor, ln: torch.nn.LayerNorm) -> torch.Tensor:
    mean = x.mean(-1, keepdim=True)
    var = ((x - mean) ** 2).mean(-1, keepdim=True)  # biased, as LayerNorm
    return (x - mean) / torch.sqrt(var + ln.eps) * ln.weight + ln.bias


def _fc(x: torch.Tensor, fc: torch.nn.Linear) -> torch.Tensor:
    return x @ fc.weight.T + fc.bias


def test_networks_by_hand() -> None:
    torch.manual_seed(4)
    z, a = torch.randn(B, F), torch.rand(B, A) * 2 - 1
    pt = ProbabilisticTransition(F, A, hidden_dim=H, min_sigma=0.01, max_sigma=3.0)
    dt = DeterministicTransition(F, A, hidden_dim=H)
    dec = RewardDecoder(F, hidden_dim=H)
    for net in (pt, dt, dec):  # PyTorch's default init (the original's): U(+-1/sqrt(fan_in)) for both
        for lin in (m for m in net.modules() if isinstance(m, torch.nn.Linear)):
            bound = 1 / math.sqrt(lin.in_features)
            assert lin.weight.abs().max() <= bound and lin.bias.abs().max() <= bound
            assert torch.any(lin.bias != 0)
        _perturb(net, 5)
    x = torch.relu(_ln(_fc(torch.cat([z, a], -1), pt.trunk.fc), pt.trunk.ln))
    mu, sigma = pt(z, a)
    torch.testing.assert_close(mu, _fc(x, pt.fc_mu))
    torch.testing.assert_close(sigma, 0.01 + 2.99 * torch.sigmoid(_fc(x, pt.fc_sigma)))
    eps = noise()
    torch.testing.assert_close(pt.sample(z, a, eps), mu + sigma * eps)
    torch.testing.assert_close(pt.draw(mu, sigma, eps), mu + sigma * eps)

    xd = torch.relu(_ln(_fc(torch.cat([z, a], -1), dt.trunk.fc), dt.trunk.ln))
    mu_d, sigma_d = dt(z, a)
    torch.testing.assert_close(mu_d, _fc(xd, dt.fc_mu))
    assert torch.equal(sigma_d, torch.ones(B, F))
    assert torch.equal(dt.sample(z, a, eps), mu_d) and not hasattr(dt, "fc_sigma")

    l0, ln, _, l1 = dec.net
    torch.testing.assert_close(dec(z), _fc(torch.relu(_ln(_fc(z, l0), ln)), l1))
    assert dec(z).shape == (B, 1)


def test_sigma_is_bounded() -> None:
    pt = ProbabilisticTransition(F, A, hidden_dim=H)
    z, a = torch.zeros(B, F), torch.zeros(B, A)
    for bias, bound in ((-1e4, 1e-4), (1e4, 10.0)):  # sigmoid saturates to exactly 0 / 1
        torch.nn.init.constant_(pt.fc_sigma.bias, bias)
        _, sigma = pt(z, a)
        torch.testing.assert_close(sigma, torch.full((B, F), bound))
    assert torch.isfinite(sigma.log()).all()


# ------------------------------------------------------------------- 1. the terms by hand
@pytest.mark.parametrize("transition", TRANSITIONS)
def test_terms_equal_hand_computation(transition: str) -> None:
    enc, tgt = encoders()
    m, batch, eps = make_loss(transition), make_batch(), noise()
    tgt_calls = _calls(tgt)
    terms = m.compute_terms(batch, enc, tgt, perm=PERM, eps=eps)
    loss, metrics = m(batch, enc, tgt, perm=PERM, eps=eps)
    ref = hand_terms(m, batch, enc, eps)
    # Preconditions: both smooth_l1 branches occur in the z-distances too.
    diff = (ref["h"] - ref["h"][PERM]).abs()
    assert (diff < 1).any() and (diff >= 1).any()
    for name in ("bisim", "transition", "reward"):
        torch.testing.assert_close(getattr(terms, name), ref[name], msg=name)
    torch.testing.assert_close(loss, ref["loss"])
    torch.testing.assert_close(metrics["train/dbc/loss"], ref["loss"].detach())
    torch.testing.assert_close(metrics["train/dbc/z_dist"], ref["z_dist"].detach())
    torch.testing.assert_close(metrics["train/dbc/bisim_target"], ref["bisim_target"].detach())
    for name in ("bisim", "transition", "reward"):
        torch.testing.assert_close(metrics[f"train/dbc/{name}_loss"], ref[name].detach())
    # The target encoder (perturbed) is never run and changes nothing: DBC's aux uses only the
    # online encoder; the target serves the critic's TD target alone.
    assert tgt_calls == []
    torch.testing.assert_close(m(batch, enc, enc, perm=PERM, eps=eps)[0], loss)
    assert not torch.allclose(enc(batch.views[0]), tgt(batch.views[0]))  # the perturbation bites


def test_bisim_coef_weights_only_the_bisim_term() -> None:
    enc, tgt = encoders()
    batch, eps = make_batch(), noise()
    t = make_loss().compute_terms(batch, enc, tgt, perm=PERM, eps=eps)
    for coef in (0.0, 2.0):
        loss = make_loss(bisim_coef=coef)(batch, enc, tgt, perm=PERM, eps=eps)[0]
        torch.testing.assert_close(loss, coef * t.bisim + t.transition + t.reward)


def test_random_draws_come_from_the_global_rng_perm_first() -> None:
    """perm = randperm(B), then eps = randn(B, F): seeding the global RNG fixes both, which is
    what makes a resumed run repeat them once the project restores its RNG state."""
    enc, tgt = encoders()
    m, batch = make_loss(), make_batch()
    torch.manual_seed(7)
    loss = m(batch, enc, tgt)[0]
    torch.manual_seed(7)
    perm, eps = torch.randperm(B), torch.randn(B, F)
    torch.testing.assert_close(loss, m(batch, enc, tgt, perm=perm, eps=eps)[0])
    torch.manual_seed(8)
    assert not torch.allclose(loss, m(batch, enc, tgt)[0])


# ----------------------------------------------------------------------- 2. per-dimension W2
def test_transition_distance_is_per_dimension_w2() -> None:
    mu, sigma = torch.zeros(1, 2), torch.ones(1, 2)
    mu2 = torch.tensor([[3.0, 4.0]])
    d = transition_distance(mu, sigma, mu2, sigma, transition="probabilistic")
    torch.testing.assert_close(d, torch.tensor([[3.0, 4.0]]))  # the summed norm would be 5, 5
    d = transition_distance(mu, sigma, mu, torch.tensor([[4.0, 5.0]]), transition="probabilistic")
    torch.testing.assert_close(d, torch.tensor([[3.0, 4.0]]))
    d = transition_distance(mu, sigma, mu2, 2 * sigma, transition="probabilistic")
    torch.testing.assert_close(d, torch.tensor([[math.sqrt(10.0), math.sqrt(17.0)]]))
    # deterministic: smooth_l1 of the means, sigma ignored
    mu3 = torch.tensor([[0.5, 3.0]])
    d = transition_distance(mu, sigma, mu3, 5 * sigma, transition="deterministic")
    torch.testing.assert_close(d, torch.tensor([[0.125, 2.5]]))
    with pytest.raises(ValueError, match="transition"):
        transition_distance(mu, sigma, mu, sigma, transition="ensemble")


def test_loss_uses_per_dimension_not_summed_w2() -> None:
    enc, tgt = encoders()
    m, batch, eps = make_loss(), make_batch(), noise()
    bisim = m.compute_terms(batch, enc, tgt, perm=PERM, eps=eps).bisim
    per_dim = hand_terms(m, batch, enc, eps)["bisim"]
    summed = hand_terms(m, batch, enc, eps, summed_w2=True)["bisim"]
    assert not torch.allclose(per_dim, summed, rtol=1e-3)  # the case tells the two apart
    torch.testing.assert_close(bisim, per_dim)


# ------------------------------------------------------------------------ 3. gradient routing
def _has_grad(module: torch.nn.Module) -> bool:
    """Every parameter got a gradient and some of it is non-zero."""
    grads = [p.grad for p in module.parameters()]
    return all(g is not None for g in grads) and any(g.abs().sum() > 0 for g in grads)


def _no_grad(module: torch.nn.Module) -> bool:
    return all(p.grad is None for p in module.parameters())


@pytest.mark.parametrize("transition", TRANSITIONS)
@pytest.mark.parametrize(
    ("term", "trains"),
    [
        ("bisim", {"encoder"}),
        ("transition", {"encoder", "transition"}),
        ("reward", {"encoder", "transition", "reward_decoder"}),
    ],
)
def test_gradient_routing_per_term(transition: str, term: str, trains: set[str]) -> None:
    enc, tgt = encoders()  # tgt keeps requires_grad=True: only the loss itself may protect it
    m = make_loss(transition)
    getattr(m.compute_terms(make_batch(), enc, tgt, perm=PERM, eps=noise()), term).backward()
    parts = {
        "encoder.convs": enc.convs, "encoder.head": enc.head,
        "transition.trunk": m.transition.trunk, "transition.fc_mu": m.transition.fc_mu,
        "reward_decoder": m.reward_decoder,
    }
    if transition == "probabilistic":
        parts["transition.fc_sigma"] = m.transition.fc_sigma
    for name, module in parts.items():
        if name.split(".")[0] in trains:
            assert _has_grad(module), f"{term}: {name} should learn"
        else:
            assert _no_grad(module), f"{term}: {name} must not learn"
    assert _no_grad(tgt)


def test_bisim_gradient_flows_through_both_pair_members() -> None:
    enc, tgt = encoders()
    m, batch, eps = make_loss(), make_batch(), noise()
    params = list(enc.parameters())
    got = torch.autograd.grad(m.compute_terms(batch, enc, tgt, perm=PERM, eps=eps).bisim, params)

    def bisim(detach_pair: bool) -> torch.Tensor:
        h = enc(batch.views[0])
        h2 = h[PERM].detach() if detach_pair else h[PERM]
        with torch.no_grad():
            mu, sigma = m.transition(h, batch.action)
            td = torch.sqrt((mu - mu[PERM]) ** 2 + (sigma - sigma[PERM]) ** 2)
        target = sl1(batch.reward - batch.reward[PERM]) + GAMMA * td
        return ((sl1(h - h2) - target) ** 2).mean()

    both = torch.autograd.grad(bisim(False), params)
    one_side = torch.autograd.grad(bisim(True), params)
    for g, ref in zip(got, both, strict=True):
        torch.testing.assert_close(g, ref)
    assert not all(torch.allclose(g, o) for g, o in zip(got, one_side, strict=True))


def test_next_obs_gives_the_encoder_no_gradient() -> None:
    enc, tgt = encoders()
    m, batch, eps = make_loss(), make_batch(), noise()
    calls = _calls(enc)
    trans = m.compute_terms(batch, enc, tgt, perm=PERM, eps=eps).transition
    # One pass over obs with grad, one over next_obs without.
    assert calls == [(batch.views.data_ptr(), True), (batch.next_views.data_ptr(), False)]
    params = list(enc.parameters())
    got = torch.autograd.grad(trans, params)

    def nll(detach_next: bool) -> torch.Tensor:
        mu, sigma = m.transition(enc(batch.views[0]), batch.action)
        next_h = enc(batch.next_views[0])
        next_h = next_h.detach() if detach_next else next_h
        return (0.5 * ((mu - next_h) / sigma) ** 2 + sigma.log()).mean()

    detached = torch.autograd.grad(nll(True), params)
    through_next = torch.autograd.grad(nll(False), params)
    for g, ref in zip(got, detached, strict=True):
        torch.testing.assert_close(g, ref)
    assert not all(torch.allclose(g, o) for g, o in zip(got, through_next, strict=True))


def test_target_encoder_never_gets_gradient_or_runs() -> None:
    enc, tgt = encoders()
    calls = _calls(tgt)
    loss, metrics = make_loss()(make_batch(), enc, tgt)
    loss.backward()
    assert calls == [] and _no_grad(tgt)
    assert all(v.dim() == 0 and not v.requires_grad for v in metrics.values())


# -------------------------------------------------------------------- 4. deterministic model
def test_deterministic_model_unit_sigma_and_smooth_l1_distance() -> None:
    enc, tgt = encoders()
    m, batch = make_loss("deterministic"), make_batch()
    assert isinstance(m.transition, DeterministicTransition)
    t = m.compute_terms(batch, enc, tgt, perm=PERM, eps=noise())
    assert torch.equal(t.sigma, torch.ones(B, F))
    with torch.no_grad():
        mu, _ = m.transition(enc(batch.views[0]), batch.action)
    r = batch.reward
    expected = sl1(r - r[PERM]) + GAMMA * sl1(mu - mu[PERM])
    torch.testing.assert_close(t.bisim_target, expected)
    # Nothing is sampled: the noise changes nothing, and no noise is drawn from the RNG.
    t0 = m.compute_terms(batch, enc, tgt, perm=PERM, eps=torch.zeros(B, F))
    torch.testing.assert_close(t0.reward, t.reward)
    torch.manual_seed(9)
    m(batch, enc, tgt)
    after_loss = torch.rand(1)
    torch.manual_seed(9)
    torch.randperm(B)
    assert torch.equal(after_loss, torch.rand(1))
    metrics = m(batch, enc, tgt, perm=PERM)[1]
    torch.testing.assert_close(metrics["train/dbc/sigma_mean"], torch.tensor(1.0))


# ------------------------------------------------------------------------- 5. weight decay
def _aux_optimizer(m: DBCLoss, enc: PixelEncoder) -> torch.optim.Adam:
    """The layout SACModule builds: the aux's groups, the encoder in a group of its own."""
    return torch.optim.Adam([*m.param_groups(), {"params": list(enc.parameters())}], lr=1e-3)


@pytest.mark.parametrize("wd", [0.0, 1e-2])
def test_decoder_weight_decay_group(wd: float) -> None:
    enc, _ = encoders()
    m = make_loss(decoder_weight_decay=wd)
    (group,) = m.param_groups()
    assert group["weight_decay"] == wd
    owned = [*m.transition.parameters(), *m.reward_decoder.parameters()]
    ids = {id(p) for p in group["params"]}
    assert ids == {id(p) for p in owned} == {id(p) for p in m.parameters()}
    opt = _aux_optimizer(m, enc)
    assert opt.param_groups[1]["weight_decay"] == 0.0  # the encoder is not decayed
    before = copy.deepcopy((m.state_dict(), enc.state_dict()))
    for g in opt.param_groups:
        for p in g["params"]:
            p.grad = torch.zeros_like(p)
    opt.step()
    for name, p in enc.state_dict().items():
        assert torch.equal(p, before[1][name]), name
    weights = {n: p for n, p in m.state_dict().items() if n.endswith("weight")}
    for name, p in weights.items():
        if wd == 0.0:
            assert torch.equal(p, before[0][name]), name
        else:  # coupled L2 with a zero loss gradient: every weight matrix shrinks towards 0
            assert p.norm() < before[0][name].norm(), name


def test_default_decay_is_the_originals_run_local_value() -> None:
    assert DBCLoss(F, A).param_groups()[0]["weight_decay"] == 1e-7


# ---------------------------------------------------------------------------------- 6. bf16
def test_bf16_encoder_gives_fp32_finite_loss() -> None:
    enc, tgt = encoders()
    set_encoder_precision(enc, bf16=True, channels_last=True)
    m, batch = make_loss(), make_batch()
    t = m.compute_terms(batch, enc, tgt, perm=PERM, eps=noise())
    for name in ("bisim", "transition", "reward", "z_dist", "bisim_target", "sigma"):
        value = getattr(t, name)
        assert value.dtype == torch.float32 and torch.isfinite(value).all(), name
    loss, metrics = m(batch, enc, tgt, perm=PERM, eps=noise())
    assert loss.dtype == torch.float32 and torch.isfinite(loss)
    assert all(v.dtype == torch.float32 for v in metrics.values())
    loss.backward()
    assert all(torch.isfinite(p.grad).all() for p in enc.parameters())


# ------------------------------------------------------------------ metrics, config, module
def test_metric_names() -> None:
    enc, tgt = encoders()
    _, metrics = make_loss()(make_batch(), enc, tgt)
    names = (
        "loss", "bisim_loss", "transition_loss", "reward_loss", "z_dist", "bisim_target",
        "sigma_mean",
    )
    assert set(metrics) == {f"train/dbc/{n}" for n in names}
    assert DBCLoss.n_views == 1 and DBCLoss.updates_encoder


def test_from_config_reads_the_keys_and_the_yaml_values() -> None:
    dims = {"feature_dim": F, "action_dim": A, "obs_shape": (C, HW, HW)}
    d = DBCLoss.from_config(compose_cfg(["agent=dbc"]).agent, **dims)  # conf/agent/dbc.yaml
    assert (d.discount, d.bisim_coef, d.transition_kind, d.decoder_weight_decay) == (0.99, 0.5, "probabilistic", 1e-7)
    assert isinstance(d.transition, ProbabilisticTransition)
    assert d.transition.trunk.fc.out_features == 512
    agent = compose_cfg(["agent=dbc", "agent.discount=0.95", "agent.aux.bisim_coef=0.25", "agent.aux.transition=deterministic",
                         "agent.aux.hidden_dim=32", "agent.aux.decoder_weight_decay=1e-5"]).agent
    m = DBCLoss.from_config(agent, **dims)
    assert (m.discount, m.bisim_coef, m.transition_kind) == (0.95, 0.25, "deterministic")
    assert m.transition.trunk.fc.out_features == 32 and m.reward_decoder.net[0].out_features == 32
    assert m.transition.trunk.fc.in_features == F + A
    assert m.param_groups()[0]["weight_decay"] == 1e-5
    untyped = OmegaConf.create(OmegaConf.to_container(agent))  # a config without the schema
    untyped.aux.transition_model_type = ""
    with pytest.raises(ValueError, match="transition_model_type"):
        DBCLoss.from_config(untyped, **dims)


def test_transition_model_and_reward_decoder_keep_pytorch_default_init() -> None:
    """The original's T and reward decoder are not re-initialised: every nn.Linear holds what a
    fresh nn.Linear draws (same RNG stream, same order), not orthogonal weights and zero biases."""
    torch.manual_seed(0)
    loss = DBCLoss(F, A, hidden_dim=H)
    torch.manual_seed(0)
    # the Linear layers in the order DBCLoss creates them: T's trunk, mu, sigma; the decoder's two
    expected = [nn.Linear(F + A, H), nn.Linear(H, F), nn.Linear(H, F), nn.Linear(F, H), nn.Linear(H, 1)]
    got = [m for m in (*loss.transition.modules(), *loss.reward_decoder.modules()) if isinstance(m, nn.Linear)]
    assert len(got) == len(expected)
    for mine, ref in zip(got, expected, strict=True):
        assert torch.equal(mine.weight, ref.weight) and torch.equal(mine.bias, ref.bias)
        assert mine.bias.abs().sum() > 0  # orthogonal init (nets.init.weight_init) zeroes the biases
    w = loss.transition.trunk.fc.weight
    assert not torch.allclose(w @ w.T, torch.eye(H), atol=1e-3)  # rows not orthonormal
    deterministic = DBCLoss(F, A, hidden_dim=H, transition="deterministic")
    assert all(m.bias.abs().sum() > 0 for m in deterministic.transition.modules() if isinstance(m, nn.Linear))


def test_sac_module_update_with_dbc() -> None:
    """Wired into SACModule: the optimiser layout of the contract, and updates that run."""
    from s2r_lightning.hyper import SACHyper
    from s2r_lightning.module import SACModule

    hp = SACHyper(feature_dim=F, hidden_dim=H, num_filters=8, crop_size=HW, augment="identity")
    torch.manual_seed(0)
    aux = DBCLoss(F, A, hidden_dim=H, decoder_weight_decay=1e-2)
    module = SACModule(obs_shape=(C, HW, HW), action_dim=A, hp=hp, aux=aux)
    opt = module.configure_optimizers()[-1]
    dec_group, enc_group = opt.param_groups
    assert dec_group["weight_decay"] == 1e-2 and enc_group["weight_decay"] == 0.0
    enc_ids = {id(p) for p in module.critic.encoder.parameters()}
    assert {id(p) for p in enc_group["params"]} == enc_ids
    before = [p.detach().clone() for p in aux.parameters()]
    for _ in range(2):
        metrics = module.update(random_batch(B, channels=C, size=HW, action_dim=A))
    assert torch.isfinite(metrics["train/dbc/loss"])
    assert all(not torch.equal(b, p) for b, p in zip(before, aux.parameters(), strict=True))


# ----------------------------------------------------------------------- 7. argument errors
@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"transition": "ensemble"}, "transition"),
        ({"transition": ""}, "transition"),
        ({"discount": 1.0}, "discount"),
        ({"discount": -0.1}, "discount"),
        ({"discount": float("nan")}, "discount"),
        ({"bisim_coef": -0.5}, "bisim_coef"),
        ({"bisim_coef": float("inf")}, "bisim_coef"),
        ({"decoder_weight_decay": -1e-7}, "decoder_weight_decay"),
        ({"hidden_dim": 0}, "hidden_dim"),
        ({"feature_dim": 0}, "feature_dim"),
        ({"action_dim": 0}, "action_dim"),
        ({"hidden_dim": 512.5}, "hidden_dim"),
    ],
)
def test_bad_arguments_name_the_field(kwargs: dict, field: str) -> None:
    dims = {"feature_dim": kwargs.pop("feature_dim", F), "action_dim": kwargs.pop("action_dim", A)}
    with pytest.raises(ValueError, match=field):
        DBCLoss(dims["feature_dim"], dims["action_dim"], **kwargs)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"min_sigma": 0.0}, "min_sigma"),
        ({"max_sigma": 1e-4}, "max_sigma"),
        ({"hidden_dim": 0}, "hidden_dim"),
    ],
)
def test_bad_transition_arguments(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        ProbabilisticTransition(F, A, **kwargs)


def _with_views(batch: AuxBatch, views: torch.Tensor, next_views: torch.Tensor) -> AuxBatch:
    return AuxBatch(
        views=views, next_views=next_views, action=batch.action, reward=batch.reward,
        not_done=batch.not_done, target_next_feat=None,
    )


def test_extra_views_are_ignored() -> None:
    """An agent that draws more views for its critic (DrQ's M, K) hands over V > 1: DBC reads
    view 0, the RL view, of obs and of next_obs."""
    enc, tgt = encoders()
    m, batch, eps = make_loss(), make_batch(), noise()
    other = torch.randint(0, 256, batch.views.shape, dtype=torch.uint8)
    more = _with_views(
        batch, torch.cat([batch.views, other]), torch.cat([batch.next_views, other])
    )
    torch.testing.assert_close(
        m(more, enc, tgt, perm=PERM, eps=eps)[0], m(batch, enc, tgt, perm=PERM, eps=eps)[0]
    )


def test_bad_batch_perm_or_noise_shapes_raise() -> None:
    enc, tgt = encoders()
    m, batch = make_loss(), make_batch()
    for views, nxt, field in (
        (batch.views[:, :-1], batch.next_views, "batch.views"),  # B differs from the actions'
        (batch.views, batch.next_views[0], "batch.next_views"),  # no view dim
        (batch.views[:0], batch.next_views, "batch.views"),  # V = 0
    ):
        with pytest.raises(ValueError, match=field):
            m(_with_views(batch, views, nxt), enc, tgt)
    with pytest.raises(ValueError, match="perm"):
        m(batch, enc, tgt, perm=torch.arange(B + 1))
    with pytest.raises(ValueError, match="eps"):
        m(batch, enc, tgt, perm=PERM, eps=torch.zeros(B, F + 1))
