"""The typed schema (s2r_lightning/schema.py): every config file composes onto it, a wrong type or an
unknown key fails while the config is composed (one line, exit 2, also for `--cfg job`), valid
overrides keep working; --help and tab completion offer no internal choices."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
import typing
from pathlib import Path

import pytest
from helpers import compose_cfg
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import MISSING, OmegaConf

from s2r_lightning import schema
from s2r_lightning.config import (
    CONF_DIR,
    GROUPS,
    ConfigError,
    group_options,
    help_text,
    validate,
    without_internal_options,
)
from s2r_lightning.losses import registry

ENV = {**os.environ, "HYDRA_FULL_ERROR": "0", "OMP_NUM_THREADS": "1"}


def run_cli(*args: str, cwd: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "s2r_lightning.train", *args], cwd=cwd, env=env or ENV,
                          capture_output=True, text=True, timeout=300)


def one_error_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), text
    return lines[0]


# ----------------------------------------------------------------------------- composition
@pytest.mark.parametrize("group", GROUPS)
def test_every_group_option_composes_onto_the_schema(group: str) -> None:
    for option in group_options(group):
        cfg = compose_cfg(["task=hopper_stand"] if (group, option) == ("task", "generic") else [f"{group}={option}"])
        assert OmegaConf.get_type(cfg) is schema.TrainSchema
        assert OmegaConf.get_type(cfg.agent) is schema.AgentSchema and OmegaConf.get_type(cfg.task) is schema.TaskSchema
        aux = registry.schemas().get(cfg.agent.aux.name)
        if aux is not None:  # the agent file merges its aux schema in: aux's keys are typed and closed
            assert OmegaConf.get_type(cfg.agent.aux) is aux
        # the schema holds no values: the files set every key of it
        assert OmegaConf.missing_keys(cfg) == set(), (group, option)
        validate(cfg)


@pytest.mark.parametrize("agent", group_options("agent"))
def test_every_agent_types_its_aux_keys(agent: str) -> None:
    cfg = compose_cfg([f"agent={agent}"])
    name = cfg.agent.aux.name
    assert name in registry.names(), f"agent={agent}: no auxiliary loss registers {name!r} (losses/registry.py)"
    if name != registry.NONE:
        keys = {f.name for f in dataclasses.fields(registry.entry(name).schema)}
        assert set(cfg.agent.aux) == keys  # no schema key the YAML lacks, no YAML key left untyped


#: schema fields that stay null / empty where no file sets them (optional blocks, "not set")
OPTIONAL = {("TaskSchema", "action_repeat"), ("TaskSchema", "critic_lr"), ("TaskSchema", "actor_lr"),
            ("SettingSchema", "background"), ("LoggerSchema", "wandb"), ("AgentSchema", "aux"),
            ("TrainSchema", "preset")}


def _schema_classes() -> list[type]:
    """TrainSchema, every aux schema, and every dataclass below them."""
    todo, seen = [schema.TrainSchema, *registry.schemas().values()], []
    while todo:
        cls = todo.pop()
        if cls in seen:
            continue
        seen.append(cls)
        for hint in typing.get_type_hints(cls).values():
            todo += [t for t in (hint, *typing.get_args(hint), *(a for t in typing.get_args(hint) for a in typing.get_args(t)))
                     if dataclasses.is_dataclass(t)]
    return seen


def test_the_schema_restates_no_default() -> None:
    """The YAML files are the one place a default lives: every schema field is MISSING, or
    null / empty for the optional ones."""
    for cls in _schema_classes():
        for f in dataclasses.fields(cls):
            if f.default is dataclasses.MISSING and dataclasses.is_dataclass(f.default_factory):
                continue  # a section of its own: checked as a class of its own
            value = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
            if (cls.__name__, f.name) in OPTIONAL:
                assert value in (None, {}), f"{cls.__name__}.{f.name} = {value!r}"
            else:
                assert value == MISSING, f"{cls.__name__}.{f.name} = {value!r}: the YAML holds the default"


@pytest.mark.parametrize(
    ("cls", "path", "key"),
    [
        (schema.AgentSchema, "agent/_base.yaml", None),
        (schema.TaskSchema, "task/generic.yaml", None),
        (schema.SettingSchema, "setting/default.yaml", None),
        (schema.TrainerSchema, "trainer/default.yaml", None),
        (schema.LoggerSchema, "logger/default.yaml", None),
        *((registry.entry(name).schema, f"agent/{name}.yaml", "aux") for name in registry.names()[1:]),
    ],
)
def test_the_base_files_set_every_schema_key(cls: type, path: str, key: str | None) -> None:
    yaml = OmegaConf.to_container(OmegaConf.load(CONF_DIR / path))
    yaml.pop("defaults", None)
    yaml = yaml[key] if key else yaml
    ours = {f.name for f in dataclasses.fields(cls)}
    assert set(yaml) <= ours, f"{path} has keys {cls.__name__} lacks: {set(yaml) - ours}"
    unset = ours - set(yaml) - {"aux", "wandb"}  # agent.aux: its own file; logger/wandb.yaml's block
    assert not unset, f"{cls.__name__} has keys {path} does not set: {unset}"


def test_train_yaml_sets_every_top_level_key() -> None:
    yaml = OmegaConf.to_container(OmegaConf.load(CONF_DIR / "train.yaml"))
    assert yaml["defaults"][0] == schema.TRAIN_SCHEMA  # merged first: the YAML lands on the typed schema
    groups = {"task", "agent", "setting", "trainer", "logger", "preset"}  # their own files
    assert {f.name for f in dataclasses.fields(schema.TrainSchema)} - groups == set(yaml) - {"defaults", "hydra"}


@pytest.mark.parametrize(
    ("overrides", "key", "allowed"),
    [
        (["seed=abc"], "seed='abc'", "an integer"),
        (["steps=1.5"], "steps=1.5", "an integer"),
        (["agent.batch_size=big"], "agent.batch_size='big'", "an integer"),
        (["trainer.deterministic=maybe"], "trainer.deterministic='maybe'", "true or false"),
        (["trainer.channels_last=maybe"], "trainer.channels_last='maybe'", "true, false or null"),
        (["agent.feature_tanh=yes"], "agent.feature_tanh='yes'", "true or false"),  # OmegaConf would read true
        (["agent.share_next_crop=1"], "agent.share_next_crop=1", "true or false"),
        (["agent=curl", "agent.aux.encoder_double_step=2"], "agent.aux.encoder_double_step=2", "true or false"),
        (["agent=s2r", "agent.aux.n_views=two"], "agent.aux.n_views='two'", "an integer"),
        (["agent=s2r", "agent.aux.beta.start=abc"], "agent.aux.beta.start='abc'", "a number"),
        (["env.camera_id=abc"], "env.camera_id='abc'", "null or an integer"),
        (["seed=null"], "seed=null", "an integer"),
        (["task.actor_lr=fast"], "task.actor_lr='fast'", "null or a number"),
        (["agent.actor_lr=true"], "agent.actor_lr=true", "a number"),
        (["env=5"], "env=5", "a mapping of keys"),
    ],
)
def test_a_wrong_type_is_one_line_at_composition(overrides: list[str], key: str, allowed: str) -> None:
    with pytest.raises(ConfigError) as info:
        compose_cfg(overrides)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"{key} is invalid") and msg.endswith(f"allowed: {allowed}"), msg


def _raw_compose(overrides: list[str], conf_dir: Path = CONF_DIR):
    with initialize_config_dir(config_dir=str(conf_dir), version_base=None):
        return compose(config_name="train", overrides=overrides)


@pytest.mark.parametrize("override", ["seed=abc", "steps=1.5", "agent.batch_size=big", "trainer.deterministic=maybe"])
def test_the_schema_itself_refuses_them(override: str) -> None:
    """Without preprocess_argv: Hydra's composition fails, and composition_error makes it one line."""
    with pytest.raises(ConfigCompositionException) as info:
        _raw_compose([override])
    err = schema.composition_error(info.value)
    key = override.split("=")[0]
    assert isinstance(err, ConfigError) and str(err).startswith(f"{key}=") and "\n" not in str(err)


