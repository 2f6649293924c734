"""FrameReplayBuffer against a naive frame-stacking reference that stores (obs, a, r, next_obs)."""

from __future__ import annotations

import itertools
from collections import deque

import numpy as np
import pytest
import torch

from s2r_lightning.data import FrameReplayBuffer

FRAME = (2, 3, 3)


class NaiveReference:
    """A frame-stacking env wrapper feeding an unbounded list of stacked transitions.

    Transitions are keyed by the absolute slot of their next frame (the buffer's transition id);
    each remembers the oldest slot its obs stack uses, which decides whether it is still present.
    """

    def __init__(self, frame_stack: int, n_step: int, discount: float) -> None:
        self.fs, self.n, self.g = frame_stack, n_step, discount
        self.slot = 0
        self.trans: dict[int, dict] = {}
        self.episodes: list[list[int]] = []
        self.closed: list[bool] = []

    def add_first(self, frame: np.ndarray) -> None:
        if self.episodes:
            self.closed[-1] = True
        self.stack = deque([frame] * self.fs, maxlen=self.fs)
        self.slots = deque([self.slot] * self.fs, maxlen=self.fs)
        self.episodes.append([])
        self.closed.append(False)
        self.slot += 1

    def add(self, action, reward, frame, terminated, truncated) -> None:
        obs, oldest = np.concatenate(self.stack), min(self.slots)
        self.stack.append(frame)
        self.slots.append(self.slot)
        self.trans[self.slot] = dict(
            obs=obs,
            oldest=oldest,
            action=action,
            reward=reward,
            next_obs=np.concatenate(self.stack),
            terminated=terminated,
            ended=terminated or truncated,
            ep=len(self.episodes) - 1,
            pos=len(self.episodes[-1]),
        )
        self.episodes[-1].append(self.slot)
        self.closed[-1] = terminated or truncated
        self.slot += 1

    def expected(self, j: int) -> dict | None:
        """The n-step transition j, or None while its window is still unwritten."""
        tr = self.trans[j]
        ep = self.episodes[tr["ep"]]
        ret, term, k = 0.0, False, 0
        for i in range(self.n):
            if tr["pos"] + i >= len(ep):
                if not self.closed[tr["ep"]]:
                    return None
                break
            step = self.trans[ep[tr["pos"] + i]]
            ret += self.g**i * step["reward"]
            term, k = term or step["terminated"], k + 1
            if step["ended"]:
                break
        last = self.trans[ep[tr["pos"] + k - 1]]
        return dict(
            obs=tr["obs"],
            action=tr["action"],
            reward=ret,
            next_obs=last["next_obs"],
            not_done=0.0 if term else 1.0,
            discount=self.g**k,
        )

    def present(self, capacity: int) -> set[int]:
        """Transitions fully inside the newest `capacity` slots with a complete window."""
        lo = self.slot - capacity
        return {j for j, tr in self.trans.items() if tr["oldest"] >= lo and self.expected(j)}


def random_stream(rng: np.random.Generator, n_episodes: int, action_dim: int, frame=FRAME):
    """Episodes of random lengths (0, 1, < frame_stack, longer), ending by terminal, time limit,
    both, or abandonment (the next add_first arrives without a flag); the last one stays open."""
    for e in range(n_episodes):
        yield ("first", rng.integers(0, 256, frame, dtype=np.uint8))
        length = int(rng.choice([0, 1, 1, 2, 3, 5, 8, 13]))
        end = rng.choice(["term", "trunc", "both", "abandon"], p=[0.35, 0.35, 0.1, 0.2])
        for i in range(length):
            last = i == length - 1 and e < n_episodes - 1
            term = last and end in ("term", "both")
            trunc = last and end in ("trunc", "both")
            yield (
                "step",
                rng.normal(size=action_dim).astype(np.float32),
                float(rng.normal()),
                rng.integers(0, 256, frame, dtype=np.uint8),
                bool(term),
                bool(trunc),
            )


def feed(items, *targets) -> None:
    for item in items:
        for tgt in targets:
            tgt.add_first(item[1]) if item[0] == "first" else tgt.add(*item[1:])


