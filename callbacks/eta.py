"""The remaining time of a run, estimated from its progress reports phase by phase.

A run has two speeds. The random-action phase (`agent.init_steps` policy steps, no updates) is
fast; the update phase is slow (an S2R update costs about as much as 30 random steps on a CPU).
So a rate measured over the first says nothing about the second. Nor may a pause (a suspended
process, an evaluation: a report interval many times the usual one) enter a rate, nor the first
interval of a segment (a fresh or resumed process warms up: the step-0 evaluation, the first
updates, allocator and caches). A rate is therefore the env steps per second over the recent
intervals of one phase that are none of those, and there is none until a few such intervals
exist: the ETA then says "measuring".
"""

from __future__ import annotations

import statistics
from collections import deque
from dataclasses import dataclass


def hms(seconds: float) -> str:
    """Seconds as H:MM:SS (negative: 0:00:00)."""
    s = int(max(seconds, 0))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


@dataclass(frozen=True)
class Eta:
    """An estimate of the time left.

    seconds: the estimate; None while nothing usable has been measured.
    partial: seconds covers only the rest of the random-action phase; the update phase after it
             is not measured yet.
    """

    seconds: float | None
    partial: bool = False

    def __str__(self) -> str:
        if self.seconds is None:
            return "measuring"
        return f"{hms(self.seconds)} + updates (measuring)" if self.partial else hms(self.seconds)


@dataclass(frozen=True)
class _Point:
    t: float  # seconds (any monotonic clock)
    env_steps: int  # total over ranks
    updates: int


@dataclass(frozen=True)
class _Interval:
    dt: float  # seconds
    steps: int  # env steps gained
    phase: str | None  # "random", "update", or None: spans the switch between them
    warmup: bool  # the first interval of a segment


class EtaEstimator:
    """Time left to `budget_env_steps` from (time, env steps, updates) progress reports.

    start() opens a segment (training starts or resumes), add() records one report. An interval
    belongs to the update phase when updates had started at its beginning, to the random phase
    when none had started at its end. The rate of a phase uses its intervals over the last
    `window_s` seconds of counted time, leaving out the segment's first interval and pauses (an
    interval longer than `pause_factor` x the median interval), and needs `min_intervals` of
    them. `init_env_steps` (total over ranks) is where the random phase ends.
    """

    def __init__(
        self,
        budget_env_steps: int,
        *,
        init_env_steps: int = 0,
        window_s: float = 120.0,
        min_intervals: int = 3,
        pause_factor: float = 4.0,
        max_intervals: int = 256,
    ) -> None:
        self.budget = budget_env_steps
        self.init_env_steps = init_env_steps
        self.window_s = window_s
        self.min_intervals = min_intervals
        self.pause_factor = pause_factor
        self._intervals: deque[_Interval] = deque(maxlen=max_intervals)
        self._last: _Point | None = None
        self._warmup = True

    def start(self, t: float, env_steps: int, updates: int) -> None:
        """A new segment at (t, env_steps, updates): what was measured before is forgotten (a
        resumed run may run on another machine)."""
        self._intervals.clear()
        self._last = _Point(t, env_steps, updates)
        self._warmup = True

    def add(self, t: float, env_steps: int, updates: int) -> None:
        """One progress report (before start(): it starts the segment)."""
        now = _Point(t, env_steps, updates)
        prev, self._last = self._last, now
        if prev is None:
            self.start(t, env_steps, updates)
            return
        if now.t <= prev.t:
            self._last = prev  # the same instant again: nothing to measure
            return
        phase = "update" if prev.updates > 0 else ("random" if now.updates == 0 else None)
        self._intervals.append(_Interval(now.t - prev.t, now.env_steps - prev.env_steps, phase, self._warmup))
        self._warmup = False
        self._keep_window()

    #: the pause limit follows the median of this many newest intervals: one pause among them is
    #: an outlier, while a lasting change of the report spacing is adopted within a few reports
    MEDIAN_OF = 15

    def _pause_limit(self) -> float:
        durations = [iv.dt for iv in self._intervals if not iv.warmup][-self.MEDIAN_OF :]
        # median_low: with two intervals, one of them a pause, the limit follows the normal one
        return self.pause_factor * statistics.median_low(durations) if durations else float("inf")

    def _counted(self, limit: float) -> list[_Interval]:
        return [iv for iv in self._intervals if not iv.warmup and iv.dt <= limit]

    def _keep_window(self) -> None:
        """Forget the intervals older than the newest window_s seconds of counted time, keeping
        at least min_intervals counted ones (reports spaced wider than the window still give a rate)."""
        limit, counted, n, keep = self._pause_limit(), 0.0, 0, 0
        for i in range(len(self._intervals) - 1, -1, -1):
            iv = self._intervals[i]
            if not iv.warmup and iv.dt <= limit:
                counted += iv.dt
                n += 1
            if counted >= self.window_s and n >= self.min_intervals:
                keep = i
                break
        for _ in range(keep):
            self._intervals.popleft()

    def rate(self, phase: str | None = None) -> float | None:
        """Env steps per second of `phase` ("random" | "update"; None: the phase the run is in
        now), or None until min_intervals counted intervals of it exist."""
        phase = phase or self.phase()
        intervals = [iv for iv in self._counted(self._pause_limit()) if iv.phase == phase]
        if len(intervals) < self.min_intervals:
            return None
        seconds = sum(iv.dt for iv in intervals)
        return sum(iv.steps for iv in intervals) / seconds

    def phase(self) -> str:
        """The phase of the last report: `random` before the run's first update, else `update`."""
        return "random" if self._last is not None and self._last.updates == 0 else "update"

    def eta(self, extra_s: float = 0.0) -> Eta:
        """The time left at the last report, plus `extra_s` (e.g. the evaluations still due)
        once the update phase is measured."""
        if self._last is None:
            return Eta(None)
        steps = self._last.env_steps
        update_rate = self.rate("update")
        if self.phase() == "update":
            if update_rate is None:
                return Eta(None)
            return Eta(max(self.budget - steps, 0) / update_rate + extra_s)
        random_rate = self.rate("random")
        if random_rate is None:
            return Eta(None)
        random_s = max(self.init_env_steps - steps, 0) / random_rate
        if update_rate is None:  # a random-phase rate says nothing of the updates to come
            return Eta(random_s, partial=True)
        after = max(self.budget - max(steps, self.init_env_steps), 0)
        return Eta(random_s + after / update_rate + extra_s)


def evaluations_left(env_step: int, budget: int, every: int) -> int:
    """Evaluations a run at `env_step` still makes: one per multiple of `every` in
    (env_step, budget], and one at the end when the budget is not such a multiple."""
    if env_step >= budget:
        return 0
    return budget // every - env_step // every + (1 if budget % every else 0)
