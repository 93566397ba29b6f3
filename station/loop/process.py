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
* a result pipe (child -> parent: the samples of each running trial in chunks of
  :data:`SAMPLE_CHUNK`, each with its samples' step times when ``stamp_clock``, then the
  finished trial), read by a parent thread that calls ``on_samples`` per chunk of lane 0
  (the LSL outlet pushes from there, never from the loop) and ``on_trial``;
* shared memory (``multiprocessing.RawArray`` of doubles, no locks): each lane's snapshot
  of its point, the loop's lateness window (written every step; the parent takes the
  percentiles) and counters (every 50 steps), the lanes in force, each browser input's
  handle position (parent -> child), its drag-to-force latencies and the external
  device's status (child -> parent), each laid out by one IntEnum of
  :mod:`station.loop.shared` that the writer and the reader both index with. A reader can
  see a half-written snapshot at worst one step old; a sequence counter written last lets
  it retry.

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

Inputs and lanes. A loop has one or two inputs (participant slots 0 = A and 1 = B), built
inside the child from specs: ``("browser",)``, ``("simulated", traits, seed)``,
``("device", DeviceSpec)`` (or ``("device", host, port)``); ``input_spec`` for one,
``inputs=(spec_a, spec_b)`` for two. Device inputs share one UDP socket and link
(:class:`~station.loop.udp_input.UdpDeviceLink`); with ``inputs=`` a device input's slot
is its input index. A device spec may carry a socket the parent bound (``station serve``
binds the device port at start-up): the spawned child gets a duplicate of its descriptor.

A *lane* is one :class:`~station.loop.core.StationCore` (one point, its plant and trial
logic; :class:`_Lane`) driven by one input, or by both coupled (F = F_h1 + F_h2: the core
records input 0's force in ``fhx``/``fhy`` and input 1's in ``fh2x``/``fh2y``). At most two
lanes run in the one loop, at the start ``((0,),)`` with one input and ``((0,), (1,))``
with two; :meth:`LoopProcess.set_lanes` changes them. Lane k always has plant k, so a
point keeps its position across changes; the core of no lane is not stepped. A change is
applied at the start of a step once every lane in force is idle (no trial armed or
running), else it waits (``LanesField.PENDING``) until they all are; the lanes in force
are published in shared memory (:attr:`LoopProcess.lanes`). With one lane the runner's
step is :meth:`_LoopChild.step` (the one-lane path: no loop over lanes), with two
:meth:`_LoopChild.step_lanes`; a change of their number ends the runner's slice so the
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
methods as the in-process inputs. The child's side is one object, :class:`_LoopChild`.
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
from station.loop.shared import (DEVICE_KIND_CODES, DEVICE_SLOTS, MAX_INPUTS, MAX_LANES,
                                 N_DEVICE, SNAPSHOT_BODY, DeviceField, DeviceSlotField,
                                 HandleField, LanesField, LatencyField, Snapshot,
                                 SnapshotField, StatsField, device_slot_index, lane_inputs,
                                 lane_mask)
from station.vocabulary import PHASE_CODES, PHASES, Phase, TrialAbortReason

# -- shared-memory sizes (the layouts are the IntEnums of station.loop.shared) ----------
N_SNAP = len(SnapshotField)
N_STATS = len(StatsField)
N_HANDLE = len(HandleField)
N_LANES = len(LanesField)
N_DEV = N_DEVICE
N_LAT = 1024  # drag-to-force latency ring
STATS_WINDOW_S = 10.0  # the lateness window the percentiles are taken over
STATS_EVERY = 50  # steps between publications of the lateness counters
DEVICE_EVERY = 10  # steps between publications of the device's counters (~2 us each)
GC_EVERY = 100  # steps between collections of the young generation
SAMPLE_CHUNK = 500  # samples per message while a trial runs (~65 kB pickled, ~0.2 ms to pickle)
_REACH, _DWELL = Phase.REACH.value, Phase.DWELL.value  # plain strings for the hot path
DEVICE_STALE = TrialAbortReason.DEVICE_STALE.value
DEVICE_OVER_LIMIT = TrialAbortReason.DEVICE_OVER_LIMIT.value
_PHASE_CODE = dict(PHASE_CODES)  # a stale episode's phase in the device status
_PHASE_NAME = {c: p for p, c in PHASE_CODES.items()}
MISSED_DEADLINES = TrialAbortReason.MISSED_DEADLINES.value
INPUT_KINDS = ("browser", "simulated", "device")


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




