"""FrameReplayBuffer: each rendered frame is stored once; stacks are rebuilt by index at sample time.

Slot layout. Capacity counts *frame slots*, not transitions: an episode of L steps costs L + 1
slots (its reset frame plus one per step). Slot s (an absolute, monotonic counter) lives at
physical position s % capacity and holds one frame; for a non-first slot also the action taken,
the reward received and the terminated / truncated flags of the step that produced that frame.
Transition id j (the id `_gather` takes) is the slot of its *next* frame: obs is the stack ending
at slot j - 1, next_obs the stack ending at slot j + k - 1 (k = steps summed, 1 unless n-step).

Validity. With t slots written and lo = max(t - capacity, floor) the oldest trusted slot,
transition j is sampleable iff lo <= j < t, slot j is not an episode start, every slot of its obs
stack is still present (max(episode_start, j - frame_stack) >= lo; earlier stack entries repeat
the episode's first frame, as a frame-stacking env does), and its n-step window is complete:
n steps all written (< t), or the episode ended inside the window (terminal / truncation flag, or
the next slot starts a new episode). next_obs is the stack at the last summed step.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from s2r_lightning import rng
from s2r_lightning.data.storage import make_storage

#: host bytes of per-slot metadata besides the storage's (episode start, reward, three flags)
METADATA_BYTES_PER_SLOT = 8 + 4 + 1 + 1 + 1


@dataclass(frozen=True)
class ReplayBatch:
    """A batch of transitions, all tensors on one device.

    obs, next_obs: (B, frame_stack * C, H, W) uint8, or (B, frame_stack * D) float32 for state.
                   With n_step=1 both are views of one gathered tensor: do not modify in place.
    action (B, A), reward (B, 1) (n-step discounted sum), not_done (B, 1) (0 only after a true
    terminal), discount (B, 1) = discount ** k: all float32.
    """

    obs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    next_obs: torch.Tensor
    not_done: torch.Tensor
    discount: torch.Tensor

    def to(self, device: torch.device | str, non_blocking: bool = False) -> ReplayBatch:
        """Same batch on `device`. Having `.to` also makes Lightning move it as one unit."""
        return replace(
            self, **{k: v.to(device, non_blocking=non_blocking) for k, v in self.__dict__.items()}
        )


class FrameReplayBuffer:
    """Replay of frames stored once (see module docstring for the slot layout and validity)."""

    def __init__(
        self,
        *,
        capacity: int,
        frame_shape: tuple[int, ...],
        action_dim: int,
        frame_stack: int,
        storage: str = "ram",
        device: torch.device | str = "cpu",
        directory: str | Path | None = None,
        frame_dtype: np.dtype | type = np.uint8,
        n_step: int = 1,
        discount: float = 0.99,
        seed: int = 0,
    ) -> None:
        if capacity < 2 or frame_stack < 1 or n_step < 1 or action_dim < 1:
            raise ValueError("need capacity >= 2, frame_stack >= 1, n_step >= 1, action_dim >= 1")
        self.capacity, self.frame_stack, self.n_step = int(capacity), int(frame_stack), int(n_step)
        self.frame_shape, self.action_dim = tuple(int(s) for s in frame_shape), int(action_dim)
        self.frame_dtype, self.discount = np.dtype(frame_dtype), float(discount)
        self.device = torch.device(device)
        self.storage_kind = storage
        shapes = dict(capacity=self.capacity, frame_shape=self.frame_shape, action_dim=action_dim)
        self._storage = make_storage(
            storage, frame_dtype=self.frame_dtype, device=self.device, directory=directory, **shapes
        )
        # Host-side metadata per physical slot: what the sampler needs, a few bytes each.
        self._ep_start = np.zeros(capacity, np.int64)  # absolute slot of the episode's first frame
        self._reward = np.zeros(capacity, np.float32)
        self._first = np.zeros(capacity, bool)
        self._terminated = np.zeros(capacity, bool)
        self._truncated = np.zeros(capacity, bool)
        self._t = 0  # absolute slots written
        self._floor = 0  # oldest trusted slot; raised when a reopened memmap lost older bytes
        self._episode_start = -1  # absolute first slot of the open episode, -1 when none is open
        self._powers = self.discount ** np.arange(self.n_step + 1, dtype=np.float64)
        self._rng = rng.generator(seed, "replay_sampler")

    # ------------------------------------------------------------------ writing
    def _check(
        self, name: str, x: np.ndarray, shape: tuple[int, ...], dtype: np.dtype
    ) -> np.ndarray:
        """x as `dtype`; ValueError naming the field on a wrong shape or kind (float -> uint8)."""
        x = np.asarray(x)
        if x.shape != shape:
            raise ValueError(f"replay {name}: expected shape {shape}, got {x.shape}")
        if not np.can_cast(x.dtype, dtype, "same_kind"):
            raise ValueError(f"replay {name}: expected dtype {dtype}, got {x.dtype}")
        return x.astype(dtype, copy=False)

    def _write(self, frame: np.ndarray, action: np.ndarray | None) -> None:
        self._storage.write(self._t % self.capacity, self._t, frame, action)
        self._t += 1

    def add_first(self, frame: np.ndarray) -> None:
        """Start an episode with its reset frame (C, H, W) / (D,). An open episode just ends."""
        frame = self._check("frame", frame, self.frame_shape, self.frame_dtype)
        p = self._t % self.capacity
        self._ep_start[p], self._first[p], self._reward[p] = self._t, True, 0.0
        self._terminated[p] = self._truncated[p] = False
        self._episode_start = self._t
        self._write(frame, None)

    def add(
        self,
        action: np.ndarray,
        reward: float,
        frame: np.ndarray,
        terminated: bool,
        truncated: bool,
    ) -> None:
        """One step: the action taken, the reward received and the NEW frame observed."""
        if self._episode_start < 0:
            raise RuntimeError("replay add(): no open episode; call add_first(frame) after reset")
        action = self._check("action", action, (self.action_dim,), np.dtype(np.float32))
        frame = self._check("frame", frame, self.frame_shape, self.frame_dtype)
        if np.ndim(reward) != 0:
            raise ValueError(f"replay reward: expected a scalar, got shape {np.shape(reward)}")
        p = self._t % self.capacity
        self._ep_start[p], self._first[p], self._reward[p] = self._episode_start, False, reward
        self._terminated[p], self._truncated[p] = bool(terminated), bool(truncated)
        self._write(frame, action)
        if terminated or truncated:
            self._episode_start = -1

    # ------------------------------------------------------------------ validity
    @property
    def _lo(self) -> int:
        return max(self._t - self.capacity, self._floor)

    def _inspect(self, j: np.ndarray) -> tuple[np.ndarray, ...]:
        """For transition ids j (N,): valid mask, steps k, n-step return, terminal-in-window."""
        t, lo, cap, powers = self._t, self._lo, self.capacity, self._powers
        j = np.asarray(j, np.int64)
        p = j % cap
        es = self._ep_start[p]
        ok = (j >= lo) & (j < t) & ~self._first[p] & (np.maximum(es, j - self.frame_stack) >= lo)
        k = np.ones(len(j), np.int64)
        ret = self._reward[p].astype(np.float64)
        term = self._terminated[p].copy()
        pending = ~(term | self._truncated[p])  # the episode goes on after step j
        for i in range(1, self.n_step):  # a loop over n (small), vectorised over the batch
            s, q = j + i, (j + i) % cap
            written = s < t
            ok &= ~(pending & ~written)  # the episode runs past the newest slot: not yet known
            step = pending & written & (self._ep_start[q] == es)  # else a new episode began at s
            k += step
            ret += np.where(step, powers[i] * self._reward[q], 0.0)
            term |= step & self._terminated[q]
            pending = step & ~(self._terminated[q] | self._truncated[q])
        return ok, k, ret, term

    def _valid_transitions(self) -> np.ndarray:
        """All sampleable transition ids, ascending (O(capacity): for tests and tools)."""
        j = np.arange(self._lo, self._t, dtype=np.int64)
        return j[self._inspect(j)[0]]

    def __len__(self) -> int:
        """Sampleable transitions: present non-first slots minus the few invalid at the edges."""
        t, lo, cap = self._t, self._lo, self.capacity
        if t <= lo:
            return 0
        a, n = lo % cap, t - lo
        firsts = np.count_nonzero(self._first[a : a + n]) + np.count_nonzero(
            self._first[: max(0, a + n - cap)]
        )
        # Only j < lo + frame_stack (stack reaches below lo) or j > t - n_step (window unwritten)
        # can be invalid without being a first slot.
        edge = np.union1d(
            np.arange(lo, min(lo + self.frame_stack, t)), np.arange(max(t - self.n_step + 1, lo), t)
        ).astype(np.int64)
        bad_edge = int((~self._first[edge % cap]).sum()) - int(self._inspect(edge)[0].sum())
        return n - firsts - bad_edge

    # ------------------------------------------------------------------ sampling
    def sample(self, batch_size: int) -> ReplayBatch:
        """Uniform (with replacement) over sampleable transitions, by vectorised rejection."""
        n_valid = len(self)
        if batch_size < 1 or n_valid == 0:
            raise ValueError(f"cannot sample {batch_size} from a replay with {n_valid} transitions")
        lo, t = self._lo, self._t
        parts, got = [], 0
        for _ in range(8):
            m = int(np.ceil((batch_size - got) * (t - lo) / n_valid * 1.1)) + 8
            cand = self._rng.integers(lo, t, size=m)
            cand = cand[self._inspect(cand)[0]]
            parts.append(cand)
            got += len(cand)
            if got >= batch_size:
                return self._gather(np.concatenate(parts)[:batch_size])
        valid = self._valid_transitions()  # pathological acceptance rate: draw from the list
        return self._gather(valid[self._rng.integers(0, len(valid), size=batch_size)])

    def _to(self, x: np.ndarray, device: torch.device) -> torch.Tensor:
        tensor = torch.from_numpy(x)
        if device.type == "cuda":  # pinned + async: the host never waits for the copy
            return tensor.pin_memory().to(device, non_blocking=True)
        return tensor.to(device)

    def _gather(self, j: np.ndarray) -> ReplayBatch:
        """Batch of the given transition ids (see module docstring); ValueError if one is invalid."""
        j = np.asarray(j, np.int64)
        ok, k, ret, term = self._inspect(j)
        if not ok.all():
            raise ValueError(f"replay: transitions {j[~ok][:8].tolist()} are not sampleable")
        fs, cap, b = self.frame_stack, self.capacity, len(j)
        es = self._ep_start[j % cap][:, None]
        back = np.arange(-fs + 1, 1)  # the stack's slot offsets relative to its newest frame
        if self.n_step == 1:  # obs and next_obs overlap: gather the fs + 1 distinct frames once
            slots = np.maximum(j[:, None] + np.arange(-fs, 1), es)
        else:
            slots = np.maximum(
                np.concatenate([j[:, None] - 1 + back, (j + k - 1)[:, None] + back], 1), es
            )
        scalars = np.stack([ret, 1.0 - term, self._powers[k]], 1).astype(np.float32)
        frames, action = self._storage.gather((slots % cap).reshape(-1), j % cap)
        frames = frames.view(b, -1, *self.frame_shape).to(self.device)
        action = action.to(self.device)
        sc = self._to(scalars, self.device)
        out = (b, fs * self.frame_shape[0], *self.frame_shape[1:])
        nxt = frames[:, 1:] if self.n_step == 1 else frames[:, fs:]
        return ReplayBatch(
            obs=frames[:, :fs].reshape(out),
            action=action,
            reward=sc[:, 0:1],
            next_obs=nxt.reshape(out),
            not_done=sc[:, 1:2],
            discount=sc[:, 2:3],
        )

    # ------------------------------------------------------------------ state
    @property
    def nbytes(self) -> int:
        """Bytes allocated by storage (on disk for memmap) plus host metadata."""
        meta = (self._ep_start, self._reward, self._first, self._terminated, self._truncated)
        return self._storage.nbytes + sum(a.nbytes for a in meta)

    def flush(self) -> None:
        self._storage.flush()

    def _config(self) -> dict:
        return {
            "capacity": self.capacity,
            "frame_shape": list(self.frame_shape),
            "frame_dtype": self.frame_dtype.str,
            "action_dim": self.action_dim,
        }

    def state_dict(self) -> dict:
        """Counters, sampler RNG, metadata; the frames too unless they live in a memmap."""
        n = min(self._t, self.capacity)  # physical slots ever written
        meta = {
            name: torch.from_numpy(getattr(self, f"_{name}")[:n].copy())
            for name in ("ep_start", "reward", "first", "terminated", "truncated")
        }
        return {
            "config": self._config(),
            "t": self._t,
            "floor": self._floor,
            "episode_start": self._episode_start,
            "meta": meta,
            "rng": copy.deepcopy(self._rng.bit_generator.state),
            "storage": self._storage.state_dict(self._t),
        }

    def load_state_dict(self, d: dict) -> None:
        """Restore; for memmap, slots overwritten after the checkpoint are no longer trusted."""
        if d["config"] != self._config():
            raise ValueError(f"replay checkpoint config {d['config']} != {self._config()}")
        self._storage.load_state_dict(d["storage"])
        for name, arr in d["meta"].items():
            dst = getattr(self, f"_{name}")
            dst[:] = 0  # slots the checkpoint never wrote must not keep this buffer's metadata
            dst[: len(arr)] = arr.numpy()
        self._t, self._floor, self._episode_start = d["t"], d["floor"], d["episode_start"]
        self._rng.bit_generator.state = copy.deepcopy(d["rng"])
        # A slot is trusted iff its commit id still names it; a later run may have overwritten
        # the oldest positions (and may have written past t: those slots are simply ignored).
        s = np.arange(self._lo, self._t, dtype=np.int64)
        stale = s[self._storage.slot_ids[s % self.capacity] != s]
        if len(stale):
            self._floor = int(stale.max()) + 1
