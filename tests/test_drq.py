"""DrQ: the random shift augmentation, and the K-averaged TD target / M-averaged critic loss by hand."""

from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F
from helpers import perturb as _perturb
from helpers import random_batch

import s2r_lightning.module as module_mod
from s2r_lightning.data.augment import eval_transform, make_views, replicate_pad
from s2r_lightning.hyper import SACHyper
from s2r_lightning.module import SACModule

B, SIZE, PAD = 6, 24, 4


def test_replicate_pad_matches_torch_on_floats_and_keeps_uint8() -> None:
    x = torch.randint(0, 256, (2, 9, 7, 5), dtype=torch.uint8)
    padded = replicate_pad(x, 3)
    assert padded.dtype == torch.uint8 and padded.shape == (2, 9, 13, 11)
    assert torch.equal(padded.float(), F.pad(x.float(), (3, 3, 3, 3), mode="replicate"))
    assert replicate_pad(x, 0) is x
    with pytest.raises(ValueError, match="pad"):
        replicate_pad(x, -1)


def test_shift_views_are_windows_of_the_padded_frame_shared_across_channels() -> None:
    obs = torch.randint(0, 256, (B, 9, SIZE, SIZE), dtype=torch.uint8)
    nxt = torch.randint(0, 256, (B, 9, SIZE, SIZE), dtype=torch.uint8)
    torch.manual_seed(3)
    views, nviews = make_views(obs, nxt, n_views=2, kind="shift", size=SIZE, pad=PAD)
    assert views.shape == nviews.shape == (2, B, 9, SIZE, SIZE)
    padded = replicate_pad(obs, PAD)
    shifts = set()
    for v in range(2):
        for i in range(B):
            # find the one offset in [0, 2 PAD]^2 whose window equals this view (all 9 channels)
            hits = [(t, s) for t in range(2 * PAD + 1) for s in range(2 * PAD + 1)
                    if torch.equal(padded[i, :, t:t + SIZE, s:s + SIZE], views[v, i])]
            assert hits, f"view {v} of sample {i} is not a shifted window"
            shifts.add(hits[0])
    assert len(shifts) > 3  # offsets differ between samples and views
    assert not torch.equal(views[0], views[1])
    # evaluation sees the frame itself (DrQ acts on the unshifted 84x84 observation)
    assert torch.equal(eval_transform(obs, kind="shift", size=SIZE, pad=PAD), obs)


def drq_module(k: int = 2, m: int = 2) -> SACModule:
    torch.manual_seed(0)
    hp = SACHyper(hidden_dim=32, crop_size=SIZE, augment="shift", shift_pad=PAD, feature_tanh=True,
                  critic_views=m, target_views=k)
    mod = SACModule(obs_shape=(9, SIZE, SIZE), action_dim=2, hp=hp)
    _perturb(mod.critic_target, 1)  # targets differ from the online nets: a mutant using them shows
    with torch.no_grad():
        mod.log_alpha.fill_(-1.0)
    return mod


def _hand_target(mod: SACModule, next_views: torch.Tensor, batch, noise: torch.Tensor, k: int) -> torch.Tensor:
    """mean_k [r + gamma * (min_i Qbar_i(s'_k, a'_k) - alpha log pi(a'_k|s'_k))], a'_k ~ pi(.|s'_k)."""
    ys = []
    for j in range(k):
        s = next_views[j]
        feat = mod.actor_encoder.head(mod.critic.encoder.convs(s))  # the online trunk + actor head
        mu, log_std = mod.actor.trunk(feat).chunk(2, -1)
        log_std = -10.0 + 6.0 * (torch.tanh(log_std) + 1.0)
        eps = noise[j * B:(j + 1) * B]
        pre = mu + eps * log_std.exp()
        a = torch.tanh(pre)
        gauss = (-0.5 * eps.pow(2) - log_std - 0.5 * torch.log(torch.tensor(2 * torch.pi))).sum(-1, keepdim=True)
        log_pi = gauss - torch.log(1 - a.pow(2)).sum(-1, keepdim=True)
        tf = mod.critic_target.encoder(s)
        x = torch.cat([tf, a], -1)
        tq = torch.min(mod.critic_target.q.q1(x), mod.critic_target.q.q2(x))
        ys.append(batch.reward + batch.not_done * 0.99 * (tq - mod.log_alpha.exp() * log_pi))
    return torch.stack(ys).mean(0)


def _run_update(mod: SACModule, views: torch.Tensor, next_views: torch.Tensor, batch, monkeypatch) -> dict:
    losses: dict[str, torch.Tensor] = {}
    monkeypatch.setattr(module_mod, "make_views", lambda *a, **kw: (views, next_views))
    mod.on_loss = lambda name, loss: losses.__setitem__(name, loss.detach())
    mod.apply_steps = False  # every loss from the same weights
    torch.manual_seed(11)  # the first normal draw of the update is the target path's a' noise
    mod.update(batch)
    return losses