@dataclass(frozen=True)
class DeviceSpec:
    """An external device input of a loop process (``("device", spec)``).

    ``sock``: a socket bound by the parent (``station serve`` binds the port at start-up,
    :func:`station.loop.udp_input.open_socket`); the spawned child receives a duplicate of
    its descriptor and reads it. Without one the child binds ``host:port`` itself.
    ``sock_b`` / ``port_b``: participant B's own port (bound by the parent, or a port for
    the child to bind; None: none), whose packets are all slot 1's. Two device inputs
    share one link: they must name the same ``host``, ``port``, ``sock``, ``sock_b`` and
    ``port_b``, and the link's limits (``max_force_n``, ``max_position_m``,
    ``stale_after_s``) are the first device input's."""

    host: str = "127.0.0.1"
    port: int = 9870
    sock: object = None
    sock_b: object = None
    port_b: int | None = None
    max_force_n: float = 200.0
    max_position_m: float = 2.0
    stale_after_s: float = 0.05
    #: a reach-phase gap longer than this aborts the trial (protocol device.max_gap_s)
    max_gap_s: float = float("inf")
    #: the slots the session uses with one ``input_spec`` (packets for another slot are
    #: counted ``wrong_slot``); with ``inputs=`` the slots in use are the device inputs'
    #: indices and this is not read
    slots: tuple[int, ...] = (0,)
    #: the task area (x_min, y_min, x_max, y_max) [m] the virtual wall keeps the point in
    #: outside trials; None: no wall
    area_m: tuple[float, float, float, float] | None = None


def _device_spec(spec: tuple) -> DeviceSpec:
    """The DeviceSpec of ``("device", DeviceSpec)`` or ``("device", host, port)``."""
    return spec[1] if len(spec) == 2 else DeviceSpec(host=spec[1], port=spec[2])


def _checked_inputs(input_spec, inputs) -> tuple[tuple, ...]:
    """The loop's input specs by input index (one or two), device specs as
    ``("device", DeviceSpec)``; ValueError for what the child could not build."""
    specs = (input_spec,) if inputs is None else tuple(inputs)
    if not 1 <= len(specs) <= MAX_INPUTS:
        raise ValueError(f"a loop has 1 or {MAX_INPUTS} inputs (got {len(specs)})")
    out = []
    for i, spec in enumerate(specs):
        if not isinstance(spec, tuple) or not spec or spec[0] not in INPUT_KINDS:
            raise ValueError(f"input {i}: unknown input spec {spec!r} (kinds: "
                             f"{', '.join(INPUT_KINDS)})")
        out.append(("device", _device_spec(spec)) if spec[0] == "device" else spec)
    devices = [s[1] for s in out if s[0] == "device"]
    if len(devices) == 2:
        a, b = devices
        if (a.host, a.port, a.port_b) != (b.host, b.port, b.port_b) or a.sock is not b.sock \
                or a.sock_b is not b.sock_b:
            raise ValueError("the two device inputs share one link: give both the same "
                             "host, port, sock, sock_b and port_b")
    return tuple(out)