def test_a_typo_is_refused_with_a_suggestion() -> None:
    with pytest.raises(ConfigError, match=r"^agent\.bach_size is not a config key \(did you mean agent\.batch_size\?\)"):
        compose_cfg(["agent.bach_size=1"])
    with pytest.raises(ConfigError, match=r"^agent\.aux\.n_viewz is not a config key \(did you mean agent\.aux\.n_views\?\)"):
        compose_cfg(["agent=s2r", "agent.aux.n_viewz=3"])
    with pytest.raises(ConfigError, match=r"^agent\.aux\.n_views is not a config key"):  # rad has no aux keys
        compose_cfg(["agent=rad", "agent.aux.n_views=3"])
    with pytest.raises(ConfigError, match=r"^seed\.x is not a config key \(seed is an integer"):
        compose_cfg(["seed.x=1"])


def test_a_config_file_that_does_not_fit_is_named(tmp_path: Path) -> None:
    conf = tmp_path / "conf"
    shutil.copytree(CONF_DIR, conf)
    (conf / "agent" / "typo.yaml").write_text("defaults:\n  - _base\n  - _self_\nname: typo\nbach_size: 3\n")
    (conf / "agent" / "badtype.yaml").write_text("defaults:\n  - _base\n  - _self_\nname: badtype\nbatch_size: big\n")
    for agent, start in (("typo", "agent.bach_size is not a config key (in conf/agent/typo.yaml)"),
                         ("badtype", "agent.batch_size='big' is invalid (in conf/agent/badtype.yaml)")):
        with pytest.raises(ConfigCompositionException) as info:
            _raw_compose([f"agent={agent}"], conf)
        assert str(schema.composition_error(info.value)).startswith(start)


