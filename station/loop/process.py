"""The live loop in its own process: the 1 kHz plant + controller never share a GIL with the UI.

Measured on this 2-vCPU machine: with the loop as a thread of the server process, every
millisecond the UI thread or viser's event loop holds the GIL is a millisecond the loop can
be late, and with two browsers connected the loop missed ~3x the deadlines of a bare loop.
So :class:`LoopProcess` runs :class:`~station.loop.core.StationCore` on a
:class:`~station.loop.runner.FixedRateRunner` in a child process (``spawn``) and talks to it
only through

* a command pipe (parent -> child: the :class:`~station.loop.commands.LoopCommand`
  members, with their arguments), drained at the start of a step with a non-blocking
  ``poll()``;
* a result pipe (child -> parent: the samples of the running trial in chunks of
  :data:`SAMPLE_CHUNK`, each with its samples' step times when ``stamp_clock``, then the
  finished trial), read by a parent thread that calls ``on_samples`` per chunk (the LSL
  outlet pushes from there, never from the loop) and ``on_trial``;
* shared memory (``multiprocessing.RawArray`` of doubles, no locks): the point's snapshot,
  the loop's lateness window (written every step; the parent takes the percentiles) and
  counters (every 50 steps), the browser handle position (parent -> child), the
  drag-to-force latencies and the external device's status (child -> parent), each laid
  out by one IntEnum of :mod:`station.loop.shared` that the writer and the reader both
  index with. A reader can see a half-written snapshot at worst one step old; a sequence
  counter written last lets it retry.

The child is built to keep time like the bare reference loop, so its one thread does
nothing at unchosen moments:

* no second Python thread: the loop thread writes the result pipe itself, non-blocking,
  a little each step (:class:`_ResultWriter`), and drains the external device's UDP
  socket at the start of each step (``receiver="poll"``); a sender or receiver thread
  would take the GIL at moments the loop cannot choose (a receiver thread under a 10 kHz
  flood cost the loop 3.9 % of its deadlines in one CI run);
* no automatic garbage collection: everything built at start-up is frozen
  (``gc.freeze``) and the young generation is collected right after a step, every
  :data:`GC_EVERY` steps (:class:`_GcPacer`). Measured in a probe: the automatic
  collector ran inside steps for 0.08 ms (young), 0.7 ms (middle) and 13.5 ms (full,
  over every module's objects: 13 missed deadlines);
* no percentiles in the loop: they are computed by the parent from the shared window.

Inputs are built inside the child from specs: ``("browser",)``, ``("simulated", traits,
seed)``, ``("device", DeviceSpec)`` (or ``("device", host, port)``). A device spec may carry
a socket the parent bound (``station serve`` binds the device port at start-up): the spawned
child gets a duplicate of its descriptor. The parent-side :class:`DragProxy` and
:class:`DeviceProxy` give the UI the same methods as the in-process inputs. The child's
side is one object, :class:`_LoopChild`. With a device, a reach-phase gap longer than the
spec's ``max_gap_s`` ends the trial ``aborted`` (``abort_reason`` ``device_stale``), and
every finished trial carries the device's record of it (``FinishedTrial.device``).
"""

from __future__ import annotations

import gc
import math
import multiprocessing as mp
import os
import struct
import sys
import threading
import time
from array import array
from dataclasses import dataclass

import numpy as np

from station.loop.commands import LoopCommand
from station.loop.runner import window_percentile_ms
from station.loop.shared import (DEVICE_KIND_CODES, DEVICE_SLOTS, N_DEVICE, SNAPSHOT_BODY,
                                 DeviceField, DeviceSlotField, HandleField, LatencyField,
                                 Snapshot, SnapshotField, StatsField, device_slot_index)
from station.vocabulary import PHASE_CODES, PHASES, Phase, TrialAbortReason

# -- shared-memory sizes (the layouts are the IntEnums of station.loop.shared) ----------
N_SNAP = len(SnapshotField)
N_STATS = len(StatsField)
N_HANDLE = len(HandleField)
N_DEV = N_DEVICE
N_LAT = 1024  # drag-to-force latency ring
STATS_WINDOW_S = 10.0  # the lateness window the percentiles are taken over
STATS_EVERY = 50  # steps between publications of the lateness counters
DEVICE_EVERY = 10  # steps between publications of the device's counters (~2 us each)
GC_EVERY = 100  # steps between collections of the young generation
SAMPLE_CHUNK = 500  # samples per message while a trial runs (~65 kB pickled, ~0.2 ms to pickle)
_REACH, _DWELL = Phase.REACH.value, Phase.DWELL.value  # plain strings for the hot path
DEVICE_STALE = TrialAbortReason.DEVICE_STALE.value
MISSED_DEADLINES = TrialAbortReason.MISSED_DEADLINES.value


