"""The child side of the loop process: what runs in the spawned process (``spawn`` pickles
:func:`child_main` by this module's path, so this module and what it imports at the top
stay light: the core, the runner and the inputs are imported inside :class:`LoopChild`,
after the scheduling request). The parent side is :mod:`station.loop.process`; what
crosses between them, :mod:`station.loop.messages` and :mod:`station.loop.shared`.

The child is built to keep time like the bare reference loop, so its one thread does
nothing at unchosen moments:

* no second Python thread: the loop thread writes the result pipe itself, non-blocking,
  a little each step (:class:`ResultWriter`), and drains the external device's UDP
  socket at the start of each step (``receiver="poll"``); a sender or receiver thread
  would take the GIL at moments the loop cannot choose (a receiver thread under a 10 kHz
  flood cost the loop 3.9 % of its deadlines in one CI run);
* no automatic garbage collection: everything built at start-up is frozen
  (``gc.freeze``) and the young generation is collected right after a step, every
  :data:`GC_EVERY` steps (:class:`GcPacer`). Measured in a probe: the automatic
  collector ran inside steps for 0.08 ms (young), 0.7 ms (middle) and 13.5 ms (full,
  over every module's objects: 13 missed deadlines);
* no percentiles in the loop: they are computed by the parent from the shared window.

A lane's part of a step (one point: its core, the transfer of its trial) is
:class:`~station.loop.lane.Lane`; the loop's one object is :class:`LoopChild`.
"""

from __future__ import annotations

import gc
import os
import struct
import threading
import time
from typing import Any, Callable

from station.loop.lane import ForceRecorder, Lane, SharedDragInput, share_effort
from station.loop.messages import (AbortTrial, ArmIgnored, ArmTrial, BrowserInput, ChildConfig,
                                   Command, DeviceSpec, DisarmTrial, LoopFailed, LoopReady,
                                   PauseRunner, ResetStats, ResumeRunner, SetLanes,
                                   SimulatedInput, StopLoop)
from station.loop.shared import (DEVICE_KIND_CODES, DeviceField, DeviceSlotField,
                                 SharedArrays, StatsField, device_slot_index, publish_lanes)
from station.vocabulary import PHASE_CODES

STATS_EVERY = 50  # steps between publications of the lateness counters
DEVICE_EVERY = 10  # steps between publications of the device's counters (~2 us each)
GC_EVERY = 100  # steps between collections of the young generation
_PHASE_CODE = dict(PHASE_CODES)  # a stale episode's phase in the device status


def child_main(config: ChildConfig, shared: SharedArrays, cmd, res) -> None:
    """The loop process: ask for real-time scheduling first (before the imports that
    build the core), build the loop, report ``ready`` (or the error) and run it."""
    from station.loop.priority import request_realtime

    scheduling = (request_realtime() if config.realtime
                  else "normal scheduling (not requested)")
    try:
        child = LoopChild(config, shared, cmd, res)
    except Exception as err:  # reported to the parent, which raises
        res.send(LoopFailed(f"{type(err).__name__}: {err}"))
        return
    child.run(scheduling)


