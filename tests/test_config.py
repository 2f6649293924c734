"""Config groups compose and instantiate; bad input is one clear line, exit 2, nothing on disk."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from helpers import compose_cfg
from hydra import compose, initialize_config_dir

from s2r_lightning import build
from s2r_lightning.config import CONF_DIR, ConfigError, group_options, validate
from s2r_lightning.hyper import SACHyper
from s2r_lightning.losses import registry
from s2r_lightning.module import SACModule

ENV = {**os.environ, "HYDRA_FULL_ERROR": "0"}


def run_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "s2r_lightning.train", *args], cwd=cwd, env=ENV,
        capture_output=True, text=True, timeout=300,
    )


@pytest.mark.parametrize("group", ["task", "agent", "setting", "trainer", "logger", "preset"])
def test_every_group_option_composes_and_validates(group: str) -> None:
    options = group_options(group)
    assert options, group
    for option in options:
        if group == "task" and option == "generic":
            cfg = compose_cfg(["task=hopper_stand"])
            assert cfg.task.name == "hopper_stand"
        else:
            cfg = compose_cfg([f"{group}={option}"])
        validate(cfg)


#: each shipped agent's aux loss and the views of each transition it draws (the aux's N, DrQ's K / M)
AGENT_VIEWS = {
    "curl": ("curl", 2), "dbc": ("dbc", 1), "drq": ("none", 2), "pixel_sac": ("none", 1), "rad": ("none", 1),
    "rad_translate": ("none", 1), "s2r": ("s2r", 2), "s2r_beta_fixed": ("s2r", 2), "s2r_ceb": ("s2r", 1),
    "s2r_ema_targets": ("s2r", 2), "s2r_mib": ("s2r", 2), "s2r_predict_latent": ("s2r", 2),
    "s2r_predict_reward": ("s2r", 2), "s2r_views3": ("s2r", 3), "s2r_views4": ("s2r", 4), "sac_ae": ("sac_ae", 1),
    "state_sac": ("none", 1),
}


def test_every_shipped_agent_is_listed() -> None:
    assert set(group_options("agent")) == set(AGENT_VIEWS)


@pytest.mark.parametrize("agent", group_options("agent"))
def test_every_agent_instantiates(agent: str) -> None:
    cfg = compose_cfg([f"agent={agent}", "agent.hidden_dim=16"])
    obs_shape = (5,) if cfg.agent.obs == "state" else (9, build.render_size(cfg), build.render_size(cfg))
    module = build.module(cfg, obs_shape=obs_shape, action_dim=2)
    assert isinstance(module, SACModule)
    aux_name, views = AGENT_VIEWS[agent]
    aux = module.aux
    assert cfg.agent.aux.name == aux_name and (aux is None) == (aux_name == "none")
    if aux is not None:
        assert type(aux) is registry.entry(aux_name).loss
    assert module.n_views == views


def test_sachyper_defaults_are_the_yaml_values() -> None:
    """SACHyper's defaults (for direct construction: tests, notebooks) are conf/agent/_base.yaml's,
    and its aux optimiser settings those of every aux loss's agent file: the YAML stays the source."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        base = compose(config_name="train", overrides=["agent=_base"])  # the file every agent builds on
    assert build.hyper(base) == SACHyper()
    for name in registry.names()[1:]:
        aux = compose_cfg([f"agent={name}"]).agent.aux
        assert (aux.lr, aux.beta1) == (SACHyper.aux_lr, SACHyper.aux_beta), name


def test_task_defaults_follow_the_reference() -> None:
    expected = {"cartpole_swingup": 8, "cup_catch": 4, "cheetah_run": 4, "finger_spin": 2,
                "reacher_easy": 4, "walker_walk": 2, "walker_run": 2}
    for task, repeat in expected.items():
        cfg = compose_cfg([f"task={task}"])
        assert cfg.task.action_repeat == repeat
        assert (cfg.env.image_size, cfg.agent.crop_size, cfg.env.frame_stack, cfg.env.episode_length) == (100, 84, 3, 1000)
    assert compose_cfg(["task=cheetah_run"]).task.critic_lr == pytest.approx(2e-4)
    from s2r_lightning.build import hyper

    # RAD's cheetah script lowers the actor's learning rate with the critic's; other tasks keep 1e-3
    cheetah, cup = hyper(compose_cfg(["task=cheetah_run"])), hyper(compose_cfg(["task=cup_catch"]))
    assert (cheetah.actor_lr, cheetah.critic_lr) == (pytest.approx(2e-4), pytest.approx(2e-4))
    assert (cup.actor_lr, cup.critic_lr) == (pytest.approx(1e-3), pytest.approx(1e-3))
    assert compose_cfg([]).agent.name == "s2r" and compose_cfg([]).task.name == "cup_catch"


