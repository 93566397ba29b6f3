"""Two inputs and up to two lanes in the one loop process (real LoopProcess children).

* Two simulated participants on two lanes ``((0,), (1,))``, one trial armed on each with
  its own geometry: both finish, each FinishedTrial has its lane and its tag, no sample has
  a second participant's force, each lane's samples start in its own start disc and reach
  its own target, ``snapshot_of`` follows each point, and ``on_samples`` saw lane 0's
  samples only.
* Two browser inputs coupled on one lane ``((0, 1),)``: the stored forces are each input's
  spring force (the handle each was dragged to, through the input's filter), and the
  recorded states obey the plant's integrator, M (v_i - v_{i-1}) / dt = F1 + F2 - B v_{i-1}.
* ``set_lanes``: validation in the parent; a change waits while a lane has a trial armed
  and is applied once it is idle; a lane's point keeps its position while it is not in
  force; an arm on a lane not in force is ignored.
* ABORT acts on every lane, ``abort(lane)`` on one.
* Two UDP devices on the one socket, coupled: the stored forces are each slot's force,
  both slots show in use, a version-3 device's replies carry the partner's force of each
  step (as stored in fh2x/fh2y) and a version-2 device's replies stay version 2; a device
  coupled with a browser input hears the browser's force the same way.
* A stalled device aborts its own lane's trial (``device_stale``) only.
* A real stall of the loop process (SIGSTOP): the missed deadlines count into both
  running trials, and each over ``max_missed_per_trial`` ends ``missed_deadlines``.
"""

from __future__ import annotations

import math
import socket
import threading
import time

import pytest
from conftest import wait_until

from station.loop import udp_input as ui
from station.loop.messages import LoopCommand
from station.loop.core import TrialSetup
from station.loop.drag import BrowserDragInput
from station.loop.process import DeviceSpec, LoopProcess
from station.model.geometry import make_geometry
from station.model.participant import draw_population
from station.model.trial import TrialRules

M, B = 2.0, 8.0  # the plant of every loop here [kg], [N s/m]
START = (0.0, -0.12)
DT = 1e-3
FH, FH2 = 6, 12  # sample columns: fhx (fhy next), fh2x (fh2y next)


class _Trials:
    """Collects the finished trials (on_trial, results thread)."""

    def __init__(self):
        self.done: list = []

    def __call__(self, done) -> None:
        self.done.append(done)

    def of_lane(self, lane: int) -> list:
        return [d for d in self.done if d.lane == lane]


def _loop(inputs, trials, **kw) -> LoopProcess:
    return LoopProcess(1000, M, B, None, trials, start_xy=START, realtime=False,
                       inputs=inputs, **kw)


@pytest.mark.slow
def test_two_simulated_participants_on_two_lanes_each_finish_their_own_trial():
    traits = draw_population(2, 11)
    trials = _Trials()
    seen = []  # what the LSL outlet would push
    loop = _loop((("simulated", traits[0], 11), ("simulated", traits[1], 12)), trials,
                 on_samples=lambda samples, stamps: seen.extend(samples))
    try:
        assert loop.lanes == ((0,), (1,))  # the default with two inputs
        geom_a = make_geometry(0.15, 0.03, start_xy=START)
        geom_b = make_geometry(0.10, 0.04, start_xy=START, direction_deg=45.0)
        rules = TrialRules(dwell_s=0.2, return_timeout_s=4.0)
        loop.arm(TrialSetup(geom_a, rules, obstacle=False, hold_at_start_s=0.2, tag="A"), 0)
        loop.arm(TrialSetup(geom_b, rules, obstacle=False, hold_at_start_s=0.2, tag="B"),
                 lane=1)
        snaps = {0: [], 1: []}

        def both_done():
            for lane in (0, 1):
                snaps[lane].append(loop.snapshot_of(lane))
            return len(trials.done) == 2

        wait_until(both_done, 60, "both lanes' trials")
        (a,), (b,) = trials.of_lane(0), trials.of_lane(1)
        assert (a.setup.tag, b.setup.tag) == ("A", "B")
        for done, geom in ((a, geom_a), (b, geom_b)):
            assert done.outcome == "success", done.outcome
            assert all(s[FH2] is None and s[FH2 + 1] is None for s in done.samples)
            assert len(done.clock_s) == len(done.samples)
            x0, y0 = done.samples[0][2:4]
            assert math.hypot(x0 - geom.start_x, y0 - geom.start_y) <= rules.start_radius_m
            closest = min(math.hypot(s[2] - geom.target_x, s[3] - geom.target_y)
                          for s in done.samples)
            assert closest <= geom.target_width_m / 2
        # each lane's snapshot followed its own point: a snapshot taken in a trial phase
        # is the state of one of that lane's samples, and carried that trial's tag
        for lane, done in ((0, a), (1, b)):
            states = {s[2:6] for s in done.samples}
            live = [s for s in snaps[lane] if s.phase in ("reach", "dwell", "return")]
            assert len(live) > 20
            assert all(s.tag == done.setup.tag for s in live)
            assert all((s.x, s.y, s.vx, s.vy) in states for s in live)
        # the points went different ways
        assert max(math.hypot(s0.x - s1.x, s0.y - s1.y)
                   for s0, s1 in zip(snaps[0], snaps[1])) > 0.05
        # on_samples (the LSL outlet) got lane 0's samples, all of them, and nothing else
        assert seen == a.samples
    finally:
        loop.stop()