class _StatsView:
    """Parent-side view of the child's LatenessStats (same ``summary()``/``reset()``):
    the counters the child publishes every :data:`STATS_EVERY` steps, and percentiles
    taken here over the shared lateness window."""

    def __init__(self, counters, window, send):
        self._a, self._window, self._send = counters, window, send

    def summary(self) -> dict:
        a = self._a
        values = self.window_values_s()
        filled = len(values)
        steps, missed = int(a[StatsField.STEPS]), int(a[StatsField.MISSED])
        return {"steps": steps, "missed": missed,
                "missed_events": int(a[StatsField.MISSED_EVENTS]),
                "miss_rate": missed / (steps + missed) if steps + missed else 0.0,
                "p50_ms": window_percentile_ms(values, filled, 50),
                "p99_ms": window_percentile_ms(values, filled, 99),
                "max_ms": a[StatsField.MAX_S] * 1e3,
                "late_over_half_ms_fraction":
                    a[StatsField.LATE_OVER_HALF_MS] / steps if steps else 0.0}

    def window_values_s(self) -> np.ndarray:
        """A copy of the lateness values in the window [s] (not in time order), e.g. to
        pool the percentiles of several segments."""
        filled = int(self._a[StatsField.WINDOW_FILLED])
        return np.array(np.frombuffer(self._window, dtype=np.float64)[:filled])

    def reset(self, timeout_s: float = 2.0) -> None:
        """Restart the statistics window; returns once the loop has done so."""
        target = self._a[StatsField.RESET_SEQ] + 1.0
        self._send((LoopCommand.RESET_STATS, target))
        end = time.monotonic() + timeout_s
        while self._a[StatsField.RESET_SEQ] < target and time.monotonic() < end:
            time.sleep(0.002)


class DragProxy:
    """The browser handle as the UI sees it: ``set_handle`` writes shared memory."""

    def __init__(self, handle_arr, lat_arr):
        self._h, self._lat = handle_arr, lat_arr

    def set_handle(self, x: float, y: float, arrived_s: float | None = None) -> None:
        h = self._h
        h[HandleField.X], h[HandleField.Y] = float(x), float(y)
        # written last: the child takes the position once this changes
        h[HandleField.ARRIVED_S] = time.monotonic() if arrived_s is None else float(arrived_s)

    @property
    def latencies_s(self) -> list[float]:
        n = int(self._lat[LatencyField.COUNT])
        return list(self._lat[LatencyField.RING:LatencyField.RING + min(n, N_LAT)])

    def clear_latencies(self) -> None:
        self._lat[LatencyField.COUNT] = 0.0


class DeviceProxy:
    """The external device's status as the loop process publishes it (DeviceField layout):
    :meth:`status` of one slot, :meth:`statuses` of every slot the session uses. The age of
    the last packet and the staleness are computed here, at the call, from the station
    clock of the last packet: they are never older than the call."""

    _KINDS = {code: kind for kind, code in DEVICE_KIND_CODES.items()}

    def __init__(self, arr, port: int, clock=time.monotonic):
        self._a, self.port, self.clock = arr, port, clock

    def status(self, slot: int = 0) -> dict:
        a = self._a
        S = DeviceSlotField

        def f(field):
            return a[device_slot_index(slot, field)]

        last, last_seq = f(S.LAST_PACKET_CLOCK_S), f(S.LAST_SEQ)
        age = None if last < 0 else max(0.0, self.clock() - last)
        stale_after = a[DeviceField.STALE_AFTER_S]
        start, end = f(S.EPISODE_START_S), f(S.EPISODE_END_S)
        episodes, ended = int(f(S.EPISODES)), int(f(S.EPISODES_ENDED))
        version = int(f(S.VERSION))
        return {"packet_rate_hz": f(S.PACKET_RATE_HZ) if age is not None and age < 0.5 else 0.0,
                "last_packet_age_s": age,
                "malformed": int(a[DeviceField.MALFORMED]),
                "byte_swapped": int(a[DeviceField.BYTE_SWAPPED]),
                "wrong_slot": int(a[DeviceField.WRONG_SLOT]),
                "received": int(f(S.RECEIVED)),
                "stale": age is None or age > stale_after, "port": int(a[DeviceField.PORT]),
                "out_of_order": int(f(S.OUT_OF_ORDER)), "foreign": int(f(S.FOREIGN)),
                "kind": self._KINDS.get(f(S.KIND)),
                "last_seq": None if last_seq < 0 else int(last_seq),
                "version": version or None, "slot": slot, "in_use": bool(f(S.IN_USE)),
                "stale_after_s": stale_after,
                "stale_episodes": episodes, "stale_episodes_ended": ended,
                "episode_start_s": None if start < 0 else start,
                "episode_end_s": None if end < 0 else end}

    def statuses(self) -> tuple[dict, ...]:
        """The status of each slot the session uses, in slot order."""
        return tuple(self.status(k) for k in range(DEVICE_SLOTS)
                     if self._a[device_slot_index(k, DeviceSlotField.IN_USE)])