@dataclass(frozen=True)
class _ChildConfig:
    """What the loop process is built from (pickled to the ``spawn`` child)."""

    rate_hz: int
    mass_kg: float
    damping_n_s_per_m: float
    #: the one input's spec: ``("browser",)``, ``("simulated", traits, seed)``,
    #: ``("device", DeviceSpec)`` or ``("device", host, port)``; None with ``inputs``
    input_spec: tuple | None
    record_every: int
    start_xy: tuple[float, float]
    snapshot_every: int
    realtime: bool
    #: stamp each recorded sample with the station clock (time.monotonic()) of its step
    stamp_clock: bool = True
    #: a trial that has missed this many deadlines ends aborted (protocol
    #: loop.max_missed_per_trial); None: no limit
    max_missed_per_trial: int | None = None
    #: the specs of the inputs by index (participant slot), when built with ``inputs=``
    inputs: tuple | None = None

    @property
    def input_specs(self) -> tuple:
        return self.inputs if self.inputs is not None else (self.input_spec,)


@dataclass(frozen=True)
class _SharedArrays:
    """The shared memory of one loop process (layouts in :mod:`station.loop.shared`); the
    per-lane and per-input arrays are allocated for :data:`MAX_LANES` lanes and
    :data:`MAX_INPUTS` inputs (a few kB)."""

    snapshots: tuple  # per lane: N_SNAP doubles, SnapshotField
    stats: object  # N_STATS doubles, StatsField
    window: object  # the lateness window [s], STATS_WINDOW_S * rate_hz doubles
    handles: tuple  # per input: N_HANDLE doubles, HandleField (read by a browser input)
    latency_rings: tuple  # per input: 1 + N_LAT doubles, LatencyField
    device: object  # N_DEV doubles, DeviceField
    lanes: object  # N_LANES doubles, LanesField

    @property
    def snapshot(self):
        """Lane 0's snapshot array."""
        return self.snapshots[0]

    @property
    def handle(self):
        """Input 0's handle array."""
        return self.handles[0]

    @property
    def latencies(self):
        """Input 0's latency ring."""
        return self.latency_rings[0]

    @classmethod
    def allocate(cls, ctx, rate_hz: int, start_xy) -> _SharedArrays:
        arrays = cls(tuple(ctx.RawArray("d", N_SNAP) for _ in range(MAX_LANES)),
                     ctx.RawArray("d", N_STATS),
                     ctx.RawArray("d", max(1, int(round(STATS_WINDOW_S * rate_hz)))),
                     tuple(ctx.RawArray("d", N_HANDLE) for _ in range(MAX_INPUTS)),
                     tuple(ctx.RawArray("d", 1 + N_LAT) for _ in range(MAX_INPUTS)),
                     ctx.RawArray("d", N_DEV), ctx.RawArray("d", N_LANES))
        for h in arrays.handles:
            h[HandleField.X], h[HandleField.Y] = start_xy[0], start_xy[1]
            h[HandleField.ARRIVED_S] = -1.0  # no drag yet
        d = arrays.device
        d[DeviceField.STALE_AFTER_S] = 0.05
        for slot in range(DEVICE_SLOTS):  # no packet yet: stale
            for field in (DeviceSlotField.LAST_PACKET_CLOCK_S, DeviceSlotField.LAST_SEQ,
                          DeviceSlotField.EPISODE_START_S, DeviceSlotField.EPISODE_END_S,
                          DeviceSlotField.EPISODE_PHASE):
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


def read_lanes(arr) -> tuple[tuple[tuple[int, ...], ...], int, int] | None:
    """The lanes in the shared array ``arr`` (LanesField layout) with the ids of the
    request in force and of a deferred one, if consistent and ever written, else None."""
    seq = arr[LanesField.SEQ]
    vals = arr[:]
    if vals[LanesField.SEQ] != seq or seq <= 0:
        return None
    count = int(vals[LanesField.COUNT])
    lanes = tuple(lane_inputs(vals[LanesField.LANE_0 + k]) for k in range(count))
    return lanes, int(vals[LanesField.APPLIED]), int(vals[LanesField.PENDING])


