"""The loop process keeps to itself: one thread, a pipe it never blocks on, garbage
collection only at chosen moments, and lateness statistics the parent can read.

* :class:`ResultWriter` writes Connection-framed messages without ever blocking: with no
  reader, ``pump`` returns; once the reader reads, every message arrives whole and in
  order (also one larger than the pipe's buffer); a vanished reader drops messages
  instead of raising.
* :class:`GcPacer` freezes what exists, turns automatic collection off, collects the
  young generation every ``every`` steps, and gives everything back on ``close``.
* :class:`LatenessStats` over a shared buffer: the values land in the buffer, and the
  parent's :class:`_StatsView` reports what the child's stats would.
* A real :class:`LoopProcess`: its child runs exactly one thread, ``reset()`` returns once
  the loop has restarted its window, and an armed trial's tag never crosses the pipe.
"""

from __future__ import annotations

import gc
import multiprocessing as mp
import socket
import threading
import time
import weakref
from multiprocessing.reduction import ForkingPickler

import numpy as np
import pytest
from conftest import wait_until

from station.loop.core import TrialSetup
from station.loop.child import GcPacer, LoopChild, ResultWriter, publish_device, publish_stats
from station.loop.messages import (ArmTrial, ChildConfig, DisarmTrial, LoopCommand, LoopReady,
                                   StopLoop)
from station.loop.process import DeviceProxy, LoopProcess, _StatsView, read_snapshot
from station.loop.reference import run_bare_loop_process
from station.loop.shared import N_STATS, SharedArrays, SnapshotField
from station.loop.runner import LatenessStats, window_percentile_ms


def _pipe():
    return mp.get_context("spawn").Pipe(duplex=False)


def _returns_within(fn, timeout_s=5.0) -> bool:
    t = threading.Thread(target=fn, daemon=True)
    t.start()
    t.join(timeout_s)
    return not t.is_alive()


def test_the_writer_never_blocks_and_delivers_every_message_in_order():
    reader, conn = _pipe()
    writer = ResultWriter(conn)
    messages = [("samples", (1, [(float(i), "reach")] * 50)) for i in range(20)]
    messages.insert(7, ("big", b"x" * 300_000))  # several times the pipe's 64 kB buffer
    for m in messages:
        writer.put(ForkingPickler.dumps(m))
    # nobody reads yet: the pipe fills, and pump() still returns at once
    assert _returns_within(writer.pump)
    assert writer._pending  # what the pipe did not take is kept, not dropped
    got = []

    def read_all():
        while len(got) < len(messages):
            got.append(reader.recv())

    t = threading.Thread(target=read_all, daemon=True)
    t.start()
    end = time.monotonic() + 20
    while t.is_alive() and time.monotonic() < end:
        writer.pump()  # as the loop does after each step
        time.sleep(0.001)
    assert got == messages
    assert not writer._pending and not writer.broken


def test_the_writer_drops_messages_once_the_reader_is_gone():
    reader, conn = _pipe()
    writer = ResultWriter(conn)
    reader.close()
    writer.put(ForkingPickler.dumps(("trial", (1, None, 0))))
    writer.pump()  # EPIPE: no exception reaches the loop
    assert writer.broken and not writer._pending
    writer.put(b"more")
    assert not writer._pending


def test_flush_waits_for_the_reader_but_not_forever():
    reader, conn = _pipe()
    writer = ResultWriter(conn)
    writer.put(b"y" * 200_000)
    t0 = time.monotonic()
    writer.flush(0.3)  # nobody reads: gives up after its timeout
    assert 0.25 < time.monotonic() - t0 < 5.0
    assert writer._pending
    got = []
    t = threading.Thread(target=lambda: got.append(reader.recv_bytes()))
    t.start()
    writer.flush(10.0)
    t.join(10.0)
    assert got == [b"y" * 200_000] and not writer._pending


class _Node:
    me: object = None