@dataclass(frozen=True)
class DeviceSpec:
    """The external device input of a loop process (``input_spec = ("device", spec)``).

    ``sock``: a socket bound by the parent (``station serve`` binds the port at start-up,
    :func:`station.loop.udp_input.open_socket`); the spawned child receives a duplicate of
    its descriptor and reads it. Without one the child binds ``host:port`` itself."""

    host: str = "127.0.0.1"
    port: int = 9870
    sock: object = None
    max_force_n: float = 200.0
    max_position_m: float = 2.0
    stale_after_s: float = 0.05
    #: a reach-phase gap longer than this aborts the trial (protocol device.max_gap_s)
    max_gap_s: float = float("inf")
    slots: tuple[int, ...] = (0,)
    #: the task area (x_min, y_min, x_max, y_max) [m] the virtual wall keeps the point in
    #: outside trials; None: no wall
    area_m: tuple[float, float, float, float] | None = None


@dataclass(frozen=True)
class _ChildConfig:
    """What the loop process is built from (pickled to the ``spawn`` child)."""

    rate_hz: int
    mass_kg: float
    damping_n_s_per_m: float
    #: ``("browser",)``, ``("simulated", traits, seed)``, ``("device", DeviceSpec)`` or
    #: ``("device", host, port)``
    input_spec: tuple
    record_every: int
    start_xy: tuple[float, float]
    snapshot_every: int
    realtime: bool
    #: stamp each recorded sample with the station clock (time.monotonic()) of its step
    stamp_clock: bool = True
    #: a trial that has missed this many deadlines ends aborted (protocol
    #: loop.max_missed_per_trial); None: no limit
    max_missed_per_trial: int | None = None


@dataclass(frozen=True)
class _SharedArrays:
    """The shared memory of one loop process (layouts in :mod:`station.loop.shared`)."""

    snapshot: object  # N_SNAP doubles, SnapshotField
    stats: object  # N_STATS doubles, StatsField
    window: object  # the lateness window [s], STATS_WINDOW_S * rate_hz doubles
    handle: object  # N_HANDLE doubles, HandleField
    latencies: object  # 1 + N_LAT doubles, LatencyField
    device: object  # N_DEV doubles, DeviceField

    @classmethod
    def allocate(cls, ctx, rate_hz: int, start_xy) -> _SharedArrays:
        arrays = cls(ctx.RawArray("d", N_SNAP), ctx.RawArray("d", N_STATS),
                     ctx.RawArray("d", max(1, int(round(STATS_WINDOW_S * rate_hz)))),
                     ctx.RawArray("d", N_HANDLE), ctx.RawArray("d", 1 + N_LAT),
                     ctx.RawArray("d", N_DEV))
        h, d = arrays.handle, arrays.device
        h[HandleField.X], h[HandleField.Y] = start_xy[0], start_xy[1]
        h[HandleField.ARRIVED_S] = -1.0  # no drag yet
        d[DeviceField.STALE_AFTER_S] = 0.05
        for slot in range(DEVICE_SLOTS):  # no packet yet: stale
            for field in (DeviceSlotField.LAST_PACKET_CLOCK_S, DeviceSlotField.LAST_SEQ,
                          DeviceSlotField.EPISODE_START_S, DeviceSlotField.EPISODE_END_S):
                d[device_slot_index(slot, field)] = -1.0
        return arrays


def read_snapshot(arr, tags: dict) -> Snapshot | None:
    """The snapshot in the shared array ``arr`` (SnapshotField layout) if it is
    consistent and was ever written, else None; ``tags`` maps the child's tag ids back to
    the parent's tags."""
    seq = arr[SnapshotField.SEQ]
    vals = arr[:]
    if vals[SnapshotField.SEQ] != seq or seq <= 0:
        return None
    F = SnapshotField
    rx, ry = vals[F.REF_X], vals[F.REF_Y]
    return Snapshot(
        wall_s=vals[F.WALL_S], x=vals[F.X], y=vals[F.Y], vx=vals[F.VX], vy=vals[F.VY],
        phase=PHASES[int(vals[F.PHASE])], trial_t=vals[F.TRIAL_T],
        ref_x=None if np.isnan(rx) else rx, ref_y=None if np.isnan(ry) else ry,
        fhx=vals[F.FHX], fhy=vals[F.FHY], frx=vals[F.FRX], fry=vals[F.FRY],
        tag=tags.get(int(vals[F.TAG])), steps=int(vals[F.STEPS]))


