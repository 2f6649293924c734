"""Typed schema of the train config: Hydra merges every YAML file onto these dataclasses, so a value
of the wrong type (`seed=abc`, `steps=1.5`, `trainer.deterministic=maybe`) or an unknown key fails
while the config is composed, for a run and for `--cfg job` alike.

The dataclasses only fix types and the set of keys: their values are MISSING (or null / empty
where a key is optional), because the YAML files are the one place a default lives (conf/ stays
the commented source of truth); value ranges are `config.validate`'s. Registered with Hydra's
ConfigStore on import (s2r_lightning.config imports this module):

* `train_schema`: the whole config, first in conf/train.yaml's defaults list;
* `aux_<name>_schema`: the keys of one auxiliary loss (the schema its module registers with
  losses.registry), pulled in by the agent files that use it (conf/agent/s2r.yaml:
  `- /aux_s2r_schema@aux`). `agent.aux` itself is an open mapping with `name`: an agent file
  without an aux schema still composes, its extra keys untyped.
"""

from __future__ import annotations

import dataclasses
import difflib
import re
import types
import typing
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING
from omegaconf.errors import (
    ConfigAttributeError,
    ConfigKeyError,
    MissingMandatoryValue,
    OmegaConfBaseException,
    ValidationError,
)

from s2r_lightning.errors import ConfigError
from s2r_lightning.losses import registry


@dataclass
class TaskSchema:
    name: str = MISSING
    # null = not set (the domain's action repeat, the agent's learning rates): every task file
    # but generic.yaml sets them
    action_repeat: int | None = None
    critic_lr: float | None = None
    actor_lr: float | None = None


@dataclass
class AgentSchema:
    name: str = MISSING
    obs: str = MISSING
    feature_dim: int = MISSING
    num_layers: int = MISSING
    num_filters: int = MISSING
    hidden_dim: int = MISSING
    log_std_min: float = MISSING
    log_std_max: float = MISSING
    log_prob_correction: str = MISSING
    augment: str = MISSING
    crop_size: int = MISSING
    share_next_crop: bool = MISSING
    shift_pad: int = MISSING
    translate_size: int | None = MISSING
    feature_tanh: bool = MISSING
    critic_views: int = MISSING
    target_views: int = MISSING
    image_size: int | None = MISSING
    discount: float = MISSING
    init_temperature: float = MISSING
    actor_lr: float = MISSING
    actor_beta: float = MISSING
    critic_lr: float = MISSING
    critic_beta: float = MISSING
    alpha_lr: float = MISSING
    alpha_beta: float = MISSING
    actor_update_freq: int = MISSING
    critic_tau: float = MISSING
    encoder_tau: float = MISSING
    target_update_freq: int = MISSING
    batch_size: int = MISSING
    init_steps: int = MISSING
    updates_per_step: int = MISSING
    # open: typed (and closed) by the aux_<name>_schema an agent file merges in, else any keys
    aux: dict[str, Any] = field(default_factory=dict)


@dataclass
class SettingSchema:
    name: str = MISSING
    # null, or setting/image.yaml's and video.yaml's {kind, source_dir, eval_source_dir} (checked
    # by config.validate). Untyped: a typed `X | None` null node takes no key below it in OmegaConf
    # (`setting.background.kind=image` with setting=default: an AssertionError, not a key error),
    # and evaluate.py loads those files raw (no defaults list to pull a schema in).
    background: Any = None


@dataclass
class TrainerSchema:
    accelerator: str = MISSING
    devices: Any = MISSING  # auto | an integer (OmegaConf 2.3 has no Union): config.validate checks it
    num_nodes: int = MISSING
    strategy: str = MISSING
    precision: str = MISSING
    channels_last: bool | None = MISSING
    compile: str = MISSING  # off | encoder | update (s2r_lightning.compilation)
    deterministic: bool = MISSING
    matmul_precision: str = MISSING  # highest | high | medium
    threads: Any = MISSING  # auto | an integer (OmegaConf 2.3 has no Union): config.validate checks it


@dataclass
class LoggerSchema:
    tensorboard: bool = MISSING
    csv: bool = MISSING
    log_every: int = MISSING
    progress: bool = MISSING
    progress_every_s: float = MISSING
    # a logger file's optional wandb block (logger/wandb.yaml: its own keys); null = no W&B. Any,
    # not `dict[str, Any] | None`, for the same reason as setting.background.
    wandb: Any = None


@dataclass
class EnvSchema:
    image_size: int = MISSING
    frame_stack: int = MISSING
    episode_length: int = MISSING
    camera_id: int | None = MISSING


@dataclass
class ReplaySchema:
    capacity: int = MISSING
    storage: str = MISSING
    n_step: int = MISSING


@dataclass
class EvalSchema:
    every: int = MISSING
    episodes: int = MISSING
    seed_offset: int = MISSING
    video: bool = MISSING
    target_return: float | None = MISSING


@dataclass
class CheckpointSchema:
    every: int = MISSING
    keep_last: int = MISSING
    save_best: bool = MISSING


