"""SACModule: gradient routing of each loss, the order of the steps, update frequencies, EMA
arithmetic, finiteness, and that the S2R loss gets the critic's target encoder."""

from __future__ import annotations

import copy
from typing import Any

import pytest
import torch
from helpers import perturb, random_batch
from s2r_lightning.callbacks import TargetEMA, soft_update
from torch import nn

from s2r_lightning.hyper import SACHyper
from s2r_lightning.losses.base import AuxBatch
from s2r_lightning.losses.s2r import MCEBLoss
from s2r_lightning.metrics_log import NonFiniteLossError
from s2r_lightning.module import SACModule


def make_module(aux: bool = False, **kw) -> SACModule:
    hp = SACHyper(hidden_dim=32, crop_size=20, **kw)
    a = MCEBLoss(feature_dim=50, action_dim=2, hidden_dim=32, latent_dim=16) if aux else None
    return SACModule(obs_shape=(9, 24, 24), action_dim=2, hp=hp, aux=a)


def param_groups(m: SACModule) -> dict[str, list[nn.Parameter]]:
    groups = {
        "convs": list(m.critic.encoder.convs.parameters()),
        "critic_head": list(m.critic.encoder.head.parameters()),
        "critic_q": list(m.critic.q.parameters()),
        "actor": list(m.actor.parameters()),
        "actor_head": list(m.actor_encoder.head.parameters()),
        "log_alpha": [m.log_alpha],
        "target": list(m.critic_target.parameters()),
    }
    if m.aux is not None:
        tgt = {id(p) for _, t in m.aux.ema_pairs() for p in t.parameters()}
        groups["aux"] = [p for p in m.aux.parameters() if id(p) not in tgt]
        groups["aux_target"] = [p for p in m.aux.parameters() if id(p) in tgt]
    return groups


def record_routing(m: SACModule, batch: Any = None) -> dict[str, set[str]]:
    """Backprop each loss alone (grads cleared before each, no step) and note which groups got
    gradient (on `batch`, a random pixel batch by default)."""
    groups = param_groups(m)
    seen: dict[str, set[str]] = {}

    def observe(name: str, loss: torch.Tensor) -> None:
        for p in m.parameters():
            p.grad = None
        loss.backward()
        seen[name] = {
            g
            for g, ps in groups.items()
            if any(p.grad is not None and p.grad.abs().sum() > 0 for p in ps)
        }
        for p in m.parameters():
            p.grad = None

    m.on_loss, m.apply_steps = observe, False
    m.update(random_batch() if batch is None else batch)
    return seen


def test_gradient_routing_rad() -> None:
    seen = record_routing(make_module())
    assert seen["critic_loss"] == {"convs", "critic_head", "critic_q"}
    assert seen["actor_loss"] == {"actor", "actor_head"}  # never the encoder, never the critic
    assert seen["alpha_loss"] == {"log_alpha"}


def test_gradient_routing_s2r() -> None:
    seen = record_routing(make_module(aux=True))
    assert seen["critic_loss"] == {"convs", "critic_head", "critic_q"}
    assert seen["actor_loss"] == {"actor", "actor_head"}
    # The S2R loss moves the online encoder and its own networks, never a target or the actor.
    assert seen["aux_loss"] == {"convs", "critic_head", "aux"}


def _baseline_module(name: str) -> SACModule:
    from s2r_lightning.losses.curl import CURLLoss
    from s2r_lightning.losses.dbc import DBCLoss
    from s2r_lightning.losses.sac_ae import SACAELoss

    if name == "curl":
        return SACModule(obs_shape=(9, 24, 24), action_dim=2, hp=SACHyper(hidden_dim=32, crop_size=20), aux=CURLLoss(50))
    hp = SACHyper(hidden_dim=32, augment="identity", crop_size=24, feature_tanh=name == "sac_ae")
    aux = SACAELoss((9, 24, 24), feature_dim=50) if name == "sac_ae" else DBCLoss(50, 2, hidden_dim=16)
    return SACModule(obs_shape=(9, 24, 24), action_dim=2, hp=hp, aux=aux)


@pytest.mark.parametrize("name", ["curl", "sac_ae", "dbc"])
def test_gradient_routing_of_each_baseline(name: str) -> None:
    """In the whole module: the aux loss moves the online encoder and the aux's own networks,
    never a target, the actor or the Q heads; the RL losses route as for RAD."""
    seen = record_routing(_baseline_module(name))
    assert seen["critic_loss"] == {"convs", "critic_head", "critic_q"}
    assert seen["actor_loss"] == {"actor", "actor_head"}
    assert seen["alpha_loss"] == {"log_alpha"}
    assert seen["aux_loss"] == {"convs", "critic_head", "aux"}