class LoopProcess:
    """Parent side of the loop process: commands in, snapshots, statistics and finished
    trials out."""

    def __init__(self, rate_hz: int, mass_kg: float, damping_n_s_per_m: float, input_spec: tuple,
                 on_trial, *, record_every: int = 1, start_xy=(0.0, 0.0), snapshot_every: int = 4,
                 startup_timeout_s: float = 30.0, realtime: bool = True,
                 stamp_clock: bool = True, on_samples=None,
                 max_missed_per_trial: int | None = None):
        ctx = mp.get_context("spawn")
        self.rate_hz = rate_hz
        self.on_trial = on_trial
        #: called on the results thread with (samples, their step times [s, station
        #: clock] or None) as each chunk arrives, in order, before on_trial (e.g. the LSL
        #: state outlet); it must not block for long: it delays the next chunk
        self.on_samples = on_samples
        shared = _SharedArrays.allocate(ctx, rate_hz, start_xy)
        self._snap, self._stats, self._dev = shared.snapshot, shared.stats, shared.device
        cmd_r, self._cmd = ctx.Pipe(duplex=False)
        self._res, res_w = ctx.Pipe(duplex=False)
        self._tags: dict[int, object] = {}
        self._chunks: dict[int, list] = {}  # samples of running trials, as they arrive
        self._chunk_stamps: dict[int, list] = {}  # and their step times (stamp_clock)
        self._last_snapshot: Snapshot | None = None
        self._next_tag = 1
        self._lock = threading.Lock()
        self.drag = DragProxy(shared.handle, shared.latencies)
        self.stats = _StatsView(shared.stats, shared.window, self._send)
        config = _ChildConfig(rate_hz, mass_kg, damping_n_s_per_m, tuple(input_spec),
                              record_every, (float(start_xy[0]), float(start_xy[1])),
                              snapshot_every, realtime, stamp_clock,
                              max_missed_per_trial)
        self.proc = ctx.Process(target=_child_main, name="station-loop", daemon=True,
                                args=(config, shared, cmd_r, res_w))
        self.proc.start()
        cmd_r.close()
        res_w.close()
        ready = self._res.poll(startup_timeout_s)
        if not ready:
            self.proc.kill()
            raise RuntimeError("the loop process did not start")
        kind, payload = self._res.recv()
        if kind == "error":
            self.proc.join(5)
            raise RuntimeError(f"the loop process failed to start: {payload}")
        self.device = None
        #: what the operating system granted the loop (see station.loop.priority)
        self.scheduling: str = payload["scheduling"]
        #: Python threads in the loop process: 1, the loop (it also reads the UDP device)
        self.python_threads: int = payload["python_threads"]
        if input_spec[0] == "device":
            self.device = DeviceProxy(self._dev, payload["port"])
        self._reader = threading.Thread(target=self._read_results, name="loop-results",
                                        daemon=True)
        self._reader.start()

    # -- API used by the controller, the UI and the benchmarks ----------------------------
    def _send(self, message: tuple) -> None:
        with self._lock:
            try:
                self._cmd.send(message)
            except (BrokenPipeError, OSError):
                pass  # the child is gone; stop() reports it

    def post(self, command: LoopCommand | str, *args) -> None:
        """Send a command to the loop: ``ARM`` (setup) | ``ABORT`` | ``DISARM`` |
        ``PAUSE_RUNNER`` | ``RESUME_RUNNER`` (see :class:`LoopCommand`; a plain string
        of the same value works too). Raises ValueError for an unknown command."""
        command = LoopCommand(command)
        if command is LoopCommand.ARM:
            setup = args[0]
            tag_id = self._next_tag
            self._next_tag += 1
            self._tags[tag_id] = setup.tag
            # the tag stays here: pickled, it would make the loop process import the
            # session engine (and with it pydantic, scipy, sqlite) in the middle of a step
            self._send((command, _with_tag(setup, None), tag_id))
        else:
            self._send((command, *args))

    def start(self) -> None:
        """Resume stepping after :meth:`pause_stepping` (the process runs from creation)."""
        self._send((LoopCommand.RESUME_RUNNER,))

    def pause_stepping(self) -> None:
        """Stop stepping (the process stays; benchmarks use it to run a bare loop). The
        loop stops after the step that reads the command; this waits 20 ms for it."""
        self._send((LoopCommand.PAUSE_RUNNER,))
        time.sleep(0.02)

    def stop(self, timeout: float = 5.0):
        self._send((LoopCommand.STOP,))
        self.proc.join(timeout)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(1.0)
        return self.stats

    @property
    def snapshot(self) -> Snapshot | None:
        """The newest consistent snapshot (the previous one if the child is mid-write)."""
        for _ in range(5):
            snap = read_snapshot(self._snap, self._tags)
            if snap is not None:
                self._last_snapshot = snap
                return snap
        return self._last_snapshot


    def _read_results(self) -> None:
        while True:
            try:
                kind, payload = self._res.recv()
            except (EOFError, OSError):
                return
            if kind == "samples":
                tag_id, chunk, stamps = payload
                self._chunks.setdefault(tag_id, []).extend(chunk)
                if stamps is not None:
                    self._chunk_stamps.setdefault(tag_id, []).extend(stamps)
                self._hand_samples(chunk, stamps)
            elif kind == "trial":
                tag_id, done, n_samples = payload
                self._hand_samples(done.samples, done.clock_s)
                if done.clock_s is not None:
                    done.clock_s = self._chunk_stamps.pop(tag_id, []) + list(done.clock_s)
                done.samples = self._chunks.pop(tag_id, []) + done.samples
                if len(done.samples) != n_samples:  # cannot happen with an intact pipe
                    # say so, and still hand the trial on: the reader must not die
                    print(f"station: trial samples lost in transfer from the loop process: "
                          f"{len(done.samples)} of {n_samples} arrived", file=sys.stderr)
                tag = self._tags.pop(tag_id, None)
                if tag is not None:
                    done.setup = _with_tag(done.setup, tag)
                self.on_trial(done)


    def _hand_samples(self, samples, stamps) -> None:
        if self.on_samples is None or not samples:
            return
        try:
            self.on_samples(samples, stamps)
        except Exception as err:  # a failing consumer must not stop the trials' delivery
            print(f"station: the sample consumer failed: {type(err).__name__}: {err}",
                  file=sys.stderr)