def assert_matches(buf: FrameReplayBuffer, ref: NaiveReference, ids: np.ndarray, batch) -> None:
    for row, j in enumerate(ids.tolist()):
        exp = ref.expected(j)
        np.testing.assert_array_equal(batch.obs[row].numpy(), exp["obs"])
        np.testing.assert_array_equal(batch.next_obs[row].numpy(), exp["next_obs"])
        np.testing.assert_array_equal(batch.action[row].numpy(), exp["action"])
        np.testing.assert_allclose(batch.reward[row, 0].item(), exp["reward"], rtol=1e-5, atol=1e-5)
        assert batch.not_done[row, 0].item() == exp["not_done"]
        np.testing.assert_allclose(batch.discount[row, 0].item(), exp["discount"], rtol=1e-6)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize(
    "frame_stack,n_step,capacity", [(3, 1, 17), (1, 1, 9), (3, 3, 23), (2, 3, 40)]
)
def test_matches_naive_reference(seed: int, frame_stack: int, n_step: int, capacity: int) -> None:
    rng = np.random.default_rng(seed)
    buf = FrameReplayBuffer(
        capacity=capacity,
        frame_shape=FRAME,
        action_dim=2,
        frame_stack=frame_stack,
        n_step=n_step,
        discount=0.9,
        seed=seed,
    )
    ref = NaiveReference(frame_stack, n_step, 0.9)
    stream = list(random_stream(rng, 60, 2))
    checkpoints = sorted(rng.choice(len(stream), size=12, replace=False).tolist()) + [len(stream)]
    done = 0
    for stop in checkpoints:
        feed(stream[done:stop], buf, ref)
        done = stop
        ids = buf._valid_transitions()
        # Exactly the transitions the naive buffer holds among the newest `capacity` slots.
        assert set(ids.tolist()) == ref.present(capacity)
        assert len(buf) == len(ids)
        if not len(ids):
            with pytest.raises(ValueError, match="cannot sample 4 from a replay with 0 transitions"):
                buf.sample(4)
            continue
        assert_matches(buf, ref, ids, buf._gather(ids))
        batch = buf.sample(64)
        by_action = {ref.trans[j]["action"].tobytes(): j for j in ids.tolist()}
        sampled = np.array([by_action[a.numpy().tobytes()] for a in batch.action])
        assert_matches(buf, ref, sampled, batch)
    assert ref.slot > 3 * capacity  # the stream wrapped around several times


def test_sample_covers_all_valid_transitions() -> None:
    rng = np.random.default_rng(0)
    buf = FrameReplayBuffer(capacity=30, frame_shape=FRAME, action_dim=2, frame_stack=3)
    feed(random_stream(rng, 20, 2), buf)
    ids = set(buf._valid_transitions().tolist())
    actions = {tuple(a) for a in buf.sample(4000).action.numpy().tolist()}
    assert len(actions) == len(ids)


def make_empty(storage: str, seed: int = 0, **kw) -> FrameReplayBuffer:
    """The 40-slot, stack-3, 2-step buffer the state and backend tests share."""
    return FrameReplayBuffer(
        capacity=40, frame_shape=FRAME, action_dim=2, frame_stack=3, storage=storage, n_step=2,
        seed=seed, **kw,
    )


def make_filled(storage: str, seed: int = 0, **kw) -> FrameReplayBuffer:
    buf = make_empty(storage, seed, **kw)
    feed(random_stream(np.random.default_rng(1), 15, 2), buf)
    return buf


def assert_batches_equal(a, b) -> None:
    for name, value in a.__dict__.items():
        assert torch.equal(value, getattr(b, name)), name


def test_device_backend_equals_ram() -> None:
    ram, dev = make_filled("ram", seed=3), make_filled("device", seed=3, device="cpu")
    for _ in range(3):
        assert_batches_equal(ram.sample(32), dev.sample(32))


