"""Config checks: every bad value becomes one line naming the key and what is allowed.

`preprocess_argv` runs before Hydra composes: it turns `task=<any dm_control domain_task>` into the
generic task file and rejects unknown group options with a one-line message (Hydra's own is a
multi-line listing). `validate` checks the composed config before anything touches the disk.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from s2r_lightning import schema as _schema  # registers the typed schema with Hydra's ConfigStore
from s2r_lightning.checks import boolean, check, choice, get, int_at_least, is_int, num, pos_float
from s2r_lightning.errors import ConfigError
from s2r_lightning.losses import registry

CONF_DIR = Path(__file__).resolve().parent / "conf"
if not CONF_DIR.is_dir():  # editable / source checkout: conf/ sits at the repository root
    CONF_DIR = Path(__file__).resolve().parents[2] / "conf"

GROUPS = ("task", "agent", "setting", "trainer", "logger", "preset")
IMAGE_EXTS = (".png", ".jpg", ".jpeg")
VIDEO_EXTS = (".mp4", ".avi", ".gif")


def _sweep_suffix() -> str:
    """'/<overrides>' for a job of a Hydra -m sweep (its override_dirname, without the keys the
    run_dir path already holds), else ''. Jobs that differ in any override get their own run_dir."""
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        if not HydraConfig.initialized():
            return ""
        hc = HydraConfig.get()
        if hc.mode != RunMode.MULTIRUN:
            return ""
        name = str(hc.job.override_dirname)
    except (ImportError, ValueError):  # no Hydra runtime (compose API, tests)
        return ""
    return f"/{name.replace('/', '_')}" if name else ""


def _first_set(value: Any, default: Any) -> Any:
    """`${s2r_or:${task.actor_lr},1.0e-3}`: the task's value where it sets one, else the default.
    An agent whose published settings lower a task's learning rate opts in with it in its YAML;
    a value given on the command line replaces the interpolation, so it always wins."""
    return default if value is None else value


if not OmegaConf.has_resolver("s2r_sweep_suffix"):
    OmegaConf.register_new_resolver("s2r_sweep_suffix", _sweep_suffix)
if not OmegaConf.has_resolver("s2r_pid"):  # a sweep's folder: two sweeps started in one second
    OmegaConf.register_new_resolver("s2r_pid", os.getpid)
if not OmegaConf.has_resolver("s2r_or"):
    OmegaConf.register_new_resolver("s2r_or", _first_set)


def group_options(group: str, config_dir: Path | None = None) -> list[str]:
    """The selectable files of a config group (names starting with _ are internal bases), with
    those of a user's `--config-dir`."""
    dirs = [CONF_DIR] if config_dir is None else [CONF_DIR, config_dir]
    return sorted({p.stem for d in dirs for p in (d / group).glob("*.yaml") if not p.stem.startswith("_")})


#: Hydra's options that take a value (the next word, or `--option=value`): not overrides
VALUE_FLAGS = ("--config-dir", "-cd", "--config-path", "-cp", "--config-name", "-cn", "--cfg", "-c",
               "--package", "-p", "--experimental-rerun")
CONFIG_DIR_FLAGS = ("--config-dir", "-cd")


def user_config_dir(argv: Sequence[str]) -> Path | None:
    """The directory of `--config-dir DIR` / `--config-dir=DIR` / `-cd DIR` (the last one, as
    Hydra takes it), or None. ConfigError when it is not a directory, or when a file of it has the
    name of one of the project's own: Hydra's search path puts conf/ first, so that file would be
    ignored without a word."""
    found: str | None = None
    args = list(argv)
    for i, arg in enumerate(args):
        flag, eq, value = arg.partition("=")
        if flag in CONFIG_DIR_FLAGS:
            if not eq:
                if i + 1 >= len(args):
                    raise ConfigError(f"{flag} needs a directory; allowed: {flag} DIR (a directory of group folders "
                                      "such as agent/ and task/ holding YAML files)")
                value = args[i + 1]
            found = value
    if found is None:
        return None
    path = Path(found).expanduser()
    if not path.is_dir():
        raise ConfigError(f"--config-dir={found!r} is not a directory; allowed: a directory of group folders "
                          "(agent/, task/, setting/, ...) holding YAML files")
    for own in sorted(CONF_DIR.rglob("*.yaml")):  # conf/ is small; the user's directory may not be
        rel = own.relative_to(CONF_DIR)
        f = path / rel
        if f.is_file():
            group, name = (rel.parent.as_posix(), rel.stem) if rel.parent != Path(".") else ("", rel.stem)
            what = f"the project's {group}={name}" if group else "the project's root config"
            raise ConfigError(f"--config-dir: {str(f)!r} has the name of {what}, which Hydra would use instead; "
                              "allowed: another file name (e.g. my_" + rel.name + ")")
    return path.resolve()