def _with_tag(setup, tag):
    import dataclasses

    return dataclasses.replace(setup, tag=tag)


# -- the child --------------------------------------------------------------------------
def _child_main(config: _ChildConfig, shared: _SharedArrays, cmd, res) -> None:
    """The loop process: ask for real-time scheduling first (before the imports that
    build the core), build the loop, report ``ready`` (or the error) and run it."""
    from station.loop.priority import request_realtime

    scheduling = (request_realtime() if config.realtime
                  else "normal scheduling (not requested)")
    try:
        child = _LoopChild(config, shared, cmd, res)
    except Exception as err:  # reported to the parent, which raises
        res.send(("error", f"{type(err).__name__}: {err}"))
        return
    child.run(scheduling)


class _LoopChild:
    """The loop process's one thread: the core on a fixed-rate runner, fed by the command
    pipe, publishing to shared memory and writing finished trials to the result pipe.

    :meth:`step` is the runner's step (the hot path: everything it needs is bound to
    attributes here, once). :meth:`run` runs the runner in slices of 0.5 s; a pause or a
    stop command ends the current slice at once (``FixedRateRunner.request_stop``), and
    while paused :meth:`_rest` keeps the pipes and the device socket drained.
    """

    def __init__(self, config: _ChildConfig, shared: _SharedArrays, cmd, res):
        from multiprocessing.reduction import ForkingPickler

        from station.loop.core import StationCore
        from station.loop.runner import FixedRateRunner, LatenessStats
        from station.model.plant import PointMass

        self.src, self.device = _build_input(config, shared)
        plant = PointMass(config.mass_kg, config.damping_n_s_per_m)
        plant.place(*config.start_xy)
        self.core = StationCore(plant, 1.0 / config.rate_hz, [self.src],
                                record_every=config.record_every)
        self.cmd, self.res = cmd, res
        self.snap, self.stats_arr, self.dev_arr = shared.snapshot, shared.stats, shared.device
        self.snapshot_every = config.snapshot_every
        self.max_missed = (config.max_missed_per_trial if config.max_missed_per_trial
                           else 1 << 62)
        self.overrun = False  # the running trial reached max_missed (set in _note_missed)
        self.tag_id = 0  # the parent's id of the armed trial's tag (0: none)
        self.n = 0  # steps run
        self.running = True  # stepping (False: paused)
        self.stopping = False
        self.idle_slice = True  # the runner's slice runs without a trial armed (no spin)
        # samples go to the parent in chunks while the trial runs: a whole trial's
        # samples in one message (~400 kB) would block in send() until the parent, busy
        # with the UI, read the pipe (measured: 3-20 ms stalls of the loop at every
        # trial's end). sent_list is the trial's sample list, sent_upto how many went.
        self.sent_list: list | None = None
        self.sent_upto = 0
        # the station clock at the step of each sample of sent_list (stamp_clock only):
        # one clock read per step, an array append per recorded sample
        self.stamping = config.stamp_clock
        self.stamps = array("d")
        self.clock = time.monotonic
        self.dumps = ForkingPickler.dumps  # what Connection.send does; recv() reads it
        self.phase_codes = {p: float(c) for p, c in PHASE_CODES.items()}
        device = self.device
        if device is not None:
            device.core = self.core  # outside trials the wall bounds the point (area_m)
        self.publish_reply = device.publish_core if device is not None else None
        self.poll_device = device.link.poll if device is not None else None
        self.handlers = {LoopCommand.ARM: self._arm, LoopCommand.ABORT: self.core.abort,
                         LoopCommand.DISARM: self.core.disarm,
                         LoopCommand.RESET_STATS: self._reset_stats,
                         LoopCommand.PAUSE_RUNNER: self._pause,
                         LoopCommand.RESUME_RUNNER: self._resume, LoopCommand.STOP: self._stop}
        self.runner = FixedRateRunner(
            self.step, config.rate_hz, on_missed=self._note_missed,
            stats=LatenessStats(len(shared.window), buffer=shared.window))
        self.writer: _ResultWriter | None = None  # made in run(), after "ready"
        self.gc_pacer: _GcPacer | None = None

    # -- running --------------------------------------------------------------------------
    def run(self, scheduling: str) -> None:
        self.write_snapshot()
        device = self.device
        self.res.send(("ready", {"port": device.port if device is not None else 0,
                                 "scheduling": scheduling,
                                 "python_threads": threading.active_count()}))
        self.writer = _ResultWriter(self.res)
        self.gc_pacer = _GcPacer(GC_EVERY)
        runner = self.runner
        armed_spin_s = runner.spin_s
        while not self.stopping:
            if self.running:
                # No trial armed: the runner only sleeps to each deadline (no busy-wait
                # before it); the point still moves with the input. A slice ends as soon as
                # a trial is armed or ends (step), so an armed or running trial always has
                # the runner's full timing.
                self.idle_slice = self.core.mode == "idle"
                runner.spin_s = 0.0 if self.idle_slice else armed_spin_s
                runner.run_for(0.5)  # a pause or a stop ends the slice early (request_stop)
            else:
                self._rest()
        self.gc_pacer.close()
        self.writer.flush(10.0)  # the last trial reaches the parent before the process ends
        if device is not None:
            device.close()

    def _rest(self) -> None:
        """One wait of at most 50 ms for a command while paused."""
        self.writer.pump()  # what the pipe did not take before the pause still goes out
        if self.poll_device is not None:
            self.poll_device(4096)  # no backlog of old packets when stepping resumes
        if self.cmd.poll(0.05):
            try:
                done = self._handle(self.cmd.recv())
            except (EOFError, OSError):  # the parent is gone
                self._stop()
                return
            if done is not None:  # an abort while paused: the trial still goes out
                self._send_trial(done)

    def step(self) -> None:
        """One step of the loop (called by the runner on each deadline)."""
        now = self.clock() if self.stamping else 0.0  # the step's time, first
        aborted = None
        cmd = self.cmd
        while cmd.poll():
            try:
                message = cmd.recv()
            except (EOFError, OSError):  # the parent is gone
                self._stop()
                return None
            aborted = self._handle(message) or aborted
        if self.poll_device is not None:
            self.poll_device()
        core = self.core
        done = core.step() or aborted
        if self.overrun:  # checked where deadlines are missed, not on every step
            self.overrun = False
            if done is None and core.mode == "trial":
                done = core.abort()  # the machine cannot keep the loop's time for this trial
                done.abort_reason = MISSED_DEADLINES
        device = self.device
        if device is not None:
            if done is None and device.gap_exceeded:
                # the device went silent in the reach phase for longer than max_gap_s
                done = core.abort()
                done.abort_reason = DEVICE_STALE
            if done is not None:
                done.device = device.trial_record
        if done is None:
            samples = core.samples  # after a finished trial: already the next trial's list
            if samples is not self.sent_list:
                self.sent_list, self.sent_upto = samples, 0
                if self.stamping:
                    self.stamps = array("d")
                    self._stamp(samples, now)
            else:
                if self.stamping:
                    self._stamp(samples, now)
                if len(samples) - self.sent_upto >= SAMPLE_CHUNK:
                    self._send_chunk(samples)
        elif self.stamping and done.samples is self.sent_list:
            self._stamp(done.samples, now)  # the trial's last sample
        if self.publish_reply is not None:
            self.publish_reply(core)
        n = self.n = self.n + 1
        if n % self.snapshot_every == 0 or done is not None:
            self.write_snapshot()
        if n % STATS_EVERY == 0:
            _publish_stats(self.runner.stats, self.stats_arr)
        if device is not None and n % DEVICE_EVERY == 0:
            _publish_device(device, self.dev_arr)
        if done is not None:
            self._send_trial(done)
        self.writer.pump()
        self.gc_pacer.after_step(n)
        if (core.mode == "idle") is not self.idle_slice:
            self.runner.request_stop()  # armed or ended: the next slice has the right timing
        return None

    # -- results ----------------------------------------------------------------------------
    def write_snapshot(self) -> None:
        """The point's state into shared memory (SnapshotField layout, SEQ last)."""
        core = self.core
        p, partner, logic = core.plant, core.partner, core.logic
        phase = core.phase
        live = partner is not None and (phase == _REACH or phase == _DWELL)
        snap = self.snap
        seq = snap[SnapshotField.SEQ] + 1.0
        snap[SnapshotField.SEQ] = -seq  # writing
        fhx, fhy = core.last_fh
        frx, fry = core.last_fr
        # WALL_S .. STEPS, in SnapshotField order
        snap[SNAPSHOT_BODY] = (
            time.monotonic(), p.x, p.y, p.vx, p.vy, self.phase_codes.get(phase, 0.0),
            logic.t if logic is not None else 0.0,
            partner.plan.x if live else math.nan, partner.plan.y if live else math.nan,
            fhx, fhy, frx, fry, float(self.tag_id if core.mode != "idle" else 0),
            float(self.n))
        snap[SnapshotField.SEQ] = seq

    def _note_missed(self, n: int) -> None:
        """The runner skipped ``n`` deadlines: count them into the trial, and flag the trial
        for abort once it has missed ``max_missed`` (the next step ends it)."""
        core = self.core
        core.note_missed_deadlines(n)
        if core.mode == "trial" and core.missed >= self.max_missed:
            self.overrun = True

    def _stamp(self, samples: list, now: float) -> None:
        """Stamp the samples this step recorded (none or one)."""
        stamps = self.stamps
        while len(stamps) < len(samples):
            stamps.append(now)

    def _send_chunk(self, samples: list) -> None:
        upto = self.sent_upto
        end = upto + SAMPLE_CHUNK
        stamps = self.stamps[upto:end] if self.stamping else None
        self.writer.put(self.dumps(("samples", (self.tag_id, samples[upto:end], stamps))))
        self.sent_upto = end

    def _send_trial(self, done) -> None:
        done.stamp_wall_end(time.time(), self.core.dt)
        n_samples = len(done.samples)
        if done.samples is self.sent_list:
            if self.stamping:
                done.clock_s = self.stamps[self.sent_upto:]
            done.samples = done.samples[self.sent_upto:]  # the rest went in chunks
        self.sent_list, self.sent_upto = None, 0
        self.writer.put(self.dumps(("trial", (self.tag_id, done, n_samples))))
        self.tag_id = 0

    # -- commands ---------------------------------------------------------------------------
    def _handle(self, message: tuple):
        """Run one command; returns the trial an abort ended (else None)."""
        return self.handlers[message[0]](*message[1:])

    def _arm(self, setup, tag_id: int) -> None:
        if self.core.mode != "trial":
            self.tag_id = tag_id
            self.core.arm(setup)

    def _reset_stats(self, reset_seq: float) -> None:
        self.runner.stats.reset()
        _publish_stats(self.runner.stats, self.stats_arr)
        self.stats_arr[StatsField.RESET_SEQ] = reset_seq  # the parent waits for this

    def _pause(self) -> None:
        self.running = False
        self.runner.request_stop()  # now, not at the end of the runner's 0.5 s slice

    def _resume(self) -> None:
        self.running = True

    def _stop(self) -> None:
        self.stopping = True
        self.runner.request_stop()


