"""The run directory's life: one owner at a time, which checkpoint a start continues from.

- `RunDirLock`: an exclusive `flock` on `run_dir/.lock`, held for the life of the process and
  released by the kernel when it dies (kill -9, OOM): a second launch is refused naming the
  owner's pid, and no stale lock can ever block a requeue.
- `loadable(path)`: is this file an s2r-lightning checkpoint that loads (not empty, truncated,
  garbage or some other torch file)?
- `resumable(path)`: loadable and, for a multi-rank run, with every other rank's state beside it
  from the same env step (a kill can fall between two ranks' writes).
- `decide_start(run_dir, resume)`: which checkpoint to continue from (or none), or a one-line
  refusal; `resume=auto` continues from the newest resumable checkpoint and otherwise starts
  afresh, so a cluster requeue always makes progress.
- `clean_orphans(dir)`: temporary checkpoint files a killed write left behind.
- `set_aside_later(run_dir, step)`: a resume from a checkpoint older than the run's newest moves
  the later checkpoints (and copies the logs as they were) out of the run's way.
- `create(run_dir)`: make the directory, or refuse in one line (a file in the way, read-only,
  no permission, a full disk) before anything is created.
"""

from __future__ import annotations

import errno
import fcntl
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from s2r_lightning.errors import check_writable_dir, os_error

LOCK_NAME = ".lock"
#: what a run writes into its directory (besides the lock and checkpoints)
RUN_OUTPUTS = ("config.yaml", "metrics.csv", "eval.csv", "tensorboard", "videos", "replay", "wandb", "wandb_run_id")
ABANDONED = "abandoned_start"
#: where a resume from an older checkpoint puts what came after it: `<SUPERSEDED>_<env step>`
SUPERSEDED = "superseded_after"
#: the best evaluation's checkpoint (checkpoint.save_best): written at an evaluation, so an attempt
#: killed before its first periodic checkpoint can leave one
BEST_CHECKPOINT = "best.ckpt"


class RunDirError(ValueError):
    """A run directory cannot be used as asked (one line, names the path and what is allowed)."""