#: group options that exist for the machinery, not to be chosen by name
HIDDEN_OPTIONS = {"task": {"generic"}}


def without_internal_options(completion: str) -> str:
    """Hydra's tab-completion answer without the `group=option` words --help does not offer."""
    def internal(word: str) -> bool:
        group, _, option = word.partition("=")
        return group in GROUPS and (option.startswith("_") or option in HIDDEN_OPTIONS.get(group, set()))

    return "".join(w for w in re.split(r"(\s+)", completion) if not internal(w))


def help_text() -> str:
    """`--help`: the choices a user can make (not the internal `_base` / `generic` files)."""
    lines = ["usage: python -m s2r_lightning.train [group=option ...] [key=value ...] [-m for a sweep]", "",
             "Config groups (group=option):"]
    for group in GROUPS:
        options = [o for o in group_options(group) if o not in HIDDEN_OPTIONS.get(group, set())]
        extra = " | any dm_control domain_task (e.g. hopper_stand)" if group == "task" else ""
        lines.append(f"  {group:8s} {', '.join(options)}{extra}")
    lines += ["", "Any key can be overridden (agent.batch_size=256, steps=500000); every key is commented in",
              f"{CONF_DIR}. Print the resolved config: --cfg job. Hydra's own help: --hydra-help.",
              "Files of your own: --config-dir DIR, then DIR/agent/NAME.yaml is agent=NAME (any group).",
              "Units: steps / eval.every / checkpoint.every in ENV steps; agent.init_steps in POLICY steps."]
    return "\n".join(lines)


def preprocess_argv(argv: Sequence[str]) -> list[str]:
    """Check group choices (a `--config-dir`'s files among them); map `task=<domain_task>` without
    a file to `task=generic task.name=...`; `key=value` overrides as `schema.check_override` has
    them. Hydra's own options and their values pass unchanged."""
    config_dir = user_config_dir(argv)
    out: list[str] = []
    takes_value, dir_value = False, False
    for arg in argv:
        if takes_value:  # the value of a Hydra option (a path, a config name), not an override
            # the directory as checked here (~ expanded, absolute): Hydra reads the same one
            out.append(str(config_dir) if dir_value else arg)
            takes_value = False
            continue
        if arg.startswith("-"):
            flag, eq, _ = arg.partition("=")
            takes_value, dir_value = arg in VALUE_FLAGS, flag in CONFIG_DIR_FLAGS
            out.append(f"{flag}={config_dir}" if dir_value and eq else arg)
            continue
        m = re.fullmatch(r"(\+{0,2})(task|agent|setting|trainer|logger|preset)=(.*)", arg)
        if not m:
            out.append(_schema.check_override(arg))  # strict booleans; steps=1e5 -> steps=100000
            continue
        group, value = m.group(2), m.group(3)
        options = group_options(group, config_dir)
        if value in options:
            out.append(arg)
            continue
        if "," in value:  # a -m sweep over group options: each must have its config file
            bad = [v for v in value.split(",") if v not in options]
            if not bad:
                _check_swept_names(group, value.split(","), config_dir)
                out.append(arg)
                continue
            raise ConfigError(f"{group}={value!r}: {', '.join(map(repr, bad))} cannot be swept (no conf/{group}/ file); "
                              f"allowed in a sweep: {', '.join(options)}; run other suite tasks one per command")
        if group == "task":
            from s2r_lightning.envs import resolve_task  # raises a one-line ValueError when unknown

            try:
                resolve_task(value)
            except ValueError as err:
                raise ConfigError(str(err)) from None
            out += ["task=generic", f"task.name={value}"]
            continue
        raise ConfigError(f"{group}={value!r} is not a known {group}; allowed: {', '.join(options)}, "
                          f"or a file of your own, DIR/{group}/{value}.yaml, with --config-dir DIR")
    check_sweep_run_dir(out)
    check_trials(out)
    return out