def test_curl_double_step_moves_the_encoder_twice_on_one_gradient() -> None:
    """encoder_double_step (CURL's original): one more Adam step of the encoder per aux update,
    on the same gradient; W and everything else as with the single step."""
    from s2r_lightning.losses.curl import CURLLoss

    torch.manual_seed(0)
    single = _baseline_module("curl")
    double = SACModule(obs_shape=(9, 24, 24), action_dim=2, hp=single.hp, aux=CURLLoss(50, encoder_double_step=True))
    double.load_state_dict(single.state_dict())
    assert len(single.configure_optimizers()) == 4 and len(double.configure_optimizers()) == 5
    for m in (single, double):
        torch.manual_seed(1)
        m.update(random_batch())
    extra = double._optimizers()[4]
    # The extra Adam took exactly one step, over the encoder only, and on the aux gradient: its
    # first step is lr * g / (|g| + eps) per weight (bias-corrected moments of one gradient).
    enc = list(double.critic.encoder.parameters())
    assert [p for g in extra.param_groups for p in g["params"]] == enc
    assert all(int(extra.state[p]["step"]) == 1 for p in enc)
    w = next(p for p in enc if p.dim() == 4)
    g = extra.state[w]["exp_avg"] / (1 - 0.9)  # = the gradient it stepped on
    expected = single.critic.encoder.convs.net[0].weight.detach() - 1e-3 * g / (g.abs() + 1e-8)
    torch.testing.assert_close(w.detach(), expected, rtol=1e-4, atol=1e-6)
    # W (the aux's own parameter) moved identically: it is not in the extra optimiser
    torch.testing.assert_close(double.aux.W.detach(), single.aux.W.detach())


def test_state_sac_routing() -> None:
    m = SACModule(obs_shape=(5,), action_dim=2, hp=SACHyper(hidden_dim=16, augment="identity"))
    groups = param_groups(m)
    assert groups["convs"] == [] and groups["critic_head"] == []
    b = random_batch()
    state = torch.rand(8, 5)
    batch = type(b)(obs=state, action=b.action, reward=b.reward, next_obs=torch.rand(8, 5),
                    not_done=b.not_done, discount=b.discount)
    seen = record_routing(m, batch)
    # no encoder: the critic loss moves the Q heads only, the actor loss the actor only
    assert seen["critic_loss"] == {"critic_q"}
    assert seen["actor_loss"] == {"actor"}
    assert seen["alpha_loss"] == {"log_alpha"}
    assert m.counters.updates == 1


def test_actor_update_frequency_and_counter() -> None:
    m = make_module()
    actor_before = [p.detach().clone() for p in m.actor.parameters()]
    keys = []
    for i in range(4):
        metrics = m.update(random_batch(seed=i))
        keys.append("train/actor_loss" in metrics)
    assert keys == [True, False, True, False]  # every actor_update_freq=2 updates, from the first
    assert m.counters.updates == 4
    assert any(
        not torch.equal(a, b) for a, b in zip(actor_before, m.actor.parameters(), strict=True)
    )


def test_targets_are_not_moved_by_an_update() -> None:
    """(Their EMA steps are the target-EMA callback's: test_target_ema_callback_taus_and_frequency.)"""
    m = make_module()
    before = [p.detach().clone() for p in m.critic_target.parameters()]
    m.update(random_batch())
    assert all(torch.equal(a, b) for a, b in zip(before, m.critic_target.parameters(), strict=True))


def test_soft_update_arithmetic() -> None:
    online, target = nn.Linear(3, 2), nn.Linear(3, 2)
    o = [p.detach().clone() for p in online.parameters()]
    t = [p.detach().clone() for p in target.parameters()]
    soft_update(online, target, 0.25)
    for pt, po, p in zip(t, o, target.parameters(), strict=True):
        torch.testing.assert_close(p, 0.25 * po + 0.75 * pt)


class _FakeModule:
    def __init__(self, m: SACModule) -> None:
        self.critic, self.critic_target, self.aux, self.counters = (
            m.critic,
            m.critic_target,
            m.aux,
            m.counters,
        )


