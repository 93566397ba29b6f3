"""The fixed-rate real-time runner: calls ``step()`` on the deadlines ``t0 + k / rate``.

Waiting is hybrid: the runner sleeps until ``spin_s`` before the next deadline (the OS
wakes a sleeping thread late by tens to hundreds of microseconds), then busy-waits on the
clock until the deadline has come.

Missed-deadline rule
--------------------
Each step has a deadline; its *lateness* is ``step start - deadline`` (>= 0). When the
pending deadline ``d`` is found at ``now = d + L``:

* ``L <= period``: the step runs now (late, not missed) and the schedule is kept, so the
  following deadline ``d + period`` may already be due and runs right after it. A step is
  caught up only while it is less than one period late.
* ``L > period``: the deadlines ``d, d + P, ..., d + m P`` with ``m = floor(L / P)`` have
  all passed (the last of them at most one period ago). The runner runs **one** nominal
  step now in place of all of them and counts the other ``m`` as *missed deadlines*. It
  reports ``m`` through ``on_missed(m)`` (:meth:`StationCore.note_missed_deadlines
  <station.loop.core.StationCore.note_missed_deadlines>` fits), re-anchors the schedule to
  now (the next deadline is ``now + P``) and carries on. There is no burst of catch-up
  steps and no bigger dt: simulated time lags wall time by ``m P`` after the stall, by
  design, and each trial records how many deadlines it missed.

A stall that outlasts a timed run (:meth:`~FixedRateRunner.run_for`) ends it: the
deadlines left before the end are counted as missed and no step runs after the end. So
``steps + missed`` equals the number of deadlines that fell during a run. Example: a
step that starts on time and then takes 50 periods (a stall of 50 periods) lets the
deadlines of the next 50 periods pass; the next step starts 49 periods late (exactly on
the 50th), so one step runs and 49 deadlines are counted as missed.

Consecutive timed runs (:meth:`~FixedRateRunner.run_for` with ``continue_grid=True``)
keep one schedule: the next run's first deadline is the one that followed the previous
run's last step, so the time spent between the runs is part of the timing (a gap of more
than a period counts as missed deadlines, by the rule above) and the steps stay on one
grid ``t0 + k / rate`` across the runs. :meth:`~FixedRateRunner.forget_grid` starts the
next run afresh (after a deliberate pause).

The clock and the sleep function are injectable, so the logic is tested with a fake clock.
Results of ``step()`` that are not None (finished trials) go to ``on_result``; hand them
to another thread (a queue) there, never store from inside the loop.

Running in a thread (:meth:`FixedRateRunner.start`): the loop thread has to win the GIL
back after every sleep. CPython lets the holding thread keep it for ``sys.getswitchinterval()``
(5 ms by default), which would make a 1 kHz loop miss deadlines whenever another Python
thread is busy; ``start()`` therefore lowers the switch interval while the loop runs
(``switch_interval_s``) and restores it on :meth:`~FixedRateRunner.stop`.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from array import array
from typing import Any, Callable

import numpy as np

__all__ = ["FixedRateRunner", "LatenessStats", "bare_reference_loop", "bare_runner",
           "window_percentile_ms"]

_FLOOR_EPS = 1e-6  # in periods: 49 periods computed as 48.9999999 still count as 49


class LatenessStats:
    """Lateness of every step (a preallocated ring buffer) plus missed-deadline counts.

    ``record`` writes one float into an ``array('d')``; no Python object is kept per step.
    Percentiles are taken over the last ``capacity`` steps (the window); ``steps``,
    ``missed``, ``max_s`` and ``late_over_half_ms`` cover everything recorded since the
    last :meth:`reset`.

    ``buffer`` (optional): any writable buffer of ``capacity`` doubles to keep the window
    in, e.g. shared memory, so that another process can take the percentiles (they cost
    ~0.1 ms over 10 000 values, which a real-time loop should not spend).
    """

    __slots__ = ("capacity", "_buf", "_next", "_filled", "steps", "missed", "missed_events",
                 "max_s", "late_over_half_ms")

    def __init__(self, capacity: int = 60_000, buffer=None):
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.capacity = int(capacity)
        self._buf: array[float] | memoryview[Any]  # own, or a view of the shared window
        if buffer is None:
            self._buf = array("d", bytes(8 * self.capacity))
        else:
            view = memoryview(buffer).cast("B").cast("d")
            if len(view) != self.capacity:
                raise ValueError(f"buffer holds {len(view)} doubles, capacity is {capacity}")
            self._buf = view
        self.reset()

    @property
    def window_filled(self) -> int:
        """How many values of the window hold lateness (``capacity`` once it wrapped)."""
        return self.capacity if self._filled else self._next

    def reset(self) -> None:
        """Forget everything recorded (the buffer is reused, not reallocated)."""
        self._next = 0
        self._filled = False
        self.steps = 0
        self.missed = 0
        self.missed_events = 0
        self.max_s = 0.0
        self.late_over_half_ms = 0

    def record(self, lateness_s: float) -> None:
        """One step started ``lateness_s`` after its deadline."""
        i = self._next
        self._buf[i] = lateness_s
        i += 1
        if i == self.capacity:
            i = 0
            self._filled = True
        self._next = i
        self.steps += 1
        if lateness_s > self.max_s:
            self.max_s = lateness_s
        if lateness_s > 0.0005:
            self.late_over_half_ms += 1

    def note_missed(self, n: int) -> None:
        """``n`` deadlines were skipped at once (one stall)."""
        self.missed += n
        self.missed_events += 1

    def lateness_s(self) -> np.ndarray:
        """The lateness values in the window [s], oldest first (a copy)."""
        buf = np.frombuffer(self._buf, dtype=np.float64)
        if not self._filled:
            return buf[: self._next].copy()
        return np.concatenate([buf[self._next:], buf[: self._next]])

    def percentile_ms(self, q: float) -> float:
        """The q-th percentile (0..100) of the lateness in the window [ms]; nan if empty."""
        return window_percentile_ms(self._buf, self.window_filled, q)

    @property
    def p50_ms(self) -> float:
        return self.percentile_ms(50)

    @property
    def p99_ms(self) -> float:
        return self.percentile_ms(99)

    @property
    def max_ms(self) -> float:
        return self.max_s * 1e3

    @property
    def deadlines(self) -> int:
        """Deadlines that fell: steps run plus deadlines missed."""
        return self.steps + self.missed

    @property
    def miss_rate(self) -> float:
        """Missed deadlines / deadlines (0 when nothing ran)."""
        d = self.deadlines
        return self.missed / d if d else 0.0

    def summary(self) -> dict:
        """Plain numbers for reports and logs."""
        return {
            "steps": self.steps,
            "missed": self.missed,
            "missed_events": self.missed_events,
            "miss_rate": self.miss_rate,
            "p50_ms": self.p50_ms,
            "p99_ms": self.p99_ms,
            "max_ms": self.max_ms,
            "late_over_half_ms_fraction": self.late_over_half_ms / self.steps if self.steps else 0.0,
        }


def window_percentile_ms(buffer, n_filled: int, q: float) -> float:
    """The q-th percentile (0..100) of the first ``n_filled`` lateness values [s] of a
    window buffer, in ms; nan if empty (the order of the values does not matter)."""
    if n_filled <= 0:
        return float("nan")
    values = np.frombuffer(buffer, dtype=np.float64)[:n_filled]
    return float(np.percentile(values, q)) * 1e3


class FixedRateRunner:
    """Runs ``step()`` at ``rate_hz`` on fixed deadlines (see the module doc for the rules).

    Parameters
    ----------
    step : called once per deadline; a non-None return value goes to ``on_result``.
    rate_hz : the step rate.
    clock, sleep : time source [s] and sleep function (injectable for tests).
    on_result : receives every non-None result of ``step()`` (None: results are dropped).
    on_missed : receives ``n`` when ``n`` deadlines were skipped at once.
    spin_s : how long before a deadline sleeping stops and busy-waiting starts [s].
    stats_window_s : length of the lateness window kept for percentiles [s].
    stats : a :class:`LatenessStats` to record into (e.g. over shared memory) instead of
        one of ``stats_window_s`` made here.
    """

    def __init__(self, step: Callable[[], object], rate_hz: float, *,
                 clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], object] = time.sleep,
                 on_result: Callable[[object], object] | None = None,
                 on_missed: Callable[[int], object] | None = None,
                 spin_s: float = 0.0003, stats_window_s: float = 60.0,
                 stats: LatenessStats | None = None):
        if not rate_hz > 0:
            raise ValueError("rate_hz must be > 0")
        if spin_s < 0:
            raise ValueError("spin_s must be >= 0")
        self._step = step
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self._clock = clock
        self._sleep = sleep
        self.on_result = on_result
        self.on_missed = on_missed
        self.spin_s = float(spin_s)
        self.stats = stats if stats is not None else LatenessStats(
            max(1, int(round(stats_window_s * self.rate_hz))))
        self._stop_requested = False
        # the first unserved deadline when the last run ended (None: start afresh)
        self._next_deadline: float | None = None
        self._thread: threading.Thread | None = None
        self._saved_switch: float | None = None
        self.error: BaseException | None = None

    def set_step(self, step: Callable[[], object]) -> None:
        """The step the next :meth:`run_for` / :meth:`run_steps` / :meth:`start` calls (a
        running loop keeps the step it started with)."""
        self._step = step

    # -- running in the calling thread --------------------------------------------------
    def run_for(self, seconds: float, *, continue_grid: bool = False) -> LatenessStats:
        """Run the deadlines that fall in the next ``seconds`` of the clock; returns stats.

        Without stalls that is ``round(seconds * rate)`` steps; with stalls, steps + missed.
        ``continue_grid``: the run starts on the deadline that followed the previous run's
        last step (the ``seconds`` count from it), instead of now; a first run, or one after
        :meth:`forget_grid`, starts now.
        """
        if seconds < 0:
            raise ValueError("seconds must be >= 0")
        self._check_idle()
        self._stop_requested = False
        self._loop(max_steps=0, duration_s=seconds,
                   anchor=self._next_deadline if continue_grid else None)
        return self.stats

    def forget_grid(self) -> None:
        """The next ``run_for(..., continue_grid=True)`` starts a new schedule at its start
        (the time until then is a deliberate pause, not missed deadlines)."""
        self._next_deadline = None

    def run_steps(self, n: int) -> LatenessStats:
        """Run exactly ``n`` steps (missed deadlines do not count as steps); returns stats."""
        if n < 0:
            raise ValueError("n must be >= 0")
        self._check_idle()
        self._stop_requested = False
        if n:
            self._loop(max_steps=n, duration_s=None)
        return self.stats

    # -- running on a daemon thread -----------------------------------------------------
    def start(self, *, switch_interval_s: float | None = 0.0002) -> None:
        """Run on a daemon thread until :meth:`stop`.

        ``switch_interval_s`` (if not None) becomes ``sys.setswitchinterval`` while the loop
        runs, so that the loop gets the GIL back promptly after each sleep.
        """
        self._check_idle()
        self._stop_requested = False
        self.error = None
        if switch_interval_s is not None:
            self._saved_switch = sys.getswitchinterval()
            sys.setswitchinterval(switch_interval_s)
        self._thread = threading.Thread(target=self._thread_main, name="station-loop",
                                        daemon=True)
        self._thread.start()

    def request_stop(self) -> None:
        """End the running loop after the current step, without waiting: from ``step``
        itself or from another thread. The next ``run_for``/``run_steps``/``start``
        begins afresh (they clear the request)."""
        self._stop_requested = True

    def stop(self, timeout: float = 5.0) -> LatenessStats:
        """Stop the loop thread and wait for it; re-raises an exception raised by ``step``."""
        thread = self._thread
        self.request_stop()
        if thread is not None:
            thread.join(timeout)
            if thread.is_alive():
                raise RuntimeError(f"the loop thread did not stop within {timeout} s")
            self._thread = None
        if self._saved_switch is not None:
            sys.setswitchinterval(self._saved_switch)
            self._saved_switch = None
        if self.error is not None:
            err, self.error = self.error, None
            raise err
        return self.stats

    @property
    def running(self) -> bool:
        """True while the loop thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    def _thread_main(self) -> None:
        try:
            self._loop(max_steps=0, duration_s=None)
        except BaseException as err:  # handed to stop()
            self.error = err

    def _check_idle(self) -> None:
        if self.running:
            raise RuntimeError("the runner is already running on its thread")

    # -- the loop -----------------------------------------------------------------------
    def _loop(self, max_steps: int, duration_s: float | None,
              anchor: float | None = None) -> None:
        clock, sleep, spin = self._clock, self._sleep, self.spin_s
        rate, period = self.rate_hz, self.period_s
        step, on_result, on_missed = self._step, self.on_result, self.on_missed
        stats = self.stats
        record = stats.record
        if anchor is None:
            anchor = clock()
        end = None if duration_s is None else anchor + duration_s - _FLOOR_EPS * period
        k = 0
        n = 0
        try:
            while not self._stop_requested:
                deadline = anchor + k / rate
                if end is not None and deadline >= end:
                    break
                now = clock()
                while now < deadline:
                    remaining = deadline - now
                    if remaining > spin:
                        sleep(remaining - spin)
                    now = clock()
                late = now - deadline
                if late > period:
                    if end is not None and now >= end:
                        # the stall outlasted the run: its deadlines left all passed unserved
                        missed = math.ceil((end - deadline) * rate)
                        k += missed  # the grid goes on at the first deadline after the end
                    else:
                        missed = int(late * rate + _FLOOR_EPS)
                    stats.note_missed(missed)
                    if on_missed is not None:
                        on_missed(missed)
                    if end is not None and now >= end:
                        break
                    anchor, k = now, 0
                record(late)
                result = step()
                k += 1
                n += 1
                if result is not None and on_result is not None:
                    on_result(result)
                if n == max_steps:
                    break
        finally:
            self._next_deadline = anchor + k / rate  # the first deadline not served


def bare_runner(rate_hz: float, **kwargs) -> FixedRateRunner:
    """A runner with a no-op step (keyword arguments as for :class:`FixedRateRunner`)."""
    return FixedRateRunner(_no_op, rate_hz, **kwargs)


def bare_reference_loop(rate_hz: float, seconds: float, *,
                        clock: Callable[[], float] = time.perf_counter,
                        sleep: Callable[[float], object] = time.sleep,
                        spin_s: float = 0.0003) -> LatenessStats:
    """The same deadline scheme with no work for ``seconds``: the machine's own jitter.

    Benchmarks compare the loaded loop against this, measured in the same run (to
    interleave segments, keep one :func:`bare_runner` and call ``run_for`` repeatedly).
    """
    runner = bare_runner(rate_hz, clock=clock, sleep=sleep, spin_s=spin_s,
                         stats_window_s=max(seconds, 1.0 / rate_hz))
    return runner.run_for(seconds)


def _no_op() -> None:
    """The bare loop's step."""
    return None