@dataclass
class TrainSchema:
    # the order of conf/train.yaml's composition: the resolved config keeps its key order
    task: TaskSchema = field(default_factory=TaskSchema)
    agent: AgentSchema = field(default_factory=AgentSchema)
    setting: SettingSchema = field(default_factory=SettingSchema)
    trainer: TrainerSchema = field(default_factory=TrainerSchema)
    logger: LoggerSchema = field(default_factory=LoggerSchema)
    seed: int = MISSING
    steps: int = MISSING
    run_dir: str = MISSING
    resume: str | None = MISSING
    allow_config_change: bool = MISSING
    env: EnvSchema = field(default_factory=EnvSchema)
    replay: ReplaySchema = field(default_factory=ReplaySchema)
    eval: EvalSchema = field(default_factory=EvalSchema)
    checkpoint: CheckpointSchema = field(default_factory=CheckpointSchema)
    preset: dict[str, Any] = field(default_factory=dict)  # preset/none.yaml: empty (smoke is _global_)


#: ConfigStore names: not group options, so neither --help nor tab completion offers them
TRAIN_SCHEMA = "train_schema"


def aux_schema_name(aux: str) -> str:
    return f"aux_{aux}_schema"


def register() -> None:
    """Put the schemas into Hydra's ConfigStore (idempotent): before any composition."""
    cs = ConfigStore.instance()
    cs.store(name=TRAIN_SCHEMA, node=TrainSchema)
    for aux, node in registry.schemas().items():
        cs.store(name=aux_schema_name(aux), node=node)


register()


# ----------------------------------------------------------------------------- key types
def _hints(cls: type) -> dict[str, Any]:
    try:
        return typing.get_type_hints(cls)
    except (NameError, TypeError):  # another library's dataclass (Hydra's own config) we cannot read
        return {}


def _unwrap(tp: Any) -> tuple[Any, bool]:
    """(type, optional) for `X | None` / X."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return (args[0] if len(args) == 1 else Any), True
    return tp, False


def _is_schema(node: Any) -> bool:
    return isinstance(node, type) and dataclasses.is_dataclass(node)


def _lookup(node: Any, parts: list[str]) -> Any:
    """The annotation of the dotted key `parts` under the dataclass `node` (None: not known)."""
    for i, part in enumerate(parts):
        if node is AgentSchema and part == "aux" and i + 1 < len(parts):
            # through the aux schemas that have the key, where they agree on its type
            found = {repr(t): t for t in (_lookup(s, parts[i + 1:]) for s in registry.schemas().values()) if t is not None}
            return next(iter(found.values())) if len(found) == 1 else None
        if not _is_schema(node) or part not in _hints(node):
            return None
        node = _hints(node)[part]
        if i + 1 < len(parts):
            node = _unwrap(node)[0]
    return node


def key_type(key: str) -> Any:
    """The annotated type of a dotted config key (`agent.aux.n_views` through the aux schemas),
    or None where the schema does not say (unknown keys, open mappings, list items)."""
    return _lookup(TrainSchema, key.split("."))


def describe(tp: Any) -> str:
    """A type as the one-line errors say it ('an integer', 'null or a number', ...)."""
    base, optional = _unwrap(tp)
    origin = typing.get_origin(base)
    if base is bool:
        text = "true or false"
    elif base is int:
        text = "an integer"
    elif base is float:
        text = "a number"
    elif base is str:
        text = "a string"
    elif origin is list:
        text = "a list"
    elif origin is dict or _is_schema(base):
        text = "a mapping of keys"
    else:
        text = "a value"
    if optional:
        return "true, false or null" if base is bool else f"null or {text}"
    return text


# ----------------------------------------------------------------------------- CLI overrides
_OVERRIDE = re.compile(r"(\+{0,2})([A-Za-z_][\w.]*)=(.*)")
_TRUE_FALSE = re.compile(r"(?i)true|false")
_NULL = re.compile(r"(?i)null")
_FLOAT = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")


def check_override(arg: str) -> str:
    """A `key=value` override as Hydra should see it: strict booleans (OmegaConf would read `yes`,
    `on` or `2` as true: refused here, one line), integral floats for integer keys written as
    integers (`steps=1e5` -> `steps=100000`). Sweeps (`a,b`) are checked value by value; anything
    else (interpolations, sweep functions, quoted strings, unknown keys) is left to composition."""
    m = _OVERRIDE.fullmatch(arg)
    if not m or m.group(2).startswith("hydra."):
        return arg
    prefix, key, value = m.groups()
    tp = key_type(key)
    base, optional = _unwrap(tp)
    if base not in (bool, int) or re.search(r"[\[\]{}()'\"$\\]", value):
        return arg
    parts = value.split(",")
    out = []
    for part in parts:
        p = part.strip()
        if optional and _NULL.fullmatch(p):
            out.append(part)
        elif base is bool:
            if not _TRUE_FALSE.fullmatch(p):
                raise ConfigError(f"{key}={p if _FLOAT.fullmatch(p) else repr(p)} is invalid; allowed: {describe(tp)}")
            out.append(part)
        elif _FLOAT.fullmatch(p) and not re.fullmatch(r"[+-]?\d+", p) and float(p).is_integer():
            out.append(str(int(float(p))))
        else:
            out.append(part)
    return f"{prefix}{key}={','.join(out)}"


# ----------------------------------------------------------------------------- composition errors
def _omegaconf_cause(err: BaseException) -> OmegaConfBaseException | None:
    seen: set[int] = set()
    e: BaseException | None = err
    while e is not None and id(e) not in seen:
        if isinstance(e, OmegaConfBaseException):
            return e
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return None


def _did_you_mean(cause: OmegaConfBaseException, full_key: str) -> str:
    """' (did you mean agent.batch_size?)' for a key close to one of its parent's schema keys."""
    parent, _, leaf = full_key.rpartition(".")
    node = getattr(cause, "object_type", None)
    if not _is_schema(node):
        node = _unwrap(key_type(parent))[0] if parent else TrainSchema
    if not _is_schema(node):
        return ""
    close = difflib.get_close_matches(leaf, [f.name for f in dataclasses.fields(node)], n=1)
    return f" (did you mean {parent + '.' if parent else ''}{close[0]}?)" if close else ""