def test_state_dict_roundtrip_same_samples(tmp_path) -> None:
    buf = make_filled("ram", seed=5)
    torch.save(buf.state_dict(), tmp_path / "replay.pt")
    expected = buf.sample(32)
    for storage in ("ram", "device"):  # the data travels with the state for both
        fresh = make_empty(storage, seed=99)
        fresh.load_state_dict(torch.load(tmp_path / "replay.pt", weights_only=True))
        assert len(fresh) == len(buf)
        assert_batches_equal(expected, fresh.sample(32))


def test_a_ram_checkpoint_writes_the_filled_slots_from_the_buffer_without_a_copy(tmp_path) -> None:
    frame = (3, 16, 16)
    buf = FrameReplayBuffer(capacity=1000, frame_shape=frame, action_dim=2, frame_stack=3, storage="ram")
    feed(itertools.islice(random_stream(np.random.default_rng(0), 100, 2, frame=frame), 30), buf)
    frames = buf.state_dict()["storage"]["frames"]
    assert frames.shape[0] == 30
    assert frames.data_ptr() == buf._storage.frames.data_ptr()  # the buffer's own bytes, not a copy
    torch.save(buf.state_dict(), tmp_path / "replay.pt")
    slot = int(np.prod(frame))
    size = (tmp_path / "replay.pt").stat().st_size
    assert 30 * slot <= size < 100 * slot  # the 30 filled slots, not the 1000 allocated
    restored = torch.load(tmp_path / "replay.pt", weights_only=True)["storage"]["frames"]
    assert torch.equal(restored, buf._storage.frames[:30])


def test_memmap_reopen_gives_same_samples(tmp_path) -> None:
    buf = make_filled("memmap", seed=2, directory=tmp_path / "rb")
    buf.flush()
    torch.save(buf.state_dict(), tmp_path / "replay.pt")
    assert "frames" not in buf.state_dict()["storage"]  # the bytes stay on disk
    expected = buf.sample(32)
    del buf
    again = make_empty("memmap", seed=7, directory=tmp_path / "rb")
    again.load_state_dict(torch.load(tmp_path / "replay.pt", weights_only=True))
    assert_batches_equal(expected, again.sample(32))
    with pytest.raises(ValueError, match="capacity"):
        FrameReplayBuffer(
            capacity=41,
            frame_shape=FRAME,
            action_dim=2,
            frame_stack=3,
            storage="memmap",
            directory=tmp_path / "rb",
        )
    with pytest.raises(ValueError, match="directory"):
        FrameReplayBuffer(
            capacity=41, frame_shape=FRAME, action_dim=2, frame_stack=3, storage="memmap"
        )


def test_memmap_ignores_writes_after_checkpoint(tmp_path) -> None:
    rng = np.random.default_rng(4)
    kw = dict(
        capacity=30,
        frame_shape=FRAME,
        action_dim=2,
        frame_stack=3,
        storage="memmap",
        directory=tmp_path / "rb",
    )
    buf, ref = FrameReplayBuffer(**kw), NaiveReference(3, 1, 0.99)
    feed(random_stream(rng, 12, 2), buf, ref)
    buf.flush()
    state, before = buf.state_dict(), set(buf._valid_transitions().tolist())
    # The killed run went on for 10 more slots, overwriting the 10 oldest.
    feed(itertools.islice(random_stream(rng, 1000, 2), 10), buf)
    buf.flush()
    del buf
    resumed = FrameReplayBuffer(**kw)
    resumed.load_state_dict(state)
    ids = resumed._valid_transitions()
    assert 0 < len(ids) < len(before) and set(ids.tolist()) <= before
    assert_matches(resumed, ref, ids, resumed._gather(ids))  # only untouched checkpoint data
    assert len(resumed) == len(ids)
    feed(random_stream(rng, 12, 2), resumed, ref)  # the resumed run overwrites the rest
    assert ref.slot - state["t"] >= 30
    ids = resumed._valid_transitions()
    assert set(ids.tolist()) == ref.present(30)
    assert_matches(resumed, ref, ids, resumed._gather(ids))