def test_target_ema_callback_taus_and_frequency() -> None:
    m = make_module(aux=True)
    with torch.no_grad():
        for p in m.critic.parameters():
            p.add_(1.0)
        for online, _ in m.aux.ema_pairs():
            for p in online.parameters():
                p.add_(1.0)
    cb = TargetEMA(critic_tau=0.01, encoder_tau=0.05, every=2)
    q_t = [p.detach().clone() for p in m.critic_target.q.parameters()]
    e_t = [p.detach().clone() for p in m.critic_target.encoder.parameters()]
    a_t = [p.detach().clone() for _, t in m.aux.ema_pairs() for p in t.parameters()]
    fake = _FakeModule(m)
    m.counters.updates = 2  # the update just made had index 1: not a target step
    cb.on_train_batch_end(None, fake, None, None, 0)
    assert all(torch.equal(a, b) for a, b in zip(q_t, m.critic_target.q.parameters(), strict=True))
    m.counters.updates = 3  # index 2: a target step
    cb.on_train_batch_end(None, fake, None, None, 0)
    for old, new, on in zip(
        q_t, m.critic_target.q.parameters(), m.critic.q.parameters(), strict=True
    ):
        torch.testing.assert_close(new, old + 0.01 * (on - old))
    for old, new, on in zip(
        e_t, m.critic_target.encoder.parameters(), m.critic.encoder.parameters(), strict=True
    ):
        torch.testing.assert_close(new, old + 0.05 * (on - old))
    aux_targets = [p for _, t in m.aux.ema_pairs() for p in t.parameters()]
    aux_online = [p for o, _ in m.aux.ema_pairs() for p in o.parameters()]
    for old, new, on in zip(a_t, aux_targets, aux_online, strict=True):
        torch.testing.assert_close(new, old + 0.05 * (on - old))


def test_non_finite_loss_is_reported_with_name_and_step() -> None:
    m = make_module()
    b = random_batch()
    m.counters.env_steps = 1234
    bad = type(b)(
        obs=b.obs,
        action=b.action,
        reward=b.reward * float("nan"),
        next_obs=b.next_obs,
        not_done=b.not_done,
        discount=b.discount,
    )
    m.metrics.add(m.update(bad))
    with pytest.raises(NonFiniteLossError, match=r"non-finite critic_loss at env step 1234"):
        m.check_finite()


def test_act_shapes_and_bounds() -> None:
    m = make_module()
    obs = random_batch().obs
    a1 = m.act(obs[0], deterministic=True)
    assert a1.shape == (2,)
    a = m.act(obs, deterministic=False)
    assert a.shape == (8, 2) and a.abs().max() <= 1.0
    torch.testing.assert_close(m.act(obs[0], deterministic=True), a1)  # deterministic = mean action


def test_encoder_gradient_norms_are_logged_per_loss() -> None:
    m = make_module(aux=True)
    seen: dict[str, torch.Tensor] = {}
    encoder = list(m.critic.encoder.parameters())

    def observe(name: str, loss: torch.Tensor) -> None:
        if name not in ("critic_loss", "aux_loss"):  # the losses that reach the encoder
            return
        # the norm the update reports is that of this loss's own encoder gradient
        grads = torch.autograd.grad(loss, encoder, retain_graph=True, allow_unused=True)
        seen[name] = torch.cat([g.flatten() for g in grads if g is not None]).norm()

    m.on_loss = observe
    metrics = m.update(random_batch())
    torch.testing.assert_close(metrics["train/encoder_grad_norm"], seen["critic_loss"])
    torch.testing.assert_close(metrics["train/aux_encoder_grad_norm"], seen["aux_loss"])
    assert metrics["train/encoder_grad_norm"] > 0 and metrics["train/aux_encoder_grad_norm"] > 0
    state = SACModule(obs_shape=(5,), action_dim=2, hp=SACHyper(hidden_dim=16, augment="identity"))
    b = random_batch()
    s = torch.rand(8, 5)
    out = state.update(type(b)(obs=s, action=b.action, reward=b.reward, next_obs=s, not_done=b.not_done,
                               discount=b.discount))
    assert "train/encoder_grad_norm" not in out  # an identity encoder has no gradient
    assert "train/encoder_update_norm" not in out