def _publish_lanes(arr, lanes, applied: int, pending: int) -> None:
    """The lanes in force into shared memory (LanesField layout, SEQ last)."""
    seq = arr[LanesField.SEQ] + 1.0
    arr[LanesField.SEQ] = -seq  # writing
    masks = [lane_mask(inputs) for inputs in lanes] + [0.0] * (MAX_LANES - len(lanes))
    arr[LanesField.APPLIED:] = (float(applied), float(pending), float(len(lanes)), *masks)
    arr[LanesField.SEQ] = seq


class LoopProcess:
    """Parent side of the loop process: commands in, snapshots, statistics and finished
    trials out.

    ``input_spec``: the one input's spec; ``inputs=(spec_a, spec_b)``: one spec per
    participant slot (``input_spec`` may then be None). ``on_trial(done)`` is called on the
    results thread for the finished trials of every lane, in the order they ended
    (``done.lane``). ``on_samples`` sees lane 0's samples only."""

    def __init__(self, rate_hz: int, mass_kg: float, damping_n_s_per_m: float,
                 input_spec: tuple | None, on_trial, *, record_every: int = 1,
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
        #: the input specs by input index (participant slot)
        self.input_specs: tuple[tuple, ...] = specs
        shared = _SharedArrays.allocate(ctx, rate_hz, start_xy)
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
        self._last_lanes = ((0,),) if len(specs) == 1 else ((0,), (1,))
        self._next_tag = 1
        self._lane_request = 0  # the id of the last set_lanes request sent
        #: ARM commands the child ignored (the lane ran a trial, or was not in force)
        self.arms_ignored = 0
        self._lock = threading.Lock()
        #: per input: the browser handle's proxy (None for another kind of input)
        self.drags: tuple[DragProxy | None, ...] = tuple(
            DragProxy(shared.handles[i], shared.latency_rings[i]) if spec[0] == "browser"
            else None for i, spec in enumerate(specs))
        first_browser = next((d for d in self.drags if d is not None), None)
        #: the first browser input's proxy; without a browser input, a proxy of input 0's
        #: handle that no input reads (code that feeds it unconditionally keeps working)
        self.drag: DragProxy = first_browser if first_browser is not None else \
            DragProxy(shared.handles[0], shared.latency_rings[0])
        self.stats = _StatsView(shared.stats, shared.window, self._send)
        config = _ChildConfig(rate_hz, mass_kg, damping_n_s_per_m,
                              specs[0] if inputs is None else None,
                              record_every, (float(start_xy[0]), float(start_xy[1])),
                              snapshot_every, realtime, stamp_clock,
                              max_missed_per_trial, None if inputs is None else specs)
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
        if any(spec[0] == "device" for spec in specs):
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
            self._send((command, self._checked_lane(args[0])))
        else:
            self._send((command, *args))

    def arm(self, setup, lane: int = 0) -> None:
        """Arm a trial on ``lane`` (ignored by the loop while that lane runs a trial, or
        when the lane is not in force: :attr:`arms_ignored` counts it)."""
        lane = self._checked_lane(lane)
        tag_id = self._next_tag
        self._next_tag += 1
        self._tags[tag_id] = setup.tag
        # the tag stays here: pickled, it would make the loop process import the
        # session engine (and with it pydantic, scipy, sqlite) in the middle of a step
        message = (LoopCommand.ARM, _with_tag(setup, None), tag_id)
        self._send(message if lane == 0 else message + (lane,))

    def abort(self, lane: int | None = None) -> None:
        """End the running trial of ``lane`` (None: of every lane) as aborted."""
        self._send((LoopCommand.ABORT,) if lane is None else
                   (LoopCommand.ABORT, self._checked_lane(lane)))

    def disarm(self, lane: int | None = None) -> None:
        """Take back the armed, not yet started trial of ``lane`` (None: of every lane)."""
        self._send((LoopCommand.DISARM,) if lane is None else
                   (LoopCommand.DISARM, self._checked_lane(lane)))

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
        self._send((LoopCommand.SET_LANES, lanes, request))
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
                kind, payload = self._res.recv()
            except (EOFError, OSError):
                return
            if kind == "samples":
                tag_id, chunk, stamps, lane, seqs = payload
                self._chunks.setdefault(tag_id, []).extend(chunk)
                if stamps is not None:
                    self._chunk_stamps.setdefault(tag_id, []).extend(stamps)
                if seqs is not None:
                    self._chunk_seqs.setdefault(tag_id, []).extend(seqs)
                if lane == 0:
                    self._hand_samples(chunk, stamps)
            elif kind == "trial":
                tag_id, done, n_samples = payload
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
                    done.setup = _with_tag(done.setup, tag)
                self.on_trial(done)
            elif kind == "ignored":  # an ARM the loop did not take: its tag is not needed
                self._tags.pop(payload[0], None)
                self.arms_ignored += 1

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


class _Lane:
    """One lane of the loop child: a StationCore (one point: plant, trial logic), the
    inputs that drive it (set by :meth:`_LoopChild._apply_lanes`), its snapshot array and
    the transfer of its running trial (samples in chunks, their step times, its tag).

    :meth:`advance` is the lane's part of a step (the hot path: what it needs is bound to
    attributes once), called by both :meth:`_LoopChild.step` (one lane) and
    :meth:`_LoopChild.step_lanes` (two)."""

    def __init__(self, index: int, core, snap, *, stamping: bool, snapshot_every: int,
                 dumps, phase_codes: dict):
        self.index = index
        self.core = core
        self.snap = snap
        self.inputs: tuple[int, ...] = ()  # the input indices driving the lane
        self.tag_id = 0  # the parent's id of the armed trial's tag (0: none)
        self.overrun = False  # the running trial reached max_missed (set in _note_missed)
        # the lane's device inputs (its first one's record goes with each trial) and
        # their replies (bound publish_core); None: none
        self.device = self.device2 = None
        self.publish_reply = self.publish_reply2 = None
        # the device inputs behind the core's inputs 0 and 1 (None: not a device), whose
        # used_seq each recorded sample keeps (samples.device_seq, device2_seq), in seqs:
        # two per sample, -1 for none
        self.seq_src = self.seq_src2 = None
        self.seqs = array("q")
        # samples go to the parent in chunks while the trial runs: a whole trial's
        # samples in one message (~400 kB) would block in send() until the parent, busy
        # with the UI, read the pipe (measured: 3-20 ms stalls of the loop at every
        # trial's end). sent_list is the trial's sample list, sent_upto how many went.
        self.sent_list: list | None = None
        self.sent_upto = 0
        # the station clock at the step of each sample of sent_list (stamp_clock only):
        # one clock read per step, an array append per recorded sample
        self.stamping = stamping
        self.stamps = array("d")
        self.snapshot_every = snapshot_every
        self.dumps = dumps  # what Connection.send does; recv() reads it
        self.phase_codes = phase_codes
        self.put = None  # the result writer's put (bound when the loop runs)

    def advance(self, now: float, n: int):
        """Step the lane's core; stream its trial's samples, reply to its devices, write
        its snapshot and send its trial if one ended (returned, else None)."""
        core = self.core
        done = core.step()
        if self.overrun:  # checked where deadlines are missed, not on every step
            self.overrun = False
            if done is None and core.mode == "trial":
                done = core.abort()  # the machine cannot keep the loop's time for this trial
                done.abort_reason = MISSED_DEADLINES
        device = self.device
        if device is not None:
            device2 = self.device2
            if done is None and (device.over_limit_exceeded or (
                    device2 is not None and device2.over_limit_exceeded)):
                # only forces over the limit came for longer than the stale limit
                done = core.abort()
                done.abort_reason = DEVICE_OVER_LIMIT
            elif done is None and (device.gap_exceeded or (
                    device2 is not None and device2.gap_exceeded)):
                # a device went silent in the reach phase for longer than max_gap_s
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
                if device is not None:  # sample 0 (target onset): no force acted yet
                    self.seqs = array("q", (-1, -1) * len(samples))
            else:
                if self.stamping:
                    self._stamp(samples, now)
                if device is not None:
                    self._keep_seq(samples)
                if len(samples) - self.sent_upto >= SAMPLE_CHUNK:
                    self._send_chunk(samples)
        elif done.samples is self.sent_list:  # the trial's last sample
            if self.stamping:
                self._stamp(done.samples, now)
            if device is not None:
                self._keep_seq(done.samples)
        publish_reply = self.publish_reply
        if publish_reply is not None:
            publish_reply(core)
            if self.publish_reply2 is not None:
                self.publish_reply2(core)
        if n % self.snapshot_every == 0 or done is not None:
            self.write_snapshot(n)
        if done is not None:
            self.send_trial(done)
        return done

    def write_snapshot(self, n: int) -> None:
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
            float(n))
        snap[SnapshotField.SEQ] = seq

    def _stamp(self, samples: list, now: float) -> None:
        """Stamp the samples this step recorded (none or one)."""
        stamps = self.stamps
        while len(stamps) < len(samples):
            stamps.append(now)

    def _keep_seq(self, samples: list) -> None:
        """The packets behind the forces of the samples this step recorded (none or one)."""
        seqs = self.seqs
        a, b = self.seq_src, self.seq_src2
        while len(seqs) < 2 * len(samples):
            s1 = None if a is None else a.used_seq
            s2 = None if b is None else b.used_seq
            seqs.append(-1 if s1 is None else s1)
            seqs.append(-1 if s2 is None else s2)

    def _send_chunk(self, samples: list) -> None:
        upto = self.sent_upto
        end = upto + SAMPLE_CHUNK
        stamps = self.stamps[upto:end] if self.stamping else None
        seqs = self.seqs[2 * upto:2 * end] if self.device is not None else None
        self.put(self.dumps(("samples", (self.tag_id, samples[upto:end], stamps,
                                         self.index, seqs))))
        self.sent_upto = end

    def send_trial(self, done) -> None:
        """The finished trial (what its chunks did not carry) to the parent."""
        done.lane = self.index
        done.stamp_wall_end(time.time(), self.core.dt)
        n_samples = len(done.samples)
        if done.samples is self.sent_list:
            if self.stamping:
                done.clock_s = self.stamps[self.sent_upto:]
            if self.device is not None:
                done.device_seq = self.seqs[2 * self.sent_upto:]  # flat; paired by the parent
            done.samples = done.samples[self.sent_upto:]  # the rest went in chunks
        self.sent_list, self.sent_upto = None, 0
        self.put(self.dumps(("trial", (self.tag_id, done, n_samples))))
        self.tag_id = 0