def check_trials(argv: Sequence[str]) -> None:
    """ConfigError for a search of no trials (`hydra.sweeper.n_trials=0`): Optuna's sweeper would
    start, run nothing and fail with a traceback asking for the best of no trials."""
    for arg in argv:
        m = re.fullmatch(r"\+{0,2}hydra\.sweeper\.n_trials=(.*)", arg)
        if m and not re.fullmatch(r"[1-9]\d*", m.group(1).strip()):
            raise ConfigError(f"hydra.sweeper.n_trials={m.group(1)!r} is invalid; allowed: an integer >= 1 (the trials of the search)")


def _check_swept_names(group: str, options: list[str], config_dir: Path | None) -> None:
    """ConfigError when two options of a swept group (`agent=s2r,mine`) set the same `name`: the
    run directory path holds the name, so their jobs would share one folder."""
    seen: dict[str, str] = {}
    for option in dict.fromkeys(options):
        files = [d / group / f"{option}.yaml" for d in ([config_dir] if config_dir else []) + [CONF_DIR]]
        path = next((f for f in files if f.is_file()), None)
        name = OmegaConf.load(path).get("name") if path is not None else None
        if not isinstance(name, str) or "${" in name:  # no literal name: nothing to compare
            continue
        if name in seen:
            raise ConfigError(f"{group}={','.join(options)}: {seen[name]!r} and {option!r} both have name {name!r}, "
                              f"so their jobs would share one run directory; allowed: {group} files with distinct "
                              "`name:` values")
        seen[name] = option


