"""S2R MCEB loss: Eq. 14 by hand, each ablation's terms, gradient routing, beta, argument errors."""

from __future__ import annotations

import copy

import pytest
import torch
from helpers import perturb as _perturb
from torch.distributions import Normal, kl_divergence

from s2r_lightning.losses.base import AuxBatch
from s2r_lightning.losses.s2r import (
    MCEBLoss,
    explained_variance,
    gaussian_kl_std_normal,
    gaussian_log_prob,
    marginal_nll,
    mceb_objective,
)
from s2r_lightning.nets.encoder import PixelEncoder
from s2r_lightning.nets.s2r import GaussianMLP

B, A, F, L, C, HW = 4, 3, 16, 8, 9, 24  # batch, action, feature, latent, 3x3 stack, crop 24
BETAS = (0.3, 0.7, 1.1)


def encoders() -> tuple[PixelEncoder, PixelEncoder]:
    torch.manual_seed(0)
    enc = PixelEncoder((C, HW, HW), feature_dim=F, num_filters=8)
    tgt = copy.deepcopy(enc)
    _perturb(tgt, 10)
    return enc, tgt


def make_loss(n_views: int = 2, **kw: object) -> MCEBLoss:
    torch.manual_seed(1)
    kw.setdefault("objective", "ceb" if n_views == 1 else "mceb")
    kw.setdefault("beta_init", BETAS[:n_views])
    m = MCEBLoss(feature_dim=F, action_dim=A, latent_dim=L, hidden_dim=32, n_views=n_views, **kw)
    if m.target_heads is not None and m.target_fusion is not None:
        _perturb(m.target_heads, 11)
        _perturb(m.target_fusion, 12)
    return m


def make_batch(n: int, target_next_feat: torch.Tensor | None = None) -> AuxBatch:
    g = torch.Generator().manual_seed(2)
    views = torch.randint(0, 256, (2, n, B, C, HW, HW), dtype=torch.uint8, generator=g)
    return AuxBatch(
        views=views[0],
        next_views=views[1],
        action=torch.rand(B, A, generator=g) * 2 - 1,
        reward=torch.rand(B, 1, generator=g),
        not_done=torch.ones(B, 1),
        target_next_feat=target_next_feat,
    )


