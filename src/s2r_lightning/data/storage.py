"""Slot storage backends for FrameReplayBuffer: RAM (numpy), disk memmap, device (torch).

Every backend holds, per physical slot p in [0, capacity):
    frames   (capacity, *frame_shape)  frame dtype (uint8 pixels / float32 state)
    actions  (capacity, action_dim)    float32, the action that led to the slot's frame
    slot_ids (capacity,)               int64 host array: the absolute slot index last written at p
                                       (-1 = never). It is written last, so it is the commit mark
                                       that tells a reopened memmap which bytes are trustworthy.
`frames` and `actions` are exposed as torch tensors on `self.device` (host backends wrap their
numpy / memmap arrays without copying). `gather` is the one read path: host backends use np.take
(a memcpy per frame, several times faster than torch's CPU index_select on uint8), the device
backend ships the small index array once and gathers on the device.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

STORAGE_KINDS = ("ram", "memmap", "device")
#: the memmap files of one buffer: frames, actions, slot ids
MEMMAP_NAMES = ("frames", "actions", "slot_ids")


def frame_bytes(frame_shape: tuple[int, ...], frame_dtype: np.dtype | type) -> int:
    return int(np.prod(frame_shape)) * np.dtype(frame_dtype).itemsize


def slot_bytes(frame_shape: tuple[int, ...], frame_dtype: np.dtype | type, action_dim: int) -> int:
    """Bytes one slot takes in a storage: its frame, its float32 action and its int64 slot id."""
    return frame_bytes(frame_shape, frame_dtype) + 4 * int(action_dim) + 8


def _memmap_shapes(
    capacity: int, frame_shape: tuple[int, ...], frame_dtype: np.dtype, action_dim: int
) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    return {
        "frames": ((capacity, *frame_shape), np.dtype(frame_dtype)),
        "actions": ((capacity, action_dim), np.dtype(np.float32)),
        "slot_ids": ((capacity,), np.dtype(np.int64)),
    }


def memmap_new_bytes(
    directory: str | Path, *, capacity: int, frame_shape: tuple[int, ...], frame_dtype: np.dtype | type,
    action_dim: int,
) -> int:
    """Disk bytes a MemmapStorage in `directory` would newly allocate: every file it creates is
    reserved in full up front; an existing file is reopened (or refused), never grown."""
    shapes = _memmap_shapes(int(capacity), tuple(frame_shape), np.dtype(frame_dtype), int(action_dim))
    return sum(
        int(np.prod(shape)) * dtype.itemsize
        for name, (shape, dtype) in shapes.items()
        if not (Path(directory) / f"{name}.npy").exists()
    )


def memory_available() -> int | None:
    """Bytes this process may still allocate in RAM without swapping or being OOM-killed: Linux's
    MemAvailable, capped by what this process's memory cgroup (a SLURM job, a container) leaves.
    None where neither can be read (not Linux)."""
    found: list[int] = []
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                found.append(int(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        pass
    left = _cgroup_memory_left()
    if left is not None:
        found.append(left)
    return min(found) if found else None


def _cgroup_memory_left() -> int | None:
    """The least any memory cgroup above this process leaves (limit - usage + reclaimable page
    cache), or None where no limit is set or the files cannot be read."""
    try:
        entries = Path("/proc/self/cgroup").read_text().splitlines()
    except OSError:
        return None
    lefts: list[int] = []
    for entry in entries:
        parts = entry.split(":", 2)
        if len(parts) != 3:
            continue
        _, controllers, rel = parts
        if controllers == "":  # cgroup v2
            root, files = Path("/sys/fs/cgroup"), ("memory.max", "memory.current", "inactive_file")
        elif "memory" in controllers.split(","):  # cgroup v1
            root = Path("/sys/fs/cgroup/memory")
            files = ("memory.limit_in_bytes", "memory.usage_in_bytes", "total_inactive_file")
        else:
            continue
        d = root / rel.lstrip("/")
        while True:  # limits nest: each level up may hold a tighter one
            left = _cgroup_level_left(d, *files)
            if left is not None:
                lefts.append(left)
            if d == root or root not in d.parents:
                break
            d = d.parent
    return min(lefts) if lefts else None


def _cgroup_level_left(d: Path, limit_file: str, usage_file: str, cache_key: str) -> int | None:
    try:
        limit_text = (d / limit_file).read_text().strip()
        if limit_text == "max" or int(limit_text) >= 2**60:  # no limit at this level
            return None
        usage = int((d / usage_file).read_text().strip())
        cache = 0
        for line in (d / "memory.stat").read_text().splitlines():
            key, _, value = line.partition(" ")
            if key == cache_key:
                cache = int(value)
        return max(0, int(limit_text) - usage + cache)
    except (OSError, ValueError):
        return None


def device_memory_free(device: torch.device) -> int | None:
    """Free bytes on a CUDA device (None for any other device)."""
    if device.type != "cuda" or not torch.cuda.is_available():
        return None
    free, _ = torch.cuda.mem_get_info(device)
    return int(free)


class SlotStorage:
    """Base: fixed-size slot arrays plus the per-slot commit ids. Subclasses only allocate."""

    persistent = False  # True: the bytes outlive the process and are not part of state_dict()

    def __init__(
        self, *, capacity: int, frame_shape: tuple[int, ...], frame_dtype: np.dtype, action_dim: int
    ) -> None:
        self.capacity = int(capacity)
        self.frame_shape = tuple(int(s) for s in frame_shape)
        self.frame_dtype = np.dtype(frame_dtype)
        self.action_dim = int(action_dim)
        self.device = torch.device("cpu")
        self.frames: torch.Tensor
        self.actions: torch.Tensor
        self.slot_ids: np.ndarray
        self._host: tuple[np.ndarray, np.ndarray]  # numpy views of (frames, actions), host only

    def gather(self, frame_pos: np.ndarray, action_pos: np.ndarray) -> tuple[torch.Tensor, ...]:
        """frames (N, *frame_shape) at positions frame_pos (N,), actions (B, A) at action_pos."""
        frames, actions = self._host
        return (
            torch.from_numpy(np.take(frames, frame_pos, axis=0)),
            torch.from_numpy(np.take(actions, action_pos, axis=0)),
        )

    def write(self, pos: int, slot: int, frame: np.ndarray, action: np.ndarray | None) -> None:
        """Write one slot; `action` is None for an episode's first frame (left as zeros).

        A plain (synchronous) copy: the env may reuse its frame buffer as soon as this returns.
        """
        # Uncommitted first: a memmap file left by a kill inside this write must not show the old
        # slot's id over the new slot's bytes (a resume trusts a slot whose id still names it).
        self.slot_ids[pos] = -1
        self.frames[pos].copy_(torch.from_numpy(np.ascontiguousarray(frame)))
        if action is None:
            self.actions[pos].zero_()
        else:
            self.actions[pos].copy_(torch.from_numpy(np.ascontiguousarray(action)))
        self.slot_ids[pos] = slot  # last: commits the slot

    def flush(self) -> None:
        """Make written bytes durable (memmap only)."""

    @property
    def nbytes(self) -> int:
        """Bytes allocated for frames, actions and slot ids (on disk for memmap)."""
        per = self.frames.element_size() * self.frames[0].numel()
        return self.capacity * (per + 4 * self.action_dim) + self.slot_ids.nbytes

    def state_dict(self, n_written: int) -> dict:
        """A host copy of the first `n_written` physical slots (empty for persistent storage)."""
        if self.persistent:
            return {}
        n = min(int(n_written), self.capacity)
        return {
            "frames": self.frames[:n].detach().to("cpu", copy=True),
            "actions": self.actions[:n].detach().to("cpu", copy=True),
            "slot_ids": torch.from_numpy(self.slot_ids[:n].copy()),
        }

    def load_state_dict(self, d: dict) -> None:
        """Copy a state_dict()'s data in; an empty one is only valid for persistent storage."""
        if not d:
            if not self.persistent:
                raise ValueError(
                    "the replay checkpoint holds no frames (it was saved from a "
                    "memmap buffer): reopen it with storage='memmap'"
                )
            return
        n = d["slot_ids"].shape[0]
        if tuple(d["frames"].shape[1:]) != self.frame_shape or n > self.capacity:
            raise ValueError(
                f"storage state has frames {tuple(d['frames'].shape)}, expected "
                f"at most ({self.capacity}, *{self.frame_shape})"
            )
        self.frames[:n].copy_(d["frames"])
        self.actions[:n].copy_(d["actions"])
        self.slot_ids[:] = -1
        self.slot_ids[:n] = d["slot_ids"].numpy()