def test_the_gc_pacer_collects_only_when_asked_and_restores_everything():
    was_enabled = gc.isenabled()
    pacer = GcPacer(every=10)
    try:
        assert not gc.isenabled()
        assert gc.get_freeze_count() > 1000  # the modules' objects are frozen
        for n in range(1, 10):
            pacer.after_step(n)
        assert pacer.collections == [0, 0, 0]
        pacer.after_step(10)
        assert pacer.collections == [1, 0, 0]
        for n in range(11, 2001):
            pacer.after_step(n)
        # 200 chances: the middle generation at the 100th, the oldest at the 200th
        assert pacer.collections == [198, 1, 1]
        # a cycle made after the freeze: kept while nothing collects, then collected
        node = _Node()
        node.me = node
        alive = weakref.ref(node)
        del node
        pacer.after_step(2005)
        assert alive() is not None  # automatic collection is off
        pacer.after_step(2010)
        assert alive() is None
    finally:
        pacer.close()
    assert gc.isenabled() == was_enabled
    assert gc.get_freeze_count() == 0


def test_lateness_stats_over_a_shared_buffer_and_the_parents_view():
    ctx = mp.get_context("spawn")
    window = ctx.RawArray("d", 100)
    counters = ctx.RawArray("d", N_STATS)
    stats = LatenessStats(100, buffer=window)
    rng = np.random.default_rng(1)
    values = rng.exponential(2e-5, 130)  # wraps the window once
    for v in values:
        stats.record(float(v))
    stats.note_missed(3)
    assert np.array_equal(np.frombuffer(window)[:30], values[100:])  # written in place
    publish_stats(stats, counters)
    view = _StatsView(counters, window, send=lambda msg: None).summary()
    mine = stats.summary()
    for key in ("steps", "missed", "missed_events", "miss_rate", "p50_ms", "p99_ms", "max_ms",
                "late_over_half_ms_fraction"):
        assert view[key] == pytest.approx(mine[key]), key
    assert view["p99_ms"] == pytest.approx(np.percentile(values[30:], 99) * 1e3)
    assert np.isnan(window_percentile_ms(window, 0, 50))
    with pytest.raises(ValueError, match="capacity"):
        LatenessStats(50, buffer=window)


def _summary_after(lp: LoopProcess, steps: int) -> dict | None:
    """The loop's statistics once they count more than ``steps`` steps, else None."""
    summary = lp.stats.summary()
    return summary if summary["steps"] > steps else None


def test_the_loop_process_runs_one_thread_and_reports_fresh_statistics():
    lp = LoopProcess(1000, 2.0, 8.0, ("browser",), on_trial=lambda done: None)
    try:
        assert lp.python_threads == 1  # (numpy's BLAS may add an idle C thread)
        before = wait_until(lambda: _summary_after(lp, 200), 30, "200 steps")
        lp.stats.reset()  # returns once the loop has restarted its window
        after = lp.stats.summary()
        assert after["steps"] < before["steps"]
        t_reset = time.monotonic()
        s = wait_until(lambda: _summary_after(lp, 200), 30, "200 steps after the reset")
        # no more steps than deadlines since the reset (+ one publication of 50 steps)
        assert s["steps"] <= 1000 * (time.monotonic() - t_reset) + 50
        assert 0 <= s["p50_ms"] <= s["p99_ms"] <= s["max_ms"] + 1e-9
        values = lp.stats.window_values_s()
        assert len(values) >= s["steps"] - 1  # the window holds the steps since the reset
        assert values.max() <= lp.stats.summary()["max_ms"] / 1e3 + 1e-12
    finally:
        lp.stop()
    bare = run_bare_loop_process(1000.0, 0.3, values=True)
    assert len(bare["lateness_s"]) == bare["steps"]
    assert bare["p99_ms"] == pytest.approx(np.percentile(bare["lateness_s"], 99) * 1e3)