class RunDirLock:
    """Exclusive lock on `run_dir/.lock` (the file holds the owner's pid). Not re-entrant."""

    def __init__(self, run_dir: Path) -> None:
        self.path = Path(run_dir) / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> None:
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:  # read-only, not ours, a full disk: one line, not a traceback
            raise os_error(f"run_dir={str(self.path.parent)!r}", err) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            os.close(fd)
            if err.errno in (errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOLCK, errno.EINVAL):
                raise RunDirError(  # e.g. a cluster filesystem mounted without flock
                    f"run_dir={str(self.path.parent)!r} is on a filesystem without file locks ({os.strerror(err.errno)}); "
                    "allowed: a run_dir on a filesystem with flock (a local disk, or one mounted with flock)"
                ) from None
            if err.errno not in (errno.EWOULDBLOCK, errno.EACCES):
                raise
            owner = self.path.read_text().strip() or "unknown"
            raise RunDirError(
                f"run_dir={str(self.path.parent)!r} is in use by another process (pid {owner}); "
                "allowed: wait for it to end, stop it, or use another run_dir"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the flock
            self._fd = None


def create(run_dir: Path) -> None:
    """Make `run_dir` (and its parents), or refuse in one line naming the path and what to do:
    a file in its place or above it, a read-only filesystem, no permission, a full disk. Checked
    first, so a refused run creates nothing; an existing file is never replaced."""
    what = f"run_dir={str(run_dir)!r}"
    check_writable_dir(what, run_dir)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise os_error(what, err) from None


def write_text(run_dir: Path, name: str, text: str) -> None:
    """`run_dir/name` := text; a failed write is one line naming the file (ConfigError or ResourceError)."""
    try:
        (run_dir / name).write_text(text)
    except OSError as err:
        raise os_error(f"run_dir={str(run_dir)!r}", err) from None


#: keys of config.yaml that say how and where this process was launched, not how the run trains
PER_LAUNCH_KEYS = ("resume", "allow_config_change", "run_dir")


def refresh_config(run_dir: Path, text: str, resume_step: int) -> str | None:
    """On a resume: config.yaml := `text` (this segment's resolved config) where it changes more
    than PER_LAUNCH_KEYS (a longer budget, another evaluation cadence, ...); the config it replaces
    is kept as `config.until_<resume_step>.yaml`. Returns a notice naming what changed, or None.
    config.yaml so always holds the config the run finishes under (its budget for the ledger)."""
    import yaml  # PyYAML comes with omegaconf

    path = run_dir / "config.yaml"
    try:
        then = yaml.safe_load(path.read_text()) if path.is_file() else None
    except yaml.YAMLError:
        then = None  # unreadable: replaced below, its text kept
    now = yaml.safe_load(text)
    flat_then, flat_now = flatten(then), flatten(now)
    changed = sorted(k for k in set(flat_then) | set(flat_now)
                     if k.split(".")[0] not in PER_LAUNCH_KEYS and flat_then.get(k) != flat_now.get(k))
    if then is not None and not changed:
        return None
    kept = f"config.until_{resume_step}.yaml"
    try:
        if path.is_file():
            os.replace(path, run_dir / kept)
        path.write_text(text)
    except OSError as err:
        raise os_error(f"run_dir={str(run_dir)!r}", err) from None
    shown = "; ".join(f"{k}: {flat_then.get(k)!r} -> {flat_now.get(k)!r}" for k in changed[:4])
    more = "; ..." if len(changed) > 4 else ""
    return f"config.yaml now holds this segment's config ({shown or 'unreadable before'}{more}); the previous one is {kept}"


def flatten(d: object, prefix: str = "") -> dict[str, object]:
    """{'a.b': leaf} of a nested dict (a leaf at the top: {})."""
    if not isinstance(d, dict):
        return {prefix: d} if prefix else {}
    out: dict[str, object] = {}
    for k, v in d.items():
        out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    return out


def _torch_file(path: Path) -> object | None:
    """What the torch file at `path` holds (mmap: no full read of the replay), or None when it is
    missing, empty, truncated, garbage, or another project's pickled objects that do not import."""
    import pickle
    import zipfile

    import torch

    if not path.is_file() or path.stat().st_size == 0:
        return None
    try:
        return torch.load(path, map_location="cpu", weights_only=False, mmap=True)
    except (RuntimeError, EOFError, OSError, ValueError, pickle.UnpicklingError, zipfile.BadZipFile,
            AttributeError, ImportError):
        # torch's zip reader raises RuntimeError on a truncated file
        return None


def _load(path: Path) -> dict | None:
    """The checkpoint at `path`, or None when it is not one of this project's that loads."""
    ckpt = _torch_file(path)
    ok = isinstance(ckpt, dict) and "counters" in ckpt and "run_config" in ckpt and "state_dict" in ckpt
    return ckpt if ok else None  # type: ignore[return-value]


def loadable(path: Path) -> bool:
    """True iff `path` loads as a checkpoint of this project."""
    return _load(path) is not None


def rank_sidecar(checkpoint: str | Path, rank: int) -> Path:
    """Where rank > 0 keeps its env / buffer / RNG state beside a checkpoint."""
    return Path(f"{checkpoint}.rank{rank}")


def rank_state_problem(path: Path, ckpt: dict) -> str | None:
    """Why checkpoint `ckpt` (loaded from `path`) of a multi-rank run cannot be continued: a
    rank's state file beside it is missing, does not load, or was written at another env step
    (a kill between the ranks' writes of last.ckpt); None when every rank's is there (and always
    for a one-rank run)."""
    counters = ckpt.get("counters", {})
    for rank in range(1, int(counters.get("world_size", 1))):
        side = rank_sidecar(path, rank)
        state = _torch_file(side)
        if not isinstance(state, dict) or "collector" not in state or "buffer" not in state:
            return f"rank {rank}'s state {side.name} is missing or does not load"
        if "env_steps" in state and int(state["env_steps"]) != int(counters.get("env_steps", -1)):
            return (f"rank {rank}'s state {side.name} is from env step {int(state['env_steps'])}, the checkpoint "
                    f"from {int(counters.get('env_steps', -1))} (per rank)")
    return None


def resumable(path: Path) -> bool:
    """True iff a run can continue from `path`: loadable, and every rank's state beside it."""
    ckpt = _load(path)
    return ckpt is not None and rank_state_problem(path, ckpt) is None


def checkpoints_newest_first(ckpt_dir: Path) -> list[Path]:
    """last.ckpt, then step_*.ckpt from the newest env step down."""
    steps = sorted(ckpt_dir.glob("step_*.ckpt"), reverse=True)
    last = ckpt_dir / "last.ckpt"
    return ([last] if last.exists() else []) + steps


def newest_loadable(ckpt_dir: Path) -> Path | None:
    """The newest checkpoint a run can continue from (`resumable`), or None."""
    return next((p for p in checkpoints_newest_first(ckpt_dir) if resumable(p)), None)


@dataclass(frozen=True)
class Start:
    """How a run starts: from `checkpoint` (None: afresh); `notice` is printed as one line."""

    checkpoint: Path | None
    notice: str | None = None
    abandon: bool = False  # move an earlier attempt's outputs aside before starting afresh


def _holds_outputs(run_dir: Path) -> bool:
    return any((run_dir / name).exists() for name in RUN_OUTPUTS)


def decide_start(run_dir: Path, resume: str | None) -> Start:
    """resume: None (a new run), "last", "auto", or a checkpoint path. Read-only."""
    ckpt_dir = run_dir / "checkpoints"
    existing = checkpoints_newest_first(ckpt_dir) if ckpt_dir.is_dir() else []
    if resume is None:
        if existing:
            raise RunDirError(
                f"run_dir={str(run_dir)!r} already holds a run with checkpoints; allowed: resume=last or "
                "resume=auto to continue it, or a new run_dir"
            )
        if _holds_outputs(run_dir):
            return Start(None, f"run_dir={str(run_dir)!r} holds an earlier start that never reached a checkpoint: "
                         "its outputs are moved aside and the run starts afresh", abandon=True)
        return Start(None)
    if resume == "auto":
        found = newest_loadable(ckpt_dir) if existing else None
        if found is not None:
            skipped = [p.name for p in existing[: existing.index(found)]]
            note = f" ({', '.join(skipped)} did not load)" if skipped else ""
            return Start(found, f"resume=auto: continuing from {found}{note}")
        note = " (none of its checkpoints loads)" if existing else ""
        return Start(None, f"resume=auto: no checkpoint in {str(ckpt_dir)!r}{note}; starting afresh",
                     abandon=_holds_outputs(run_dir) or bool(existing))
    if resume == "last":
        last = ckpt_dir / "last.ckpt"
        ckpt = _load(last)
        problem = rank_state_problem(last, ckpt) if ckpt is not None else None
        if ckpt is not None and problem is None:
            return Start(last)
        other = newest_loadable(ckpt_dir) if existing else None
        what = f": {problem}" if problem else (" is not a loadable checkpoint" if last.exists() else " does not exist")
        hint = f"the newest loadable one is {str(other)!r} (or use resume=auto)" if other else "resume=auto starts afresh"
        raise RunDirError(f"resume=last: {str(last)!r}{what}; allowed: {hint}")
    path = Path(resume)
    if not path.is_file():
        raise RunDirError(f"resume={resume!r}: no file there; allowed: last, auto or an existing .ckpt path")
    ckpt = _load(path)
    if ckpt is None:
        raise RunDirError(f"not a checkpoint: {path}; allowed: a checkpoint written by s2r-lightning, last or auto")
    problem = rank_state_problem(path, ckpt)
    if problem is not None:
        raise RunDirError(f"resume={resume!r}: {problem}; allowed: a checkpoint with every rank's state beside it, "
                          "or resume=auto (the newest such one)")
    return Start(path)


def free_folder(run_dir: Path, name: str) -> Path:
    """run_dir/name, or name_2, name_3, ... : the first that does not exist (nothing is replaced)."""
    dest, n = run_dir / name, 1
    while dest.exists():
        n += 1
        dest = run_dir / f"{name}_{n}"
    return dest


def abandon_outputs(run_dir: Path) -> Path:
    """Move an earlier attempt's outputs to run_dir/abandoned_start/ (abandoned_start_2/, ... when
    an earlier one is there: nothing is replaced or deleted) and return that folder. Its
    checkpoints go too, to <that folder>/checkpoints/: its best.ckpt (left in place, it would pass
    for the new attempt's best until the new attempt's first evaluation) and, where resume=auto
    found none that loads, its step files and last.ckpt (left in place, they would outrank the new
    attempt's own: keep_last keeps the newest env steps)."""
    dest = free_folder(run_dir, ABANDONED)
    dest.mkdir()
    for name in RUN_OUTPUTS:
        src = run_dir / name
        if src.exists():
            src.rename(dest / name)
    ckpt_dir = run_dir / "checkpoints"
    old = [p for p in [ckpt_dir / BEST_CHECKPOINT, *checkpoints_newest_first(ckpt_dir)] if p.is_file()] \
        if ckpt_dir.is_dir() else []
    if old:
        (dest / "checkpoints").mkdir()
    for p in old:
        for f in [p, *sorted(ckpt_dir.glob(p.name + ".rank*"))]:
            f.rename(dest / "checkpoints" / f.name)
    return dest


def _step_of(path: Path) -> int | None:
    """The env step in a step checkpoint's name (step_000040000.ckpt -> 40000), else None."""
    digits = path.name.removeprefix("step_").removesuffix(".ckpt")
    return int(digits) if path.name.startswith("step_") and path.name.endswith(".ckpt") and digits.isdigit() else None


def set_aside_later(run_dir: Path, step: int) -> tuple[Path, int] | None:
    """Before a resume from env step `step`: move the step checkpoints of later env steps (each
    rank's file) and a last.ckpt that names one of them into run_dir/superseded_after_<step>/
    (a new name if that exists), with copies of eval.csv and metrics.csv as they were (the resumed
    run drops their rows after `step`). Left in place, the later files would outrank the resumed
    run's own: keep_last prunes by env step, and a resume takes the newest. Returns (that folder,
    the newest env step moved), or None when no checkpoint is later than `step`."""
    ckpt_dir = run_dir / "checkpoints"
    later = sorted(p for p in ckpt_dir.glob("step_*.ckpt") if (s := _step_of(p)) is not None and s > step)
    if not later:
        return None
    dest = free_folder(run_dir, f"{SUPERSEDED}_{step}")
    (dest / "checkpoints").mkdir(parents=True)
    for name in ("eval.csv", "metrics.csv"):
        if (run_dir / name).is_file():
            shutil.copy2(run_dir / name, dest / name)
    last = ckpt_dir / "last.ckpt"
    moved = [last] if last.is_file() and any(os.path.samefile(last, p) for p in later) else []
    for p in [*later, *moved]:
        for f in [p, *sorted(ckpt_dir.glob(p.name + ".rank*"))]:
            f.rename(dest / "checkpoints" / f.name)
    return dest, max(_step_of(p) or 0 for p in later)


def clean_orphans(ckpt_dir: Path) -> list[Path]:
    """Delete `*.tmp` files a killed checkpoint write left in `ckpt_dir`; return them."""
    if not ckpt_dir.is_dir():
        return []
    orphans = sorted(p for p in ckpt_dir.iterdir() if p.name.endswith(".tmp") or ".tmp." in p.name)
    for p in orphans:
        p.unlink()
    return orphans
