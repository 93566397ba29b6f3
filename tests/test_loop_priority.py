"""Real-time scheduling of the loop process: asked for, granted or refused, and reported truthfully."""

from __future__ import annotations

import multiprocessing as mp
import os

import pytest

from station.loop.priority import current_scheduling, request_realtime
from station.loop.process import LoopProcess
from station.loop.reference import run_bare_loop_process


def _ask(out) -> None:
    out.send((request_realtime(), current_scheduling()))


def _in_child():
    ctx = mp.get_context("spawn")
    r, w = ctx.Pipe(duplex=False)
    p = ctx.Process(target=_ask, args=(w,))
    p.start()
    w.close()
    got = r.recv()
    p.join(10)
    return got


def test_the_report_matches_what_the_kernel_granted():
    said, actual = _in_child()  # in a child: the test process keeps its own scheduling
    if said.startswith("real-time"):
        assert actual == "SCHED_FIFO 50"
    elif said.startswith("nice -10"):
        assert actual == "SCHED_OTHER nice -10"
    else:
        assert said.startswith("normal scheduling") and actual.startswith("SCHED_OTHER")


def test_a_bad_priority_is_refused():
    with pytest.raises(ValueError, match="1..99"):
        request_realtime(0)


def test_the_live_and_the_bare_loop_get_the_same_scheduling():
    lp = LoopProcess(1000, 2.0, 8.0, ("browser",), on_trial=lambda done: None)
    try:
        fifo = os.sched_getscheduler(lp.proc.pid) == os.SCHED_FIFO
        assert fifo == lp.scheduling.startswith("real-time"), lp.scheduling
        if fifo:
            assert os.sched_getparam(lp.proc.pid).sched_priority == 50
    finally:
        lp.stop()
    bare = run_bare_loop_process(1000.0, 0.2)
    assert bare["scheduling"] == lp.scheduling
    assert bare["steps"] > 100
    lp_plain = LoopProcess(1000, 2.0, 8.0, ("browser",), on_trial=lambda done: None,
                           realtime=False)
    try:
        assert os.sched_getscheduler(lp_plain.proc.pid) == os.SCHED_OTHER
        assert lp_plain.scheduling == "normal scheduling (not requested)"
    finally:
        lp_plain.stop()