class _LoopChild:
    """The loop process's one thread: the lanes' cores on a fixed-rate runner, fed by the
    command pipe, publishing to shared memory and writing finished trials to the result
    pipe.

    :meth:`step` (one lane) and :meth:`step_lanes` (two) are the runner's step (the hot
    path: everything they need is bound to attributes here, once). :meth:`run` runs the
    runner in slices of 0.5 s; a pause or a stop command ends the current slice at once
    (``FixedRateRunner.request_stop``), and while paused :meth:`_rest` keeps the pipes and
    the device socket drained. ``core`` is lane 0's core.
    """

    def __init__(self, config: _ChildConfig, shared: _SharedArrays, cmd, res):
        from multiprocessing.reduction import ForkingPickler

        from station.loop.core import StationCore
        from station.loop.runner import FixedRateRunner, LatenessStats
        from station.model.plant import PointMass

        self.inputs, self.devices, self.link = _build_inputs(config, shared)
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
            _Lane(k, core, shared.snapshots[k], stamping=config.stamp_clock,
                  snapshot_every=config.snapshot_every, dumps=ForkingPickler.dumps,
                  phase_codes=phase_codes) for k, core in enumerate(self.cores))
        self.lanes: tuple[_Lane, ...] = ()  # in force
        self.pending_lanes: tuple | None = None  # (lanes, request id) waiting for idle
        self.applied_request = 0
        self.poll_device = self.link.poll if self.link is not None else None
        self.handlers = {LoopCommand.ARM: self._arm, LoopCommand.ABORT: self._abort,
                         LoopCommand.DISARM: self._disarm,
                         LoopCommand.SET_LANES: self._set_lanes,
                         LoopCommand.RESET_STATS: self._reset_stats,
                         LoopCommand.PAUSE_RUNNER: self._pause,
                         LoopCommand.RESUME_RUNNER: self._resume, LoopCommand.STOP: self._stop}
        self.dumps = ForkingPickler.dumps
        self.step_fn = self.step  # the runner's step: step (one lane) or step_lanes
        self.runner = FixedRateRunner(
            self.step, config.rate_hz, on_missed=self._note_missed,
            stats=LatenessStats(len(shared.window), buffer=shared.window))
        self._apply_lanes(((0,),) if len(self.inputs) == 1 else ((0,), (1,)), 0)
        self.writer: _ResultWriter | None = None  # made in run(), after "ready"
        self.gc_pacer: _GcPacer | None = None

    # -- running --------------------------------------------------------------------------
    def run(self, scheduling: str) -> None:
        self.write_snapshot()
        device = self.device
        self.res.send(("ready", {"port": device.port if device is not None else 0,
                                 "scheduling": scheduling,
                                 "python_threads": threading.active_count()}))
        self.use_writer(_ResultWriter(self.res))
        self.gc_pacer = _GcPacer(GC_EVERY)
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

    def use_writer(self, writer: _ResultWriter) -> None:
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
        0's :meth:`_Lane.advance`, then the loop's own publications."""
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
            _publish_stats(self.runner.stats, self.stats_arr)
        device = self.device
        if device is not None and n % DEVICE_EVERY == 0:
            _publish_device(device, self.dev_arr, self._other_devices)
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
            _publish_stats(self.runner.stats, self.stats_arr)
        device = self.device
        if device is not None and n % DEVICE_EVERY == 0:
            _publish_device(device, self.dev_arr, self._other_devices)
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
                        partner = srcs[other] = _ForceRecorder(srcs[other])
                    device.partner = partner
            lane.core.inputs = srcs
            _share_effort([self.inputs[i] for i in members])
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
        _publish_lanes(self.lanes_arr, lanes, request_id,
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

    def _set_lanes(self, lanes: tuple, request_id: int) -> None:
        self.pending_lanes = (lanes, request_id)
        _publish_lanes(self.lanes_arr, tuple(lane.inputs for lane in self.lanes),
                       self.applied_request, request_id)
        self._apply_pending()

    def _lanes_of(self, lane: int | None) -> tuple[_Lane, ...]:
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

    def _finish_now(self, lane: _Lane, done) -> None:
        """A trial a command ended (abort): out at once, with the lane's device record."""
        if lane.device is not None:
            done.device = lane.device.trial_record
        lane.write_snapshot(self.n)
        lane.send_trial(done)

    # -- commands ---------------------------------------------------------------------------
    def _handle(self, message: tuple) -> None:
        """Run one command."""
        self.handlers[message[0]](*message[1:])

    def _arm(self, setup, tag_id: int, lane: int = 0) -> None:
        if lane < len(self.lanes) and self.lanes[lane].core.mode != "trial":
            target = self.lanes[lane]
            target.tag_id = tag_id
            target.core.arm(setup)
        else:  # the parent forgets the tag
            self.writer.put(self.dumps(("ignored", (tag_id, lane))))

    def _abort(self, lane: int | None = None) -> None:
        for target in self._lanes_of(lane):
            done = target.core.abort()
            if done is not None:
                self._finish_now(target, done)
        self._apply_pending()

    def _disarm(self, lane: int | None = None) -> None:
        for target in self._lanes_of(lane):
            target.core.disarm()
        self._apply_pending()

    def _reset_stats(self, reset_seq: float) -> None:
        self.runner.stats.reset()
        _publish_stats(self.runner.stats, self.stats_arr)
        self.stats_arr[StatsField.RESET_SEQ] = reset_seq  # the parent waits for this

    def _pause(self) -> None:
        self.running = False
        self.runner.request_stop()  # now, not at the end of the runner's 0.5 s slice

    def _resume(self) -> None:
        self.running = True
        self.runner.forget_grid()  # the pause was deliberate: no missed deadlines for it

    def _stop(self) -> None:
        self.stopping = True
        self.runner.request_stop()