class LoopChild:
    """The loop process's one thread: the lanes' cores on a fixed-rate runner, fed by the
    command pipe, publishing to shared memory and writing finished trials to the result
    pipe.

    :meth:`step` (one lane) and :meth:`step_lanes` (two) are the runner's step (the hot
    path: everything they need is bound to attributes here, once). :meth:`run` runs the
    runner in slices of 0.5 s; a pause or a stop command ends the current slice at once
    (``FixedRateRunner.request_stop``), and while paused :meth:`_rest` keeps the pipes and
    the device socket drained. ``core`` is lane 0's core.
    """

    def __init__(self, config: ChildConfig, shared: SharedArrays, cmd, res):
        from multiprocessing.reduction import ForkingPickler

        from station.loop.core import StationCore
        from station.loop.runner import FixedRateRunner, LatenessStats
        from station.model.plant import PointMass

        self.inputs, self.devices, self.link = build_inputs(config, shared)
        #: the first device input (None without one)
        self.device = next((d for d in self.devices if d is not None), None)
        self._other_devices = tuple(d for d in self.devices
                                    if d is not None and d is not self.device)
        dt = 1.0 / config.rate_hz
        self.cores = []
        for k in range(len(self.inputs)):  # a lane per input at most: plant k is lane k's
            plant = PointMass(config.mass_kg, config.damping_n_s_per_m)
            plant.place(*config.start_xy)
            self.cores.append(StationCore(plant, dt, [self.inputs[k]],
                                          record_every=config.record_every))
        self.core = self.cores[0]
        self.cmd, self.res = cmd, res
        self.stats_arr, self.dev_arr = shared.stats, shared.device
        self.lanes_arr = shared.lanes
        self.max_missed = (config.max_missed_per_trial if config.max_missed_per_trial
                           else 1 << 62)
        self.n = 0  # steps run
        self.running = True  # stepping (False: paused)
        self.stopping = False
        self.idle_slice = True  # the runner's slice runs without a trial armed (no spin)
        self.stamping = config.stamp_clock
        self.clock = time.monotonic
        phase_codes = {p: float(c) for p, c in PHASE_CODES.items()}
        self.all_lanes = tuple(
            Lane(k, core, shared.snapshots[k], stamping=config.stamp_clock,
                 snapshot_every=config.snapshot_every, dumps=ForkingPickler.dumps,
                 phase_codes=phase_codes) for k, core in enumerate(self.cores))
        self.lanes: tuple[Lane, ...] = ()  # in force
        self.pending_lanes: tuple | None = None  # (lanes, request id) waiting for idle
        self.applied_request = 0
        self.poll_device = self.link.poll if self.link is not None else None
        #: the method that runs each command message, by its type
        self.handlers: dict[type, Callable[[Any], None]] = {
            ArmTrial: self._arm, AbortTrial: self._abort, DisarmTrial: self._disarm,
            SetLanes: self._set_lanes, ResetStats: self._reset_stats,
            PauseRunner: self._pause, ResumeRunner: self._resume, StopLoop: self._stop}
        self.dumps = ForkingPickler.dumps
        self.step_fn = self.step  # the runner's step: step (one lane) or step_lanes
        self.runner = FixedRateRunner(
            self.step, config.rate_hz, on_missed=self._note_missed,
            stats=LatenessStats(len(shared.window), buffer=shared.window))
        self._apply_lanes(((0,),) if len(self.inputs) == 1 else ((0,), (1,)), 0)
        self.writer: ResultWriter  # made in run(), after "ready"
        self.gc_pacer: GcPacer

    # -- running --------------------------------------------------------------------------
    def run(self, scheduling: str) -> None:
        self.write_snapshot()
        device = self.device
        self.res.send(LoopReady(port=device.port if device is not None else 0,
                                scheduling=scheduling,
                                python_threads=threading.active_count()))
        self.use_writer(ResultWriter(self.res))
        self.gc_pacer = GcPacer(GC_EVERY)
        runner = self.runner
        armed_spin_s = runner.spin_s
        while not self.stopping:
            if self.running:
                # No trial armed: the runner only sleeps to each deadline (no busy-wait
                # before it); the points still move with their inputs. A slice ends as
                # soon as a trial is armed or ends (step), so an armed or running trial
                # always has the runner's full timing.
                self.idle_slice = self._all_idle()
                runner.spin_s = 0.0 if self.idle_slice else armed_spin_s
                # a pause or a stop ends the slice early (request_stop); the slices keep one
                # deadline grid, so a sample's clock stays its step count times the period
                runner.run_for(0.5, continue_grid=True)
            else:
                self._rest()
        self.gc_pacer.close()
        self.writer.flush(10.0)  # the last trial reaches the parent before the process ends
        if self.link is not None:
            self.link.close()

    def use_writer(self, writer: ResultWriter) -> None:
        """Write the results through ``writer`` (every lane)."""
        self.writer = writer
        for lane in self.all_lanes:
            lane.put = writer.put

    def _rest(self) -> None:
        """One wait of at most 50 ms for a command while paused."""
        self.writer.pump()  # what the pipe did not take before the pause still goes out
        if self.poll_device is not None:
            self.poll_device(4096)  # no backlog of old packets when stepping resumes
        if self.cmd.poll(0.05):
            try:
                message = self.cmd.recv()
            except (EOFError, OSError):  # the parent is gone
                self._stop()
                return
            self._handle(message)  # an abort while paused: its trial still goes out

    def _drain_commands(self) -> bool:
        """Run the commands waiting in the pipe; False when the parent is gone."""
        cmd = self.cmd
        while cmd.poll():
            try:
                message = cmd.recv()
            except (EOFError, OSError):  # the parent is gone
                self._stop()
                return False
            self._handle(message)
        return True

    def step(self) -> None:
        """One step of the loop with one lane (called by the runner on each deadline): lane
        0's :meth:`Lane.advance`, then the loop's own publications."""
        now = self.clock() if self.stamping else 0.0  # the step's time, first
        if self.cmd.poll() and not self._drain_commands():
            return None
        if self.poll_device is not None:
            self.poll_device()
        n = self.n = self.n + 1
        lane = self.lane0
        if lane.advance(now, n) is not None and self.pending_lanes is not None:
            self._apply_pending()
        if n % STATS_EVERY == 0:
            publish_stats(self.runner.stats, self.stats_arr)
        device = self.device
        if device is not None and n % DEVICE_EVERY == 0:
            publish_device(device, self.dev_arr, self._other_devices)
        self.writer.pump()
        self.gc_pacer.after_step(n)
        if (lane.core.mode == "idle") is not self.idle_slice:
            self.runner.request_stop()  # armed or ended: the next slice has the right timing
        return None

    def step_lanes(self) -> None:
        """One step of the loop with two lanes: :meth:`step` with each lane advanced."""
        now = self.clock() if self.stamping else 0.0
        if self.cmd.poll() and not self._drain_commands():
            return None
        if self.poll_device is not None:
            self.poll_device()
        n = self.n = self.n + 1
        ended = False
        for lane in self.lanes:
            if lane.advance(now, n) is not None:
                ended = True
        if ended and self.pending_lanes is not None:
            self._apply_pending()
        if n % STATS_EVERY == 0:
            publish_stats(self.runner.stats, self.stats_arr)
        device = self.device
        if device is not None and n % DEVICE_EVERY == 0:
            publish_device(device, self.dev_arr, self._other_devices)
        self.writer.pump()
        self.gc_pacer.after_step(n)
        if self._all_idle() is not self.idle_slice:
            self.runner.request_stop()
        return None

    def _all_idle(self) -> bool:
        for lane in self.lanes:
            if lane.core.mode != "idle":
                return False
        return True

    # -- lanes ------------------------------------------------------------------------------
    def _apply_lanes(self, lanes: tuple, request_id: int) -> None:
        """Put ``lanes`` (input indices per lane) in force (every lane idle) and publish
        them; the runner's next slice runs the step for their number."""
        devices = self.devices
        for d in devices:
            if d is not None:
                d.core = d.partner = None
        for k, members in enumerate(lanes):
            lane = self.all_lanes[k]
            lane.inputs = tuple(members)
            srcs = [self.inputs[i] for i in members]
            if len(members) == 2:  # coupled: each device's reply carries the other's force
                for me, other in ((0, 1), (1, 0)):
                    device = devices[members[me]]
                    if device is None:
                        continue
                    partner = devices[members[other]]
                    if partner is None:  # a browser or simulated partner: keep its force
                        partner = srcs[other] = ForceRecorder(srcs[other])
                    device.partner = partner
            lane.core.inputs = srcs
            share_effort([self.inputs[i] for i in members])
            devs = [devices[i] for i in members if devices[i] is not None]
            lane.device = devs[0] if devs else None
            lane.device2 = devs[1] if len(devs) > 1 else None
            lane.seq_src = devices[members[0]]
            lane.seq_src2 = devices[members[1]] if len(members) > 1 else None
            for d in devs:  # the phase a stall began in (StaleEpisode.phase)
                d.phase_core = lane.core
            lane.publish_reply = devs[0].publish_core if devs else None
            lane.publish_reply2 = devs[1].publish_core if len(devs) > 1 else None
            if devs:  # outside trials the wall bounds the point (area_m), once per point
                devs[0].core = lane.core
        self.lanes = self.all_lanes[:len(lanes)]
        self.lane0 = self.all_lanes[0]
        self.applied_request = request_id
        publish_lanes(self.lanes_arr, lanes, request_id,
                      self.pending_lanes[1] if self.pending_lanes is not None else 0)
        step = self.step if len(lanes) == 1 else self.step_lanes
        if step != self.step_fn:
            self.step_fn = step
            self.runner.set_step(step)
            self.runner.request_stop()  # the next slice runs the step for this many lanes

    def _apply_pending(self) -> None:
        """Apply the waiting lanes if every lane in force is idle."""
        if self.pending_lanes is not None and self._all_idle():
            lanes, request_id = self.pending_lanes
            self.pending_lanes = None
            self._apply_lanes(lanes, request_id)

    def _set_lanes(self, message: SetLanes) -> None:
        self.pending_lanes = (message.lanes, message.request_id)
        publish_lanes(self.lanes_arr, tuple(lane.inputs for lane in self.lanes),
                      self.applied_request, message.request_id)
        self._apply_pending()

    def _lanes_of(self, lane: int | None) -> tuple[Lane, ...]:
        return self.lanes if lane is None else self.lanes[lane:lane + 1]

    # -- results ----------------------------------------------------------------------------
    def write_snapshot(self) -> None:
        """Each lane's point into its shared snapshot array."""
        for lane in self.lanes:
            lane.write_snapshot(self.n)

    def _note_missed(self, n: int) -> None:
        """The runner skipped ``n`` deadlines: count them into every lane's trial, and
        flag each trial that has missed ``max_missed`` for abort (the next step ends it)."""
        for lane in self.lanes:
            core = lane.core
            core.note_missed_deadlines(n)
            if core.mode == "trial" and core.missed >= self.max_missed:
                lane.overrun = True

    def _finish_now(self, lane: Lane, done) -> None:
        """A trial a command ended (abort): out at once, with the lane's device record."""
        if lane.device is not None:
            done.device = lane.device.trial_record
        lane.write_snapshot(self.n)
        lane.send_trial(done)

    # -- commands ---------------------------------------------------------------------------
    def _handle(self, message: Command) -> None:
        """Run one command."""
        self.handlers[type(message)](message)

    def _arm(self, message: ArmTrial) -> None:
        lane = message.lane
        if lane < len(self.lanes) and self.lanes[lane].core.mode != "trial":
            target = self.lanes[lane]
            target.tag_id = message.tag_id
            target.core.arm(message.setup)
        else:  # the parent forgets the tag
            self.writer.put(self.dumps(ArmIgnored(message.tag_id, lane)))

    def _abort(self, message: AbortTrial) -> None:
        for target in self._lanes_of(message.lane):
            done = target.core.abort()
            if done is not None:
                self._finish_now(target, done)
        self._apply_pending()

    def _disarm(self, message: DisarmTrial) -> None:
        for target in self._lanes_of(message.lane):
            target.core.disarm()
        self._apply_pending()

    def _reset_stats(self, message: ResetStats) -> None:
        self.runner.stats.reset()
        publish_stats(self.runner.stats, self.stats_arr)
        self.stats_arr[StatsField.RESET_SEQ] = message.reset_seq  # the parent waits for this

    def _pause(self, message: PauseRunner | None = None) -> None:
        self.running = False
        self.runner.request_stop()  # now, not at the end of the runner's 0.5 s slice

    def _resume(self, message: ResumeRunner | None = None) -> None:
        self.running = True
        self.runner.forget_grid()  # the pause was deliberate: no missed deadlines for it

    def _stop(self, message: StopLoop | None = None) -> None:
        self.stopping = True
        self.runner.request_stop()