def test_valid_overrides_keep_working() -> None:
    cfg = compose_cfg(["agent=s2r", "agent.aux.n_views=3", "task=hopper_stand", "trainer.precision=bf16-mixed",
                       "agent.feature_tanh=True", "trainer.channels_last=null", "resume=last", "agent.actor_lr=1"])
    validate(cfg)
    assert (cfg.agent.aux.n_views, cfg.task.name, cfg.task.action_repeat) == (3, "hopper_stand", None)
    assert cfg.trainer.precision == "bf16-mixed" and cfg.agent.feature_tanh is True and cfg.trainer.channels_last is None
    assert cfg.resume == "last" and cfg.agent.actor_lr == 1.0 and isinstance(cfg.agent.actor_lr, float)
    assert cfg.agent.critic_lr == pytest.approx(1e-3) and cfg.agent.aux.beta.start == pytest.approx(1e-4)  # 1.0e-3 in YAML
    assert cfg.run_dir == "runs/hopper_stand/s2r/default/seed_1"  # interpolations and s2r_sweep_suffix resolve
    assert compose_cfg(["task=cheetah_run"]).task.critic_lr == pytest.approx(2e-4)
    # an integral float for an integer key is the integer (steps=1e5 reads as 100000, as before the schema)
    assert compose_cfg(["steps=1e5", "agent.batch_size=256.0"]).steps == 100000
    cfg = compose_cfg(["agent.aux.beta.per_view=[{start:1e-4,end:1e-2},{start:1e-3,end:1e-3}]"])
    validate(cfg)
    assert cfg.agent.aux.beta.per_view[1].end == pytest.approx(1e-3)
    cfg = compose_cfg(["setting=image", "logger=quiet", "+agent.aux.extra=1", "agent=rad"])  # + still adds a key
    assert cfg.setting.background.kind == "image" and cfg.agent.aux.extra == 1


def test_missing_values_stay_missing() -> None:
    cfg = _raw_compose(["agent=_base"])  # agent.name: ??? (the base every agent file completes)
    assert OmegaConf.is_missing(cfg.agent, "name")
    with pytest.raises(ConfigError, match=r"Missing mandatory value: agent\.name"):
        validate(cfg)