def check_sweep_run_dir(argv: Sequence[str]) -> None:
    """ConfigError when a -m sweep of several jobs names one literal run_dir for all of them: each
    job after the first would find the first's run there (and refuse it, or resume it as its own).
    Checked before Hydra starts, so no job runs. A run_dir with ${hydra:job.num} passes; one
    with other interpolations must name every swept key (`_check_interpolated_run_dir`)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    flags = {a.partition("=")[0] for a in argv if a.startswith("-")}
    overrides, takes_value = [], False
    for arg in argv:
        if takes_value or arg.startswith("-"):
            takes_value = not takes_value and arg in VALUE_FLAGS
            continue
        overrides.append(arg)
    try:
        parsed = OverridesParser.create().parse_overrides(overrides)
    except HydraException:  # Hydra reports a malformed override itself
        return
    if not ({"-m", "--multirun"} & flags or any(o.key_or_group == "hydra.mode" and o.value() == "MULTIRUN" for o in parsed)):
        return
    run_dirs = [o for o in parsed if o.key_or_group == "run_dir" and not o.is_delete()]
    if not run_dirs:  # the default path: the swept keys other than its own are appended
        _check_swept_keys_outside_path(parsed)
        _check_repeated_values(parsed)
        return
    given = str(run_dirs[-1].input_line).partition("=")[2]
    if any(tag in given for tag in _NAMES_EVERY_JOB):
        return
    if "${" in given:
        _check_repeated_values(parsed)  # a repeated value is the same job, in the same folder
        _check_interpolated_run_dir(given, parsed)
        return
    run_dir = run_dirs[-1]
    others = [o for o in parsed if o.key_or_group != "run_dir"]
    # jobs per run_dir value: the product of the other sweeps (None: a sweeper's trials, an interval)
    per_dir: int | None = 1
    for o in others:
        if o.key_or_group.startswith(("hydra/sweeper", "hydra.sweeper")):
            per_dir = None
        elif o.is_sweep_override() and per_dir is not None:
            try:
                per_dir *= len(list(o.sweep_string_iterator()))
            except HydraException:  # an interval sweep: as many jobs as its sweeper draws
                per_dir = None
    tail = ("allowed: one distinct run_dir per job, a run_dir with ${hydra:job.num} in it or one that interpolates "
            "every swept key, or no run_dir= (the default path names each job)")
    if not run_dir.is_sweep_override():
        if per_dir == 1:
            return
        raise ConfigError(f"run_dir={str(run_dir.value())!r} is the same for every job of this -m sweep (each job after the first "
                          f"would find the first one's run there); {tail}")
    try:
        values = list(run_dir.sweep_string_iterator())
    except HydraException:  # Hydra refuses a run_dir it cannot enumerate itself
        return
    if per_dir == 1 and len(set(values)) == len(values):
        return
    jobs = "more" if per_dir is None else str(len(values) * per_dir)
    raise ConfigError(f"run_dir={run_dir.input_line.partition('=')[2]} gives {len(set(values))} folder(s) to {jobs} jobs of "
                      f"this -m sweep (jobs would share a folder and find each other's runs there); {tail}")


#: interpolations in a run_dir that name every job of a sweep apart on their own
_NAMES_EVERY_JOB = ("hydra:job.num", "hydra:job.id")
#: interpolations that append a job's swept overrides except train.yaml's override_dirname
#: exclude_keys (task, agent, setting, seed, steps, ...): those must be in the path besides
_SUFFIXES = ("s2r_sweep_suffix", "hydra:job.override_dirname")


def _override_dirname_excluded() -> list[str]:
    """train.yaml's override_dirname exclude_keys: the swept keys a job's suffix leaves out."""
    cfg = OmegaConf.load(CONF_DIR / "train.yaml")
    return [str(k) for k in OmegaConf.select(cfg, "hydra.job.config.override_dirname.exclude_keys", default=[]) or []]


def _swept_keys(parsed: Sequence[Any]) -> list[tuple[str, str]]:
    """(key, override as given) of each key the sweep gives several values: a list or range of
    several values, an interval, a parameter of the sweeper's search (`hydra.sweeper.params.KEY=`,
    `hydra.sweeper.params={KEY: ...}`, or the `params:` of a sweeper file of this project chosen
    with `hydra/sweeper=NAME`)."""
    from hydra.errors import HydraException

    out = []
    for o in parsed:
        key = str(o.key_or_group)
        if key == "hydra/sweeper" and not o.is_delete():
            path = CONF_DIR / "hydra" / "sweeper" / f"{o.value()}.yaml"
            params = OmegaConf.load(path).get("params") if path.is_file() else None
            out += [(str(k), f"{o.input_line} (its params)") for k in (params or {})]
            continue
        if key.startswith("hydra.sweeper.params."):
            out.append((key.removeprefix("hydra.sweeper.params."), str(o.input_line)))
            continue
        if key == "hydra.sweeper.params" and isinstance(o.value(), dict):
            out += [(str(k), str(o.input_line)) for k in o.value()]
            continue
        if key.startswith(("hydra.", "hydra/")) or key == "run_dir" or not o.is_sweep_override():
            continue
        try:
            several = len(set(o.sweep_string_iterator())) > 1
        except HydraException:  # an interval: its sweeper draws several values
            several = True
        if several:
            out.append((key, str(o.input_line)))
    return out


def _in_path(key: str, refs: set[str]) -> bool:
    """Whether a run_dir interpolating `refs` tells apart the values of `key`: a config group
    (task, agent, ...) by `${group}` or `${group.name}` (a sweep's options of a group have distinct
    names, _check_swept_names); any other key by itself or a node above it (`${agent}` for agent.lr)."""
    if (CONF_DIR / key).is_dir():
        return key in refs or f"{key}.name" in refs
    return any(r == key or key.startswith(r + ".") for r in refs)


def _check_interpolated_run_dir(run_dir: str, parsed: Sequence[Any]) -> None:
    """ConfigError when a run_dir with interpolations leaves out a key the sweep varies: the jobs
    that differ only in that key would share one folder, and each after the first would resume
    (or refuse) another's run as its own. ${hydra:job.num} names every job; with
    ${s2r_sweep_suffix:} (or ${hydra:job.override_dirname}) only the keys it leaves out (train.yaml's
    override_dirname exclude_keys: task, agent, setting, seed, steps, ...) must be interpolated;
    otherwise every swept key (`_in_path`)."""
    import re

    if any(tag in run_dir for tag in _NAMES_EVERY_JOB):
        return
    refs = {m.strip() for m in re.findall(r"\$\{([^}:${]+)\}", run_dir)}
    refs |= {m.strip() for m in re.findall(r"\$\{oc\.select:([^,}]+)", run_dir)}
    suffixed = any(tag in run_dir for tag in _SUFFIXES)
    excluded = set(_override_dirname_excluded())
    for key, given in _swept_keys(parsed):
        bare = key.lstrip("+~")
        if (suffixed and bare not in excluded) or _in_path(bare, refs):
            continue
        ways = f"${{{bare}}}" + (" or ${" + bare + ".name}" if (CONF_DIR / bare).is_dir() else "")
        suffix = "" if bare in excluded else ", with ${s2r_sweep_suffix:}"
        raise ConfigError(f"{given}: {bare} is swept but run_dir={run_dir} does not contain it, so jobs that differ only in "
                          f"{bare} would share one folder; allowed: a run_dir with {ways} in it{suffix}, with "
                          "${hydra:job.num}, or no run_dir= (the default path names each job)")


#: keys the default run_dir holds in its path (the rest of the excluded keys are left out of it)
PATH_KEYS = ("task", "agent", "setting", "seed", "run_dir")


def _keys_outside_path() -> list[str]:
    """Keys of train.yaml's override_dirname exclude_keys that the default run_dir path does not
    hold either (logger, preset, trainer.threads, resume, steps, eval.every, checkpoint.every): a
    job's folder does not show them."""
    return [k for k in _override_dirname_excluded() if k not in PATH_KEYS and not k.startswith("hydra")]


