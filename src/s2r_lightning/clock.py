"""TrainClock: training wall time over every segment of a resumed run, and the throughput between
two rows of training metrics (the `perf/*` columns of metrics.csv)."""

from __future__ import annotations

import time


class TrainClock:
    """perf_counter based; `base_s` is the training time of earlier segments (a checkpoint's
    `elapsed_s`). The time between a segment's last checkpoint and its interruption is not
    counted: it was redone."""

    def __init__(self) -> None:
        self.base_s = 0.0
        self._segment_start: float | None = None  # perf_counter() when this process's fit began
        self._last_row: tuple[float, int, int] | None = None  # (time, env steps, updates)

    def start_segment(self) -> None:
        self._segment_start = time.perf_counter()

    def elapsed_s(self) -> float:
        """Wall seconds of training so far, over every segment."""
        now = time.perf_counter()
        return self.base_s + (now - self._segment_start if self._segment_start is not None else 0.0)

    def perf_row(self, env_step: int, updates: int) -> dict[str, float]:
        """perf/env_steps_per_s and perf/updates_per_s since the previous row (from the second
        row of this process on), and perf/elapsed_s."""
        row: dict[str, float] = {}
        now = time.perf_counter()
        if self._last_row is not None:
            t0, steps0, updates0 = self._last_row
            dt = max(now - t0, 1e-9)
            row["perf/env_steps_per_s"] = (env_step - steps0) / dt
            row["perf/updates_per_s"] = (updates - updates0) / dt
        self._last_row = (now, env_step, updates)
        row["perf/elapsed_s"] = self.elapsed_s()
        return row