def test_rad_translate_renders_at_the_canvas_and_pastes_its_centre() -> None:
    # RAD's code for translate renders at --image_size (108) and pastes the centre
    # --pre_transform_image_size (100) of it: the agent sees 100/108 of the field of view
    cfg = compose_cfg(["agent=rad_translate"])
    validate(cfg)
    hp = build.hyper(cfg)
    assert (build.render_size(cfg), hp.translate_size, hp.crop_size, hp.share_next_crop) == (108, 100, 108, True)
    module = build.module(compose_cfg(["agent=rad_translate", "agent.hidden_dim=16"]), obs_shape=(9, 108, 108), action_dim=2)
    obs = torch.randint(1, 256, (9, 108, 108), dtype=torch.uint8)
    border = obs.clone()
    border[:, 4:104, 4:104] = 0  # only the frame's border differs: the policy never sees it
    assert torch.equal(module.act(obs, deterministic=True), module.act(obs - border, deterministic=True))
    assert build.hyper(compose_cfg(["agent=rad"])).translate_size is None


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        (["seed=abc"], "seed"),
        (["steps=-5"], "steps"),
        (["replay.storage=tape"], "replay.storage"),
        (["agent.augment=blur"], "agent.augment"),
        (["agent.crop_size=120"], "agent.crop_size"),
        (["agent=s2r", "agent.aux.n_views=1"], "agent.aux.n_views"),
        (["agent=s2r_ceb", "agent.aux.n_views=2"], "agent.aux.n_views"),
        (["agent.aux.objective=vib"], "agent.aux.objective"),
        (["setting=image", "setting.background.source_dir=/nonexistent/dir"], "setting.background.source_dir"),
        (["agent=state_sac", "setting=video"], "setting"),
        (["agent=s2r", "agent.augment=identity"], "agent.augment"),
        (["agent.aux.targets=online"], "agent.aux.targets"),
        (["trainer.precision=16-mixed"], "trainer.precision"),
        (["trainer.channels_last=maybe"], "trainer.channels_last"),
        (["trainer.compile=fast"], "trainer.compile"),
        (["trainer.strategy=ddp_spawn"], "trainer.strategy"),
        (["trainer.strategy=fsdp"], "trainer.strategy"),
        (["trainer.compile=false"], "trainer.compile"),  # the mode is a word: off, not false
        (["task=cheetah_run", "task.actor_lr=-1"], "task.actor_lr"),
        (["agent=curl", "agent.augment=identity"], "agent.augment"),
        (["agent=curl", "agent.aux.encoder_double_step=2"], "agent.aux.encoder_double_step"),
        (["agent=sac_ae", "agent.aux.bits=9"], "agent.aux.bits"),
        (["agent=sac_ae", "agent.aux.latent_lambda=-1e-6"], "agent.aux.latent_lambda"),
        (["agent=dbc", "agent.aux.transition=ensemble"], "agent.aux.transition"),
        (["agent=dbc", "agent.aux.bisim_coef=-0.5"], "agent.aux.bisim_coef"),
        (["agent=dbc", "replay.n_step=3"], "replay.n_step"),
        (["agent=dbc", "agent.discount=1.0"], "agent.discount"),  # legal for SAC, not for the bisimulation metric
        (["agent=drq", "agent.obs=state"], "agent.critic_views"),  # a state has one view
        (["agent=state_sac", "agent.target_views=2"], "agent.target_views"),
        (["agent=rad", "replay.n_step=3", "agent.init_steps=2"], "agent.init_steps"),  # no 3-step transition yet
        (["agent=curl", "agent.batch_size=1"], "agent.batch_size"),  # no negatives
        (["env.camera_id=-1"], "env.camera_id"),
        (["task=cartpole_balance", "env.episode_length=4"], "env.episode_length"),  # the domain's repeat, 8
        (["agent=s2r", "replay.n_step=3"], "replay.n_step"),
        (["agent=drq", "agent.target_views=0"], "agent.target_views"),
        (["agent=drq", "agent.augment=identity"], "agent.critic_views"),
        (["agent=drq", "agent.shift_pad=-1"], "agent.shift_pad"),
        (["agent.feature_tanh=yes"], "agent.feature_tanh"),
        (["agent=rad_translate", "agent.translate_size=120"], "agent.translate_size"),
        (["agent=rad_translate", "agent.crop_size=96"], "agent.crop_size"),
        (["agent=state_sac", "agent.aux.name=curl"], "agent.aux.name"),
        (["trainer.accelerator=tpu"], "trainer.accelerator"),
    ],
)
def test_validate_names_the_key(overrides: list[str], key: str) -> None:
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        validate(compose_cfg(overrides))


@pytest.mark.parametrize(
    "overrides",
    [
        ["agent=s2r_ceb", "agent.augment=identity"],  # one view: CEB needs no augmentation
        ["agent=rad", "replay.n_step=3", "agent.init_steps=3"],
        ["agent=s2r", "agent.target_views=3"],  # S2R beside DrQ's K: the aux takes its first 2
        ["task=cartpole_balance", "env.episode_length=8"],
    ],
)
def test_validate_lets_through_what_runs(overrides: list[str]) -> None:
    validate(compose_cfg(overrides))