def noise(n: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(3)
    return {
        "view_eps": torch.randn(n, B, L, generator=g),
        "joint_eps": torch.randn(B, L, generator=g),
    }


def hand_loss(m: MCEBLoss, batch: AuxBatch, enc, tgt, eps: dict[str, torch.Tensor]) -> torch.Tensor:
    """Eq. 14 from the module's submodules, one view at a time, with torch.distributions."""
    n, a, r = m.n_views, batch.action, batch.reward
    std_normal = Normal(torch.zeros(B, L), torch.ones(B, L))
    kl, z = [], []
    for j in range(n):
        mu, std = m.heads[j](enc(batch.views[j]))
        kl.append(kl_divergence(Normal(mu, std), std_normal).sum(-1))
        z.append(mu + std * eps["view_eps"][j])
    fmu, fstd = m.fusion(torch.cat(z, -1))
    z_joint = fmu + fstd * eps["joint_eps"]
    if m.targets == "encoder":  # paper-literal: z'_j = rho_bar(s'_j), z' = their mean
        tz = [tgt(batch.next_views[j]) for j in range(n)]
        tz_joint = sum(tz) / n
    else:  # EMA heads: z'_j = psi_bar_j(rho_bar(s'_j)) means, z' = f_bar(z'_1..z'_N) mean
        tz = [m.target_heads[j](tgt(batch.next_views[j]))[0] for j in range(n)]
        tz_joint = m.target_fusion(torch.cat(tz, -1))[0]

    def nll(pred, zin, z_next):
        y = {"both": torch.cat([z_next, r], -1), "latent": z_next, "reward": r}[m.predict]
        mu, std = pred(torch.cat([zin, a], -1))
        return -Normal(mu, std).log_prob(y).sum(-1)

    total = nll(m.joint_predictor, z_joint, tz_joint)
    for j in range(n):
        view_nll = 0.0 if m.objective == "mib" else nll(m.view_predictors[j], z[j], tz[j])
        total = total + m.beta[j] * (kl[j] + view_nll)
    return total.mean()


def test_gaussian_math_matches_torch_distributions() -> None:
    g = torch.Generator().manual_seed(4)
    mu, x = torch.randn(5, 7, generator=g), torch.randn(5, 7, generator=g)
    std = torch.rand(5, 7, generator=g) + 0.1
    ref_kl = kl_divergence(Normal(mu, std), Normal(0.0, 1.0)).sum(-1)
    torch.testing.assert_close(gaussian_kl_std_normal(mu, std), ref_kl)
    torch.testing.assert_close(gaussian_log_prob(x, mu, std), Normal(mu, std).log_prob(x).sum(-1))
    kl, nll, joint = torch.rand(2, 5), torch.rand(2, 5), torch.rand(5)
    beta = torch.tensor([0.5, 2.0])
    expected = (0.5 * (kl[0] + nll[0]) + 2.0 * (kl[1] + nll[1]) + joint).mean()
    torch.testing.assert_close(
        mceb_objective(kl=kl, view_nll=nll, joint_nll=joint, beta=beta), expected
    )


@pytest.mark.parametrize("targets", ["encoder", "ema_heads"])
@pytest.mark.parametrize(
    ("objective", "n_views", "predict", "learn_std"),
    [
        ("mceb", 2, "both", False),
        ("mceb", 3, "both", True),
        ("ceb", 1, "both", False),
        ("mib", 2, "both", True),
        ("mceb", 2, "latent", False),
        ("mceb", 3, "reward", True),
    ],
)
def test_loss_equals_hand_computed_eq14(objective, n_views, predict, learn_std, targets) -> None:
    enc, tgt = encoders()
    m = make_loss(n_views, objective=objective, predict=predict, learn_predictor_std=learn_std, targets=targets)
    batch, eps = make_batch(n_views), noise(n_views)
    loss, metrics = m(batch, enc, tgt, **eps)
    torch.testing.assert_close(loss, hand_loss(m, batch, enc, tgt, eps))
    torch.testing.assert_close(metrics["train/s2r/loss"], loss.detach())  # values only
    assert len(m.view_predictors) == (0 if objective == "mib" else n_views)


@pytest.mark.parametrize("targets", ["encoder", "ema_heads"])
def test_targets_come_from_the_target_networks(targets: str) -> None:
    """A loss that read its targets through the online encoder (or online heads) differs."""
    enc, tgt = encoders()
    m = make_loss(2, targets=targets)
    batch, eps = make_batch(2), noise(2)
    loss = m(batch, enc, tgt, **eps)[0]
    assert not torch.allclose(loss, m(batch, enc, enc, **eps)[0])  # rho_bar matters
    if targets == "ema_heads":
        online_heads = copy.deepcopy(m)
        online_heads.target_heads.load_state_dict(m.heads.state_dict())
        online_heads.target_fusion.load_state_dict(m.fusion.state_dict())
        assert not torch.allclose(loss, online_heads(batch, enc, tgt, **eps)[0])
    else:  # paper-literal: no target heads exist, nothing but rho_bar is averaged
        assert m.target_heads is None and m.target_fusion is None and m.ema_pairs() == []


def test_target_variance_is_logged() -> None:
    enc, tgt = encoders()
    m = make_loss(2)
    batch, eps = make_batch(2), noise(2)
    _, metrics = m(batch, enc, tgt, **eps)
    with torch.no_grad():
        feats = torch.stack([tgt(batch.next_views[j]) for j in range(2)])
    torch.testing.assert_close(metrics["train/s2r/view_target_var"], feats.var(1).mean())
    torch.testing.assert_close(metrics["train/s2r/target_var"], feats.mean(0).var(0).mean())


def test_marginal_baseline_is_the_batch_mean_prediction() -> None:
    g = torch.Generator().manual_seed(5)
    y = torch.randn(64, 6, generator=g) * 0.7 + 3.0
    ones = torch.ones_like(y)
    mean = y.mean(0, keepdim=True).expand_as(y)
    # fixed std: the predictor's own std around the batch mean; learned: the batch std
    torch.testing.assert_close(marginal_nll(y, ones, False), -Normal(mean, ones).log_prob(y).sum(-1))
    sd = y.std(0, correction=0, keepdim=True).expand_as(y)
    torch.testing.assert_close(marginal_nll(y, ones, True), -Normal(mean, sd).log_prob(y).sum(-1))
    # the fitted Gaussian is the best constant one: never worse than unit std around the mean
    assert marginal_nll(y, ones, True).mean() <= marginal_nll(y, ones, False).mean()
    assert float(explained_variance(y, mean)) == pytest.approx(0.0, abs=1e-6)
    assert float(explained_variance(y, y)) == pytest.approx(1.0)
    assert float(explained_variance(y, mean + 0.5 * (y - mean))) == pytest.approx(0.75, abs=1e-5)
    # a batch of equal targets (a sparse reward's all-zero batch): 0, not -1e10 in the logged mean
    for flat in (torch.zeros(64, 1), torch.full((64, 1), 2.5)):
        assert float(explained_variance(flat, flat + 0.3)) == 0.0
    tiny = 1e-3 * torch.randn(64, 1, generator=g)  # small but varying targets keep their R²
    assert float(explained_variance(tiny, tiny)) == pytest.approx(1.0)


@pytest.mark.parametrize("learn_std", [False, True])
def test_nll_baselines_are_logged_beside_each_nll(learn_std: bool) -> None:
    enc, tgt = encoders()
    m = make_loss(2, learn_predictor_std=learn_std)
    batch, eps = make_batch(2), noise(2)
    _, metrics = m(batch, enc, tgt, **eps)
    p = "train/s2r/"
    with torch.no_grad():
        feats = torch.stack([tgt(batch.next_views[j]) for j in range(2)])
        y = feats.mean(0)  # the joint target z'
        terms = m.compute_terms(batch, enc, tgt, **eps)
    for part in ("latent", "reward"):
        assert p + f"joint_nll_{part}_marginal" in metrics and p + f"joint_nll_{part}_r2" in metrics
        for j in range(2):
            assert p + f"view_nll_{part}_marginal_v{j}" in metrics and p + f"view_nll_{part}_r2_v{j}" in metrics
    # the joint latent baseline scores the batch mean of the joint target z'
    std = torch.ones_like(y) if not learn_std else y.std(0, correction=0, keepdim=True).expand_as(y)
    want = -Normal(y.mean(0, keepdim=True).expand_as(y), std).log_prob(y).sum(-1).mean()
    if not learn_std:
        torch.testing.assert_close(metrics[p + "joint_nll_latent_marginal"], want)
    else:
        torch.testing.assert_close(metrics[p + "joint_nll_latent_marginal"], want, rtol=1e-4, atol=1e-4)
    assert not any(v.requires_grad for v in terms.joint_baselines.values())


@pytest.mark.parametrize(
    ("predict", "targets", "dim"),
    [("both", "encoder", F + 1), ("latent", "encoder", F), ("both", "ema_heads", L + 1),
     ("latent", "ema_heads", L), ("reward", "encoder", 1)],
)
def test_predict_ablation_models_only_its_targets(predict: str, targets: str, dim: int) -> None:
    enc, tgt = encoders()
    m = make_loss(2, predict=predict, targets=targets)
    batch, eps = make_batch(2), noise(2)
    for pred in [*m.view_predictors, m.joint_predictor]:
        mean, std = pred(torch.zeros(B, L + A))
        assert mean.shape == std.shape == (B, dim)
    terms = m.compute_terms(batch, enc, tgt, **eps)
    keys = {"both": {"latent", "reward"}, "latent": {"latent"}, "reward": {"reward"}}[predict]
    assert set(terms.joint_nll_parts) == set(terms.view_nll_parts) == keys
    torch.testing.assert_close(terms.joint_nll, sum(terms.joint_nll_parts.values()))
    torch.testing.assert_close(terms.view_nll, sum(terms.view_nll_parts.values()))
    expected = ((m.beta[:, None] * (terms.kl + terms.view_nll)).sum(0) + terms.joint_nll).mean()
    torch.testing.assert_close(m(batch, enc, tgt, **eps)[0], expected)


def test_mib_is_mceb_without_view_prediction_terms() -> None:
    enc, tgt = encoders()
    mceb, mib = make_loss(2), make_loss(2, objective="mib")
    res = mib.load_state_dict(mceb.state_dict(), strict=False)
    assert not res.missing_keys and all(
        k.startswith("view_predictors.") for k in res.unexpected_keys
    )
    batch, eps = make_batch(2), noise(2)
    terms = mceb.compute_terms(batch, enc, tgt, **eps)
    view_term = (mceb.beta[:, None] * terms.view_nll).sum(0).mean()
    torch.testing.assert_close(
        mib(batch, enc, tgt, **eps)[0], mceb(batch, enc, tgt, **eps)[0] - view_term
    )
    assert mib.compute_terms(batch, enc, tgt, **eps).view_nll is None


def test_beta_zero_leaves_only_the_multi_view_term() -> None:
    enc, tgt = encoders()
    m = make_loss(3, beta_init=0.0)
    batch, eps = make_batch(3), noise(3)
    loss, _ = m(batch, enc, tgt, **eps)
    torch.testing.assert_close(loss, m.compute_terms(batch, enc, tgt, **eps).joint_nll.mean())


def test_ceb_single_view_formula() -> None:
    enc, tgt = encoders()
    m = make_loss(1, beta_init=0.2)
    batch, eps = make_batch(1), noise(1)
    t = m.compute_terms(batch, enc, tgt, **eps)
    assert t.kl.shape == t.view_nll.shape == (1, B)
    expected = (0.2 * (t.kl[0] + t.view_nll[0]) + t.joint_nll).mean()
    torch.testing.assert_close(m(batch, enc, tgt, **eps)[0], expected)


def _record_batch_sizes(module: torch.nn.Module) -> list[int]:
    sizes: list[int] = []
    module.register_forward_hook(lambda _m, inputs, _out: sizes.append(inputs[0].shape[0]))
    return sizes


def test_gradient_routing_and_target_feature_reuse() -> None:
    enc, tgt = encoders()  # tgt keeps requires_grad=True: only the loss's no_grad may protect it
    m = make_loss(3, learn_predictor_std=True, targets="ema_heads")
    eps = noise(3)
    reused = make_batch(3)
    with torch.no_grad():  # what the critic step hands over: target features of next view 0
        feat0 = tgt(reused.next_views[0])
    reused = make_batch(3, target_next_feat=feat0)
    online_sizes, target_sizes = _record_batch_sizes(enc), _record_batch_sizes(tgt)
    loss, _ = m(reused, enc, tgt, **eps)
    assert online_sizes == [3 * B] and target_sizes == [2 * B]
    loss.backward()

    trained = [enc.convs, enc.head, m.heads, m.fusion, m.view_predictors, m.joint_predictor]
    for module in trained:
        for name, p in module.named_parameters():
            assert p.grad is not None, name
        assert any(p.grad.abs().sum() > 0 for p in module.parameters())
    assert all(p.grad is None for p in tgt.parameters())
    for module in (m.target_heads, m.target_fusion):
        assert all(not p.requires_grad and p.grad is None for p in module.parameters())
    pairs = [(m.heads, m.target_heads), (m.fusion, m.target_fusion)]
    assert m.ema_pairs() == pairs

    target_sizes.clear()
    recomputed, _ = m(make_batch(3), enc, tgt, **eps)
    assert target_sizes == [3 * B]
    torch.testing.assert_close(recomputed, loss.detach())  # already backpropagated: values only


def test_reward_only_and_ceb_reuse_skip_the_target_encoder() -> None:
    enc, tgt = encoders()
    sizes = _record_batch_sizes(tgt)
    make_loss(2, predict="reward")(make_batch(2), enc, tgt)
    assert sizes == []  # reward-only: no latent target, so the target encoder never runs
    with torch.no_grad():  # stand-in for the critic step's target features
        feat0 = tgt(make_batch(1).next_views[0])
    sizes.clear()
    make_loss(1)(make_batch(1, target_next_feat=feat0), enc, tgt)
    assert sizes == []


def test_set_beta_in_place_reweights_and_is_saved() -> None:
    enc, tgt = encoders()
    m = make_loss(2)
    batch, eps = make_batch(2), noise(2)
    ptr = m.beta.data_ptr()
    terms = m.compute_terms(batch, enc, tgt, **eps)
    _, metrics = m(batch, enc, tgt, **eps)
    for values in ([0.0, 0.0], torch.tensor([1.5, 0.25]), 0.5):
        m.set_beta(values)
        beta = torch.as_tensor(values, dtype=torch.float32).expand(2)
        assert m.beta.data_ptr() == ptr and torch.equal(m.beta, beta)
        expected = ((beta[:, None] * (terms.kl + terms.view_nll)).sum(0) + terms.joint_nll).mean()
        torch.testing.assert_close(m(batch, enc, tgt, **eps)[0], expected)
    assert metrics["train/s2r/beta_v0"] == pytest.approx(BETAS[0])  # a snapshot, not the buffer
    assert torch.equal(m.state_dict()["beta"], torch.full((2,), 0.5))
    fresh = make_loss(2)
    fresh.load_state_dict(m.state_dict())
    assert torch.equal(fresh.beta, m.beta)
    for bad in ([1.0], [1.0, -1.0], torch.ones(3)):
        with pytest.raises(ValueError, match="beta"):
            m.set_beta(bad)


def test_metrics_are_detached_scalars() -> None:
    enc, tgt = encoders()
    _, metrics = make_loss(2)(make_batch(2), enc, tgt)
    for j in range(2):
        for name in ("kl", "beta", "view_nll", "view_nll_latent", "view_nll_reward"):
            assert f"train/s2r/{name}_v{j}" in metrics
    for name in (
        "joint_nll",
        "joint_nll_latent",
        "joint_nll_reward",
        "sigma_mean",
        "fused_sigma_mean",
        "target_var",
        "view_target_var",
    ):
        assert f"train/s2r/{name}" in metrics
    assert all(v.dim() == 0 and not v.requires_grad for v in metrics.values())
    assert MCEBLoss.updates_encoder and make_loss(3).n_views == 3


def test_std_floor() -> None:
    head = GaussianMLP(4, 2, hidden_dim=8, depth=1, min_std=1e-4)
    torch.nn.init.constant_(head.net[-1].bias, -1e4)  # softplus underflows to exactly 0
    _, std = head(torch.zeros(3, 4))
    assert torch.all(std >= 1e-4) and torch.isfinite(std.log()).all()


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"objective": "vib"}, "objective"),
        ({"predict": "pixels"}, "predict"),
        ({"n_views": 1, "objective": "mceb"}, "n_views"),
        ({"n_views": 1, "objective": "mib"}, "n_views"),
        ({"n_views": 2, "objective": "ceb"}, "n_views"),
        ({"n_views": 5}, "n_views"),
        ({"beta_init": [0.1, 0.2, 0.3]}, "beta_init"),
        ({"beta_init": -0.1}, "beta_init"),
        ({"min_std": 0.0}, "min_std"),
        ({"latent_dim": 0}, "latent_dim"),
        ({"targets": "online"}, "targets"),
    ],
)
def test_bad_arguments_name_the_field(kwargs: dict, field: str) -> None:
    kwargs = {"n_views": 2, "beta_init": 0.1, **kwargs}
    with pytest.raises(ValueError, match=field):
        MCEBLoss(feature_dim=F, action_dim=A, **kwargs)


def test_bad_batch_or_noise_shapes_raise() -> None:
    enc, tgt = encoders()
    m = make_loss(2)
    with pytest.raises(ValueError, match="batch.views"):
        m(make_batch(3), enc, tgt)
    with pytest.raises(ValueError, match="view_eps"):
        m(make_batch(2), enc, tgt, view_eps=torch.zeros(2, B, L + 1))