def build_inputs(config: ChildConfig, shared: SharedArrays):
    """The inputs from their specs: (inputs by index, the device input or None by index,
    the UDP link the device inputs share or None)."""
    specs = config.input_specs
    inputs: list[Any] = []
    devices: list[Any] = []
    link = None
    device_specs = [(i, s) for i, s in enumerate(specs) if isinstance(s, DeviceSpec)]
    if device_specs:
        from station.loop.udp_input import UdpDeviceLink, UdpForceInput, discard_queued

        first = device_specs[0][1]
        # one input: the session's slots (its packets on slot 0); with inputs=, device
        # input i is slot i
        slots = tuple(first.slots) if config.inputs is None else \
            tuple(i for i, _ in device_specs)
        for sock in (first.sock, first.sock_b):
            if sock is not None:
                discard_queued(sock)  # sent while no device session ran: none is fresh
        # read by the loop thread itself, each step: no receiver thread in this process
        link = UdpDeviceLink(first.host, first.port, max_force_n=first.max_force_n,
                             max_position_m=first.max_position_m,
                             stale_after_s=first.stale_after_s, receiver="poll",
                             sock=first.sock, slots=slots, sock_b=first.sock_b,
                             port_b=first.port_b)
        d = shared.device
        d[DeviceField.PORT], d[DeviceField.STALE_AFTER_S] = link.port, first.stale_after_s
        d[DeviceField.PORT_B] = -1 if link.port_b is None else link.port_b
        for slot in slots:
            d[device_slot_index(slot, DeviceSlotField.IN_USE)] = 1.0
    for i, spec in enumerate(specs):
        device = None
        src: Any
        if isinstance(spec, BrowserInput):
            src = SharedDragInput(shared.handles[i], shared.latency_rings[i])
        elif isinstance(spec, SimulatedInput):
            from station.model.participant import SimulatedParticipant

            src = SimulatedParticipant(spec.traits, seed=spec.seed, mass_kg=config.mass_kg,
                                       damping_n_s_per_m=config.damping_n_s_per_m)
            src.set_rest(*config.start_xy)
        elif isinstance(spec, DeviceSpec):
            ds = spec
            src = device = UdpForceInput(
                slot=0 if config.inputs is None else i, link=link,
                stale_after_s=ds.stale_after_s, max_force_n=ds.max_force_n,
                max_position_m=ds.max_position_m, max_gap_s=ds.max_gap_s, area_m=ds.area_m)
        else:
            raise ValueError(f"unknown input spec {spec!r}")
        inputs.append(src)
        devices.append(device)
    return inputs, devices, link