def test_memmap_a_write_killed_halfway_leaves_its_slot_untrusted(tmp_path) -> None:
    rng = np.random.default_rng(6)
    kw = dict(capacity=30, frame_shape=FRAME, action_dim=2, frame_stack=3, storage="memmap",
              directory=tmp_path / "rb")
    buf, ref = FrameReplayBuffer(**kw), NaiveReference(3, 1, 0.99)
    feed(random_stream(rng, 30, 2), buf, ref)
    buf.flush()
    state = buf.state_dict()
    t = state["t"]
    assert t > 30  # wrapped: the next write's position holds slot t - 30, still in the buffer
    # the process dies inside the next write: its frame is on disk, its action never arrives
    with pytest.raises(RuntimeError, match="size"):  # the shape mismatch, not some other failure
        buf._storage.write(t % 30, t, np.full(FRAME, 255, np.uint8), np.zeros(5, np.float32))
    buf.flush()
    del buf
    resumed = FrameReplayBuffer(**kw)
    resumed.load_state_dict(state)
    assert resumed._floor == t - 29  # the half-written slot is no longer the old one
    ids = resumed._valid_transitions()
    assert len(ids) > 0
    assert_matches(resumed, ref, ids, resumed._gather(ids))


def test_state_observations() -> None:
    buf = FrameReplayBuffer(
        capacity=20, frame_shape=(5,), action_dim=1, frame_stack=1, frame_dtype=np.float32
    )
    ref = NaiveReference(1, 1, 0.99)
    rng = np.random.default_rng(0)
    state = [
        (x[0], (x[1] / 7).astype(np.float32))
        if x[0] == "first"
        else (*x[:3], (x[3] / 7).astype(np.float32), *x[4:])
        for x in random_stream(rng, 10, 1, frame=(5,))
    ]
    feed(state, buf, ref)
    feed([("first", np.zeros(5))], buf, ref)  # float64 state is cast (same kind)
    batch = buf.sample(8)
    assert batch.obs.shape == (8, 5) and batch.obs.dtype == torch.float32
    ids = buf._valid_transitions()
    assert_matches(buf, ref, ids, buf._gather(ids))


def test_add_errors_name_the_field() -> None:
    buf = FrameReplayBuffer(capacity=10, frame_shape=FRAME, action_dim=2, frame_stack=3)
    frame, action = np.zeros(FRAME, np.uint8), np.zeros(2, np.float32)
    with pytest.raises(RuntimeError, match="add_first"):
        buf.add(action, 0.0, frame, False, False)
    with pytest.raises(ValueError, match="frame"):
        buf.add_first(np.zeros((3, 3, 3), np.uint8))
    with pytest.raises(ValueError, match="frame"):
        buf.add_first(np.zeros(FRAME, np.float32))
    buf.add_first(frame)
    with pytest.raises(ValueError, match="action"):
        buf.add(np.zeros(3, np.float32), 0.0, frame, False, False)
    with pytest.raises(ValueError, match="reward"):
        buf.add(action, np.zeros(2), frame, False, False)
    with pytest.raises(ValueError, match="cannot sample 4 from a replay with 0 transitions"):
        buf.sample(4)  # nothing sampleable yet


def test_nbytes_at_paper_capacity() -> None:
    small = FrameReplayBuffer(capacity=1000, frame_shape=(3, 100, 100), action_dim=6, frame_stack=3)
    per_slot = small.nbytes / 1000  # everything scales with capacity (no fixed arrays)
    assert 30_000 <= per_slot and per_slot * 100_000 <= 3.1e9


def test_the_sampler_and_the_warm_up_actions_draw_from_streams_of_their_own() -> None:
    from s2r_lightning import rng

    actions = rng.generator(7, "random_actions").random(64)
    indices = rng.generator(7, "replay_sampler").random(64)
    assert abs(np.corrcoef(actions, indices)[0, 1]) < 0.5  # two default_rng(7) would give 1.0
    assert np.array_equal(actions, rng.generator(7, "random_actions").random(64))  # one seed, one stream
    assert not np.array_equal(actions, rng.generator(8, "random_actions").random(64))
    with pytest.raises(KeyError):
        rng.generator(7, "no_such_stream")