def _spring_handles(samples, k, b, col):
    """Per sample i >= 1 the filtered handle h_f its force implies, F = k (h_f - x) - b v
    with (x, v) the state before the step (sample i - 1)."""
    out = []
    for prev, s in zip(samples, samples[1:]):
        out.append(((s[col] + b * prev[4]) / k + prev[2],
                    (s[col + 1] + b * prev[5]) / k + prev[3]))
    return out


def _follows_filter(hf, handles, a) -> bool:
    """Each step of h_f is the drag filter's step toward one of the handles set."""
    for h0, h1 in zip(hf, hf[1:]):
        if not any(abs(h1[0] - (h0[0] + a * (hx - h0[0]))) < 1e-9 and
                   abs(h1[1] - (h0[1] + a * (hy - h0[1]))) < 1e-9 for hx, hy in handles):
            return False
    return True


@pytest.mark.slow
def test_two_browser_inputs_coupled_on_one_point():
    trials = _Trials()
    loop = _loop((("browser",), ("browser",)), trials)
    try:
        assert loop.set_lanes(((0, 1),), wait_s=5.0)
        assert loop.lanes == ((0, 1),) and loop.snapshot_of(1) is None
        d0, d1 = loop.drags
        assert d0 is not None and d1 is not None and loop.drag is d0
        geom = make_geometry(0.12, 0.04, start_xy=START)
        # the two springs (equal stiffness) hold the point at the mean of the handles
        at_start = ((START[0] + 0.02, START[1]), (START[0] - 0.02, START[1]))
        d0.set_handle(*at_start[0])
        d1.set_handle(*at_start[1])
        rules = TrialRules(dwell_s=0.2, return_timeout_s=5.0)
        loop.arm(TrialSetup(geom, rules, obstacle=False, hold_at_start_s=0.2, tag="AB"))
        wait_until(lambda: loop.snapshot.phase == "reach", 20, "target onset")
        # different pulls: the point settles at their mean, inside the target
        at_target = ((geom.target_x + 0.03, geom.target_y),
                     (geom.target_x - 0.01, geom.target_y + 0.02))
        d0.set_handle(*at_target[0])
        d1.set_handle(*at_target[1])
        wait_until(lambda: loop.snapshot.phase == "return", 20, "the return phase")
        d0.set_handle(*at_start[0])
        d1.set_handle(*at_start[1])
        wait_until(lambda: trials.done, 20, "the trial's end")
    finally:
        loop.stop()
    (done,) = trials.done
    assert done.lane == 0 and done.setup.tag == "AB" and done.outcome == "success"
    samples = done.samples
    assert len(samples) > 500  # several chunks and the rest
    drag = BrowserDragInput()
    a = DT / (drag.tau + DT)
    # each input's stored force is its own spring's: input 0 in fhx/fhy, input 1 in fh2x/fh2y
    hf0 = _spring_handles(samples, drag.k, drag.b, FH)
    hf1 = _spring_handles(samples, drag.k, drag.b, FH2)
    assert _follows_filter(hf0, (at_start[0], at_target[0]), a)
    assert _follows_filter(hf1, (at_start[1], at_target[1]), a)
    assert not _follows_filter(hf0, (at_start[1], at_target[1]), a)
    assert max(abs(s[FH] - s[FH2]) for s in samples) > 1.0  # the two forces differ
    # the point obeys M a = F1 + F2 - B v: semi-implicit Euler, v_i = v_{i-1} + dt (F - B
    # v_{i-1}) / M, x_i = x_{i-1} + dt v_i, exactly up to float64 rounding (relative 1e-16
    # of v ~ 0.5 m/s, divided by dt: ~1e-13 N) and the rest-speed dead zone (2e-12 N)
    worst = 0.0
    for prev, s in zip(samples, samples[1:]):
        for axis in (0, 1):
            v0, v1 = prev[4 + axis], s[4 + axis]
            force = s[FH + axis] + s[FH2 + axis] + s[8 + axis]  # frx/fry: 0, no robot
            worst = max(worst, abs(M * (v1 - v0) / DT - (force - B * v0)))
            assert s[2 + axis] - prev[2 + axis] == pytest.approx(DT * v1, abs=1e-15)
    assert worst < 1e-9
    assert all(s[8] == 0.0 and s[9] == 0.0 for s in samples)