def _build_input(config: _ChildConfig, shared: _SharedArrays):
    """The participant's input from its spec; returns (input, the UDP device or None)."""
    kind = config.input_spec[0]
    if kind == "browser":
        return _SharedDragInput(shared.handle, shared.latencies), None
    if kind == "simulated":
        from station.model.participant import SimulatedParticipant

        _, traits, seed = config.input_spec
        src = SimulatedParticipant(traits, seed=seed, mass_kg=config.mass_kg,
                                   damping_n_s_per_m=config.damping_n_s_per_m)
        src.set_rest(*config.start_xy)
        return src, None
    if kind == "device":
        from station.loop.udp_input import UdpForceInput, discard_queued

        spec = config.input_spec[1] if len(config.input_spec) == 2 else \
            DeviceSpec(host=config.input_spec[1], port=config.input_spec[2])
        if spec.sock is not None:
            discard_queued(spec.sock)  # sent while no device session ran: none is fresh
        # read by the loop thread itself, each step: no receiver thread in this process
        device = UdpForceInput(spec.host, spec.port, receiver="poll", sock=spec.sock,
                               slots=tuple(spec.slots), max_force_n=spec.max_force_n,
                               max_position_m=spec.max_position_m,
                               stale_after_s=spec.stale_after_s, max_gap_s=spec.max_gap_s,
                               area_m=spec.area_m)
        d = shared.device
        d[DeviceField.PORT], d[DeviceField.STALE_AFTER_S] = device.port, spec.stale_after_s
        # one input, slot 0: a live two-participant session (slot 1's input) is not built
        # yet; its packets are received and counted, and shown per slot
        for slot in spec.slots:
            d[device_slot_index(slot, DeviceSlotField.IN_USE)] = 1.0
        return device, device
    raise ValueError(f"unknown input spec {config.input_spec!r}")


