"""The live loop in its own process: the 1 kHz plant + controller never share a GIL with the UI.

Measured on this 2-vCPU machine: with the loop as a thread of the server process, every
millisecond the UI thread or viser's event loop holds the GIL is a millisecond the loop can
be late, and with two browsers connected the loop missed ~3x the deadlines of a bare loop.
So :class:`LoopProcess` runs :class:`~station.loop.core.StationCore` on a
:class:`~station.loop.runner.FixedRateRunner` in a child process (``spawn``) and talks to it
only through

* a command pipe (parent -> child: arm, abort, disarm, reset_stats, stop), drained at the
  start of a step with a non-blocking ``poll()``;
* a result pipe (child -> parent: the samples of the running trial in chunks of
  :data:`SAMPLE_CHUNK`, then the finished trial), read by a parent
  thread that calls ``on_trial``;
* shared memory (``multiprocessing.RawArray`` of doubles, no locks): the point's snapshot,
  the loop's lateness window (written every step; the parent takes the percentiles) and
  counters (every 50 steps), the browser handle position (parent -> child), the
  drag-to-force latencies and the external device's status (child -> parent). A reader can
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

Inputs are built inside the child from specs: ``("browser",)``, ``("simulated", traits,
seed)``, ``("device", host, port)``. The parent-side :class:`DragProxy` and
:class:`DeviceProxy` give the UI the same methods as the in-process inputs.
"""

from __future__ import annotations

import gc
import multiprocessing as mp
import os
import struct
import sys
import threading
import time

import numpy as np

from station.loop.live import Snapshot
from station.loop.runner import window_percentile_ms

# -- shared-memory layout -------------------------------------------------------------
PHASES = ("idle", "hold", "reach", "dwell", "return", "done")
_S = dict(seq=0, wall=1, x=2, y=3, vx=4, vy=5, phase=6, t=7, ref_x=8, ref_y=9, fhx=10, fhy=11,
          frx=12, fry=13, tag=14, steps=15)
N_SNAP = 16
_T = dict(steps=0, missed=1, missed_events=2, max=3, late_half=4, window=5, reset_seq=6)
N_STATS = 8
STATS_WINDOW_S = 10.0  # the lateness window the percentiles are taken over
STATS_EVERY = 50  # steps between publications of the lateness counters
GC_EVERY = 100  # steps between collections of the young generation
N_LAT = 1024  # drag-to-force latency ring
SAMPLE_CHUNK = 500  # samples per message while a trial runs (~65 kB pickled, ~0.2 ms to pickle)
N_DEV = 10  # device status: rate, age, malformed, received, stale, port, out_of_order, kind, last_seq, valid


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
        steps, missed = int(a[_T["steps"]]), int(a[_T["missed"]])
        return {"steps": steps, "missed": missed, "missed_events": int(a[_T["missed_events"]]),
                "miss_rate": missed / (steps + missed) if steps + missed else 0.0,
                "p50_ms": window_percentile_ms(values, filled, 50),
                "p99_ms": window_percentile_ms(values, filled, 99),
                "max_ms": a[_T["max"]] * 1e3,
                "late_over_half_ms_fraction": a[_T["late_half"]] / steps if steps else 0.0}

    def window_values_s(self) -> np.ndarray:
        """A copy of the lateness values in the window [s] (not in time order), e.g. to
        pool the percentiles of several segments."""
        filled = int(self._a[_T["window"]])
        return np.array(np.frombuffer(self._window, dtype=np.float64)[:filled])

    def reset(self, timeout_s: float = 2.0) -> None:
        """Restart the statistics window; returns once the loop has done so."""
        target = self._a[_T["reset_seq"]] + 1.0
        self._send(("reset_stats", target))
        end = time.monotonic() + timeout_s
        while self._a[_T["reset_seq"]] < target and time.monotonic() < end:
            time.sleep(0.002)


class DragProxy:
    """The browser handle as the UI sees it: ``set_handle`` writes shared memory."""

    def __init__(self, handle_arr, lat_arr):
        self._h, self._lat = handle_arr, lat_arr

    def set_handle(self, x: float, y: float, arrived_s: float | None = None) -> None:
        h = self._h
        h[0], h[1] = float(x), float(y)
        h[2] = time.monotonic() if arrived_s is None else float(arrived_s)  # written last

    @property
    def latencies_s(self) -> list[float]:
        n = int(self._lat[0])
        vals = list(self._lat[1:1 + min(n, N_LAT)])
        return vals

    def clear_latencies(self) -> None:
        self._lat[0] = 0.0