def test_overrides_are_checked_as_written() -> None:
    from s2r_lightning.config import preprocess_argv

    assert preprocess_argv(["steps=1e5", "agent.batch_size=8,16", "seed=1,2.0", "agent.feature_tanh=true,false",
                            "trainer.channels_last=null", "hydra/launcher=local", "seed='range(1,6)'", "eval.every=1.5"]) == [
        "steps=100000", "agent.batch_size=8,16", "seed=1,2", "agent.feature_tanh=true,false",
        "trainer.channels_last=null", "hydra/launcher=local", "seed='range(1,6)'", "eval.every=1.5"]
    with pytest.raises(ConfigError, match=r"^eval\.video='on' is invalid; allowed: true or false$"):
        preprocess_argv(["eval.video=true,on"])


# ----------------------------------------------------------------------------- the CLI
@pytest.mark.parametrize(
    ("args", "start"),
    [
        (["seed=abc"], "error: seed='abc' is invalid; allowed: an integer"),
        (["steps=1.5", "--cfg", "job"], "error: steps=1.5 is invalid; allowed: an integer"),
        (["agent.batch_size=big", "--cfg", "job"], "error: agent.batch_size='big' is invalid; allowed: an integer"),
        (["agent.bach_size=1", "--cfg", "job"], "error: agent.bach_size is not a config key (did you mean agent.batch_size?)"),
    ],
)
def test_cli_type_errors_are_one_line_exit_2_and_leave_nothing(tmp_path: Path, args: list[str], start: str) -> None:
    run_dir = tmp_path / "run"
    proc = run_cli(f"run_dir={run_dir}", *args, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert one_error_line(proc.stderr).startswith(start)
    assert proc.stdout == ""  # --cfg job printed no config
    assert not run_dir.exists() and sorted(tmp_path.iterdir()) == []


def test_help_offers_no_internal_choices(tmp_path: Path) -> None:
    proc = run_cli("--help", cwd=tmp_path)
    assert proc.returncode == 0 and proc.stdout.strip() == help_text()
    text = proc.stdout
    assert "s2r_views3" in text and "cup_catch" in text and "smoke" in text
    internal = ["_base", "generic", schema.TRAIN_SCHEMA, *map(schema.aux_schema_name, registry.schemas())]
    assert not [w for w in internal if w in text], text
    assert sorted(tmp_path.iterdir()) == []


def test_completion_drops_internal_choices() -> None:
    words = "agent=_base agent=curl agent=s2r task=cup_catch task=generic agent.aux.beta. seed=\n"
    kept = without_internal_options(words)
    assert kept.split() == ["agent=curl", "agent=s2r", "task=cup_catch", "agent.aux.beta.", "seed="]
    assert kept.endswith("\n")


def test_bash_completion_as_the_readme_installs_it(tmp_path: Path) -> None:
    """`eval "$(s2r-train -sc install=bash)"` in a bash without rc files: TAB on `agent=` offers the
    agents and not the internal `_base`."""
    exe = Path(sys.executable).parent / "s2r-train"
    if shutil.which("bash") is None or not exe.exists():
        pytest.skip("needs bash and the s2r-train console script (pip install -e .)")
    line = "s2r-train agent="
    script = f"""eval "$(s2r-train -sc install=bash)"
COMP_LINE='{line}'; COMP_POINT={len(line)}; COMP_WORDS=(s2r-train agent=); COMP_CWORD=1
hydra_bash_completion
printf '%s\\n' "${{COMPREPLY[@]}}"
"""
    env = {**ENV, "PATH": f"{exe.parent}{os.pathsep}{ENV.get('PATH', '')}"}
    proc = subprocess.run(["bash", "--norc", "--noprofile", "-c", script], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    offered = proc.stdout.split()
    assert "agent=s2r" in offered and "agent=rad" in offered
    assert "agent=_base" not in offered and all(w.startswith("agent=") for w in offered)