class RamStorage(SlotStorage):
    """numpy arrays in host RAM; np.zeros maps pages lazily, so unused capacity costs nothing."""

    def __init__(self, **kw) -> None:
        super().__init__(**kw)
        try:
            self._host = (
                np.zeros((self.capacity, *self.frame_shape), dtype=self.frame_dtype),
                np.zeros((self.capacity, self.action_dim), np.float32),
            )
        except MemoryError:  # the kernel refused even the lazy mapping
            from s2r_lightning.errors import ResourceError, gib

            need = self.capacity * slot_bytes(self.frame_shape, self.frame_dtype, self.action_dim)
            raise ResourceError(
                f"replay.storage=ram: {gib(need)} for replay.capacity={self.capacity} cannot be "
                "allocated; allowed: replay.storage=memmap, or a smaller replay.capacity="
            ) from None
        self.frames, self.actions = (torch.from_numpy(a) for a in self._host)
        self.slot_ids = np.full(self.capacity, -1, dtype=np.int64)

    def state_dict(self, n_written: int) -> dict:
        """The first `n_written` slots' frames and actions as views of the live arrays, not copies.

        A tensor made from a numpy prefix owns a storage of exactly that prefix, so `torch.save`
        writes those slots and nothing more, straight from the buffer: a checkpoint needs no
        second copy of the replay in RAM. The views change when the buffer is written again, so
        serialise the dict before collecting more (a checkpoint does; nothing writes meanwhile).
        """
        n = min(int(n_written), self.capacity)
        frames, actions = self._host
        return {
            "frames": torch.from_numpy(frames[:n]),
            "actions": torch.from_numpy(actions[:n]),
            "slot_ids": torch.from_numpy(self.slot_ids[:n].copy()),
        }


