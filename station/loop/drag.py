"""The participant's handle dragged in the browser, as a force input of the loop core."""

from __future__ import annotations

import collections
import time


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
