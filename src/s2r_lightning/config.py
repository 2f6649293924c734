"""Config checks: every bad value becomes one line naming the key and what is allowed.

`preprocess_argv` runs before Hydra composes: it turns `task=<any dm_control domain_task>` into the
generic task file and rejects unknown group options with a one-line message (Hydra's own is a
multi-line listing). `validate` checks the composed config before anything touches the disk.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from s2r_lightning import schema as _schema  # registers the typed schema with Hydra's ConfigStore

CONF_DIR = Path(__file__).resolve().parent / "conf"
if not CONF_DIR.is_dir():  # editable / source checkout: conf/ sits at the repository root
    CONF_DIR = Path(__file__).resolve().parents[2] / "conf"

GROUPS = ("task", "agent", "setting", "trainer", "logger", "preset")
#: agent.aux.name choices: the auxiliary losses of losses/ (build.aux_loss maps each to its class)
AUX_NAMES = ("none", "s2r", "curl", "sac_ae", "dbc")
IMAGE_EXTS = (".png", ".jpg", ".jpeg")
VIDEO_EXTS = (".mp4", ".avi", ".gif")


class ConfigError(ValueError):
    """A user-facing configuration error (printed as one line, exit code 2)."""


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
if not OmegaConf.has_resolver("s2r_or"):
    OmegaConf.register_new_resolver("s2r_or", _first_set)


def group_options(group: str) -> list[str]:
    """The selectable files of a config group (names starting with _ are internal bases)."""
    return sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml") if not p.stem.startswith("_"))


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
              "Units: steps / eval.every / checkpoint.every in ENV steps; agent.init_steps in POLICY steps."]
    return "\n".join(lines)


def preprocess_argv(argv: Sequence[str]) -> list[str]:
    """Check group choices; map `task=<domain_task>` without a file to `task=generic task.name=...`;
    `key=value` overrides as `schema.check_override` has them."""
    out: list[str] = []
    for arg in argv:
        m = re.fullmatch(r"(\+{0,2})(task|agent|setting|trainer|logger|preset)=(.*)", arg)
        if not m:
            out.append(_schema.check_override(arg))  # strict booleans; steps=1e5 -> steps=100000
            continue
        group, value = m.group(2), m.group(3)
        options = group_options(group)
        if value in options:
            out.append(arg)
            continue
        if "," in value:  # a -m sweep over group options: each must have its config file
            bad = [v for v in value.split(",") if v not in options]
            if not bad:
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
        raise ConfigError(f"{group}={value!r} is not a known {group}; allowed: {', '.join(options)}")
    return out


def _get(cfg: DictConfig, key: str) -> Any:
    try:
        return OmegaConf.select(cfg, key, throw_on_missing=True)
    except OmegaConfBaseException as err:  # missing mandatory value, bad interpolation
        first = str(err).strip().splitlines()[0]
        raise ConfigError(f"{key}: {first}") from None


def _check(cfg: DictConfig, key: str, ok: Callable[[Any], bool], allowed: str) -> Any:
    value = _get(cfg, key)
    try:
        good = ok(value)
    except (TypeError, ValueError):
        good = False
    if not good:
        raise ConfigError(f"{key}={value!r} is invalid; allowed: {allowed}")
    return value


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) or (isinstance(v, float) and v.is_integer())


def _int(lo: int) -> Callable[[Any], bool]:
    return lambda v: _is_int(v) and v >= lo


def _num(v: Any) -> bool:
    """A finite real number (bools are not numbers here; inf / nan are refused)."""
    import math

    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _pos_float(v: Any) -> bool:
    return _num(v) and v > 0


def _bool(v: Any) -> bool:
    return isinstance(v, bool)


#: seeds go to numpy's legacy RandomState (dm_control tasks): below 2**32, derived ones too
SEED_LIMIT = 2**32
#: rank r runs with seed + RANK_SEED_STRIDE * r (build.collector_factory)
RANK_SEED_STRIDE = 1000


def _choice(*choices: Any) -> Callable[[Any], bool]:
    return lambda v: v in choices


def _check_media_dir(key: str, path: Any, exts: tuple[str, ...]) -> None:
    if path is None:
        return
    p = Path(str(path)).expanduser()
    if not p.is_dir():
        raise ConfigError(f"{key}={str(path)!r} is not a directory; allowed: a directory of {'/'.join(exts)} files or null")
    if not any(f.suffix.lower() in exts for f in p.iterdir()):
        raise ConfigError(f"{key}={str(path)!r} holds no {'/'.join(exts)} files; allowed: a directory of such files or null")


def validate(cfg: DictConfig) -> None:
    """Raise ConfigError (one line) for the first invalid value; nothing is created on disk."""
    seed = _check(cfg, "seed", _int(0), "an integer >= 0")
    _check(cfg, "steps", _int(1), "an integer number of env steps >= 1")
    _check(cfg, "run_dir", lambda v: isinstance(v, str) and v != "", "a directory path")
    _check(cfg, "resume", lambda v: v is None or (isinstance(v, str) and v != ""), "null, last, auto, or a checkpoint path")
    _check(cfg, "env.image_size", _int(16), "an integer >= 16 (pixels)")
    _check(cfg, "env.frame_stack", _int(1), "an integer >= 1")
    _check(cfg, "env.episode_length", _int(1), "an integer >= 1 (env steps)")
    _check(cfg, "env.camera_id", lambda v: v is None or _is_int(v), "null or an integer camera id")
    _check(cfg, "task.name", lambda v: isinstance(v, str) and v != "", "a task name (e.g. cup_catch or any domain_task)")
    repeat = _check(cfg, "task.action_repeat", lambda v: v is None or _int(1)(v), "null or an integer >= 1")
    if repeat is not None:
        _check(cfg, "env.episode_length", lambda v: v >= repeat, f"an integer >= task.action_repeat ({repeat})")
    _check(cfg, "task.critic_lr", lambda v: v is None or _pos_float(v), "null or a float > 0")
    _check(cfg, "task.actor_lr", lambda v: v is None or _pos_float(v), "null or a float > 0")
    _check(cfg, "replay.capacity", _int(2), "an integer >= 2 (frame slots)")
    _check(cfg, "replay.storage", _choice("auto", "ram", "memmap", "device"), "auto, ram, memmap, device")
    n_step = _check(cfg, "replay.n_step", _int(1), "an integer >= 1")
    stack = int(_get(cfg, "env.frame_stack")) if _get(cfg, "agent.obs") == "pixels" else 1
    _check(cfg, "replay.capacity", lambda v: v >= stack + n_step + 1,
           f"an integer >= frame_stack + n_step + 1 = {stack + n_step + 1} (frame slots: one full transition)")
    _check(cfg, "eval.every", _int(1), "an integer >= 1 (env steps)")
    _check(cfg, "eval.episodes", _int(1), "an integer >= 1")
    offset = _check(cfg, "eval.seed_offset", _int(0), "an integer >= 0")
    devices = _get(cfg, "trainer.devices")
    nodes = _get(cfg, "trainer.num_nodes")
    ranks = (int(devices) if _is_int(devices) else 1) * (int(nodes) if _is_int(nodes) else 1)
    top = max(int(seed) + int(offset), int(seed) + RANK_SEED_STRIDE * (ranks - 1))
    if top >= SEED_LIMIT:
        raise ConfigError(
            f"seed={seed} is invalid with eval.seed_offset={offset} and {ranks} rank(s): derived seeds reach {top}; "
            f"allowed: seed + eval.seed_offset and seed + {RANK_SEED_STRIDE} x (ranks - 1) below 2**32"
        )
    for key in ("eval.video", "allow_config_change", "trainer.deterministic", "agent.share_next_crop",
                "logger.tensorboard", "logger.csv", "logger.progress"):
        _check(cfg, key, _bool, "true or false")
    _check(cfg, "logger.progress_every_s", _pos_float, "a finite number of seconds > 0")
    _check(cfg, "checkpoint.every", _int(1), "an integer >= 1 (env steps)")
    _check(cfg, "checkpoint.keep_last", _int(1), "an integer >= 1")
    _check(cfg, "logger.log_every", _int(1), "an integer >= 1 (updates)")
    if OmegaConf.select(cfg, "logger.wandb", default=None) is not None:  # logger=wandb
        _check(cfg, "logger.wandb.mode", _choice("offline", "online", "disabled"), "offline, online, disabled")
    a = "agent."
    _check(cfg, a + "obs", _choice("pixels", "state"), "pixels, state")
    aug = _check(cfg, a + "augment", _choice("crop", "translate", "shift", "identity"), "crop, translate, shift, identity")
    _check(cfg, a + "feature_tanh", _bool, "true or false")
    _check(cfg, a + "shift_pad", _int(0), "an integer >= 0 (pixels)")
    for k in ("critic_views", "target_views"):
        views = _check(cfg, a + k, lambda v: _is_int(v) and 1 <= v <= 8, "an integer in 1..8")
        if views > 1 and aug == "identity":
            raise ConfigError(f"agent.{k}={views} is invalid with agent.augment='identity': every view would be identical; allowed: 1, or augment=crop|translate|shift")
    for k in ("feature_dim", "num_layers", "num_filters", "hidden_dim", "batch_size", "updates_per_step"):
        _check(cfg, a + k, _int(1), "an integer >= 1")
    _check(cfg, a + "init_steps", _int(1), "an integer >= 1 (policy steps)")
    for k in ("actor_update_freq", "target_update_freq"):
        _check(cfg, a + k, _int(1), "an integer >= 1 (updates)")
    for k in ("actor_lr", "critic_lr", "alpha_lr", "init_temperature"):
        _check(cfg, a + k, _pos_float, "a float > 0")
    for k in ("actor_beta", "critic_beta", "alpha_beta", "discount"):
        hi_ok = k == "discount"  # gamma = 1 is legal; an Adam beta1 of 1 is not
        _check(cfg, a + k, lambda v, hi_ok=hi_ok: _num(v) and (0 <= v < 1 or (hi_ok and v == 1)),
               "a float in [0, 1]" if hi_ok else "a float in [0, 1)")
    for k in ("critic_tau", "encoder_tau"):
        _check(cfg, a + k, lambda v: _num(v) and 0 < v <= 1, "a float in (0, 1]")
    _check(cfg, a + "log_prob_correction", _choice("exact", "rad"), "exact, rad")
    lo_std = _check(cfg, a + "log_std_min", _num, "a finite float")
    _check(cfg, a + "log_std_max", lambda v: _num(v) and v > lo_std, f"a finite float > agent.log_std_min ({lo_std})")
    _check(cfg, a + "image_size", lambda v: v is None or _int(16)(v), "null or an integer >= 16")
    render = _get(cfg, a + "image_size") or _get(cfg, "env.image_size")
    if aug == "crop":
        _check(cfg, a + "crop_size", lambda v: _int(8)(v) and v <= render, f"an integer in [8, {render}] (the render size)")
    elif aug == "translate":
        _check(cfg, a + "crop_size", lambda v: _is_int(v) and v >= render, f"an integer >= {render} (the translate canvas)")
    if _get(cfg, a + "obs") == "pixels":
        seen = int(render if aug in ("identity", "shift") else _get(cfg, a + "crop_size"))
        layers = int(_get(cfg, a + "num_layers"))
        # one stride-2 3x3 conv, then (layers - 1) valid 3x3 convs: the output must keep >= 1 pixel
        need = 2 * (2 * (layers - 1) + 1) + 1
        if (seen - 3) // 2 + 1 - 2 * (layers - 1) < 1:
            raise ConfigError(f"agent.num_layers={layers} is invalid for an encoder input of {seen} px; "
                              f"allowed: an input of at least {need} px for {layers} layers, or fewer layers")
    aux = _check(cfg, a + "aux.name", _choice(*AUX_NAMES), ", ".join(AUX_NAMES))
    if aux != "none" and _get(cfg, a + "obs") != "pixels":
        raise ConfigError(f"agent.aux.name={aux!r} needs agent.obs=pixels; allowed: pixels")
    if aux != "none":
        _check(cfg, a + "aux.lr", _pos_float, "a finite float > 0")
        _check(cfg, a + "aux.beta1", lambda v: _num(v) and 0 <= v < 1, "a float in [0, 1)")
    if aux == "curl":
        if aug == "identity":
            raise ConfigError("agent.augment='identity' is invalid with agent.aux.name='curl': anchor and positive would be identical; allowed: crop, translate, shift")
        _check(cfg, a + "aux.encoder_double_step", _bool, "true or false")
    elif aux == "sac_ae":
        _check(cfg, a + "aux.bits", lambda v: _is_int(v) and 1 <= v <= 8, "an integer in 1..8")
        for k in ("latent_lambda", "decoder_weight_decay"):
            _check(cfg, a + f"aux.{k}", lambda v: _num(v) and v >= 0, "a finite float >= 0")
    elif aux == "dbc":
        _check(cfg, a + "aux.bisim_coef", lambda v: _num(v) and v >= 0, "a finite float >= 0")
        _check(cfg, a + "aux.transition", _choice("probabilistic", "deterministic"), "probabilistic, deterministic")
        _check(cfg, a + "aux.hidden_dim", _int(1), "an integer >= 1")
        _check(cfg, a + "aux.decoder_weight_decay", lambda v: _num(v) and v >= 0, "a finite float >= 0")
        if n_step != 1:  # the bisimulation metric and the transition model are one-step quantities
            raise ConfigError(f"replay.n_step={n_step} is invalid with agent.aux.name='dbc'; allowed: 1")
    if aux == "s2r":
        n = _check(cfg, a + "aux.n_views", lambda v: _is_int(v) and 1 <= v <= 4, "an integer in 1..4")
        if aug == "identity":
            raise ConfigError("agent.augment='identity' is invalid with agent.aux.name='s2r': every view would be identical; allowed: crop, translate, shift")
        obj = _check(cfg, a + "aux.objective", _choice("mceb", "ceb", "mib"), "mceb, ceb, mib")
        _check(cfg, a + "aux.predict", _choice("both", "latent", "reward"), "both, latent, reward")
        _check(cfg, a + "aux.targets", _choice("encoder", "ema_heads"), "encoder, ema_heads")
        if obj == "ceb" and n != 1:
            raise ConfigError(f"agent.aux.n_views={n} is invalid for objective ceb; allowed: 1")
        if obj in ("mceb", "mib") and n < 2:
            raise ConfigError(f"agent.aux.n_views={n} is invalid for objective {obj}; allowed: 2..4 (ceb for 1)")
        for k in ("latent_dim", "hidden_dim"):
            _check(cfg, a + f"aux.{k}", _int(1), "an integer >= 1")
        _check(cfg, a + "aux.learn_predictor_std", _bool, "true or false")
        for k in ("start", "end"):
            _check(cfg, a + f"aux.beta.{k}", _pos_float, "a finite float > 0")
        _check(cfg, a + "aux.beta.length", _int(1), "an integer >= 1 (env steps)")
        _check(cfg, a + "aux.beta.update_every", _int(1), "an integer >= 1 (env steps)")
        per_view = _get(cfg, a + "aux.beta.per_view")
        if per_view is not None:
            if not OmegaConf.is_list(per_view) or len(per_view) != n:
                raise ConfigError(f"agent.aux.beta.per_view={per_view!r} is invalid; allowed: null or a list of one {{start, end}} per view ({n})")
            for j in range(n):
                for k in ("start", "end"):
                    _check(cfg, a + f"aux.beta.per_view.{j}.{k}", _pos_float, "a finite float > 0")
    bg = _get(cfg, "setting.background")
    if bg is not None:
        kind = _check(cfg, "setting.background.kind", _choice("image", "video"), "image, video")
        exts = IMAGE_EXTS if kind == "image" else VIDEO_EXTS
        if _get(cfg, a + "obs") != "pixels":
            raise ConfigError(f"setting={cfg.setting.name!r} needs pixel observations; agent.obs=state sees no background")
        for k in ("source_dir", "eval_source_dir"):
            _check_media_dir(f"setting.background.{k}", _get(cfg, f"setting.background.{k}"), exts)
    _check(cfg, "trainer.devices", lambda v: v == "auto" or _int(1)(v), "auto or an integer >= 1")
    _check(cfg, "trainer.num_nodes", _int(1), "an integer >= 1")
    _check(cfg, "trainer.precision", _choice("32-true", "bf16-mixed", "auto"), "32-true, bf16-mixed, auto")
    _check(cfg, "trainer.channels_last", lambda v: v is None or isinstance(v, bool), "null, true, false")
    _check(cfg, "trainer.threads", lambda v: v == "auto" or _int(1)(v), "auto or an integer >= 1 (torch intra-op threads)")