def _check_swept_keys_outside_path(parsed: Sequence[Any]) -> None:
    """ConfigError when a sweep gives several values to a key its run directories leave out: every
    value's job would land in one folder and resume (or refuse) the others' run."""
    from hydra.errors import HydraException

    outside = _keys_outside_path()
    for o in parsed:
        if o.key_or_group not in outside or not o.is_sweep_override():
            continue
        try:
            values = set(o.sweep_string_iterator())
        except HydraException:  # an interval: always several values
            values = {"", " "}
        if len(values) > 1:
            raise ConfigError(f"{o.input_line}: {o.key_or_group} is swept but is not part of the run directory's path, so "
                              "its jobs would share one folder; allowed: one value per sweep, or a run_dir that tells "
                              "the jobs apart (e.g. run_dir=runs/mine/${hydra:job.num})")


def _check_repeated_values(parsed: Sequence[Any]) -> None:
    """ConfigError when a swept list repeats a value (`seed=1,1`, `agent=s2r,s2r`): the repeats are
    the same job, named by the same folder, so the second would resume (or refuse) the first's run."""
    from hydra.errors import HydraException

    for o in parsed:
        if not o.is_sweep_override():
            continue
        try:
            values = list(o.sweep_string_iterator())
        except HydraException:  # an interval: its sweeper draws the values
            continue
        repeated = sorted({v for v in values if values.count(v) > 1}, key=values.index)
        if repeated:
            raise ConfigError(f"{o.input_line}: {', '.join(map(repr, repeated))} given more than once, and a repeated value is "
                              "the same job in the same run directory; allowed: each value once (more seeds are "
                              "new seed values)")