def _build_inputs(config: _ChildConfig, shared: _SharedArrays):
    """The inputs from their specs: (inputs by index, the device input or None by index,
    the UDP link the device inputs share or None)."""
    specs = config.input_specs
    inputs, devices = [], []
    link = None
    device_specs = [(i, _device_spec(s)) for i, s in enumerate(specs) if s[0] == "device"]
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
        kind = spec[0]
        device = None
        if kind == "browser":
            src = _SharedDragInput(shared.handles[i], shared.latency_rings[i])
        elif kind == "simulated":
            from station.model.participant import SimulatedParticipant

            _, traits, seed = spec
            src = SimulatedParticipant(traits, seed=seed, mass_kg=config.mass_kg,
                                       damping_n_s_per_m=config.damping_n_s_per_m)
            src.set_rest(*config.start_xy)
        elif kind == "device":
            ds = _device_spec(spec)
            src = device = UdpForceInput(
                slot=0 if config.inputs is None else i, link=link,
                stale_after_s=ds.stale_after_s, max_force_n=ds.max_force_n,
                max_position_m=ds.max_position_m, max_gap_s=ds.max_gap_s, area_m=ds.area_m)
        else:
            raise ValueError(f"unknown input spec {spec!r}")
        inputs.append(src)
        devices.append(device)
    return inputs, devices, link