class MemmapStorage(SlotStorage):
    """.npy memmaps in `directory`; reopening with the same capacity and shapes maps the old data.

    RAM use is bounded by the OS page cache. A mismatching existing file raises ValueError rather
    than being silently overwritten.
    """

    persistent = True

    def __init__(self, *, directory: str | Path, **kw) -> None:
        super().__init__(**kw)
        self.directory = Path(directory)
        _check_disk(self.directory, memmap_new_bytes(self.directory, **kw))
        self.directory.mkdir(parents=True, exist_ok=True)
        frames = self._open("frames", (self.capacity, *self.frame_shape), self.frame_dtype, 0)
        actions = self._open("actions", (self.capacity, self.action_dim), np.dtype(np.float32), 0)
        self._maps, self._host = [frames, actions], (frames, actions)
        self.frames, self.actions = torch.from_numpy(frames), torch.from_numpy(actions)
        self.slot_ids = self._open("slot_ids", (self.capacity,), np.dtype(np.int64), -1)
        self._maps.append(self.slot_ids)

    def _open(self, name: str, shape: tuple[int, ...], dtype: np.dtype, fill: int) -> np.memmap:
        path = self.directory / f"{name}.npy"
        if path.exists():
            arr = np.lib.format.open_memmap(path, mode="r+")
            if arr.shape != shape or arr.dtype != dtype:
                raise ValueError(
                    f"{path} holds {arr.dtype}{arr.shape}, expected {dtype}{shape}: "
                    "replay capacity/shapes differ from the run that wrote it"
                )
            return arr
        arr = np.lib.format.open_memmap(path, mode="w+", dtype=dtype, shape=shape)
        _reserve(path)  # before the first write: a full disk is an error now, not a SIGBUS later
        if fill:
            arr[:] = fill
        return arr

    def flush(self) -> None:
        for arr in self._maps:
            arr.flush()