@pytest.mark.parametrize(
    ("args", "must_name", "allowed"),
    [
        (["task=nope_task"], "task", "cup_catch"),
        (["agent=nope"], "agent", "state_sac"),
        (["setting=foggy"], "setting", "video"),
        (["seed=abc"], "seed", "integer"),
        (["setting=image", "setting.background.source_dir=/nonexistent/bg"], "setting.background.source_dir", "directory"),
    ],
)
def test_cli_bad_input_is_one_line_exit_2_and_leaves_nothing(tmp_path: Path, args: list[str], must_name: str, allowed: str) -> None:
    run_dir = tmp_path / "run"
    proc = run_cli(*args, f"run_dir={run_dir}", "logger.progress=false", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, proc.stderr
    assert must_name in lines[0] and allowed in lines[0]
    assert not run_dir.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no stray log or output folders


@pytest.mark.skipif(torch.cuda.is_available(), reason="a machine with a CUDA GPU accepts the request")
def test_a_gpu_run_on_a_machine_without_one_is_one_line_and_leaves_nothing(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    proc = run_cli("trainer.accelerator=gpu", "steps=8", f"run_dir={run_dir}", "logger.progress=false", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    errors = [ln for ln in proc.stderr.strip().splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "no CUDA GPU; allowed here: auto, cpu" in errors[0], proc.stderr
    assert "Traceback" not in proc.stderr and not run_dir.exists()


def test_empty_background_dir_is_refused(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ConfigError, match=r"setting\.background\.source_dir.*no \.mp4/\.avi/\.gif"):
        validate(compose_cfg(["setting=video", f"setting.background.source_dir={empty}"]))


def test_cfg_job_prints_resolved_config_without_running(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    proc = run_cli("task=walker_walk", "agent=rad", "setting=image", f"run_dir={run_dir}", "--cfg", "job", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "name: walker_walk" in proc.stdout and "name: rad" in proc.stdout and "kind: image" in proc.stdout
    assert "action_repeat: 2" in proc.stdout
    assert not run_dir.exists()


def test_existing_run_dir_is_refused(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    (run_dir / "checkpoints").mkdir(parents=True)
    (run_dir / "config.yaml").write_text("seed: 1\n")
    (run_dir / "checkpoints" / "step_000000080.ckpt").write_bytes(b"x")
    proc = run_cli(f"run_dir={run_dir}", "logger.progress=false", cwd=tmp_path)
    assert proc.returncode == 2
    assert "already holds a run" in proc.stderr and "resume=last" in proc.stderr and "resume=auto" in proc.stderr
    assert (run_dir / "config.yaml").read_text() == "seed: 1\n"  # untouched


@pytest.mark.parametrize(
    ("args", "actor_lr", "critic_lr"),
    [(["task=cheetah_run", "agent=rad"], 2e-4, 2e-4),  # RAD's cheetah script
     (["task=cheetah_run", "agent=s2r"], 2e-4, 2e-4),
     (["task=cheetah_run", "agent=curl"], 2e-4, 2e-4),
     (["task=cheetah_run", "agent=s2r_ceb"], 2e-4, 2e-4),  # ablations inherit S2R's settings
     (["task=cheetah_run", "agent=drq"], 1e-3, 1e-3),  # one lr for every task in DrQ's config
     (["task=cheetah_run", "agent=sac_ae"], 1e-3, 1e-3),
     (["task=cheetah_run", "agent=dbc"], 1e-3, 1e-3),
     (["task=cartpole_swingup", "agent=rad"], 1e-3, 1e-3),
     (["task=cheetah_run", "agent=rad", "agent.actor_lr=5e-4"], 5e-4, 2e-4),  # the command line wins
     (["task=cheetah_run", "agent=s2r", "agent.critic_lr=3e-3"], 2e-4, 3e-3)],
)
def test_a_tasks_lr_reaches_only_the_agents_that_opt_in(args: list[str], actor_lr: float, critic_lr: float) -> None:
    from s2r_lightning import build

    hp = build.hyper(compose_cfg(args))
    assert (hp.actor_lr, hp.critic_lr) == pytest.approx((actor_lr, critic_lr))


def test_a_smoke_run_keeps_out_of_the_real_runs_folder() -> None:
    from omegaconf import OmegaConf

    real = OmegaConf.to_container(compose_cfg(["task=cup_catch", "seed=2"]), resolve=True)["run_dir"]
    smoke = OmegaConf.to_container(compose_cfg(["task=cup_catch", "seed=2", "preset=smoke"]), resolve=True)["run_dir"]
    assert real == "runs/cup_catch/s2r/default/seed_2" and smoke == "runs/smoke/cup_catch/s2r/default/seed_2"
    assert OmegaConf.to_container(compose_cfg(["preset=smoke", "run_dir=/tmp/mine"]))["run_dir"] == "/tmp/mine"
