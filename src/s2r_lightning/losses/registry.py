"""The auxiliary losses by `agent.aux.name`: each loss class and the schema of its config keys.

A loss module registers its class where it defines it:

    @register("curl", schema=CurlAuxSchema)
    class CURLLoss(AuxLoss): ...

The lookups (`names`, `entry`, `schemas`) first import every module of this package, so a new
module is found without being listed anywhere: build, config and schema read the names, classes
and schemas from here.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, TypeVar

if TYPE_CHECKING:  # annotations only: base.py imports nothing from here
    from s2r_lightning.losses.base import AuxLoss

#: agent.aux.name of an agent without an auxiliary loss (RAD, SAC, DrQ)
NONE = "none"

L = TypeVar("L", bound="type[AuxLoss]")


@dataclass(frozen=True)
class AuxEntry:
    name: str
    loss: type[AuxLoss]  # built by loss.from_config(cfg.agent, ...)
    schema: type  # dataclass of the agent.aux keys (Hydra ConfigStore: aux_<name>_schema)


_ENTRIES: dict[str, AuxEntry] = {}
_scanned = False


def register(name: str, *, schema: type) -> Callable[[L], L]:
    """Class decorator: `name` (agent.aux.name) builds this loss; `schema` types its keys."""

    def add(cls: L) -> L:
        if name == NONE:
            raise ValueError(f"aux loss name {name!r} is reserved: it means no auxiliary loss")
        known = _ENTRIES.get(name)
        # Compared by where the class is defined, so importlib.reload of its module re-registers it.
        if known is not None and _where(known.loss) != _where(cls):
            raise ValueError(f"aux loss name {name!r} is taken by {_where(known.loss)}")
        _ENTRIES[name] = AuxEntry(name=name, loss=cls, schema=schema)
        return cls

    return add


def _where(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def _scan() -> None:
    """Import every module of s2r_lightning.losses once: their decorators fill the registry."""
    global _scanned
    if _scanned:
        return
    package = importlib.import_module(__package__)
    for info in pkgutil.iter_modules(package.__path__):
        importlib.import_module(f"{__package__}.{info.name}")
    _scanned = True


def names() -> tuple[str, ...]:
    """The agent.aux.name choices: `none`, then the registered losses by name (an order that does
    not depend on which loss module happened to be imported first)."""
    _scan()
    return (NONE, *sorted(_ENTRIES))


def entry(name: str) -> AuxEntry:
    """The registered loss `name` (KeyError naming the choices when there is none)."""
    _scan()
    if name not in _ENTRIES:
        raise KeyError(f"no auxiliary loss {name!r}; registered: {', '.join(_ENTRIES)}")
    return _ENTRIES[name]


def schemas() -> dict[str, type]:
    """agent.aux.name -> the schema dataclass of its keys."""
    _scan()
    return {name: _ENTRIES[name].schema for name in sorted(_ENTRIES)}