class _ResultWriter:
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

    def put(self, payload: bytes) -> None:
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


class _GcPacer:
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


def _publish_stats(stats, arr) -> None:
    """The counters of the child's LatenessStats (the window itself is shared)."""
    arr[StatsField.STEPS] = stats.steps
    arr[StatsField.MISSED] = stats.missed
    arr[StatsField.MISSED_EVENTS] = stats.missed_events
    arr[StatsField.MAX_S] = stats.max_s
    arr[StatsField.LATE_OVER_HALF_MS] = stats.late_over_half_ms
    arr[StatsField.WINDOW_FILLED] = stats.window_filled


def _publish_device(device, arr) -> None:
    """The link's counters and the device slot's state (DeviceField layout); the other
    slot's counters too (packets for it are counted, never obeyed). Slices of plain
    floats: a few ctypes calls, no dict."""
    link = device.link
    arr[DeviceField.MALFORMED:DeviceField.STALE_AFTER_S] = (
        float(link.malformed), float(link.byte_swapped), float(link.wrong_slot))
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
    eps = device.episodes
    if eps:
        last = eps[-1]
        ended = device.episodes_ended
        base = device_slot_index(device.slot, DeviceSlotField.EPISODES)
        arr[base:base + 4] = (float(len(eps)), float(ended), last.start_s,
                              last.end_s if last.end_s is not None else
                              (eps[-2].end_s if len(eps) > 1 else -1.0))