@pytest.mark.parametrize(("k", "m"), [(2, 2), (2, 1), (1, 2)])
def test_drq_critic_loss_by_hand(monkeypatch: pytest.MonkeyPatch, k: int, m: int) -> None:
    mod = drq_module(k, m)
    batch = random_batch(B, size=SIZE, seed=5)
    torch.manual_seed(2)
    views, next_views = make_views(batch.obs, batch.next_obs, n_views=2, kind="shift", size=SIZE, pad=PAD)
    losses = _run_update(mod, views, next_views, batch, monkeypatch)
    torch.manual_seed(11)
    noise = torch.randn(k * B, 2)
    with torch.no_grad():
        y = _hand_target(mod, next_views, batch, noise, k)
        per_view = []
        for j in range(m):
            x = torch.cat([mod.critic.encoder(views[j]), batch.action], -1)
            per_view.append(((mod.critic.q.q1(x) - y) ** 2).mean() + ((mod.critic.q.q2(x) - y) ** 2).mean())
        expected = torch.stack(per_view).mean()
    torch.testing.assert_close(losses["critic_loss"], expected, rtol=1e-5, atol=1e-5)
    if k == 2:  # a target from view 0 alone (RAD's) would give another loss
        with torch.no_grad():
            y1 = _hand_target(mod, next_views, batch, noise, 1)
            x = torch.cat([mod.critic.encoder(views[0]), batch.action], -1)
            single = ((mod.critic.q.q1(x) - y1) ** 2).mean() + ((mod.critic.q.q2(x) - y1) ** 2).mean()
        assert abs(float(single) - float(per_view[0])) > 1e-4


def test_drq_uses_online_trunk_and_target_critic(monkeypatch: pytest.MonkeyPatch) -> None:
    """Swapping in other target networks changes the loss; the online actor head feeds a'."""
    mod = drq_module()
    batch = random_batch(B, size=SIZE, seed=6)
    torch.manual_seed(2)
    views, next_views = make_views(batch.obs, batch.next_obs, n_views=2, kind="shift", size=SIZE, pad=PAD)
    base = _run_update(copy.deepcopy(mod), views, next_views, batch, monkeypatch)["critic_loss"]
    other = copy.deepcopy(mod)
    _perturb(other.critic_target, 7)
    moved = _run_update(other, views, next_views, batch, monkeypatch)["critic_loss"]
    assert abs(float(base) - float(moved)) > 1e-4
    # a' comes from the online actor head: another head gives another target, so another loss
    head = copy.deepcopy(mod)
    _perturb(head.actor_encoder.head, 8)
    _perturb(head.actor, 9)
    by_head = _run_update(head, views, next_views, batch, monkeypatch)["critic_loss"]
    assert abs(float(base) - float(by_head)) > 1e-4


def test_drq_gradient_routing_matches_rad() -> None:
    mod = drq_module()
    seen: dict[str, set[str]] = {}
    groups = {
        "encoder": list(mod.critic.encoder.parameters()), "critic_q": list(mod.critic.q.parameters()),
        "actor": list(mod.actor.parameters()) + list(mod.actor_encoder.head.parameters()),
        "log_alpha": [mod.log_alpha], "target": list(mod.critic_target.parameters()),
    }

    def observe(name: str, loss: torch.Tensor) -> None:
        for p in mod.parameters():
            p.grad = None
        loss.backward()
        seen[name] = {g for g, ps in groups.items() if any(p.grad is not None and p.grad.abs().sum() > 0 for p in ps)}

    mod.on_loss, mod.apply_steps = observe, False
    mod.update(random_batch(B, size=SIZE))
    assert seen["critic_loss"] == {"encoder", "critic_q"}
    assert seen["actor_loss"] == {"actor"}
    assert seen["alpha_loss"] == {"log_alpha"}


def test_feature_tanh_bounds_the_features() -> None:
    mod = drq_module()
    feat = mod.critic.encoder(random_batch(B, size=SIZE).obs)
    assert feat.abs().max() < 1.0
    assert mod.critic.encoder.head.tanh and mod.actor_encoder.head.tanh


def test_identity_with_several_critic_views_is_refused() -> None:
    with pytest.raises(ValueError, match="identical"):
        SACModule(obs_shape=(9, SIZE, SIZE), action_dim=2,
                  hp=SACHyper(hidden_dim=32, augment="identity", crop_size=SIZE, critic_views=2))
