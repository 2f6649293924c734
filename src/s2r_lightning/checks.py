"""Config value checks: read a key of a composed config and refuse a bad value in one line.

Shared by `config.validate` and the auxiliary losses' `check_config` (each loss checks its own
`agent.aux.*` keys), so both speak the same `key=value is invalid; allowed: ...` messages.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from s2r_lightning.errors import ConfigError


def get(cfg: DictConfig, key: str) -> Any:
    """The value at the dotted `key`; ConfigError for a missing mandatory value or a bad
    interpolation."""
    try:
        return OmegaConf.select(cfg, key, throw_on_missing=True)
    except OmegaConfBaseException as err:  # missing mandatory value, bad interpolation
        first = str(err).strip().splitlines()[0]
        raise ConfigError(f"{key}: {first}") from None


def check(cfg: DictConfig, key: str, ok: Callable[[Any], bool], allowed: str) -> Any:
    """The value at `key` if `ok(value)`, else ConfigError naming the key and what is allowed."""
    value = get(cfg, key)
    try:
        good = ok(value)
    except (TypeError, ValueError):
        good = False
    if not good:
        raise ConfigError(f"{key}={value!r} is invalid; allowed: {allowed}")
    return value


def is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) or (isinstance(v, float) and v.is_integer())


def int_at_least(lo: int) -> Callable[[Any], bool]:
    return lambda v: is_int(v) and v >= lo


def num(v: Any) -> bool:
    """A finite real number (bools are not numbers here; inf / nan are refused)."""
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def pos_float(v: Any) -> bool:
    return num(v) and v > 0


def boolean(v: Any) -> bool:
    return isinstance(v, bool)


def choice(*choices: Any) -> Callable[[Any], bool]:
    return lambda v: v in choices