def _check_disk(directory: Path, need: int) -> None:
    """Refuse, before any file is created, memmaps that do not fit the disk's free space."""
    from s2r_lightning.errors import ResourceError, free_bytes, gib, nearest_existing

    if need == 0:
        return
    free = free_bytes(str(nearest_existing(directory)))
    if need > free:
        raise ResourceError(
            f"replay.storage=memmap: no space for the replay in {str(directory)!r} ({gib(need)} needed, "
            f"{gib(free)} free); allowed: free disk space, a smaller replay.capacity=, or replay.storage=ram"
        )


def _reserve(path: Path) -> None:
    """Allocate every block of `path` (a new memmap is a sparse file). On a full disk, a write
    into a hole of a mapped file kills the process with SIGBUS; posix_fallocate fails instead."""
    import errno
    import os

    from s2r_lightning.errors import ResourceError, free_bytes, gib

    size = path.stat().st_size
    fd = os.open(path, os.O_RDWR)
    try:
        os.posix_fallocate(fd, 0, size)
    except OSError as err:
        if err.errno not in (errno.ENOSPC, errno.EDQUOT):
            raise
        free = free_bytes(str(path.parent))
        os.close(fd)
        fd = -1
        path.unlink()
        raise ResourceError(
            f"replay.storage=memmap: no space for {path} ({gib(size)} needed, {gib(free)} free); "
            "allowed: free disk space, a smaller replay.capacity, or replay.storage=ram"
        ) from None
    finally:
        if fd >= 0:
            os.close(fd)


class DeviceStorage(SlotStorage):
    """torch tensors on `device` (a GPU in training): batches are gathered there, no host copy."""

    def __init__(self, *, device: torch.device, **kw) -> None:
        super().__init__(**kw)
        self.device = torch.device(device)
        dtype = torch.from_numpy(np.zeros(0, self.frame_dtype)).dtype
        try:
            self.frames = torch.zeros(
                (self.capacity, *self.frame_shape), dtype=dtype, device=self.device
            )
            self.actions = torch.zeros(
                (self.capacity, self.action_dim), dtype=torch.float32, device=self.device
            )
        except torch.OutOfMemoryError:
            from s2r_lightning.errors import ResourceError, gib

            need = self.capacity * slot_bytes(self.frame_shape, self.frame_dtype, self.action_dim)
            raise ResourceError(
                f"replay.storage=device: {gib(need)} for replay.capacity={self.capacity} does not fit "
                f"on {self.device}; allowed: replay.storage=ram or memmap, or a smaller replay.capacity="
            ) from None
        # Host-side: the sampler reads it; it never travels per batch.
        self.slot_ids = np.full(self.capacity, -1, dtype=np.int64)

    def gather(self, frame_pos: np.ndarray, action_pos: np.ndarray) -> tuple[torch.Tensor, ...]:
        # One small host->device index transfer (pinned + async on CUDA, so the host never waits);
        # the frames are gathered where they live.
        idx = torch.from_numpy(np.concatenate([frame_pos, action_pos]))
        if self.device.type == "cuda":
            idx = idx.pin_memory().to(self.device, non_blocking=True)
        else:
            idx = idx.to(self.device)
        n = len(frame_pos)
        return self.frames.index_select(0, idx[:n]), self.actions.index_select(0, idx[n:])


def make_storage(
    kind: str,
    *,
    capacity: int,
    frame_shape: tuple[int, ...],
    frame_dtype: np.dtype,
    action_dim: int,
    device: torch.device,
    directory: str | Path | None,
) -> SlotStorage:
    """Build the backend named `kind` ("ram" | "memmap" | "device")."""
    kw = dict(
        capacity=capacity, frame_shape=frame_shape, frame_dtype=frame_dtype, action_dim=action_dim
    )
    if kind == "ram":
        return RamStorage(**kw)
    if kind == "memmap":
        if directory is None:
            raise ValueError("replay storage 'memmap' needs a directory")
        return MemmapStorage(directory=directory, **kw)
    if kind == "device":
        return DeviceStorage(device=device, **kw)
    raise ValueError(f"replay storage must be one of {STORAGE_KINDS}, got {kind!r}")
