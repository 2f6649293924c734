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
        """The data of the first `n_written` physical slots (empty for persistent storage)."""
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
        self._host = (
            np.zeros((self.capacity, *self.frame_shape), dtype=self.frame_dtype),
            np.zeros((self.capacity, self.action_dim), np.float32),
        )
        self.frames, self.actions = (torch.from_numpy(a) for a in self._host)
        self.slot_ids = np.full(self.capacity, -1, dtype=np.int64)


class MemmapStorage(SlotStorage):
    """.npy memmaps in `directory`; reopening with the same capacity and shapes maps the old data.

    RAM use is bounded by the OS page cache. A mismatching existing file raises ValueError rather
    than being silently overwritten.
    """

    persistent = True

    def __init__(self, *, directory: str | Path, **kw) -> None:
        super().__init__(**kw)
        self.directory = Path(directory)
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
        self.frames = torch.zeros(
            (self.capacity, *self.frame_shape), dtype=dtype, device=self.device
        )
        self.actions = torch.zeros(
            (self.capacity, self.action_dim), dtype=torch.float32, device=self.device
        )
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