def test_an_armed_trials_tag_stays_in_the_parent():
    """The session engine's planned trial (the tag) once went down the pipe with each
    setup: unpickling it made the loop process import the engine (pydantic, scipy,
    sqlite) inside a step, a 0.35 s stall (374 missed deadlines) at each session's first
    trial (`station serve` probe, 2026-12-12)."""
    from station.session.engine import PlannedTrial

    lp = LoopProcess(1000, 2.0, 8.0, ("browser",), on_trial=lambda done: None)
    sent = []
    try:
        lp._send = sent.append  # what would go down the command pipe
        tag = PlannedTrial(block_id=1, block_ordinal=0, ordinal=0, condition=None,
                           obstacles=False)
        setup = TrialSetup(geom=None, rules=None, obstacle=False, leader_coefficient=0.0,
                           partner_params=None, kp_n_per_m=0.0, kd_n_s_per_m=0.0,
                           partner_start_delay_s=0.0, hold_at_start_s=0.0, tag=tag)
        lp.post("arm", setup)  # a plain string still works
        (message,) = sent
        shipped, tag_id = message.setup, message.tag_id
        assert message.command is LoopCommand.ARM and shipped.tag is None
        with pytest.raises(ValueError):
            lp.post("arm_now", setup)  # refused in the parent, nothing sent
        assert len(sent) == 1
        assert b"station.session" not in ForkingPickler.dumps(sent[0])
        assert lp._tags[tag_id] is tag
    finally:
        del lp._send
        lp.stop()


def test_the_child_writes_the_snapshot_the_parent_reads_field_by_field():
    """Writer (the child's ``write_snapshot``) and reader (``read_snapshot``) agree on every
    field of the SnapshotField layout, here without a process."""
    ctx = mp.get_context("spawn")
    shared = SharedArrays.allocate(ctx, 1000, (0.01, 0.02))
    cmd_r, cmd_w = ctx.Pipe(duplex=False)
    res_r, res_w = ctx.Pipe(duplex=False)
    config = ChildConfig(1000, 2.0, 8.0, ("browser",), 1, (0.01, 0.02), 4, False)
    child = LoopChild(config, shared, cmd_r, res_w)
    assert read_snapshot(shared.snapshot, {}) is None  # never written
    plant = child.core.plant
    plant.place(0.125, -0.25)
    plant.vx, plant.vy = 0.5, -0.75
    child.core.last_fh, child.core.last_fr = (1.5, -2.5), (3.5, -4.5)
    child.n = 42
    child.write_snapshot()
    snap = read_snapshot(shared.snapshot, {})
    assert shared.snapshot[SnapshotField.SEQ] == 1.0
    assert (snap.x, snap.y, snap.vx, snap.vy) == (0.125, -0.25, 0.5, -0.75)
    assert (snap.fhx, snap.fhy, snap.frx, snap.fry) == (1.5, -2.5, 3.5, -4.5)
    assert snap.phase == "idle" and snap.trial_t == 0.0 and snap.steps == 42
    assert snap.ref_x is None and snap.ref_y is None and snap.tag is None
    assert snap.wall_s == pytest.approx(time.monotonic(), abs=5.0)
    shared.snapshot[SnapshotField.SEQ] = -2.0  # mid-write: no snapshot
    assert read_snapshot(shared.snapshot, {}) is None
    for conn in (cmd_r, cmd_w, res_r, res_w):
        conn.close()