class ResultWriter:
    """Writes pickled messages to the result pipe in Connection's framing (a 4-byte size,
    then the bytes; the parent's ``recv()`` reads them) without ever blocking the loop.

    The pipe is full whenever the parent, busy with the UI, has not read it for a while,
    so the write end is non-blocking: :meth:`put` only queues, and :meth:`pump`, called
    after every step, writes what the pipe takes (nothing to do: one truth test; else one
    ``write`` call of at most the pipe's 64 kB). History: a blocking ``send`` in the step
    stalled the loop 3-20 ms at trial ends; a sender thread fixed that but took the GIL at
    moments the loop could not choose.
    """

    def __init__(self, conn):
        import collections

        self._conn = conn  # keeps the descriptor open
        self._fd = conn.fileno()
        os.set_blocking(self._fd, False)
        self._pending = collections.deque()
        self.broken = False  # the parent is gone: messages are dropped

    def put(self, payload: bytes | memoryview) -> None:
        if len(payload) > 0x7FFFFFFF:
            raise ValueError("a result message over 2 GiB")  # not with chunked samples
        if not self.broken:
            self._pending.append(memoryview(struct.pack("!i", len(payload))))
            self._pending.append(memoryview(payload))

    def pump(self) -> None:
        pending = self._pending
        while pending:
            view = pending[0]
            try:
                k = os.write(self._fd, view)
            except BlockingIOError:
                return
            except OSError:  # EPIPE: the parent is gone
                self.broken = True
                pending.clear()
                return
            if k < len(view):
                pending[0] = view[k:]
                return
            pending.popleft()

    def flush(self, timeout_s: float) -> None:
        """Write everything left, waiting for the parent to read, at most ``timeout_s``."""
        import select

        end = time.monotonic() + timeout_s
        while self._pending and not self.broken and time.monotonic() < end:
            select.select([], [self._fd], [], max(0.0, end - time.monotonic()))
            self.pump()