@pytest.mark.parametrize("aux", ["s2r", "curl"])
def test_encoder_update_norms_are_the_parameter_change_of_each_step(aux: str) -> None:
    # Each loss's update norm is how far its own optimiser step(s) moved the shared encoder;
    # CURL's second encoder step (a second Adam on the same gradient) counts with the first
    from s2r_lightning.losses.curl import CURLLoss

    if aux == "curl":
        m = SACModule(obs_shape=(9, 24, 24), action_dim=2, hp=SACHyper(hidden_dim=32, crop_size=20), aux=CURLLoss(50, encoder_double_step=True))
        assert m.aux.extra_encoder_steps == 1
    else:
        m = make_module(aux=True)
    encoder = list(m.critic.encoder.parameters())
    snapshots: dict[str, list[torch.Tensor]] = {}
    last: list[str] = []

    def observe(name: str, loss: torch.Tensor) -> None:
        if last:  # the previous loss's steps are done: the encoder as they left it
            snapshots[f"after_{last[-1]}"] = [p.detach().clone() for p in encoder]
        snapshots[f"before_{name}"] = [p.detach().clone() for p in encoder]
        last.append(name)

    m.on_loss = observe
    metrics = m.update(random_batch())
    after_aux = [p.detach().clone() for p in encoder]
    assert last[0] == "critic_loss" and last[-1] == "aux_loss"

    def moved(a: list[torch.Tensor], b: list[torch.Tensor]) -> torch.Tensor:
        return torch.cat([(y - x).flatten() for x, y in zip(a, b, strict=True)]).norm()

    torch.testing.assert_close(metrics["train/encoder_update_norm"],
                               moved(snapshots["before_critic_loss"], snapshots["after_critic_loss"]))
    torch.testing.assert_close(metrics["train/aux_encoder_update_norm"], moved(snapshots["before_aux_loss"], after_aux))
    assert metrics["train/encoder_update_norm"] > 0 and metrics["train/aux_encoder_update_norm"] > 0


def test_multi_view_loss_refuses_identity_augmentation() -> None:
    hp = SACHyper(hidden_dim=32, crop_size=24, augment="identity")
    aux = MCEBLoss(feature_dim=50, action_dim=2, hidden_dim=32, latent_dim=16)
    with pytest.raises(ValueError, match="augment='identity'.*every view would be identical"):
        SACModule(obs_shape=(9, 24, 24), action_dim=2, hp=hp, aux=aux)


# ----------------------------------------------------------------------------- step order
def step_order(m: SACModule, updates: int = 2) -> list[list[str]]:
    """The losses each update steps on, in the order it steps them."""
    order: list[list[str]] = []
    m.on_loss = lambda name, loss: order[-1].append(name)
    for i in range(updates):
        order.append([])
        m.update(random_batch(seed=i))
    return order


@pytest.mark.parametrize("name", ["rad", "s2r", "curl", "sac_ae"])
def test_the_aux_step_follows_the_actor_step(name: str) -> None:
    m = make_module(aux=name == "s2r") if name in ("rad", "s2r") else _baseline_module(name)
    aux = [] if name == "rad" else ["aux_loss"]
    assert step_order(m) == [["critic_loss", "actor_loss", "alpha_loss", *aux], ["critic_loss", *aux]]


def test_dbc_steps_its_aux_loss_between_the_critic_and_the_actor() -> None:
    """DBC's original update: critic, then the encoder / transition / reward-decoder step, then
    the actor and temperature (which read the encoder that step moved)."""
    m = _baseline_module("dbc")
    assert m.aux.steps_before_actor and not MCEBLoss.steps_before_actor
    assert step_order(m) == [["critic_loss", "aux_loss", "actor_loss", "alpha_loss"], ["critic_loss", "aux_loss"]]