def test_the_device_status_crosses_shared_memory_unchanged():
    from station.loop import udp_input as ui

    ctx = mp.get_context("spawn")
    arr = SharedArrays.allocate(ctx, 1000, (0.0, 0.0)).device
    inp = ui.UdpForceInput(port=0, receiver="poll", slots=(0,))
    proxy = DeviceProxy(arr, inp.port)
    assert proxy.status()["stale"] and proxy.status()["last_seq"] is None  # no packet yet
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for seq in range(3):
            sock.sendto(ui.pack_packet(ui.KIND_POSITION, 0, seq, 1.0, 0.1, 0.0),
                        ("127.0.0.1", inp.port))
        sock.sendto(ui.pack_packet(ui.KIND_FORCE, 1, 0, 1.0, 0.1, 0.0), ("127.0.0.1", inp.port))
        sock.sendto(b"junk", ("127.0.0.1", inp.port))
        got = [0]
        wait_until(lambda: got.__setitem__(0, got[0] + inp.link.poll()) or got[0] == 5, 10,
                   "5 datagrams")
        inp.force(0.0, 1e-3, "idle", 0.0, 0.0, 0.0, 0.0)
        publish_device(inp, arr)
        mine = inp.status()
        st = proxy.status()
        for key in ("malformed", "wrong_slot", "received", "out_of_order", "foreign", "kind",
                    "last_seq", "version", "byte_swapped"):
            assert st[key] == mine[key], key
        assert (st["received"], st["malformed"], st["wrong_slot"]) == (3, 1, 1)
        assert not st["stale"] and st["last_packet_age_s"] < 0.05
        assert st["kind"] == "position" and st["last_seq"] == 2 and st["version"] == 2
        # the age is the parent's, from the clock of the last packet: stale without a new
        # publication once stale_after_s has passed
        later = DeviceProxy(arr, inp.port, clock=lambda: time.monotonic() + 0.051)
        assert later.status()["stale"]
        assert [s["slot"] for s in proxy.statuses()] == []  # IN_USE is set by the child
    finally:
        sock.close()
        inp.close()


def test_pausing_stops_the_steps_at_once_and_resuming_restarts_them():
    lp = LoopProcess(1000, 2.0, 8.0, ("browser",), on_trial=lambda done: None)
    try:
        wait_until(lambda: lp.snapshot is not None and lp.snapshot.steps > 100, 30,
                   "the loop stepping")
        lp.pause_stepping()
        # the runner's slices are 0.5 s long: stopped sooner, the pause ended the slice
        paused_at = time.monotonic()
        steps = wait_until(lambda: _steady_steps(lp), 5, "the steps to stop")
        assert time.monotonic() - paused_at < 0.45
        lp.start()
        wait_until(lambda: lp.snapshot.steps > steps + 100, 30, "the steps to restart")
    finally:
        lp.stop()


def _steady_steps(lp: LoopProcess) -> int | None:
    """The step count if it does not change over 50 ms, else None."""
    before = lp.snapshot.steps
    time.sleep(0.05)
    return before if lp.snapshot.steps == before else None


def test_the_loop_sleeps_while_no_trial_is_armed_and_spins_again_when_armed():
    """No trial armed: the runner's slices only sleep to each deadline (no busy-wait, ~10 %
    of a CPU instead of ~33 % when idle, measured 2026-12-15); an arm ends the idle slice at
    once, and the armed slice has the runner's usual spin before each deadline."""
    from station.loop.core import TrialSetup
    from station.model.geometry import make_geometry
    from station.model.trial import TrialRules

    ctx = mp.get_context("spawn")
    shared = SharedArrays.allocate(ctx, 1000, (0.0, -0.12))
    cmd_r, cmd_w = ctx.Pipe(duplex=False)
    res_r, res_w = ctx.Pipe(duplex=False)
    config = ChildConfig(1000, 2.0, 8.0, ("browser",), 1, (0.0, -0.12), 4, False)
    child = LoopChild(config, shared, cmd_r, res_w)
    armed_spin_s = child.runner.spin_s
    assert armed_spin_s > 0
    geom = make_geometry(0.15, 0.02)
    setup = TrialSetup(geom, TrialRules(), hold_at_start_s=30.0)  # stays armed (hold)
    real_run_for = child.runner.run_for
    slices = []

    def run_slice(seconds, continue_grid=False):
        assert continue_grid  # the slices keep one deadline grid
        slices.append((child.runner.spin_s, child.core.mode))
        command = {1: ArmTrial(setup, 1), 2: DisarmTrial()}.get(len(slices), StopLoop())
        cmd_w.send(command)
        t0 = time.monotonic()
        real_run_for(seconds, continue_grid=continue_grid)  # the command ends it early
        slices[-1] += (time.monotonic() - t0 < seconds,)

    child.runner.run_for = run_slice
    child.run("normal scheduling (test)")
    assert slices == [(0.0, "idle", True), (armed_spin_s, "hold", True), (0.0, "idle", True)]
    assert isinstance(res_r.recv(), LoopReady)
