"""The console's ETA (callbacks/eta.py), fed with (time, env steps, updates) progress reports."""

from __future__ import annotations

import pytest
from s2r_lightning.callbacks.eta import Eta, EtaEstimator, evaluations_left, hms

BUDGET = 100_000
INIT = 8_000  # cartpole_swingup: 1000 random policy steps x action repeat 8


def report(est: EtaEstimator, t0: float, steps0: int, updates0: int, *, n: int, dt: float, rate: float,
           updates_per_report: int = 12) -> tuple[float, int, int]:
    """n reports dt seconds apart at `rate` env steps/s; the last (t, env steps, updates)."""
    t, steps, updates = t0, steps0, updates0
    for _ in range(n):
        t, steps = t + dt, steps + round(rate * dt)
        updates += updates_per_report if updates0 > 0 else 0
        est.add(t, steps, updates)
    return t, steps, updates


def test_the_random_phase_predicts_only_itself_and_the_switch_to_updates_says_measuring() -> None:
    est = EtaEstimator(BUDGET, init_env_steps=INIT)
    est.start(0.0, 0, 0)
    report(est, 0.0, 0, 0, n=3, dt=5.0, rate=100.0)  # the first interval is the segment's warm-up
    assert str(est.eta()) == "measuring"
    report(est, 15.0, 1500, 0, n=1, dt=5.0, rate=100.0)  # a third counted interval
    assert est.rate() == pytest.approx(100.0)
    assert est.eta() == Eta((INIT - 2000) / 100.0, partial=True)
    assert str(est.eta()) == "0:01:00 + updates (measuring)"
    # The first report after the random phase (its interval spans the switch): no update rate
    # yet, so no ETA, where the run-wide random rate said 0:08:42 for a run of over an hour.
    est.add(80.0, INIT + 8, 1)
    assert est.rate() is None and str(est.eta()) == "measuring"
    t, steps, _ = report(est, 80.0, INIT + 8, 1, n=2, dt=5.0, rate=20.0)
    assert str(est.eta()) == "measuring"
    t, steps, _ = report(est, t, steps, 25, n=1, dt=5.0, rate=20.0)
    assert est.rate() == pytest.approx(20.0)
    assert est.eta().seconds == pytest.approx((BUDGET - steps) / 20.0)
    assert str(est.eta()) == "1:16:24"


def test_a_pause_does_not_enter_the_rate() -> None:
    est = EtaEstimator(BUDGET, init_env_steps=INIT)
    est.start(0.0, 20_000, 19_000)
    t, steps, updates = report(est, 0.0, 20_000, 19_000, n=30, dt=5.0, rate=20.0)
    before = est.eta().seconds
    assert before == pytest.approx((BUDGET - steps) / 20.0)
    est.add(t + 720.0, steps + 8, updates + 1)  # a 12-minute pause: one policy step in 12 minutes
    assert est.rate() == pytest.approx(20.0)
    assert est.eta().seconds == pytest.approx((BUDGET - steps - 8) / 20.0)  # not 17 hours
    report(est, t + 720.0, steps + 8, updates + 1, n=1, dt=5.0, rate=20.0)
    assert est.rate() == pytest.approx(20.0)


def test_a_resumed_segment_has_no_rate_until_a_few_reports_exist() -> None:
    est = EtaEstimator(BUDGET, init_env_steps=INIT)
    est.start(0.0, 0, 0)
    report(est, 0.0, 10_000, 9_000, n=10, dt=5.0, rate=50.0)  # the previous segment, faster
    est.start(1000.0, 40_000, 39_000)  # resumed: what the old process measured is forgotten
    est.add(1060.0, 40_008, 39_001)  # the new process warms up: a minute for one policy step
    assert est.rate() is None and str(est.eta()) == "measuring"  # not 22:35:55
    t, steps, _ = report(est, 1060.0, 40_008, 39_001, n=2, dt=5.0, rate=20.0)
    assert str(est.eta()) == "measuring"
    t, steps, _ = report(est, t, steps, 39_025, n=1, dt=5.0, rate=20.0)
    assert est.eta().seconds == pytest.approx((BUDGET - steps) / 20.0)


def test_the_rate_follows_a_change_of_speed_within_the_window() -> None:
    est = EtaEstimator(BUDGET, window_s=120.0)
    est.start(0.0, 10_000, 9_000)
    t, steps, updates = report(est, 0.0, 10_000, 9_000, n=30, dt=5.0, rate=20.0)
    t, steps, updates = report(est, t, steps, updates, n=12, dt=5.0, rate=10.0)
    assert 10.0 < est.rate() < 20.0  # half the window at each speed
    t, steps, updates = report(est, t, steps, updates, n=12, dt=5.0, rate=10.0)
    assert est.rate() == pytest.approx(10.0)  # the last 120 s only
    # Reports spaced further apart for good (each batch now outlasts the report interval) are
    # first taken for pauses, then, once they are the usual spacing, measured.
    report(est, t, steps, updates, n=12, dt=30.0, rate=4.0)
    assert est.rate() == pytest.approx(4.0)


def test_reports_spaced_wider_than_the_window_still_give_a_rate() -> None:
    """logger.progress_every_s=300 (batch logs) against a 120 s window: the window keeps the
    newest min_intervals intervals, however long."""
    est = EtaEstimator(BUDGET, window_s=120.0, min_intervals=3)
    est.start(0.0, 20_000, 19_000)
    t, steps, updates = report(est, 0.0, 20_000, 19_000, n=4, dt=300.0, rate=4.0)
    assert est.rate() == pytest.approx(4.0)
    assert est.eta().seconds == pytest.approx((BUDGET - steps) / 4.0)
    report(est, t, steps, updates, n=3, dt=300.0, rate=2.0)
    assert est.rate() == pytest.approx(2.0)  # only the newest three: the old speed is gone


def test_reports_at_the_same_instant_and_before_start() -> None:
    est = EtaEstimator(BUDGET)
    assert est.eta() == Eta(None)
    est.add(5.0, 100, 1)  # the first report starts the segment
    est.add(5.0, 100, 1)  # the same instant again: no interval, no division by zero
    assert est.rate() is None


def test_evaluations_left() -> None:
    assert evaluations_left(0, 100_000, 10_000) == 10  # the step-0 evaluation is behind
    assert evaluations_left(5_000, 100_000, 10_000) == 10
    assert evaluations_left(10_000, 100_000, 10_000) == 9
    assert evaluations_left(99_999, 100_000, 10_000) == 1
    assert evaluations_left(100_000, 100_000, 10_000) == 0
    assert evaluations_left(0, 25_000, 10_000) == 3  # 10k, 20k and the end


def test_eta_text() -> None:
    assert str(Eta(None)) == "measuring"
    assert str(Eta(3725.2)) == "1:02:05"
    assert str(Eta(30.0, partial=True)) == "0:00:30 + updates (measuring)"
    assert hms(3725.2) == "1:02:05" and hms(-3) == "0:00:00"