class DeviceProxy:
    """The external device's status (``UdpForceInput.status()`` published by the child)."""

    def __init__(self, arr, port: int):
        self._a, self.port = arr, port

    def status(self) -> dict:
        a = self._a
        age = a[1]
        return {"packet_rate_hz": a[0], "last_packet_age_s": None if age < 0 else age,
                "malformed": int(a[2]), "received": int(a[3]), "stale": bool(a[4]),
                "port": int(a[5]), "out_of_order": int(a[6]),
                "kind": {1: "force", 2: "position"}.get(int(a[7])),
                "last_seq": None if a[8] < 0 else int(a[8])}


class LoopProcess:
    """Parent side: same role as :class:`~station.loop.live.LiveLoop`, across a process."""

    def __init__(self, rate_hz: int, mass_kg: float, damping_n_s_per_m: float, input_spec: tuple,
                 on_trial, *, record_every: int = 1, start_xy=(0.0, 0.0), snapshot_every: int = 4,
                 startup_timeout_s: float = 30.0, realtime: bool = True):
        ctx = mp.get_context("spawn")
        self.rate_hz = rate_hz
        self.on_trial = on_trial
        self._snap = ctx.RawArray("d", N_SNAP)
        self._stats = ctx.RawArray("d", N_STATS)
        self._window = ctx.RawArray("d", max(1, int(round(STATS_WINDOW_S * rate_hz))))
        self._handle = ctx.RawArray("d", 3)
        self._lat = ctx.RawArray("d", 1 + N_LAT)
        self._dev = ctx.RawArray("d", N_DEV)
        self._handle[0], self._handle[1], self._handle[2] = start_xy[0], start_xy[1], -1.0
        self._dev[1], self._dev[4], self._dev[8] = -1.0, 1.0, -1.0  # no packet yet: stale
        cmd_r, self._cmd = ctx.Pipe(duplex=False)
        self._res, res_w = ctx.Pipe(duplex=False)
        self._tags: dict[int, object] = {}
        self._chunks: dict[int, list] = {}  # samples of running trials, as they arrive
        self._last_snapshot: Snapshot | None = None
        self._next_tag = 1
        self._lock = threading.Lock()
        self.drag = DragProxy(self._handle, self._lat)
        self.stats = _StatsView(self._stats, self._window, self._send)
        self.proc = ctx.Process(
            target=_child_main, name="station-loop", daemon=True,
            args=(rate_hz, mass_kg, damping_n_s_per_m, input_spec, record_every, start_xy,
                  snapshot_every, cmd_r, res_w, self._snap, self._stats, self._window,
                  self._handle, self._lat, self._dev, realtime))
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
            self._dev[5] = payload["port"]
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

    def post(self, command: str, *args) -> None:
        """arm(setup) | abort() | disarm() | pause_runner() | resume_runner()."""
        if command == "arm":
            setup = args[0]
            tag_id = self._next_tag
            self._next_tag += 1
            self._tags[tag_id] = setup.tag
            # the tag stays here: pickled, it would make the loop process import the
            # session engine (and with it pydantic, scipy, sqlite) in the middle of a step
            self._send(("arm", _with_tag(setup, None), tag_id))
        else:
            self._send((command, *args))

    def start(self) -> None:
        """Resume stepping after :meth:`pause_stepping` (the process runs from creation)."""
        self._send(("resume_runner",))

    def pause_stepping(self) -> None:
        """Stop stepping (the process stays; benchmarks use it to run a bare loop)."""
        self._send(("pause_runner",))
        time.sleep(0.02)

    def stop(self, timeout: float = 5.0):
        self._send(("stop",))
        self.proc.join(timeout)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(1.0)
        return self.stats

    @property
    def snapshot(self) -> Snapshot | None:
        """The newest consistent snapshot (the previous one if the child is mid-write)."""
        a = self._snap
        for _ in range(5):
            seq = a[_S["seq"]]
            vals = a[:]
            if vals[_S["seq"]] == seq and seq > 0:
                break
        else:
            return self._last_snapshot
        tag_id = int(vals[_S["tag"]])
        rx, ry = vals[_S["ref_x"]], vals[_S["ref_y"]]
        snap = Snapshot(
            wall_s=vals[_S["wall"]], x=vals[_S["x"]], y=vals[_S["y"]], vx=vals[_S["vx"]],
            vy=vals[_S["vy"]], phase=PHASES[int(vals[_S["phase"]])], trial_t=vals[_S["t"]],
            ref_x=None if np.isnan(rx) else rx, ref_y=None if np.isnan(ry) else ry,
            fhx=vals[_S["fhx"]], fhy=vals[_S["fhy"]], frx=vals[_S["frx"]], fry=vals[_S["fry"]],
            tag=self._tags.get(tag_id), steps=int(vals[_S["steps"]]))
        self._last_snapshot = snap
        return snap

    def _read_results(self) -> None:
        while True:
            try:
                kind, payload = self._res.recv()
            except (EOFError, OSError):
                return
            if kind == "samples":
                tag_id, chunk = payload
                self._chunks.setdefault(tag_id, []).extend(chunk)
            elif kind == "trial":
                tag_id, done, n_samples = payload
                done.samples = self._chunks.pop(tag_id, []) + done.samples
                if len(done.samples) != n_samples:  # cannot happen with an intact pipe
                    # say so, and still hand the trial on: the reader must not die
                    print(f"station: trial samples lost in transfer from the loop process: "
                          f"{len(done.samples)} of {n_samples} arrived", file=sys.stderr)
                tag = self._tags.pop(tag_id, None)
                if tag is not None:
                    done.setup = _with_tag(done.setup, tag)
                self.on_trial(done)