def _share_effort(drivers: list) -> None:
    """The simulated participants driving one point take their share of the effort: alone
    all of it; two simulated partners by strength (:func:`~station.model.participant.
    dyad_effort_shares`, as in `station simulate`); a simulated partner of a person half
    (the person's strength is unknown), so a coupled point is not pushed twice as hard."""
    simulated = [d for d in drivers if hasattr(d, "effort_share") and hasattr(d, "traits")]
    if not simulated:
        return
    if len(drivers) == 1:
        shares = (1.0,)
    elif len(simulated) == 2:
        from station.model.participant import dyad_effort_shares

        shares = dyad_effort_shares([d.traits.strength for d in simulated])
    else:
        shares = (0.5,)
    for d, share in zip(simulated, shares):
        d.effort_share = float(share)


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



def _publish_device(device, arr, others=()) -> None:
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
    _publish_episodes(device, arr)
    for other in others:
        _publish_episodes(other, arr)


def _publish_episodes(device, arr) -> None:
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


class _ForceRecorder:
    """An input whose last force is kept (``last_force``, as a device input keeps its
    own): the partner of a device on a coupled lane, for the device's version-3 reply.
    Only on such a lane: it adds a call to each step of the input it wraps."""

    def __init__(self, inner):
        self.inner = inner
        self.last_force = (0.0, 0.0)

    def force(self, t, dt, phase, x, y, vx, vy):
        f = self.last_force = self.inner.force(t, dt, phase, x, y, vx, vy)
        return f

    def begin_trial(self, *args) -> None:
        self.inner.begin_trial(*args)

    def end_trial(self) -> None:
        self.inner.end_trial()

    def __getattr__(self, name):  # set_rest, where the input has it (hasattr works)
        return getattr(self.inner, name)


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
