"""Run-time errors a user can act on: each prints as one line (`error: ...`) and exits non-zero."""

from __future__ import annotations


class ConfigError(ValueError):
    """A user-facing configuration error (printed as one line, exit code 2)."""


class ResourceError(RuntimeError):
    """A resource ran out (disk space for a checkpoint or the memmap replay): names the path,
    what was needed and what was free, and what is left intact."""


def gib(n: float) -> str:
    return f"{n / 2**30:.2f} GiB"


def free_bytes(path: str) -> int:
    """Free bytes for an unprivileged writer on the filesystem holding `path`."""
    import os

    st = os.statvfs(path)
    return st.f_bavail * st.f_frsize