class _SharedDragInput:
    """BrowserDragInput whose handle target comes from shared memory (child side)."""

    def __init__(self, handle, lat):
        from station.loop.drag import BrowserDragInput

        self._inner = BrowserDragInput()
        self._h, self._lat = handle, lat
        self._seen_t = None

    def begin_trial(self, *args) -> None:
        pass

    def end_trial(self) -> None:
        pass

    def force(self, t, dt, phase, x, y, vx, vy):
        h = self._h
        arrived = h[HandleField.ARRIVED_S]
        if arrived >= 0 and arrived != self._seen_t:
            self._seen_t = arrived
            self._inner.set_handle(h[HandleField.X], h[HandleField.Y], arrived)
            lat = self._lat
            n = int(lat[LatencyField.COUNT])
            lat[LatencyField.RING + n % N_LAT] = time.monotonic() - arrived
            lat[LatencyField.COUNT] = n + 1
        return self._inner.force(t, dt, phase, x, y, vx, vy)


def _bare_main(rate_hz: float, seconds: float, out, realtime: bool, values: bool) -> None:
    from station.loop.priority import request_realtime
    from station.loop.runner import bare_runner

    scheduling = request_realtime() if realtime else "normal scheduling (not requested)"
    stats = bare_runner(rate_hz, stats_window_s=max(seconds, 1.0)).run_for(seconds)
    extra = {"lateness_s": stats.lateness_s()} if values else {}
    out.send({**stats.summary(), "scheduling": scheduling, **extra})


def run_bare_loop_process(rate_hz: float, seconds: float, realtime: bool = True,
                          values: bool = False) -> dict:
    """The bare reference loop (same runner, no work) in its own process, like the live
    loop and with the same scheduling request: returns its lateness summary (and
    ``scheduling``; with ``values``, every step's lateness as ``lateness_s``). Benchmarks
    compare the live loop against it."""
    ctx = mp.get_context("spawn")
    r, w = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_bare_main, args=(rate_hz, seconds, w, realtime, values),
                       daemon=True)
    proc.start()
    w.close()
    if not r.poll(seconds + 30):
        proc.kill()
        raise RuntimeError("the bare loop process did not report")
    summary = r.recv()
    proc.join(5)
    return summary