class GcPacer:
    """Garbage collection at chosen moments: right after a step, when the next deadline
    is nearly a period away.

    At creation: one full collection, then ``gc.freeze()`` (everything built so far -
    modules, the model, the inputs - is never scanned again) and automatic collection
    off. :meth:`after_step` collects the young generation every ``every`` steps and the
    two older ones in turn every ``100 * every`` steps; after the freeze they hold only
    what the loop built since. Measured in the loop process with a simulated participant:
    young 12 us median, older ones 0.1-0.15 ms, against 0.08 / 0.7 / 13.5 ms when the
    automatic collector ran inside steps over everything.
    """

    def __init__(self, every: int):
        self.every = int(every)
        self._was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        self.collections = [0, 0, 0]

    def after_step(self, n: int) -> None:
        if n % self.every:
            return
        k = n // self.every
        generation = 0 if k % 100 else (1 if k % 200 else 2)
        gc.collect(generation)
        self.collections[generation] += 1

    def close(self) -> None:
        gc.unfreeze()
        if self._was_enabled:
            gc.enable()


def publish_stats(stats, arr) -> None:
    """The counters of the child's LatenessStats (the window itself is shared)."""
    arr[StatsField.STEPS] = stats.steps
    arr[StatsField.MISSED] = stats.missed
    arr[StatsField.MISSED_EVENTS] = stats.missed_events
    arr[StatsField.MAX_S] = stats.max_s
    arr[StatsField.LATE_OVER_HALF_MS] = stats.late_over_half_ms
    arr[StatsField.WINDOW_FILLED] = stats.window_filled



