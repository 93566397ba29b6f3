"""The live loop in its own process: the 1 kHz plant + controller never share a GIL with the UI.

Measured on this 2-vCPU machine: with the loop as a thread of the server process, every
millisecond the UI thread or viser's event loop holds the GIL is a millisecond the loop can
be late, and with two browsers connected the loop missed ~3x the deadlines of a bare loop.
So :class:`LoopProcess` runs :class:`~station.loop.core.StationCore` on a
:class:`~station.loop.runner.FixedRateRunner` in a child process (``spawn``) and talks to it
only through

* a command pipe (parent -> child: one frozen dataclass of
  :mod:`station.loop.messages` per command, e.g. ``ArmTrial``), drained at the start of a
  step with a non-blocking ``poll()``;
* a result pipe (child -> parent: the samples of each running trial in ``SampleChunk``
  messages of :data:`~station.loop.messages.SAMPLE_CHUNK` samples, each with their step
  times when ``stamp_clock``, then the finished trial in a ``TrialEnded``), read by a
  parent thread that calls ``on_samples`` per chunk of lane 0 (the LSL outlet pushes from
  there, never from the loop) and ``on_trial``;
* shared memory (``multiprocessing.RawArray`` of doubles, no locks): each lane's snapshot
  of its point, the loop's lateness window (written every step; the parent takes the
  percentiles) and counters (every 50 steps), the lanes in force, each browser input's
  handle position (parent -> child), its drag-to-force latencies and the external
  device's status (child -> parent), each laid out by one IntEnum of
  :mod:`station.loop.shared` that the writer and the reader both index with. A reader can
  see a half-written snapshot at worst one step old; a sequence counter written last lets
  it retry.

The module layout: this module is the parent side (:class:`LoopProcess`, what the server
process calls); :mod:`station.loop.child` the child side (what runs in the spawned process,
and why it keeps time like the bare reference loop); :mod:`station.loop.messages` every
message of the two pipes and the child's configuration, typed; :mod:`station.loop.shared`
the shared memory; :mod:`station.loop.reference` the bare reference loop the benchmarks
compare against.

Inputs and lanes. A loop has one or two inputs (participant slots 0 = A and 1 = B), built
inside the child from specs: ``("browser",)``, ``("simulated", traits, seed)``,
``("device", DeviceSpec)`` (or ``("device", host, port)``), or their typed forms
(``BrowserInput``, ``SimulatedInput``, ``DeviceSpec``: the parent types each before it
crosses, :func:`~station.loop.messages.input_spec`); ``input_spec`` for one,
``inputs=(spec_a, spec_b)`` for two. Device inputs share one UDP socket and link
(:class:`~station.loop.udp_input.UdpDeviceLink`); with ``inputs=`` a device input's slot
is its input index. A device spec may carry a socket the parent bound (``station serve``
binds the device port at start-up): the spawned child gets a duplicate of its descriptor.

A *lane* is one :class:`~station.loop.core.StationCore` (one point, its plant and trial
logic; :class:`~station.loop.lane.Lane`) driven by one input, or by both coupled
(F = F_h1 + F_h2: the core records input 0's force in ``fhx``/``fhy`` and input 1's in
``fh2x``/``fh2y``). At most two
lanes run in the one loop, at the start ``((0,),)`` with one input and ``((0,), (1,))``
with two; :meth:`LoopProcess.set_lanes` changes them. Lane k always has plant k, so a
point keeps its position across changes; the core of no lane is not stepped. A change is
applied at the start of a step once every lane in force is idle (no trial armed or
running), else it waits (``LanesField.PENDING``) until they all are; the lanes in force
are published in shared memory (:attr:`LoopProcess.lanes`). With one lane the runner's
step is ``LoopChild.step`` (the one-lane path: no loop over lanes), with two
``LoopChild.step_lanes``; a change of their number ends the runner's slice so the
next one runs the right step.

Per lane: its trial's tag, its samples' chunks and step times, its snapshot, its device
rules. A device input's reach-phase gap longer than the spec's ``max_gap_s`` ends its
lane's trial ``aborted`` (``abort_reason`` ``device_stale``); every finished trial carries
the record of the lane's first device input (``FinishedTrial.device``) and its lane
(``FinishedTrial.lane``). Missed deadlines count into every running lane's trial, and a
trial over ``max_missed_per_trial`` ends ``aborted`` (``missed_deadlines``). Each device
input replies with the state of the lane it drives; only a lane's first device input adds
the virtual wall (``area_m``), so the wall acts once per point. The parent-side
:class:`DragProxy` (one per browser input) and :class:`DeviceProxy` give the UI the same
methods as the in-process inputs. The child's side is one object,
:class:`~station.loop.child.LoopChild`.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import sys
import threading
import time
from typing import Any, Callable

import numpy as np

from station.loop.child import child_main
from station.loop.messages import (PLAIN_COMMANDS, AbortTrial, ArmIgnored, ArmTrial,
                                   BrowserInput, ChildConfig, Command, DeviceSpec,
                                   DisarmTrial, InputSpec, LoopCommand, LoopFailed, LoopReady,
                                   PauseRunner, ResetStats, ResumeRunner, SampleChunk, SetLanes,
                                   StopLoop, TrialEnded, input_spec)
from station.loop.runner import window_percentile_ms
from station.loop.shared import (DEVICE_KIND_CODES, DEVICE_SLOTS, MAX_INPUTS, MAX_LANES,
                                 N_LAT, DeviceField, DeviceSlotField, HandleField,
                                 LatencyField, SharedArrays, Snapshot, SnapshotField,
                                 StatsField, device_slot_index, read_lanes)
from station.vocabulary import PHASE_CODES, PHASES

__all__ = ["DeviceProxy", "DeviceSpec", "DragProxy", "LoopProcess", "read_snapshot"]

_PHASE_NAME = {c: p for p, c in PHASE_CODES.items()}  # a stale episode's phase code


class _StatsView:
    """Parent-side view of the child's LatenessStats (same ``summary()``/``reset()``):
    the counters the child publishes every :data:`~station.loop.child.STATS_EVERY` steps,
    and percentiles taken here over the shared lateness window."""

    def __init__(self, counters: Any, window: Any, send: Callable[[Command], None]):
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
        self._send(ResetStats(target))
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
                "over_limit": int(a[DeviceField.OVER_LIMIT]),
                "received": int(f(S.RECEIVED)),
                "stale": age is None or age > stale_after, "port": int(a[DeviceField.PORT]),
                # slot 1 may also send to participant B's own port (None: there is none)
                "port_b": None if a[DeviceField.PORT_B] < 0 else int(a[DeviceField.PORT_B]),
                "out_of_order": int(f(S.OUT_OF_ORDER)), "foreign": int(f(S.FOREIGN)),
                "kind": self._KINDS.get(f(S.KIND)),
                "last_seq": None if last_seq < 0 else int(last_seq),
                "version": version or None, "slot": slot, "in_use": bool(f(S.IN_USE)),
                "stale_after_s": stale_after,
                "stale_episodes": episodes, "stale_episodes_ended": ended,
                "episode_start_s": None if start < 0 else start,
                # the phase of the last live step before the newest episode began
                "episode_phase": _PHASE_NAME.get(int(f(S.EPISODE_PHASE))),
                "episode_end_s": None if end < 0 else end}

    def statuses(self) -> tuple[dict, ...]:
        """The status of each slot the session uses, in slot order."""
        return tuple(self.status(k) for k in range(DEVICE_SLOTS)
                     if self._a[device_slot_index(k, DeviceSlotField.IN_USE)])


def _checked_inputs(input_spec_, inputs) -> tuple[InputSpec, ...]:
    """The loop's typed input specs by input index (one or two); ValueError for what the
    child could not build."""
    specs = (input_spec_,) if inputs is None else tuple(inputs)
    if not 1 <= len(specs) <= MAX_INPUTS:
        raise ValueError(f"a loop has 1 or {MAX_INPUTS} inputs (got {len(specs)})")
    out = []
    for i, spec in enumerate(specs):
        try:
            out.append(input_spec(spec))
        except ValueError as err:
            raise ValueError(f"input {i}: {err}") from None
    devices = [s for s in out if isinstance(s, DeviceSpec)]
    if len(devices) == 2:
        a, b = devices
        if (a.host, a.port, a.port_b) != (b.host, b.port, b.port_b) or a.sock is not b.sock \
                or a.sock_b is not b.sock_b:
            raise ValueError("the two device inputs share one link: give both the same "
                             "host, port, sock, sock_b and port_b")
    return tuple(out)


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
    trials out.

    ``input_spec``: the one input's spec; ``inputs=(spec_a, spec_b)``: one spec per
    participant slot (``input_spec`` may then be None). ``on_trial(done)`` is called on the
    results thread for the finished trials of every lane, in the order they ended
    (``done.lane``). ``on_samples`` sees lane 0's samples only."""

    def __init__(self, rate_hz: int, mass_kg: float, damping_n_s_per_m: float,
                 input_spec: InputSpec | tuple | None, on_trial, *, record_every: int = 1,
                 start_xy=(0.0, 0.0), snapshot_every: int = 4,
                 startup_timeout_s: float = 30.0, realtime: bool = True,
                 stamp_clock: bool = True, on_samples=None,
                 max_missed_per_trial: int | None = None, inputs: tuple | None = None):
        specs = _checked_inputs(input_spec, inputs)
        ctx = mp.get_context("spawn")
        self.rate_hz = rate_hz
        self.on_trial = on_trial
        #: called on the results thread with (samples, their step times [s, station
        #: clock] or None) as each chunk of lane 0's trials arrives, in order, before
        #: on_trial (e.g. the LSL state outlet; a second lane's point is not streamed); it
        #: must not block for long: it delays the next chunk
        self.on_samples = on_samples
        #: the typed input specs by input index (participant slot)
        self.input_specs: tuple[InputSpec, ...] = specs
        shared = SharedArrays.allocate(ctx, rate_hz, start_xy)
        self._snap, self._stats, self._dev = shared.snapshot, shared.stats, shared.device
        self._snaps, self._lanes_arr = shared.snapshots, shared.lanes
        cmd_r, self._cmd = ctx.Pipe(duplex=False)
        self._res, res_w = ctx.Pipe(duplex=False)
        self._tags: dict[int, object] = {}
        self._chunks: dict[int, list] = {}  # samples of running trials, as they arrive
        self._chunk_seqs: dict[int, list] = {}  # their device packets' seqs (flat pairs)
        self._chunk_stamps: dict[int, list] = {}  # and their step times (stamp_clock)
        self._last_snapshot: Snapshot | None = None
        self._last_snapshots: list[Snapshot | None] = [None] * MAX_LANES
        self._last_lanes: tuple[tuple[int, ...], ...] = ((0,),) if len(specs) == 1 else \
            ((0,), (1,))
        self._next_tag = 1
        self._lane_request = 0  # the id of the last set_lanes request sent
        #: ARM commands the child ignored (the lane ran a trial, or was not in force)
        self.arms_ignored = 0
        self._lock = threading.Lock()
        #: per input: the browser handle's proxy (None for another kind of input)
        self.drags: tuple[DragProxy | None, ...] = tuple(
            DragProxy(shared.handles[i], shared.latency_rings[i])
            if isinstance(spec, BrowserInput) else None for i, spec in enumerate(specs))
        first_browser = next((d for d in self.drags if d is not None), None)
        #: the first browser input's proxy; without a browser input, a proxy of input 0's
        #: handle that no input reads (code that feeds it unconditionally keeps working)
        self.drag: DragProxy = first_browser if first_browser is not None else \
            DragProxy(shared.handles[0], shared.latency_rings[0])
        self.stats = _StatsView(shared.stats, shared.window, self._send)
        config = ChildConfig(rate_hz, mass_kg, damping_n_s_per_m,
                              specs[0] if inputs is None else None,
                              record_every, (float(start_xy[0]), float(start_xy[1])),
                              snapshot_every, realtime, stamp_clock,
                              max_missed_per_trial, None if inputs is None else specs)
        self.proc = ctx.Process(target=child_main, name="station-loop", daemon=True,
                                args=(config, shared, cmd_r, res_w))
        self.proc.start()
        cmd_r.close()
        res_w.close()
        ready = self._res.poll(startup_timeout_s)
        if not ready:
            self.proc.kill()
            raise RuntimeError("the loop process did not start")
        ready_msg = self._res.recv()
        if isinstance(ready_msg, LoopFailed):
            self.proc.join(5)
            raise RuntimeError(f"the loop process failed to start: {ready_msg.error}")
        assert isinstance(ready_msg, LoopReady)  # the child's first message
        self.device = None
        #: what the operating system granted the loop (see station.loop.priority)
        self.scheduling: str = ready_msg.scheduling
        #: Python threads in the loop process: 1, the loop (it also reads the UDP device)
        self.python_threads: int = ready_msg.python_threads
        if any(isinstance(spec, DeviceSpec) for spec in specs):
            self.device = DeviceProxy(self._dev, ready_msg.port)
        self._reader = threading.Thread(target=self._read_results, name="loop-results",
                                        daemon=True)
        self._reader.start()

    # -- API used by the controller, the UI and the benchmarks ----------------------------
    def _send(self, message: Command) -> None:
        with self._lock:
            try:
                self._cmd.send(message)
            except (BrokenPipeError, OSError):
                pass  # the child is gone; stop() reports it

    def post(self, command: LoopCommand | str, *args) -> None:
        """Send a command to the loop: ``ARM`` (setup[, lane]) | ``ABORT`` [lane] |
        ``DISARM`` [lane] | ``SET_LANES`` (lanes) | ``PAUSE_RUNNER`` | ``RESUME_RUNNER``
        (see :class:`LoopCommand`; a plain string of the same value works too). ``ABORT``
        and ``DISARM`` without a lane act on every lane. Raises ValueError for an unknown
        command or lane."""
        command = LoopCommand(command)
        if command is LoopCommand.ARM:
            self.arm(*args)
        elif command is LoopCommand.SET_LANES:
            self.set_lanes(*args)
        elif command in (LoopCommand.ABORT, LoopCommand.DISARM) and args:
            self._send(PLAIN_COMMANDS[command](self._checked_lane(args[0])))
        else:
            self._send(PLAIN_COMMANDS[command](*args))

    def arm(self, setup, lane: int = 0) -> None:
        """Arm a trial on ``lane`` (ignored by the loop while that lane runs a trial, or
        when the lane is not in force: :attr:`arms_ignored` counts it)."""
        lane = self._checked_lane(lane)
        tag_id = self._next_tag
        self._next_tag += 1
        self._tags[tag_id] = setup.tag
        # the tag stays here: pickled, it would make the loop process import the
        # session engine (and with it pydantic, scipy, sqlite) in the middle of a step
        self._send(ArmTrial(dataclasses.replace(setup, tag=None), tag_id, lane))

    def abort(self, lane: int | None = None) -> None:
        """End the running trial of ``lane`` (None: of every lane) as aborted."""
        self._send(AbortTrial(None if lane is None else self._checked_lane(lane)))

    def disarm(self, lane: int | None = None) -> None:
        """Take back the armed, not yet started trial of ``lane`` (None: of every lane)."""
        self._send(DisarmTrial(None if lane is None else self._checked_lane(lane)))

    def set_lanes(self, lanes, wait_s: float = 0.5) -> bool:
        """Which inputs drive which point: ``((0,), (1,))`` two points, one participant
        each; ``((0, 1),)`` one point driven by both (coupled; input 0's force is
        ``fhx``/``fhy``, input 1's ``fh2x``/``fh2y``: a lane's inputs are taken in
        ascending order); ``((1,),)`` one point driven by participant B. 1 or 2 lanes, each
        input index valid and used at most once (ValueError otherwise).

        The loop applies the lanes at its next step if every lane in force is idle (no
        trial armed or running), else once they all are (a newer request replaces a
        waiting one); abort or disarm first to change them at once. Returns True once
        they are in force (read back from shared memory: :attr:`lanes`), False if they
        still wait after ``wait_s``."""
        lanes = self._checked_lanes(lanes)
        self._lane_request += 1
        request = self._lane_request
        self._send(SetLanes(lanes, request))
        end = time.monotonic() + wait_s
        while True:
            got = read_lanes(self._lanes_arr)
            if got is not None and got[1] >= request:
                return True
            if time.monotonic() >= end:
                return False
            time.sleep(0.002)

    @property
    def lanes(self) -> tuple[tuple[int, ...], ...]:
        """The lanes in force (published by the loop when it applies them)."""
        for _ in range(5):
            got = read_lanes(self._lanes_arr)
            if got is not None:
                self._last_lanes = got[0]
                break
        return self._last_lanes

    @property
    def lanes_pending(self) -> bool:
        """A :meth:`set_lanes` request waits for every lane to be idle."""
        got = read_lanes(self._lanes_arr)
        return got is not None and got[2] > got[1]

    def _checked_lane(self, lane) -> int:
        if isinstance(lane, bool) or not isinstance(lane, int) or \
                not 0 <= lane < len(self.input_specs):
            raise ValueError(f"lane {lane!r}: this loop has lanes 0.."
                             f"{len(self.input_specs) - 1}")
        return lane

    def _checked_lanes(self, lanes) -> tuple[tuple[int, ...], ...]:
        n = len(self.input_specs)
        try:
            lanes = tuple(tuple(lane) for lane in lanes)
        except TypeError:
            raise ValueError(f"lanes must be a tuple of tuples of input indices, e.g. "
                             f"((0,), (1,)) (got {lanes!r})") from None
        if not 1 <= len(lanes) <= MAX_LANES:
            raise ValueError(f"1 or {MAX_LANES} lanes (got {len(lanes)}: {lanes!r})")
        seen: set[int] = set()
        for k, lane in enumerate(lanes):
            if not lane:
                raise ValueError(f"lane {k} has no input: {lanes!r}")
            for i in lane:
                if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < n:
                    raise ValueError(f"lane {k}: {i!r} is not an input of this loop "
                                     f"(inputs 0..{n - 1}): {lanes!r}")
                if i in seen:
                    raise ValueError(f"input {i} is used more than once: {lanes!r}")
                seen.add(i)
        return tuple(tuple(sorted(lane)) for lane in lanes)

    def start(self) -> None:
        """Resume stepping after :meth:`pause_stepping` (the process runs from creation)."""
        self._send(ResumeRunner())

    def pause_stepping(self) -> None:
        """Stop stepping (the process stays; benchmarks use it to run a bare loop). The
        loop stops after the step that reads the command; this waits 20 ms for it."""
        self._send(PauseRunner())
        time.sleep(0.02)

    def stop(self, timeout: float = 5.0):
        self._send(StopLoop())
        self.proc.join(timeout)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(1.0)
        return self.stats

    @property
    def snapshot(self) -> Snapshot | None:
        """Lane 0's newest consistent snapshot (the previous one if the child is
        mid-write)."""
        for _ in range(5):
            snap = read_snapshot(self._snap, self._tags)
            if snap is not None:
                self._last_snapshot = snap
                return snap
        return self._last_snapshot

    def snapshot_of(self, lane: int) -> Snapshot | None:
        """The newest consistent snapshot of ``lane``'s point; None when the lane is not
        in force (or was never written)."""
        if lane == 0:
            return self.snapshot
        if not 0 <= lane < MAX_LANES or lane >= len(self.lanes):
            return None
        for _ in range(5):
            snap = read_snapshot(self._snaps[lane], self._tags)
            if snap is not None:
                self._last_snapshots[lane] = snap
                return snap
        return self._last_snapshots[lane]

    def _read_results(self) -> None:
        while True:
            try:
                message = self._res.recv()
            except (EOFError, OSError):
                return
            if isinstance(message, SampleChunk):
                tag_id, chunk = message.tag_id, message.samples
                self._chunks.setdefault(tag_id, []).extend(chunk)
                if message.stamps is not None:
                    self._chunk_stamps.setdefault(tag_id, []).extend(message.stamps)
                if message.seqs is not None:
                    self._chunk_seqs.setdefault(tag_id, []).extend(message.seqs)
                if message.lane == 0:
                    self._hand_samples(chunk, message.stamps)
            elif isinstance(message, TrialEnded):
                tag_id, done, n_samples = message.tag_id, message.done, message.n_samples
                if done.lane == 0:
                    self._hand_samples(done.samples, done.clock_s)
                if done.clock_s is not None:
                    done.clock_s = self._chunk_stamps.pop(tag_id, []) + list(done.clock_s)
                done.samples = self._chunks.pop(tag_id, []) + done.samples
                flat = self._chunk_seqs.pop(tag_id, [])
                if done.device_seq is not None:  # -1: no packet (null)
                    it = iter(flat + list(done.device_seq))
                    done.device_seq = [(None if a < 0 else a, None if b < 0 else b)
                                       for a, b in zip(it, it)]
                if len(done.samples) != n_samples:  # cannot happen with an intact pipe
                    # say so, and still hand the trial on: the reader must not die
                    print(f"station: trial samples lost in transfer from the loop process: "
                          f"{len(done.samples)} of {n_samples} arrived", file=sys.stderr)
                tag = self._tags.pop(tag_id, None)
                if tag is not None:
                    done.setup = dataclasses.replace(done.setup, tag=tag)
                self.on_trial(done)
            elif isinstance(message, ArmIgnored):  # its tag is not needed any more
                self._tags.pop(message.tag_id, None)
                self.arms_ignored += 1

    def _hand_samples(self, samples, stamps) -> None:
        if self.on_samples is None or not samples:
            return
        try:
            self.on_samples(samples, stamps)
        except Exception as err:  # a failing consumer must not stop the trials' delivery
            print(f"station: the sample consumer failed: {type(err).__name__}: {err}",
                  file=sys.stderr)