def _with_tag(setup, tag):
    import dataclasses

    return dataclasses.replace(setup, tag=tag)


# -- the child --------------------------------------------------------------------------
def _child_main(rate_hz, mass_kg, damping, input_spec, record_every, start_xy, snapshot_every,
                cmd, res, snap, stats_arr, window, handle, lat, dev, realtime=True) -> None:
    import math
    from multiprocessing.reduction import ForkingPickler

    from station.loop.priority import request_realtime

    scheduling = request_realtime() if realtime else "normal scheduling (not requested)"
    from station.loop.core import StationCore
    from station.loop.live import BrowserDragInput
    from station.loop.runner import FixedRateRunner, LatenessStats
    from station.model.plant import PointMass

    try:
        kind = input_spec[0]
        device = None
        if kind == "browser":
            src = _SharedDragInput(handle, lat)
        elif kind == "simulated":
            from station.model.participant import SimulatedParticipant

            _, traits, seed = input_spec
            src = SimulatedParticipant(traits, seed=seed, mass_kg=mass_kg,
                                       damping_n_s_per_m=damping)
            src.set_rest(*start_xy)
        elif kind == "device":
            from station.loop.udp_input import UdpForceInput

            _, host, port = input_spec
            # read by the loop thread itself, each step: no receiver thread in this process
            src = device = UdpForceInput(host, port, receiver="poll")
        else:
            raise ValueError(f"unknown input spec {input_spec!r}")
        plant = PointMass(mass_kg, damping)
        plant.place(*start_xy)
        core = StationCore(plant, 1.0 / rate_hz, [src], record_every=record_every)
    except Exception as err:  # reported to the parent, which raises
        res.send(("error", f"{type(err).__name__}: {err}"))
        return
    state = {"tag": 0, "n": 0, "running": True, "stop": False}
    # samples go to the parent in chunks while the trial runs: a whole trial's samples in
    # one message (~400 kB) would block in send() until the parent, busy with the UI,
    # read the pipe (measured: 3-20 ms stalls of the loop at every trial's end)
    sent = {"list": None, "upto": 0}
    dumps = ForkingPickler.dumps  # what Connection.send does; the parent's recv() reads it
    codes = {p: float(i) for i, p in enumerate(PHASES)}
    nan = math.nan
    publish = device.publish_core if device is not None else None
    poll_device = device.link.poll if device is not None else None

    def write_snapshot() -> None:
        p, partner = core.plant, core.partner
        phase = core.phase
        live = partner is not None and (phase == "reach" or phase == "dwell")
        seq = snap[0] + 1.0
        snap[0] = -seq  # writing
        snap[1] = time.monotonic()
        snap[2], snap[3], snap[4], snap[5] = p.x, p.y, p.vx, p.vy
        snap[6] = codes.get(phase, 0.0)
        snap[7] = core.logic.t if core.logic is not None else 0.0
        snap[8] = partner.plan.x if live else nan
        snap[9] = partner.plan.y if live else nan
        snap[10], snap[11] = core.last_fh
        snap[12], snap[13] = core.last_fr
        snap[14] = float(state["tag"] if core.mode != "idle" else 0)
        snap[15] = float(state["n"])
        snap[0] = seq

    def handle_command(msg):
        kind = msg[0]
        if kind == "arm":
            if core.mode != "trial":
                state["tag"] = msg[2]
                core.arm(msg[1])
        elif kind == "abort":
            return core.abort()
        elif kind == "disarm":
            core.disarm()
        elif kind == "reset_stats":
            runner.stats.reset()
            _publish_stats(runner.stats, stats_arr)
            stats_arr[_T["reset_seq"]] = msg[1]
        elif kind == "pause_runner":
            state["running"] = False
        elif kind == "resume_runner":
            state["running"] = True
        elif kind == "stop":
            state["stop"] = True
            runner._stop_requested = True
        return None

    def step():
        aborted = None
        while cmd.poll():
            try:
                aborted = handle_command(cmd.recv()) or aborted
            except (EOFError, OSError):
                state["stop"] = True
                runner._stop_requested = True
                return None
        if poll_device is not None:
            poll_device()
        done = core.step() or aborted
        samples = core.samples  # after a finished trial: already the next trial's list
        if done is None and samples is not sent["list"]:
            sent["list"], sent["upto"] = samples, 0
        elif done is None and len(samples) - sent["upto"] >= SAMPLE_CHUNK:
            upto = sent["upto"]
            writer.put(dumps(("samples", (state["tag"], samples[upto:upto + SAMPLE_CHUNK]))))
            sent["upto"] = upto + SAMPLE_CHUNK
        if publish is not None:
            publish(core)
        state["n"] += 1
        n = state["n"]
        if n % snapshot_every == 0 or done is not None:
            write_snapshot()
        if n % STATS_EVERY == 0:
            _publish_stats(runner.stats, stats_arr)
        if device is not None and n % 20 == 0:
            _publish_device(device, dev)
        if done is not None:
            done.stamp_wall_end(time.time(), core.dt)
            n_samples = len(done.samples)
            if done.samples is sent["list"]:
                done.samples = done.samples[sent["upto"]:]  # the rest went in chunks
            sent["list"], sent["upto"] = None, 0
            writer.put(dumps(("trial", (state["tag"], done, n_samples))))
            state["tag"] = 0
        writer.pump()
        gc_pacer.after_step(n)
        return None

    runner = FixedRateRunner(step, rate_hz, on_missed=core.note_missed_deadlines,
                             stats=LatenessStats(len(window), buffer=window))
    write_snapshot()
    res.send(("ready", {"port": device.port if device is not None else 0,
                        "scheduling": scheduling,
                        "python_threads": threading.active_count()}))
    writer = _ResultWriter(res)
    gc_pacer = _GcPacer(GC_EVERY)
    while not state["stop"]:
        if state["running"]:
            runner._stop_requested = False
            # run in slices so a pause request is seen between them
            runner.run_for(0.5)
            if not state["running"] or state["stop"]:
                continue
        else:
            writer.pump()  # what the pipe did not take before the pause still goes out
            if poll_device is not None:
                poll_device(4096)  # no backlog of old packets when stepping resumes
            if cmd.poll(0.05):
                try:
                    handle_command(cmd.recv())
                except (EOFError, OSError):
                    break
    gc_pacer.close()
    writer.flush(10.0)  # the last trial reaches the parent before the process ends
    if device is not None:
        device.close()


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
    arr[_T["steps"]] = stats.steps
    arr[_T["missed"]] = stats.missed
    arr[_T["missed_events"]] = stats.missed_events
    arr[_T["max"]] = stats.max_s
    arr[_T["late_half"]] = stats.late_over_half_ms
    arr[_T["window"]] = stats.window_filled


