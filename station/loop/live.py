"""The live loop: StationCore on the real-time runner, with a command inbox and snapshots.

Threads: the loop thread (:class:`~station.loop.runner.FixedRateRunner`) is the only one
that touches the core. Other threads talk to it through :meth:`LiveLoop.post` (a deque the
loop drains at the start of a step: arm a trial, abort it, swap inputs) and read
:attr:`LiveLoop.snapshot` (a tuple replaced atomically every ``snapshot_every`` steps).
Finished trials leave through ``on_trial`` (the caller queues them for storage): nothing is
written from the loop thread.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import dataclass

from station.loop.core import StationCore, TrialSetup
from station.loop.runner import FixedRateRunner
from station.model.plant import PointMass


@dataclass(frozen=True)
class Snapshot:
    """What the UI needs about the point and the trial at one instant."""

    wall_s: float
    x: float
    y: float
    vx: float
    vy: float
    phase: str  # idle, hold, reach, dwell, return
    trial_t: float
    ref_x: float | None
    ref_y: float | None
    fhx: float
    fhy: float
    frx: float
    fry: float
    tag: object
    steps: int


class BrowserDragInput:
    """F_h from the participant's dragged handle through a virtual spring-damper.

    .. math:: F_h = k (h_f - x) - b v

    viser delivers drags at about 20 Hz. The loop holds the latest handle position and
    smooths the 50 ms steps with a first-order filter (``tau_s``, default 30 ms) into h_f,
    so the force has no 20 Hz jumps. Limitation: the handle lags the finger by the
    browser's throttling (~50 ms) plus the filter.
    """

    def __init__(self, stiffness_n_per_m: float = 250.0, damping_n_s_per_m: float = 20.0,
                 tau_s: float = 0.03):
        self.k, self.b, self.tau = stiffness_n_per_m, damping_n_s_per_m, tau_s
        self._target: tuple[float, float, float] | None = None
        self._consumed_t = None
        self.hx = self.hy = None
        #: server-side drag-to-force latency [s]: handle event arrival -> first loop step
        #: whose force uses it (the last 10 000 updates)
        self.latencies_s: collections.deque = collections.deque(maxlen=10_000)

    def set_handle(self, x: float, y: float, arrived_s: float | None = None) -> None:
        """Called from the UI thread with the browser's latest handle position [m];
        ``arrived_s``: ``time.monotonic()`` when the drag event reached the server."""
        self._target = (float(x), float(y), time.monotonic() if arrived_s is None else arrived_s)

    def begin_trial(self, *args) -> None:
        pass

    def end_trial(self) -> None:
        pass

    def force(self, t, dt, phase, x, y, vx, vy):
        target = self._target
        if target is None:
            return -self.b * vx, -self.b * vy
        if target[2] != self._consumed_t:
            self._consumed_t = target[2]
            self.latencies_s.append(time.monotonic() - target[2])
        if self.hx is None:
            self.hx, self.hy = target[0], target[1]
        a = dt / (self.tau + dt)
        self.hx += a * (target[0] - self.hx)
        self.hy += a * (target[1] - self.hy)
        return self.k * (self.hx - x) - self.b * vx, self.k * (self.hy - y) - self.b * vy


class LiveLoop:
    """Owns the core and its runner; thread-safe commands and snapshots."""

    def __init__(self, rate_hz: int, mass_kg: float, damping_n_s_per_m: float, inputs: list,
                 on_trial, *, record_every: int = 1, start_xy=(0.0, 0.0),
                 snapshot_every: int = 4):
        self.rate_hz = rate_hz
        plant = PointMass(mass_kg, damping_n_s_per_m)
        plant.place(*start_xy)
        self.core = StationCore(plant, 1.0 / rate_hz, inputs, record_every=record_every)
        self.inbox: collections.deque = collections.deque()
        self.publishers = [src.publish_core for src in inputs if hasattr(src, "publish_core")]
        self.on_trial = on_trial
        self.snapshot_every = snapshot_every
        self.snapshot: Snapshot | None = None
        self._n = 0
        self._tag = None
        self.runner = FixedRateRunner(self._step, rate_hz, on_result=self._finished,
                                      on_missed=self.core.note_missed_deadlines)
        self._take_snapshot()

    # -- called from other threads ------------------------------------------------------
    def post(self, command: str, *args) -> None:
        """Queue a command for the loop thread: arm(setup), abort(), disarm(),
        set_inputs(list), place(x, y)."""
        self.inbox.append((command, args))

    def start(self) -> None:
        self.runner.start()

    def stop(self):
        return self.runner.stop()

    @property
    def stats(self):
        return self.runner.stats

    # -- the loop thread ----------------------------------------------------------------
    def _step(self):
        inbox = self.inbox
        result = None
        while inbox:
            command, args = inbox.popleft()
            result = self._apply(command, args) or result
        done = self.core.step()
        for publish in self.publishers:  # device state replies (cheap when none is due)
            publish(self.core)
        self._n += 1
        if self._n % self.snapshot_every == 0 or done is not None:
            self._take_snapshot()
        return done or result

    def _apply(self, command, args):
        core = self.core
        if command == "arm":
            setup: TrialSetup = args[0]
            if core.mode == "trial":
                return None
            self._tag = setup.tag
            core.arm(setup)
        elif command == "abort":
            return core.abort()
        elif command == "disarm":
            core.disarm()
        elif command == "set_inputs":
            core.inputs = list(args[0])
            self.publishers = [s.publish_core for s in core.inputs if hasattr(s, "publish_core")]
        elif command == "place":
            core.plant.place(*args)
        return None

    def _finished(self, done) -> None:
        done.stamp_wall_end(time.time(), self.core.dt)
        self.on_trial(done)

    def _take_snapshot(self) -> None:
        c = self.core
        p = c.plant
        logic = c.logic
        partner = c.partner
        ref = (partner.plan.x, partner.plan.y) if partner is not None and \
            c.phase in ("reach", "dwell") else (None, None)
        self.snapshot = Snapshot(
            wall_s=time.monotonic(), x=p.x, y=p.y, vx=p.vx, vy=p.vy, phase=c.phase,
            trial_t=logic.t if logic is not None else 0.0, ref_x=ref[0], ref_y=ref[1],
            fhx=c.last_fh[0], fhy=c.last_fh[1], frx=c.last_fr[0], fry=c.last_fr[1],
            tag=c.setup.tag if c.setup is not None else None, steps=self._n)