#: seeds go to numpy's legacy RandomState (dm_control tasks): below 2**32, derived ones too
SEED_LIMIT = 2**32
#: rank r runs with seed + RANK_SEED_STRIDE * r (build.collector_factory)
RANK_SEED_STRIDE = 1000


def check_derived_seeds(seed: int, offset: int, ranks: int, ranks_from: str = "") -> None:
    """Refuse a seed whose derived seeds (evaluation: + offset; rank r: + RANK_SEED_STRIDE x r)
    reach SEED_LIMIT with `ranks` ranks (`ranks_from`: where that count came from, for the message)."""
    top = max(seed + offset, seed + RANK_SEED_STRIDE * (ranks - 1))
    if top >= SEED_LIMIT:
        raise ConfigError(
            f"seed={seed} is invalid with eval.seed_offset={offset} and {ranks} rank(s){ranks_from}: derived seeds reach {top}; "
            f"allowed: seed + eval.seed_offset and seed + {RANK_SEED_STRIDE} x (ranks - 1) below 2**32"
        )


def _check_media_dir(key: str, path: Any, exts: tuple[str, ...]) -> None:
    if path is None:
        return
    p = Path(str(path)).expanduser()
    if not p.is_dir():
        raise ConfigError(f"{key}={str(path)!r} is not a directory; allowed: a directory of {'/'.join(exts)} files or null")
    if not any(f.suffix.lower() in exts for f in p.iterdir()):
        raise ConfigError(f"{key}={str(path)!r} holds no {'/'.join(exts)} files; allowed: a directory of such files or null")


def _domain_action_repeat(task: str) -> int | None:
    """The default action repeat of `task`'s domain; None for a name that is no task (the
    task.name check says so)."""
    from s2r_lightning.envs import default_action_repeat, resolve_task

    try:
        return default_action_repeat(resolve_task(task)[0])
    except ValueError:
        return None