def publish_device(device, arr, others=()) -> None:
    """The link's counters and each slot's state (DeviceField layout; also of a slot the
    session does not use: its packets are counted, never obeyed), then the stale episodes
    of ``device`` and of the ``others`` on its link. Slices of plain floats: a few ctypes
    calls, no dict."""
    link = device.link
    arr[DeviceField.MALFORMED:DeviceField.STALE_AFTER_S] = (
        float(link.malformed), float(link.byte_swapped), float(link.wrong_slot))
    arr[DeviceField.OVER_LIMIT] = float(link.over_limit)
    for slot, s in link.slots.items():
        base = device_slot_index(slot, DeviceSlotField.PACKET_RATE_HZ)
        latest = s.latest
        if latest is None:
            arr[base:base + 5] = (0.0, -1.0, float(s.received), float(s.out_of_order),
                                  float(s.foreign))
            continue
        arr[base:base + 8] = (s.rate_hz, latest.received_s, float(s.received),
                              float(s.out_of_order), float(s.foreign),
                              DEVICE_KIND_CODES["force" if latest.kind == 1 else "position"],
                              float(latest.seq), float(latest.version))
    publish_episodes(device, arr)
    for other in others:
        publish_episodes(other, arr)


def publish_episodes(device, arr) -> None:
    """The stale episodes of one device input's slot."""
    eps = device.episodes
    if eps:
        last = eps[-1]
        ended = device.episodes_ended
        base = device_slot_index(device.slot, DeviceSlotField.EPISODES)
        arr[base:base + 5] = (float(len(eps)), float(ended), last.start_s,
                              last.end_s if last.end_s is not None else
                              (eps[-2].end_s if len(eps) > 1 else -1.0),
                              float(_PHASE_CODE.get(last.phase, -1)))