def _rest_at(loop, lane, xy, tol=0.002):
    snap = loop.snapshot_of(lane)
    return snap is not None and math.hypot(snap.x - xy[0], snap.y - xy[1]) < tol and \
        math.hypot(snap.vx, snap.vy) < 0.01


def test_set_lanes_is_checked_waits_for_idle_lanes_and_keeps_each_point():
    one = LoopProcess(1000, M, B, ("browser",), lambda done: None, realtime=False)
    try:
        assert one.lanes == ((0,),) and one.drags == (one.drag,)
        for bad in (((0,), (1,)), ((1,),), ()):
            with pytest.raises(ValueError):
                one.set_lanes(bad)
        with pytest.raises(ValueError):
            one.arm(TrialSetup(None, None), lane=1)
    finally:
        one.stop()
    trials = _Trials()
    loop = _loop((("browser",), ("browser",)), trials)
    try:
        for bad, says in ((((0, 0),), "more than once"), (((0,), (0,)), "more than once"),
                          (((0,), (1,), ()), "1 or 2 lanes"), (((),), "no input"),
                          (((2,),), "not an input"), ((("0",),), "not an input"),
                          ((0, 1), "tuple of tuples"), (((True,),), "not an input")):
            with pytest.raises(ValueError, match=says):
                loop.set_lanes(bad)
        with pytest.raises(ValueError):
            loop.post(LoopCommand.ABORT, 2)
        assert loop.lanes == ((0,), (1,))
        # lane 1's point goes where its handle is
        loop.drags[1].set_handle(0.05, 0.02)
        wait_until(lambda: _rest_at(loop, 1, (0.05, 0.02)), 20, "lane 1 at its handle")
        # a trial armed (held: the hold never ends) on lane 0: the change waits
        geom = make_geometry(0.12, 0.04, start_xy=START)
        loop.arm(TrialSetup(geom, TrialRules(), obstacle=False, hold_at_start_s=60.0,
                            tag="held"))
        wait_until(lambda: loop.snapshot.phase == "hold", 10, "the hold")
        assert loop.set_lanes(((0, 1),), wait_s=0.3) is False
        assert loop.lanes == ((0,), (1,)) and loop.lanes_pending
        assert loop.snapshot_of(1) is not None
        loop.disarm(0)
        wait_until(lambda: loop.lanes == ((0, 1),), 10, "the lanes once lane 0 is idle")
        assert not loop.lanes_pending and loop.snapshot_of(1) is None
        # lane 1 is not in force: an arm there is ignored (and its tag forgotten)
        loop.arm(TrialSetup(geom, TrialRules(), tag="nowhere"), lane=1)
        wait_until(lambda: loop.arms_ignored == 1, 10, "the ignored arm")
        assert "nowhere" not in loop._tags.values()
        # lane 1's point is not stepped: it stays while its input drives lane 0
        loop.drags[1].set_handle(-0.05, -0.05)
        assert loop.set_lanes(((1,), (0,)), wait_s=5.0)  # a lane's inputs: any order
        assert loop.lanes == ((1,), (0,))
        s1 = loop.snapshot_of(1)
        assert math.hypot(s1.x - 0.05, s1.y - 0.02) < 0.005
        # ... and now input 0 drives it, toward input 0's handle (never dragged: damping
        # only), while input 1 pulls lane 0's point to (-0.05, -0.05)
        wait_until(lambda: _rest_at(loop, 0, (-0.05, -0.05)), 20, "lane 0 at input 1's handle")
        assert math.hypot(loop.snapshot_of(1).x - 0.05, loop.snapshot_of(1).y - 0.02) < 0.005
        assert trials.done == []  # the disarmed trial never ran
    finally:
        loop.stop()