def _config_file(name: str) -> str:
    """Where Hydra read the config `name` (`agent/typo`): `conf/agent/typo.yaml` for a file of the
    primary config directory, else its path (a user's --config-dir). Asks the search path of the
    Hydra instance composing (the CLI's, or a `with initialize_config_dir(...)` block's)."""
    from hydra.core.global_hydra import GlobalHydra

    gh = GlobalHydra.instance()
    if gh.is_initialized():
        for source in gh.config_loader().get_sources():
            if source.provider in ("hydra", "schema") or source.scheme() != "file" or not source.is_config(name):
                continue
            return f"conf/{name}.yaml" if source.provider == "main" else f"{source.path}/{name}.yaml"
    return f"conf/{name}.yaml"


def composition_error(err: BaseException) -> Exception | None:
    """The one-line ConfigError for a Hydra composition error caused by the schema (a value of
    the wrong type, an unknown key), or None for anything else."""
    cause = _omegaconf_cause(err)
    if cause is None or isinstance(cause, MissingMandatoryValue):
        return None
    full_key = str(getattr(cause, "full_key", "") or "")
    if not full_key:
        return None
    where = ""
    in_file = re.match(r"In '([^']+)'", str(err))
    if in_file:  # a config file does not fit the schema (not a command-line override)
        where = f" (in {_config_file(in_file.group(1))})"
    override = re.match(r"Error merging override \+{0,2}([\w.]+)=", str(err))
    over_key = override.group(1) if override else full_key
    if isinstance(cause, ValidationError):
        tp = _schema_type(cause)
        allowed = describe(tp) if tp is not None else str(cause.msg).strip().splitlines()[0]
        if over_key.startswith(full_key + "."):  # seed.x=1: below a value that holds no keys
            return ConfigError(f"{over_key} is not a config key ({full_key} is {allowed}, not a mapping)")
        if over_key != full_key and not full_key.startswith(over_key + "."):  # inside a list item
            where = f" (in {over_key})"
        return ConfigError(f"{full_key}={_show(getattr(cause, 'value', None))} is invalid{where}; allowed: {allowed}")
    if isinstance(cause, ConfigKeyError | ConfigAttributeError):
        return ConfigError(f"{full_key} is not a config key{where}{_did_you_mean(cause, full_key)}; allowed: the "
                           "keys in conf/ (python -m s2r_lightning.train --cfg job lists them)")
    return None


def missing_option_error(err: BaseException) -> Exception | None:
    """The one-line ConfigError for Hydra's "Could not find 'GROUP/NAME'" (a group option with no
    config, e.g. hydra/launcher=lcoal), naming the options it lists; None for anything else."""
    text = str(err)
    found = re.search(r"Could not find '([^']+)/([^'/]+)'", text)
    listed = re.search(r"Available options in '([^']+)':\n((?:\t.*\n?)+)", text)
    if found is None or listed is None or listed.group(1) != found.group(1):
        return None
    options = [o.strip() for o in listed.group(2).splitlines() if o.strip()]
    return ConfigError(f"{found.group(1)}={found.group(2)!r} is not a known option; allowed: {', '.join(options)}")


def _show(value: Any) -> str:
    """A value as the command line writes it (null, true, 'abc', 1.5)."""
    if value is None or isinstance(value, bool):
        return {None: "null", True: "true", False: "false"}[value]
    return repr(value)


def _schema_type(cause: OmegaConfBaseException) -> Any:
    """The annotated type of the field a ValidationError is about (its parent's dataclass)."""
    obj = getattr(cause, "object_type", None)
    key = getattr(cause, "key", None)
    if _is_schema(obj) and isinstance(key, str):
        hint = _hints(obj).get(key)
        if hint is not None:
            return hint
    return key_type(str(getattr(cause, "full_key", "")))
