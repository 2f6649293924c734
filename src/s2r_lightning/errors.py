"""Run-time errors a user can act on: each prints as one line (`error: ...`) and exits non-zero."""

from __future__ import annotations

import argparse
import errno
import os
import sys
from pathlib import Path
from typing import NoReturn


class ConfigError(ValueError):
    """A user-facing configuration error (printed as one line, exit code 2)."""


class ResourceError(RuntimeError):
    """A resource ran out (disk space for a checkpoint or the memmap replay): names the path,
    what was needed and what was free, and what is left intact."""


def gib(n: float) -> str:
    return f"{n / 2**30:.2f} GiB"


def free_bytes(path: str) -> int:
    """Free bytes for an unprivileged writer on the filesystem holding `path`."""
    st = os.statvfs(path)
    return st.f_bavail * st.f_frsize


def nearest_existing(path: str | os.PathLike[str]) -> Path:
    """`path` itself, or its closest ancestor that exists (what creating `path` would write into)."""
    p = Path(os.path.abspath(path))
    while not os.path.lexists(p) and p != p.parent:
        p = p.parent
    return p


def _blocking_file(path: Path) -> Path | None:
    """The existing component of `path` (itself or an ancestor) that is not a directory, if any."""
    p = nearest_existing(path)
    return None if p.is_dir() else p


def _read_only(path: Path) -> bool:
    try:
        return bool(os.statvfs(path).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def check_writable_dir(what: str, path: str | os.PathLike[str]) -> None:
    """Refuse, before anything is created, a directory `path` that cannot be made or written to:
    a file at its place or above it, a read-only filesystem, no write permission. `what` names it
    as the user gave it (`run_dir='runs/x'`, `--out='videos'`). Raises ConfigError (one line)."""
    target = Path(path)
    blocking = _blocking_file(target)
    if blocking is not None:
        where = "is a file" if blocking == Path(os.path.abspath(target)) else f"lies under the file {str(blocking)!r}"
        raise ConfigError(f"{what} {where}, not a directory; allowed: a directory path (the file is left as it is)")
    base = nearest_existing(target)
    if _read_only(base):
        raise ConfigError(f"{what}: {str(base)!r} is on a read-only filesystem; allowed: a path on a writable filesystem")
    if not os.access(base, os.W_OK | os.X_OK):
        raise ConfigError(f"{what}: no permission to write in {str(base)!r}; allowed: a directory you can write "
                          "(or change its permissions)")


def os_error(what: str, err: OSError) -> ConfigError | ResourceError:
    """The one-line error for a failed write under a user's path: ResourceError for a full disk,
    ConfigError (another path will do) otherwise."""
    path = str(err.filename) if err.filename is not None else "?"
    code = err.errno
    if code in (errno.ENOSPC, errno.EDQUOT):
        free = gib(free_bytes(str(nearest_existing(path))))
        return ResourceError(f"{what}: no space left to write {path!r} ({free} free there); "
                             "allowed: free disk space, or a path on another disk")
    if code == errno.EROFS:
        return ConfigError(f"{what}: {path!r} is on a read-only filesystem; allowed: a path on a writable filesystem")
    if code in (errno.EACCES, errno.EPERM):
        return ConfigError(f"{what}: permission denied writing {path!r}; allowed: a path you can write "
                           "(or change its permissions)")
    blocking = _blocking_file(Path(path)) if code in (errno.ENOTDIR, errno.EEXIST) else None
    if blocking is not None:
        return ConfigError(f"{what}: {str(blocking)!r} is a file, not a directory; allowed: a directory path "
                           "(the file is left as it is)")
    return ConfigError(f"{what}: cannot write {path!r} ({err.strerror or type(err).__name__}); allowed: a writable path")


class OneLineParser(argparse.ArgumentParser):
    """argparse for the project's commands: a bad argument is one line, `error: ...; allowed:
    ...`, exit code 2 (argparse's own prints the usage and a second line)."""

    def error(self, message: str) -> NoReturn:
        print(f"error: {message}; allowed: see {self.prog} --help", file=sys.stderr)
        raise SystemExit(2)