def test_abort_acts_on_every_lane_and_on_one_lane_when_named():
    trials = _Trials()
    loop = _loop((("browser",), ("browser",)), trials)
    try:
        geom = make_geometry(0.12, 0.04, start_xy=START)
        rules = TrialRules(reach_timeout_s=60.0)
        for lane in (0, 1):  # no drag: the points rest at the start, the holds end
            loop.arm(TrialSetup(geom, rules, obstacle=False, hold_at_start_s=0.05,
                                tag=f"t{lane}"), lane)
        wait_until(lambda: all(loop.snapshot_of(k).phase == "reach" for k in (0, 1)), 20,
                   "both targets shown")
        loop.abort(1)
        wait_until(lambda: trials.done, 10, "lane 1's trial")
        (done,) = trials.done
        assert (done.lane, done.setup.tag, done.outcome) == (1, "t1", "aborted")
        assert loop.snapshot_of(0).phase == "reach"
        loop.post(LoopCommand.ABORT)  # every lane
        wait_until(lambda: len(trials.done) == 2, 10, "lane 0's trial")
        assert (trials.done[1].lane, trials.done[1].setup.tag) == (0, "t0")
        assert [loop.snapshot_of(k).phase for k in (0, 1)] == ["idle", "idle"]
    finally:
        loop.stop()


class _Device:
    """A device on one slot: its own socket, sending force packets at about 1 kHz from a
    thread, the force settable; keeps the forces it sent and the replies it got."""

    def __init__(self, port: int, slot: int, force, version: int = 2):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.port, self.slot, self.force, self.version = port, slot, force, version
        self.sent: set = set()
        self.replies: list[bytes] = []
        self.silent = False  # True: sends nothing (the device stalls)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        seq = 0
        while not self._stop.is_set():
            fx, fy = self.force
            if self.silent:
                time.sleep(0.001)
                continue
            self.sent.add((fx, fy))
            self.sock.sendto(ui.pack_packet(ui.KIND_FORCE, self.slot, seq, time.monotonic(),
                                            fx, fy, version=self.version),
                             ("127.0.0.1", self.port))
            seq += 1
            time.sleep(0.001)
            try:
                while True:
                    self.replies.append(self.sock.recv(512))
            except BlockingIOError:
                pass

    def close(self):
        self._stop.set()
        self._thread.join(5)
        self.sock.close()


def _replies_by_state(device, version):
    """The device's replies (all of ``version``'s size) by the point's state they carry."""
    layout = {2: ui.REPLY_V2, 3: ui.REPLY_V3}[version]
    assert device.replies and all(len(r) == layout.size for r in device.replies)
    replies = [layout.unpack(r) for r in device.replies]
    assert all(r[1] == version for r in replies)
    return {r[9:13]: r for r in replies}