def _publish_device(device, arr) -> None:
    s = device.status()
    arr[0] = s["packet_rate_hz"]
    arr[1] = -1.0 if s["last_packet_age_s"] is None else s["last_packet_age_s"]
    arr[2], arr[3] = s["malformed"], s["received"]
    arr[4] = 1.0 if s["stale"] else 0.0
    arr[5] = s["port"]
    arr[6] = s["out_of_order"]
    arr[7] = {"force": 1.0, "position": 2.0}.get(s["kind"], 0.0)
    arr[8] = -1.0 if s["last_seq"] is None else s["last_seq"]


class _SharedDragInput:
    """BrowserDragInput whose handle target comes from shared memory (child side)."""

    def __init__(self, handle, lat):
        from station.loop.live import BrowserDragInput

        self._inner = BrowserDragInput()
        self._h, self._lat = handle, lat
        self._seen_t = None

    def begin_trial(self, *args) -> None:
        pass

    def end_trial(self) -> None:
        pass

    def force(self, t, dt, phase, x, y, vx, vy):
        h = self._h
        arrived = h[2]
        if arrived >= 0 and arrived != self._seen_t:
            self._seen_t = arrived
            inner = self._inner
            inner._target = (h[0], h[1], arrived)
            lat = self._lat
            n = int(lat[0])
            lat[1 + n % N_LAT] = time.monotonic() - arrived
            lat[0] = n + 1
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