# ----------------------------------------------------------------------------- S2R targets
def test_s2r_targets_come_from_the_critics_target_encoder() -> None:
    """With critic_target moved away from the critic, the S2R loss of an update is the one
    computed with the target encoder rho_bar; with the online encoder in its place it is not."""
    torch.manual_seed(0)
    m = make_module(aux=True)
    perturb(m.critic_target, 3)
    seen: dict = {}

    def snapshot(aux: nn.Module, args: tuple) -> None:
        # everything the aux loss depends on, as it is when the update calls it
        b = args[0]
        seen["batch"] = AuxBatch(views=b.views.clone(), next_views=b.next_views.clone(), action=b.action.clone(),
                                 reward=b.reward.clone(), not_done=b.not_done.clone(), target_next_feat=None)
        seen["rng"] = torch.get_rng_state()
        seen["aux"] = copy.deepcopy(aux)
        seen["online"] = copy.deepcopy(m.critic.encoder)
        seen["target"] = copy.deepcopy(m.critic_target.encoder)

    m.aux.register_forward_pre_hook(snapshot)
    losses: dict[str, torch.Tensor] = {}
    m.on_loss = lambda name, loss: losses.__setitem__(name, loss.detach())
    metrics = m.update(random_batch())

    def by_hand(target_encoder: nn.Module) -> tuple[torch.Tensor, torch.Tensor]:
        torch.set_rng_state(seen["rng"])  # the update's reparameterisation noise
        with torch.no_grad():  # values only
            loss, mets = seen["aux"].forward(seen["batch"], seen["online"], target_encoder)
        return loss, mets["train/s2r/joint_nll"]

    loss, joint_nll = by_hand(seen["target"])
    torch.testing.assert_close(losses["aux_loss"], loss)
    torch.testing.assert_close(metrics["train/s2r/joint_nll"], joint_nll)
    mutant_loss, mutant_nll = by_hand(seen["online"])
    assert abs(float(mutant_nll) - float(joint_nll)) > 1e-3
    assert abs(float(mutant_loss) - float(loss)) > 1e-3


def test_restored_metric_sums_join_the_module_on_its_device_at_train_start() -> None:
    # a resume restores the partial sums on the CPU before Lightning moves the module to its GPU;
    # here the module's device is the meta device (data-free), its losses' device on a GPU
    m = make_module()
    state = {"sums": {"train/critic_loss": torch.tensor(2.0)}, "counts": {"train/critic_loss": 1},
             "first_bad": {"critic_loss": torch.tensor(-1)}}
    m.on_load_checkpoint({"metric_sums": state})
    m._device = torch.device("meta")
    m.on_train_start()
    m.metrics.add({"train/actor_loss": torch.ones((), device="meta")})
    m.metrics.watch("actor_loss", torch.ones((), device="meta"), env_step=8)
    st = m.metrics.state_dict()
    devices = {t.device.type for t in [*st["sums"].values(), *st["first_bad"].values()]}
    assert devices == {"meta"}  # one device: flush stacks them


def test_a_resume_with_another_number_of_ranks_is_refused() -> None:
    from types import SimpleNamespace

    from s2r_lightning.errors import ConfigError

    m = make_module()
    saved = {"counters": {"env_steps": 800, "policy_steps": 100, "updates": 50, "episodes": 1, "world_size": 2}}
    m._trainer = SimpleNamespace(world_size=1)  # type: ignore[assignment]
    with pytest.raises(ConfigError, match=r"^resume: the checkpoint was written by 2 process\(es\) and this run has 1; allowed"):
        m.on_load_checkpoint(saved)
    assert m.counters.env_steps == 0  # nothing restored
    m._trainer = SimpleNamespace(world_size=2)  # type: ignore[assignment]
    m.on_load_checkpoint(saved)
    assert m.counters.env_steps == 800
    fresh = make_module()  # no trainer (evaluate, export): read as it is, whatever its world size
    fresh._trainer = None
    fresh.on_load_checkpoint(saved)
    assert (fresh.counters.env_steps, fresh.counters.world_size) == (800, 2)


@pytest.mark.parametrize(("aux", "critic_views", "target_views"), [("s2r", 1, 3), ("s2r", 3, 1), ("curl", 1, 3)])
def test_an_aux_loss_gets_its_own_views_when_drq_draws_more(aux: str, critic_views: int, target_views: int) -> None:
    """S2R (2 views) or CURL (2) beside DrQ's M / K > 2: the module draws max(...) views per
    sample, the RL losses use theirs, the aux its first n_views."""
    from s2r_lightning.losses.curl import CURLLoss

    loss = MCEBLoss(feature_dim=50, action_dim=2, hidden_dim=32, latent_dim=16) if aux == "s2r" else CURLLoss(50)
    hp = SACHyper(hidden_dim=32, crop_size=20, critic_views=critic_views, target_views=target_views)
    m = SACModule(obs_shape=(9, 24, 24), action_dim=2, hp=hp, aux=loss)
    assert m.n_views == 3 and loss.n_views == 2
    seen: list[tuple[int, ...]] = []
    forward = loss.forward
    loss.forward = lambda batch, *a, **k: (seen.append(tuple(batch.views.shape)), forward(batch, *a, **k))[1]  # type: ignore[method-assign]
    metrics = m.update(random_batch(8, size=24))
    assert seen == [(2, 8, 9, 20, 20)]
    assert all(torch.isfinite(v).all() for v in metrics.values())