def test_two_devices_on_one_socket_drive_one_point_each_with_its_own_force():
    """Slot 0 speaks version 3 (its replies carry the partner's force), slot 1 version 2
    (its replies stay exactly version 2)."""
    trials = _Trials()
    spec = DeviceSpec(port=0)
    loop = _loop((("device", spec), ("device", spec)), trials)
    devices = []
    try:
        assert loop.set_lanes(((0, 1),), wait_s=5.0)
        port = loop.device.port
        # opposite forces: the point rests at the start, so the hold ends
        devices = [_Device(port, 0, (1.5, -0.5), version=3),
                   _Device(port, 1, (-1.5, 0.5), version=2)]
        wait_until(lambda: [s["slot"] for s in loop.device.statuses()] == [0, 1] and
                   all(not s["stale"] and s["in_use"] for s in loop.device.statuses()),
                   10, "both slots live")
        geom = make_geometry(0.12, 0.04, start_xy=START)
        loop.arm(TrialSetup(geom, TrialRules(reach_timeout_s=60.0), obstacle=False,
                            hold_at_start_s=0.05, tag="dev"))
        wait_until(lambda: loop.snapshot.phase == "reach", 20, "target onset")
        devices[0].force, devices[1].force = (2.0, 1.0), (-1.0, 0.25)
        wait_until(lambda: loop.snapshot.y > START[1] + 0.005, 10, "the point moving")
        loop.abort()
        wait_until(lambda: trials.done, 10, "the aborted trial")
    finally:
        for d in devices:
            d.close()
        loop.stop()
    (done,) = trials.done
    assert done.outcome == "aborted" and done.lane == 0 and done.device.received > 0
    steps = done.samples[1:]  # the first sample is the state at target onset, no force
    f1 = {(s[FH], s[FH + 1]) for s in steps}
    f2 = {(s[FH2], s[FH2 + 1]) for s in steps}
    # bit for bit a force its own slot's device sent (or 0 while that stream was stale)
    assert f1 <= devices[0].sent | {(0.0, 0.0)} and (2.0, 1.0) in f1
    assert f2 <= devices[1].sent | {(0.0, 0.0)} and (-1.0, 0.25) in f2
    assert not f1 & devices[1].sent and not f2 & devices[0].sent
    # each device got replies of the shared point's state, in its own version; a reply
    # after a trial step (matched to its sample by the state) carries, in version 3, the
    # partner's force of that step: slot 1's force, as stored in fh2x/fh2y
    v3, v2 = _replies_by_state(devices[0], 3), _replies_by_state(devices[1], 2)
    matched = 0
    for s in steps:
        r = v3.get(s[2:6])
        if r is not None:
            assert r[-2:] == (s[FH2], s[FH2 + 1]) and r[13:15] == (s[FH], s[FH + 1])
            matched += 1
        if s[2:6] in v2:
            assert v2[s[2:6]][13:15] == (s[FH2], s[FH2 + 1])  # its own force
    assert matched > 20


def test_a_device_coupled_with_a_browser_hears_the_browsers_force():
    trials = _Trials()
    loop = _loop((("device", DeviceSpec(port=0)), ("browser",)), trials)
    device = None
    try:
        assert loop.drags[0] is None and loop.drag is loop.drags[1]
        assert [s["slot"] for s in loop.device.statuses()] == [0]  # slot 1 is the browser
        assert loop.set_lanes(((0, 1),), wait_s=5.0)
        device = _Device(loop.device.port, 0, (0.0, 0.0), version=3)
        wait_until(lambda: not loop.device.status(0)["stale"], 10, "the device live")
        geom = make_geometry(0.12, 0.04, start_xy=START)
        loop.arm(TrialSetup(geom, TrialRules(reach_timeout_s=60.0), obstacle=False,
                            hold_at_start_s=0.05, tag="mixed"))
        wait_until(lambda: loop.snapshot.phase == "reach", 20, "target onset")
        loop.drags[1].set_handle(geom.target_x, geom.target_y)  # B pulls, A holds 1 N
        device.force = (1.0, 0.0)
        wait_until(lambda: loop.snapshot.y > START[1] + 0.01, 10, "the point moving")
        loop.abort()
        wait_until(lambda: trials.done, 10, "the aborted trial")
    finally:
        if device is not None:
            device.close()
        loop.stop()
    (done,) = trials.done
    steps = done.samples[1:]
    assert {(s[FH], s[FH + 1]) for s in steps} <= device.sent | {(0.0, 0.0)}
    assert max(abs(s[FH2 + 1]) for s in steps) > 1.0  # the browser spring pulled
    replies = _replies_by_state(device, 3)
    matched = 0
    for s in steps:
        r = replies.get(s[2:6])
        if r is not None:
            assert r[-2:] == (s[FH2], s[FH2 + 1])
            matched += 1
    assert matched > 20