def validate(cfg: DictConfig) -> None:
    """Raise ConfigError (one line) for the first invalid value; nothing is created on disk."""
    seed = check(cfg, "seed", int_at_least(0), "an integer >= 0")
    check(cfg, "steps", int_at_least(1), "an integer number of env steps >= 1")
    check(cfg, "run_dir", lambda v: isinstance(v, str) and v != "", "a directory path")
    check(cfg, "resume", lambda v: v is None or (isinstance(v, str) and v != ""), "null, last, auto, or a checkpoint path")
    check(cfg, "env.image_size", int_at_least(16), "an integer >= 16 (pixels)")
    check(cfg, "env.frame_stack", int_at_least(1), "an integer >= 1")
    check(cfg, "env.episode_length", int_at_least(1), "an integer >= 1 (env steps)")
    check(cfg, "env.camera_id", lambda v: v is None or (is_int(v) and v >= 0), "null or an integer camera id >= 0")
    check(cfg, "task.name", lambda v: isinstance(v, str) and v != "", "a task name (e.g. cup_catch or any domain_task)")
    repeat = check(cfg, "task.action_repeat", lambda v: v is None or int_at_least(1)(v), "null or an integer >= 1")
    if repeat is None:  # the generic task: the domain's default, as the environment resolves it
        repeat = _domain_action_repeat(str(get(cfg, "task.name")))
    if repeat is not None:
        check(cfg, "env.episode_length", lambda v: v >= repeat, f"an integer >= the action repeat ({repeat})")
    check(cfg, "task.critic_lr", lambda v: v is None or pos_float(v), "null or a float > 0")
    check(cfg, "task.actor_lr", lambda v: v is None or pos_float(v), "null or a float > 0")
    check(cfg, "replay.capacity", int_at_least(2), "an integer >= 2 (frame slots)")
    check(cfg, "replay.storage", choice("auto", "ram", "memmap", "device"), "auto, ram, memmap, device")
    n_step = check(cfg, "replay.n_step", int_at_least(1), "an integer >= 1")
    stack = int(get(cfg, "env.frame_stack")) if get(cfg, "agent.obs") == "pixels" else 1
    check(cfg, "replay.capacity", lambda v: v >= stack + n_step + 1,
          f"an integer >= frame_stack + n_step + 1 = {stack + n_step + 1} (frame slots: one full transition)")
    check(cfg, "eval.every", int_at_least(1), "an integer >= 1 (env steps)")
    check(cfg, "eval.episodes", int_at_least(1), "an integer >= 1")
    offset = check(cfg, "eval.seed_offset", int_at_least(0), "an integer >= 0")
    devices = get(cfg, "trainer.devices")
    nodes = get(cfg, "trainer.num_nodes")
    # devices=auto counts as 1 here (no torch import); fit checks again with the ranks it starts
    check_derived_seeds(int(seed), int(offset), (int(devices) if is_int(devices) else 1) * (int(nodes) if is_int(nodes) else 1))
    check(cfg, "eval.target_return", lambda v: v is None or num(v),
          "null or a finite number (a mean evaluation return)")
    for key in ("checkpoint.save_best", "eval.video", "allow_config_change", "trainer.deterministic",
                "agent.share_next_crop", "logger.tensorboard", "logger.csv", "logger.progress"):
        check(cfg, key, boolean, "true or false")
    check(cfg, "logger.progress_every_s", pos_float, "a finite number of seconds > 0")
    check(cfg, "checkpoint.every", int_at_least(1), "an integer >= 1 (env steps)")
    check(cfg, "checkpoint.keep_last", int_at_least(1), "an integer >= 1")
    check(cfg, "logger.log_every", int_at_least(1), "an integer >= 1 (updates)")
    if OmegaConf.select(cfg, "logger.wandb", default=None) is not None:  # logger=wandb
        check(cfg, "logger.wandb.mode", choice("offline", "online", "disabled"), "offline, online, disabled")
    a = "agent."
    check(cfg, a + "obs", choice("pixels", "state"), "pixels, state")
    aug = check(cfg, a + "augment", choice("crop", "translate", "shift", "identity"), "crop, translate, shift, identity")
    check(cfg, a + "feature_tanh", boolean, "true or false")
    check(cfg, a + "shift_pad", int_at_least(0), "an integer >= 0 (pixels)")
    for k in ("critic_views", "target_views"):
        views = check(cfg, a + k, lambda v: is_int(v) and 1 <= v <= 8, "an integer in 1..8")
        if views > 1 and aug == "identity":
            raise ConfigError(f"agent.{k}={views} is invalid with agent.augment='identity': every view would be identical; allowed: 1, or augment=crop|translate|shift")
        if views > 1 and get(cfg, a + "obs") == "state":  # a state is not augmented: one view of it
            raise ConfigError(f"agent.{k}={views} is invalid with agent.obs='state': a state has one view; allowed: 1")
    for k in ("feature_dim", "num_layers", "num_filters", "hidden_dim", "batch_size", "updates_per_step"):
        check(cfg, a + k, int_at_least(1), "an integer >= 1")
    # an n-step transition exists only after n policy steps: updates must not start before one does
    check(cfg, a + "init_steps", int_at_least(max(1, n_step)),
          f"an integer >= {max(1, n_step)} (policy steps; at least replay.n_step={n_step})")
    for k in ("actor_update_freq", "target_update_freq"):
        check(cfg, a + k, int_at_least(1), "an integer >= 1 (updates)")
    for k in ("actor_lr", "critic_lr", "alpha_lr", "init_temperature"):
        check(cfg, a + k, pos_float, "a float > 0")
    for k in ("actor_beta", "critic_beta", "alpha_beta", "discount"):
        hi_ok = k == "discount"  # gamma = 1 is legal; an Adam beta1 of 1 is not
        check(cfg, a + k, lambda v, hi_ok=hi_ok: num(v) and (0 <= v < 1 or (hi_ok and v == 1)),
              "a float in [0, 1]" if hi_ok else "a float in [0, 1)")
    for k in ("critic_tau", "encoder_tau"):
        check(cfg, a + k, lambda v: num(v) and 0 < v <= 1, "a float in (0, 1]")
    check(cfg, a + "log_prob_correction", choice("exact", "rad"), "exact, rad")
    lo_std = check(cfg, a + "log_std_min", num, "a finite float")
    check(cfg, a + "log_std_max", lambda v: num(v) and v > lo_std, f"a finite float > agent.log_std_min ({lo_std})")
    check(cfg, a + "image_size", lambda v: v is None or int_at_least(16)(v), "null or an integer >= 16")
    render = get(cfg, a + "image_size") or get(cfg, "env.image_size")
    if aug == "crop":
        check(cfg, a + "crop_size", lambda v: int_at_least(8)(v) and v <= render, f"an integer in [8, {render}] (the render size)")
    elif aug == "translate":
        pasted = check(cfg, a + "translate_size", lambda v: v is None or (int_at_least(8)(v) and v <= render),
                       f"null (the whole frame) or an integer in [8, {render}] (the render size)") or render
        check(cfg, a + "crop_size", lambda v: is_int(v) and v >= pasted,
              f"an integer >= {pasted} (the translate canvas holds the pasted {pasted}x{pasted} frame)")
    if get(cfg, a + "obs") == "pixels":
        seen = int(render if aug in ("identity", "shift") else get(cfg, a + "crop_size"))
        layers = int(get(cfg, a + "num_layers"))
        # one stride-2 3x3 conv, then (layers - 1) valid 3x3 convs: the output must keep >= 1 pixel
        need = 2 * (2 * (layers - 1) + 1) + 1
        if (seen - 3) // 2 + 1 - 2 * (layers - 1) < 1:
            raise ConfigError(f"agent.num_layers={layers} is invalid for an encoder input of {seen} px; "
                              f"allowed: an input of at least {need} px for {layers} layers, or fewer layers")
    names = registry.names()
    aux = check(cfg, a + "aux.name", choice(*names), ", ".join(names))
    if aux != registry.NONE:
        if get(cfg, a + "obs") != "pixels":
            raise ConfigError(f"agent.aux.name={aux!r} needs agent.obs=pixels; allowed: pixels")
        check(cfg, a + "aux.lr", pos_float, "a finite float > 0")
        check(cfg, a + "aux.beta1", lambda v: num(v) and 0 <= v < 1, "a float in [0, 1)")
        registry.entry(aux).loss.check_config(cfg)  # the loss's own keys
    bg = get(cfg, "setting.background")
    if bg is not None:
        kind = check(cfg, "setting.background.kind", choice("image", "video"), "image, video")
        exts = IMAGE_EXTS if kind == "image" else VIDEO_EXTS
        if get(cfg, a + "obs") != "pixels":
            raise ConfigError(f"setting={cfg.setting.name!r} needs pixel observations; agent.obs=state sees no background")
        for k in ("source_dir", "eval_source_dir"):
            _check_media_dir(f"setting.background.{k}", get(cfg, f"setting.background.{k}"), exts)
    check(cfg, "trainer.accelerator", choice("auto", "cpu", "gpu", "cuda"), "auto, cpu, gpu, cuda")
    check(cfg, "trainer.devices", lambda v: v == "auto" or int_at_least(1)(v), "auto or an integer >= 1")
    check(cfg, "trainer.num_nodes", int_at_least(1), "an integer >= 1")
    # ddp_spawn and the rest: DDP without the unused-parameter search the partial backward passes
    # need, and a spawn would pickle the datamodule's open env
    check(cfg, "trainer.strategy", choice("auto", "ddp"), "auto, ddp (several devices: DDP)")
    check(cfg, "trainer.precision", choice("32-true", "bf16-mixed", "auto"), "32-true, bf16-mixed, auto")
    check(cfg, "trainer.channels_last", lambda v: v is None or isinstance(v, bool), "null, true, false")
    check(cfg, "trainer.compile", choice("off", "encoder", "update"), "off, encoder, update")
    check(cfg, "trainer.matmul_precision", choice("highest", "high", "medium"), "highest, high, medium")
    check(cfg, "trainer.threads", lambda v: v == "auto" or int_at_least(1)(v), "auto or an integer >= 1 (torch intra-op threads)")
