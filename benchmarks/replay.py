"""Replay memory and sampling speed: FrameReplayBuffer (ram | memmap | device) vs a naive buffer.

The naive buffer is RAD-style: obs and next_obs stored stacked, (capacity, 9, 100, 100) uint8
each, plus action / reward / not_done; a sample is a random index gather on the host. Both
buffers are measured in the same run with the same augmentation (make_views: 2 views, random crop
100 -> 84, independent next_obs crops), so the difference is the buffer.

    python benchmarks/replay.py [--quick]

The last printed line is one JSON object (bytes per transition, samples per second, per backend).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import numpy as np
import torch

from s2r_lightning.data import FrameReplayBuffer, make_views

FRAME, STACK, ACTION_DIM, EPISODE, BATCH, VIEWS, CROP = (3, 100, 100), 3, 6, 250, 128, 2, 84


class NaiveStackedBuffer:
    """RAD's layout: every transition stores its stacked obs and stacked next_obs."""

    def __init__(self, capacity: int, seed: int = 0) -> None:
        c = STACK * FRAME[0]
        self.obs = np.zeros((capacity, c, *FRAME[1:]), np.uint8)
        self.next_obs = np.zeros((capacity, c, *FRAME[1:]), np.uint8)
        self.action = np.zeros((capacity, ACTION_DIM), np.float32)
        self.reward = np.zeros((capacity, 1), np.float32)
        self.not_done = np.zeros((capacity, 1), np.float32)
        self.size, self.rng = 0, np.random.default_rng(seed)

    def add(self, obs, action, reward, next_obs, terminated) -> None:
        i = self.size
        self.obs[i], self.next_obs[i], self.action[i] = obs, next_obs, action
        self.reward[i], self.not_done[i] = reward, 1.0 - terminated
        self.size += 1

    def sample(self, batch_size: int) -> tuple[torch.Tensor, ...]:
        idx = self.rng.integers(0, self.size, size=batch_size)
        arrays = (self.obs, self.action, self.reward, self.next_obs, self.not_done)
        return tuple(torch.from_numpy(a[idx]) for a in arrays)

    @property
    def nbytes(self) -> int:
        arrays = (self.obs, self.next_obs, self.action, self.reward, self.not_done)
        return sum(a.nbytes for a in arrays)


def stream(n_transitions: int, rng: np.random.Generator):
    """(kind, ...) items of episodes of EPISODE steps; frames cycle through a random pool."""
    pool = rng.integers(0, 256, (257, *FRAME), dtype=np.uint8)
    step = 0
    while step < n_transitions:
        yield ("first", pool[step % len(pool)])
        for i in range(min(EPISODE, n_transitions - step)):
            step += 1
            action = rng.uniform(-1, 1, ACTION_DIM).astype(np.float32)
            yield (
                "step",
                action,
                float(rng.normal()),
                pool[step % len(pool)],
                False,
                i == EPISODE - 1,
            )


def fill_ours(buf: FrameReplayBuffer, items: list) -> None:
    for item in items:
        buf.add_first(item[1]) if item[0] == "first" else buf.add(*item[1:])


def fill_naive(buf: NaiveStackedBuffer, items: list) -> None:
    stack: list[np.ndarray] = []
    for item in items:
        if item[0] == "first":
            stack = [item[1]] * STACK
            continue
        _, action, reward, frame, terminated, _ = item
        obs, stack = np.concatenate(stack), [*stack[1:], frame]
        buf.add(obs, action, reward, np.concatenate(stack), terminated)


def rate(fn, reps: int) -> float:
    """Samples (transitions) per second of fn(), a full batch + views per call."""
    for _ in range(2):
        fn()
    start = time.perf_counter()
    for _ in range(reps):
        fn()
    return BATCH * reps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (< 1 minute)")
    parser.add_argument("--fill", type=int, default=10_000, help="transitions written")
    args = parser.parse_args()
    reps = 15 if args.quick else 100
    items = list(stream(args.fill, np.random.default_rng(0)))
    slots = len(items)  # one per transition + one per episode start
    gen = torch.Generator().manual_seed(0)

    def views(obs: torch.Tensor, next_obs: torch.Tensor) -> None:
        make_views(obs, next_obs, n_views=VIEWS, kind="crop", size=CROP, generator=gen)

    result: dict = {
        "fill_transitions": args.fill,
        "episode_len": EPISODE,
        "batch": BATCH,
        "views": VIEWS,
        "crop": f"{FRAME[1]}->{CROP}",
        "torch_threads": torch.get_num_threads(),
        "quick": args.quick,
        "backends": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        for storage in ("ram", "memmap", "device"):
            buf = FrameReplayBuffer(
                capacity=slots,
                frame_shape=FRAME,
                action_dim=ACTION_DIM,
                frame_stack=STACK,
                storage=storage,
                device="cpu",
                directory=f"{tmp}/{storage}",
            )
            t0 = time.perf_counter()
            fill_ours(buf, items)
            fill_s = time.perf_counter() - t0

            def ours(buf: FrameReplayBuffer = buf) -> None:
                b = buf.sample(BATCH)
                views(b.obs, b.next_obs)

            per_t = buf.nbytes / args.fill  # episode-start slots are charged to transitions
            result["backends"][storage] = {
                "bytes_per_transition": round(per_t, 1),
                "samples_per_s": round(rate(ours, reps), 1),
                "sample_only_per_s": round(rate(lambda b=buf: b.sample(BATCH), reps), 1),
                "fill_s": round(fill_s, 2),
            }
            print(storage, result["backends"][storage], flush=True)
            del buf
    naive = NaiveStackedBuffer(args.fill)
    fill_naive(naive, items)

    def naive_fn() -> None:
        obs, _, _, next_obs, _ = naive.sample(BATCH)
        views(obs, next_obs)

    naive_per_t = naive.nbytes / naive.size
    result["naive"] = {
        "bytes_per_transition": round(naive_per_t, 1),
        "samples_per_s": round(rate(naive_fn, reps), 1),
        "sample_only_per_s": round(rate(lambda: naive.sample(BATCH), reps), 1),
    }
    print("naive", result["naive"], flush=True)
    ram = result["backends"]["ram"]
    result.update(
        bytes_per_transition=ram["bytes_per_transition"],
        naive_bytes_per_transition=result["naive"]["bytes_per_transition"],
        memory_ratio=round(naive_per_t / ram["bytes_per_transition"], 2),
        samples_per_s=ram["samples_per_s"],
        naive_samples_per_s=result["naive"]["samples_per_s"],
        extrapolated_gb={
            f"{n // 1000}k": {
                "ours": round(ram["bytes_per_transition"] * n / 1e9, 2),
                "naive": round(naive_per_t * n / 1e9, 2),
            }
            for n in (100_000, 1_000_000)
        },
    )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
