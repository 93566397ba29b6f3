"""The fixed-rate runner: deadline counts, the missed-deadline rule, results, the thread.

The logic is tested with a fake clock (sleep advances it; every read advances it by one
microsecond so a busy-wait always ends); only the last test uses the real clock.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from station.loop.runner import FixedRateRunner, LatenessStats, bare_reference_loop

RATE = 1000.0
P = 1.0 / RATE


class FakeClock:
    """A clock that moves only when slept on, read (1 us per read) or advanced by hand."""

    def __init__(self, t0: float = 100.0, tick_s: float = 1e-6):
        self.t = t0
        self.tick_s = tick_s
        self.sleeps = 0
        self.extra_next_sleep = 0.0

    def __call__(self) -> float:
        self.t += self.tick_s
        return self.t

    def sleep(self, seconds: float) -> None:
        self.sleeps += 1
        self.t += max(0.0, seconds) + self.extra_next_sleep
        self.extra_next_sleep = 0.0

    def advance(self, seconds: float) -> None:
        self.t += seconds


class Recorder:
    """A step that records the clock at each call and can stall on chosen calls."""

    def __init__(self, clock: FakeClock, stalls: dict[int, float] | None = None):
        self.clock = clock
        self.stalls = stalls or {}
        self.starts: list[float] = []

    def __call__(self):
        self.starts.append(self.clock.t)
        stall = self.stalls.get(len(self.starts))
        if stall:
            self.clock.advance(stall)
        return None


def make(step, clock, **kw):
    return FixedRateRunner(step, RATE, clock=clock, sleep=clock.sleep, **kw)


def test_steps_for_a_duration_land_on_their_deadlines():
    clock = FakeClock()
    rec = Recorder(clock)
    stats = make(rec, clock, spin_s=0.0003).run_for(1.0)
    assert stats.steps == len(rec.starts) == 1000
    assert stats.missed == 0 and stats.miss_rate == 0.0
    t0 = rec.starts[0]
    offsets = np.array(rec.starts) - (t0 + np.arange(1000) * P)
    assert np.all(offsets > -1e-9) and np.all(offsets < 5e-6)  # spin_s then ticks
    assert stats.max_ms < 0.01
    assert clock.sleeps >= 999  # it slept most of each period instead of spinning


def test_run_steps_runs_exactly_n():
    clock = FakeClock()
    rec = Recorder(clock)
    runner = make(rec, clock)
    runner.run_steps(250)
    runner.run_steps(0)
    assert len(rec.starts) == 250 == runner.stats.steps


def test_request_stop_ends_the_run_after_the_current_step_and_the_next_run_starts_afresh():
    clock = FakeClock()
    calls = []

    def step():
        calls.append(clock())
        if len(calls) == 5:
            runner.request_stop()  # from inside the step, as the loop process does

    runner = make(step, clock)
    runner.run_for(1.0)
    assert len(calls) == 5 == runner.stats.steps
    runner.run_steps(10)  # the request was for that run only
    assert len(calls) == 15


def test_a_stall_of_50_periods_gives_one_step_and_49_missed_deadlines():
    """Step 100 starts on time and takes 50 periods: the deadlines of steps 101..150 pass.
    The next step starts 49 periods late (on the 50th deadline): it runs once, the other
    49 deadlines are missed, and the schedule restarts from it with no catch-up burst."""
    clock = FakeClock()
    rec = Recorder(clock, stalls={100: 50 * P})
    reported: list[int] = []
    stats = make(rec, clock, on_missed=reported.append).run_for(1.0)
    assert reported == [49]
    assert stats.missed == 49 and stats.missed_events == 1
    assert stats.steps == 1000 - 49 == len(rec.starts)
    assert stats.deadlines == 1000
    assert stats.miss_rate == pytest.approx(49 / 1000)
    starts = np.array(rec.starts)
    after = starts[100]  # the first step after the stall
    assert after - starts[99] == pytest.approx(50 * P, abs=1e-5)
    # no burst: from there on the steps are one period apart again
    gaps = np.diff(starts[100:])
    assert gaps.min() > 0.99 * P and gaps.max() < 1.01 * P
    assert np.sum(starts < after + P - 1e-9) == 101  # exactly one step in the period after
    assert stats.max_ms == pytest.approx(49.0, abs=0.01)  # its lateness is recorded


def test_on_missed_drives_the_core_counter():
    from station.loop.core import StationCore
    from station.model.plant import PointMass

    class Still:
        def begin_trial(self, *a): pass
        def end_trial(self): pass
        def force(self, *a): return 0.0, 0.0

    core = StationCore(PointMass(2.0, 8.0), P, [Still()])
    clock = FakeClock()
    calls = [0]

    def step():
        calls[0] += 1
        if calls[0] == 10:
            clock.advance(20.5 * P)
        return core.step()

    make(step, clock, on_missed=core.note_missed_deadlines).run_for(0.1)
    # step 10 takes 20.5 periods: 20 deadlines pass, one late step stands in for them
    assert core.missed == 19


def test_a_stall_in_sleep_counts_the_same_way():
    clock = FakeClock()
    rec = Recorder(clock)
    runner = make(rec, clock)
    runner.run_steps(10)
    clock.extra_next_sleep = 7.5 * P  # the wake-up for deadline 10 comes 7.5 periods late
    runner.run_steps(10)
    assert runner.stats.missed == 7 and runner.stats.steps == 20


def test_a_stall_past_the_end_of_a_run_counts_only_the_deadlines_inside_it():
    clock = FakeClock()
    rec = Recorder(clock, stalls={95: 30 * P})  # step 95 (of 100) takes 30 periods
    reported: list[int] = []
    stats = make(rec, clock, on_missed=reported.append).run_for(0.1)
    assert stats.steps == 95 and reported == [5]  # deadlines 96..100: none ran
    assert stats.deadlines == 100


def test_late_by_less_than_a_period_is_caught_up_not_missed():
    clock = FakeClock()
    rec = Recorder(clock, stalls={10: 1.6 * P})  # next deadline found 0.6 periods late
    stats = make(rec, clock).run_for(0.1)
    assert stats.missed == 0 and stats.steps == 100
    starts = np.array(rec.starts)
    t0 = starts[0]
    assert starts[10] - (t0 + 10 * P) == pytest.approx(0.6 * P, abs=1e-5)
    assert starts[12] - (t0 + 12 * P) == pytest.approx(0.0, abs=1e-5)  # back on schedule


def test_on_result_receives_the_non_none_results():
    clock = FakeClock()
    count = [0]

    def step():
        count[0] += 1
        return count[0] if count[0] % 10 == 0 else None

    got: list[int] = []
    make(step, clock, on_result=got.append).run_steps(55)
    assert got == [10, 20, 30, 40, 50]


def test_stop_ends_the_thread():
    clock = FakeClock()
    ran = threading.Event()
    count = [0]

    def step():
        count[0] += 1
        if count[0] == 50:
            ran.set()

    runner = make(step, clock)
    runner.start()
    assert ran.wait(10.0)
    assert runner.running
    with pytest.raises(RuntimeError, match="already running"):
        runner.run_steps(1)
    stats = runner.stop()
    assert not runner.running and runner._thread is None
    n = count[0]
    assert stats.steps == n >= 50


def test_start_lowers_and_stop_restores_the_switch_interval():
    import sys

    before = sys.getswitchinterval()
    clock = FakeClock()
    runner = make(lambda: None, clock)
    runner.start(switch_interval_s=0.0001)
    try:
        assert sys.getswitchinterval() == pytest.approx(0.0001)
    finally:
        runner.stop()
    assert sys.getswitchinterval() == pytest.approx(before)


def test_an_exception_in_the_thread_comes_back_from_stop():
    clock = FakeClock()

    def step():
        raise ValueError("boom")

    runner = make(step, clock)
    runner.start()
    runner._thread.join(10.0)
    assert not runner.running
    with pytest.raises(ValueError, match="boom"):
        runner.stop()


def test_lateness_stats_window_and_totals():
    s = LatenessStats(capacity=10)
    for v in range(25):
        s.record(v * 1e-4)
    assert s.steps == 25 and s.max_ms == pytest.approx(2.4)
    window = s.lateness_s()
    assert list(np.round(window * 1e4)) == list(range(15, 25))  # the last 10, oldest first
    assert s.p50_ms == pytest.approx(np.percentile(np.arange(15, 25) * 0.1, 50))
    assert s.late_over_half_ms == 19  # 0.6 .. 2.4 ms
    s.note_missed(5)
    assert s.miss_rate == pytest.approx(5 / 30)
    s.reset()
    assert s.steps == 0 and np.isnan(s.p99_ms) and s.miss_rate == 0.0


def test_bare_reference_loop_with_the_fake_clock():
    clock = FakeClock()
    stats = bare_reference_loop(RATE, 0.5, clock=clock, sleep=clock.sleep)
    assert stats.steps == 500 and stats.missed == 0


def test_bad_arguments():
    with pytest.raises(ValueError):
        FixedRateRunner(lambda: None, 0)
    with pytest.raises(ValueError):
        FixedRateRunner(lambda: None, 1000, spin_s=-1)


def test_real_clock_smoke():
    """0.2 s at 1 kHz on the real clock: loose sanity only (this machine stalls)."""
    stats = FixedRateRunner(lambda: None, RATE).run_for(0.2)
    assert stats.steps > 100
    assert stats.steps + stats.missed <= 200  # at most one step or miss per period


# -- consecutive runs on one grid ------------------------------------------------------------

def test_consecutive_runs_that_continue_the_grid_keep_one_schedule():
    """The loop process runs 0.5 s slices; with ``continue_grid`` their steps form one
    grid t0 + k / rate, whatever the work between the slices takes (under a period)."""
    clock = FakeClock()
    rec = Recorder(clock)
    runner = make(rec, clock)
    runner.run_for(0.1)
    for _ in range(4):
        clock.advance(0.3 * P)  # the child's work between two slices
        runner.run_for(0.1, continue_grid=True)
    assert runner.stats.steps == len(rec.starts) == 500 and runner.stats.missed == 0
    offsets = np.array(rec.starts) - (rec.starts[0] + np.arange(500) * P)
    assert np.all(np.abs(offsets) < 5e-6)


def test_without_continue_grid_each_run_starts_a_schedule_of_its_own():
    clock = FakeClock()
    rec = Recorder(clock)
    runner = make(rec, clock)
    runner.run_for(0.1)
    clock.advance(0.3 * P)
    runner.run_for(0.1)
    # the second run's first step comes at once: 0.7 periods early on the first grid
    assert rec.starts[100] - rec.starts[99] == pytest.approx(0.3 * P, abs=5e-6)


def test_a_gap_of_several_periods_between_continued_runs_counts_as_missed():
    clock = FakeClock()
    rec = Recorder(clock)
    missed: list[int] = []
    runner = make(rec, clock, on_missed=missed.append)
    runner.run_for(0.1)
    # the run ended right after its last step, a period before the next deadline; 5.5
    # periods later that deadline is 4.5 periods past: 4 missed, the fifth runs now
    clock.advance(5.5 * P)
    runner.run_for(0.1, continue_grid=True)
    assert missed == [4]
    # 100 deadlines fell in the second run's 0.1 s (from its grid start): steps + missed
    assert runner.stats.steps + runner.stats.missed == 200


def test_forget_grid_makes_a_deliberate_pause_no_missed_deadlines():
    clock = FakeClock()
    rec = Recorder(clock)
    runner = make(rec, clock)
    runner.run_for(0.1)
    clock.advance(2.0)  # paused by the operator
    runner.forget_grid()
    runner.run_for(0.1, continue_grid=True)
    assert runner.stats.missed == 0 and runner.stats.steps == 200


def test_a_stop_request_mid_run_hands_the_next_deadline_to_the_next_run():
    clock = FakeClock()
    rec = Recorder(clock)
    runner = make(rec, clock)

    def step():
        rec()
        if len(rec.starts) == 37:
            runner.request_stop()  # as a step that arms a trial does

    runner.set_step(step)
    runner.run_for(0.5)
    assert len(rec.starts) == 37
    runner.run_for(0.05, continue_grid=True)
    offsets = np.array(rec.starts) - (rec.starts[0] + np.arange(len(rec.starts)) * P)
    assert len(rec.starts) == 87 and np.all(np.abs(offsets) < 5e-6)