def test_a_stalled_device_aborts_only_its_own_lanes_trial():
    trials = _Trials()
    spec = DeviceSpec(port=0, max_gap_s=0.2)
    loop = _loop((("device", spec), ("device", spec)), trials)
    devices = []
    try:
        assert loop.lanes == ((0,), (1,))
        devices = [_Device(loop.device.port, k, (0.0, 0.0)) for k in (0, 1)]
        wait_until(lambda: all(not s["stale"] for s in loop.device.statuses()), 10,
                   "both slots live")
        geom = make_geometry(0.12, 0.04, start_xy=START)
        for lane in (0, 1):
            loop.arm(TrialSetup(geom, TrialRules(reach_timeout_s=60.0), obstacle=False,
                                hold_at_start_s=0.05, tag=f"t{lane}"), lane)
        wait_until(lambda: all(loop.snapshot_of(k).phase == "reach" for k in (0, 1)), 20,
                   "both targets shown")
        devices[1].silent = True
        wait_until(lambda: trials.done, 10, "lane 1's trial to end")
        # lane 0's trial runs on for longer than max_gap_s: its device still sends
        ended_at = trials.done[0].duration_s
        wait_until(lambda: loop.snapshot_of(0).trial_t > ended_at + 0.3, 10,
                   "lane 0's trial to run on")
        assert loop.snapshot_of(0).phase == "reach" and len(trials.done) == 1
        loop.abort(0)
        wait_until(lambda: len(trials.done) == 2, 10, "lane 0's trial")
    finally:
        for d in devices:
            d.close()
        loop.stop()
    stalled, aborted = trials.done
    assert (stalled.lane, stalled.setup.tag, stalled.abort_reason) == (1, "t1", "device_stale")
    assert stalled.device.longest_gap_s > 0.2
    assert (aborted.lane, aborted.setup.tag, aborted.abort_reason) == (0, "t0", None)
    assert aborted.device.longest_gap_s < 0.2 and aborted.device.received > 0


def test_missed_deadlines_count_into_every_running_lanes_trial():
    """A real stall (the loop process stopped with SIGSTOP for 0.2 s): the runner finds the
    passed deadlines when continued, and each running trial over the limit is aborted."""
    import os
    import signal

    trials = _Trials()
    loop = _loop((("browser",), ("browser",)), trials, max_missed_per_trial=50)
    try:
        geom = make_geometry(0.12, 0.04, start_xy=START)
        for lane in (0, 1):
            loop.arm(TrialSetup(geom, TrialRules(reach_timeout_s=60.0), obstacle=False,
                                hold_at_start_s=0.05, tag=f"t{lane}"), lane)
        wait_until(lambda: all(loop.snapshot_of(k).phase == "reach" for k in (0, 1)), 20,
                   "both targets shown")
        os.kill(loop.proc.pid, signal.SIGSTOP)
        try:
            end = time.monotonic() + 0.2
            while time.monotonic() < end:  # the stall itself: the loop cannot run
                time.sleep(0.01)
        finally:
            os.kill(loop.proc.pid, signal.SIGCONT)
        wait_until(lambda: len(trials.done) == 2, 10, "both trials aborted")
    finally:
        loop.stop()
    assert sorted((d.lane, d.setup.tag) for d in trials.done) == [(0, "t0"), (1, "t1")]
    for done in trials.done:
        assert done.outcome == "aborted" and done.abort_reason == "missed_deadlines"
        assert done.missed_deadlines >= 50
