"""Trial rules: phases, dwell, collision, timeout, movement time (pure, no I/O).

A trial starts at target onset (t = 0) with the point resting at the start:

``reach``  target and obstacle shown; ends when the point's centre enters the target disc
           (-> ``dwell``), when the point (a disc of point_radius_m) touches the obstacle
           during a step (swept-disc test, outcome ``collision``), or at reach_timeout_s
           (outcome ``timeout``).
``dwell``  the point must stay inside the target for dwell_s; leaving it goes back to
           ``reach`` (the dwell restarts on the next entry). The obstacle is still live.
           Completing the dwell is outcome ``success``; the target disappears.
``return`` the target and obstacle are gone; the participant brings the point back to the
           start (within start_radius_m, slower than 0.02 m/s), or return_timeout_s passes.
``done``   the trial is over.

MT (see :mod:`station.model.fitts`) = start of the successful dwell, in s from target onset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from station.model.geometry import (TrialGeometry, point_segment_distance,
                                    segment_segment_distance)
from station.vocabulary import Phase, TrialOutcome

# Plain str objects (the member values themselves): the loop compares them with ``is``.
REACH, DWELL, RETURN, DONE = (Phase.REACH.value, Phase.DWELL.value, Phase.RETURN.value,
                              Phase.DONE.value)
SUCCESS, COLLISION, TIMEOUT, ABORTED = (TrialOutcome.SUCCESS.value, TrialOutcome.COLLISION.value,
                                        TrialOutcome.TIMEOUT.value, TrialOutcome.ABORTED.value)
RETURN_SETTLE_SPEED_M_PER_S = 0.02


@dataclass(frozen=True)
class TrialRules:
    """Timing and tolerance rules of a trial (protocol values, SI units)."""

    dwell_s: float = 0.5
    reach_timeout_s: float = 6.0
    return_timeout_s: float = 10.0
    onset_speed_m_per_s: float = 0.05
    point_radius_m: float = 0.004
    start_radius_m: float = 0.008


class TrialLogic:
    """Phase machine of one trial; call :meth:`update` after every plant step."""

    __slots__ = ("g", "rules", "t", "phase", "outcome", "onset_s", "dwell_start_s",
                 "target_entry_s", "movement_time_s", "return_start_s", "min_clearance_m",
                 "tx", "ty", "r_target2", "obstacle", "return_timed_out")

    def __init__(self, geom: TrialGeometry, rules: TrialRules, obstacle: bool | None = None):
        self.g = geom
        self.rules = rules
        self.t = 0.0
        self.phase = REACH
        self.outcome: str | None = None
        self.onset_s: float | None = None
        self.dwell_start_s: float | None = None
        self.target_entry_s: float | None = None  # first entry
        self.movement_time_s: float | None = None
        self.return_start_s: float | None = None
        self.min_clearance_m = math.inf
        self.tx, self.ty = geom.target_x, geom.target_y
        self.r_target2 = (0.5 * geom.target_width_m) ** 2
        self.obstacle = geom.has_obstacle if obstacle is None else obstacle
        self.return_timed_out = False

    @property
    def obstacle_live(self) -> bool:
        return self.obstacle and self.phase in (REACH, DWELL)

    def abort(self) -> None:
        """End the trial now with outcome ``aborted`` (operator or disconnect)."""
        self.outcome = ABORTED
        self.phase = DONE

    def update(self, x0: float, y0: float, x1: float, y1: float, vx: float, vy: float,
               dt: float) -> None:
        """Apply the rules to one step that moved the point from (x0, y0) to (x1, y1)."""
        self.t += dt
        t = self.t
        phase = self.phase
        if phase is REACH or phase is DWELL:
            if self.obstacle:
                g = self.g
                # cheap bound first: the step cannot touch the segment when its end point is
                # farther from it than the step length plus the point radius
                d = point_segment_distance(x1, y1, g.obstacle_ax, g.obstacle_ay,
                                           g.obstacle_bx, g.obstacle_by)
                if d < self.min_clearance_m:
                    self.min_clearance_m = d
                if d <= self.rules.point_radius_m + abs(x1 - x0) + abs(y1 - y0):
                    d = segment_segment_distance(x0, y0, x1, y1, g.obstacle_ax, g.obstacle_ay,
                                                 g.obstacle_bx, g.obstacle_by)
                    if d < self.min_clearance_m:
                        self.min_clearance_m = d
                    if d <= self.rules.point_radius_m:
                        self._end_reach(COLLISION)
                        return
            if self.onset_s is None and vx * vx + vy * vy >= self.rules.onset_speed_m_per_s ** 2:
                self.onset_s = t
            dx, dy = x1 - self.tx, y1 - self.ty
            inside = dx * dx + dy * dy <= self.r_target2
            if phase is REACH:
                if inside:
                    self.phase = DWELL
                    self.dwell_start_s = t
                    if self.target_entry_s is None:
                        self.target_entry_s = t
                elif t >= self.rules.reach_timeout_s:
                    self._end_reach(TIMEOUT)
            else:
                assert self.dwell_start_s is not None  # set on entering DWELL
                if not inside:
                    self.phase = REACH
                elif t - self.dwell_start_s >= self.rules.dwell_s - 1e-12:
                    self.movement_time_s = self.dwell_start_s
                    self._end_reach(SUCCESS)
        elif phase is RETURN:
            assert self.return_start_s is not None  # set on entering RETURN
            sx, sy = x1 - self.g.start_x, y1 - self.g.start_y
            if (sx * sx + sy * sy <= self.rules.start_radius_m ** 2
                    and vx * vx + vy * vy <= RETURN_SETTLE_SPEED_M_PER_S ** 2):
                self.phase = DONE
            elif t - self.return_start_s >= self.rules.return_timeout_s:
                self.return_timed_out = True
                self.phase = DONE

    def _end_reach(self, outcome: str) -> None:
        self.outcome = outcome
        self.phase = RETURN
        self.return_start_s = self.t
