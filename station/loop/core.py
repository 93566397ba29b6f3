"""The loop core: one ``step()`` advances inputs + robot partner + plant + trial rules by dt.

Used by the real-time runner (:mod:`station.loop.runner`, fixed 1 kHz deadlines) and, as
fast as possible, by the simulation. Pure: no I/O, no clocks; time is the step count.

Modes: ``idle`` (no trial armed: the inputs move the point freely), ``hold`` (a trial is
armed: the target appears once the point has rested inside the start disc for
hold_at_start_s) and ``trial`` (see :mod:`station.model.trial`). When a trial ends,
``step()`` returns a :class:`FinishedTrial` with its samples, once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from station.model.geometry import TrialGeometry, side_passed
from station.model.oa import OAParams
from station.model.partner import RobotPartner
from station.model.plant import PointMass
from station.model.trial import DONE, REACH, RETURN, TrialLogic, TrialRules
from station.vocabulary import SAMPLE_COLUMNS  # noqa: F401 - the samples' order, re-exported

HOLD_SPEED_M_PER_S = 0.02


@dataclass(frozen=True)
class TrialSetup:
    """What the core needs to run one trial."""

    geom: TrialGeometry
    rules: TrialRules
    obstacle: bool = True
    leader_coefficient: float = 0.0
    partner_params: OAParams | None = None
    kp_n_per_m: float = 150.0
    kd_n_s_per_m: float = 12.0
    partner_start_delay_s: float = 0.0
    partner_phase_stop_gain_per_m2: float = 0.0
    hold_at_start_s: float = 0.5
    tag: object = None  # the caller's handle (e.g. the planned trial), returned as is


@dataclass
class FinishedTrial:
    """A trial that ended: rule outcomes plus its recorded samples (SAMPLE_COLUMNS order)."""

    setup: TrialSetup
    outcome: str
    movement_time_s: float | None
    onset_s: float | None
    target_entry_s: float | None
    duration_s: float
    min_clearance_m: float | None
    side_passed: int | None
    missed_deadlines: int
    return_timed_out: bool
    samples: list = field(repr=False)
    #: wall-clock times (Unix seconds) of target onset and of the trial's end, set by the
    #: code that runs the loop (the core itself never reads a clock); None when unknown
    wall_start_s: float | None = None
    wall_end_s: float | None = None
    #: the station clock (``time.monotonic()``, the LSL clock on Linux) at the step of each
    #: sample, set by the code that runs the loop when it stamps them; None when not
    clock_s: list | None = None
    #: why an ``aborted`` trial was aborted (a station.vocabulary.TrialAbortReason), when
    #: the code that runs the loop knows it (the loop: device_stale); None otherwise
    abort_reason: str | None = None
    #: the external device's record of the trial
    #: (:class:`station.loop.udp_input.DeviceTrialRecord`); None without a device
    device: object = None
    #: per sample, the sequence numbers of the device packets whose forces are its fhx/fhy
    #: and fh2x/fh2y (None: not a device's, or stale), set by the loop process for a
    #: device session; None otherwise
    device_seq: list | None = None
    #: the lane (the point, one StationCore) of the loop process the trial ran on, set by
    #: the loop process (:meth:`station.loop.process.LoopProcess.set_lanes`); 0 otherwise
    lane: int = 0

    def stamp_wall_end(self, wall_end_s: float, dt: float) -> None:
        """Record the end time and derive the onset: the trial lasted ``duration_s`` of loop
        time plus one period per missed deadline (the runner skipped those steps)."""
        self.wall_end_s = wall_end_s
        self.wall_start_s = wall_end_s - (self.duration_s + self.missed_deadlines * dt)


class StationCore:
    """Plant + partner + trial rules for one station (one or two human inputs)."""

    def __init__(self, plant: PointMass, dt: float, inputs: list, record_every: int = 1):
        if not dt > 0:
            raise ValueError("dt must be > 0")
        if record_every < 1:
            raise ValueError("record_every must be >= 1")
        if not 1 <= len(inputs) <= 2:
            raise ValueError("one or two input sources")
        self.plant = plant
        self.dt = dt
        self.inputs = list(inputs)
        self.record_every = record_every
        # the modes' invariants: setup is set in "hold" and "trial", logic only in "trial"
        self.mode = "idle"
        self.setup: TrialSetup | None = None
        self.logic: TrialLogic | None = None
        self.partner: RobotPartner | None = None
        self.samples: list = []
        self.hold_s = 0.0
        self.step_index = 0
        self.missed = 0
        self.last_fh = (0.0, 0.0)
        self.last_fr = (0.0, 0.0)

    # -- control ------------------------------------------------------------------------
    def arm(self, setup: TrialSetup) -> None:
        """Arm the next trial: its target appears after the hold at the start."""
        if self.mode == "trial":
            raise RuntimeError("a trial is running")
        self.setup = setup
        self.mode = "hold"
        self.hold_s = 0.0
        for src in self.inputs:
            if hasattr(src, "set_rest"):
                src.set_rest(setup.geom.start_x, setup.geom.start_y)

    def disarm(self) -> None:
        """Cancel an armed (not yet started) trial."""
        if self.mode == "hold":
            self.mode = "idle"
            self.setup = None

    def abort(self) -> FinishedTrial | None:
        """Abort the running trial now; returns it (outcome ``aborted``)."""
        if self.mode != "trial":
            self.disarm()
            return None
        assert self.logic is not None  # mode "trial"
        self.logic.abort()
        return self._finish()

    def note_missed_deadlines(self, n: int) -> None:
        """The runner reports deadlines it could not keep (counted into the trial)."""
        self.missed += n

    @property
    def phase(self) -> str:
        if self.mode == "trial":
            assert self.logic is not None
            return self.logic.phase
        return self.mode

    # -- the step -----------------------------------------------------------------------
    def step(self) -> FinishedTrial | None:
        dt = self.dt
        plant = self.plant
        x0, y0, vx0, vy0 = plant.x, plant.y, plant.vx, plant.vy
        mode = self.mode
        logic = self.logic
        if mode == "trial":
            assert logic is not None
            phase = logic.phase
            t = logic.t + dt
        else:
            phase, t = "idle", 0.0
        fhx = fhy = 0.0
        f1x = f1y = 0.0
        f2x = f2y = None
        for i, src in enumerate(self.inputs):
            fx, fy = src.force(t, dt, phase, x0, y0, vx0, vy0)
            if i:
                f2x, f2y = fx, fy
            else:
                f1x, f1y = fx, fy
            fhx += fx
            fhy += fy
        frx = fry = 0.0
        refx = refy = None
        partner = self.partner
        if partner is not None and (phase is REACH or phase == "dwell"):
            frx, fry = partner.force(t, dt, x0, y0, vx0, vy0)
            refx, refy = partner.plan.x, partner.plan.y
        plant.step(fhx + frx, fhy + fry, dt)
        self.last_fh = (fhx, fhy)
        self.last_fr = (frx, fry)
        self.step_index += 1
        if mode == "trial":
            assert logic is not None
            logic.update(x0, y0, plant.x, plant.y, plant.vx, plant.vy, dt)
            if self.step_index % self.record_every == 0:
                # fhx/fhy: the first participant's force; a dyad's second one in fh2x/fh2y
                self.samples.append((logic.t, phase, plant.x, plant.y, plant.vx, plant.vy,
                                     f1x, f1y, frx, fry, refx, refy, f2x, f2y))
            if logic.phase is DONE:
                return self._finish()
        elif mode == "hold":
            setup = self.setup
            assert setup is not None
            g = setup.geom
            dx, dy = plant.x - g.start_x, plant.y - g.start_y
            r = setup.rules.start_radius_m
            if (dx * dx + dy * dy <= r * r and
                    plant.vx * plant.vx + plant.vy * plant.vy <= HOLD_SPEED_M_PER_S ** 2):
                self.hold_s += dt
                if self.hold_s >= setup.hold_at_start_s - 1e-12:
                    self._start_trial()
            else:
                self.hold_s = 0.0
        return None

    # -- internals ----------------------------------------------------------------------
    def _start_trial(self) -> None:
        s = self.setup
        assert s is not None  # mode "hold"
        self.mode = "trial"
        self.logic = TrialLogic(s.geom, s.rules, obstacle=s.obstacle)
        self.partner = None
        if s.partner_params is not None and s.leader_coefficient > 0:
            self.partner = RobotPartner(s.partner_params, s.geom, s.leader_coefficient,
                                        s.kp_n_per_m, s.kd_n_s_per_m, s.rules.point_radius_m,
                                        s.partner_start_delay_s,
                                        s.partner_phase_stop_gain_per_m2)
        for src in self.inputs:
            src.begin_trial(s.geom, s.obstacle, s.rules.point_radius_m)
        self.missed = 0
        self.step_index = 0
        p = self.plant
        # the state at target onset is the first sample (t = 0); no force acted yet
        f2 = 0.0 if len(self.inputs) > 1 else None  # a second participant's: null if none
        self.samples = [(0.0, REACH, p.x, p.y, p.vx, p.vy, 0.0, 0.0, 0.0, 0.0,
                         None, None, f2, f2)]

    def _finish(self) -> FinishedTrial:
        logic, s = self.logic, self.setup
        assert logic is not None and s is not None  # mode "trial"
        samples = self.samples
        xs = [r[2] for r in samples if r[1] != RETURN]
        ys = [r[3] for r in samples if r[1] != RETURN]
        done = FinishedTrial(
            setup=s,
            outcome=logic.outcome or "aborted",
            movement_time_s=logic.movement_time_s,
            onset_s=logic.onset_s,
            target_entry_s=logic.target_entry_s,
            duration_s=logic.t,
            min_clearance_m=None if logic.min_clearance_m == float("inf") else logic.min_clearance_m,
            side_passed=side_passed(xs, ys, s.geom) if s.obstacle else None,
            missed_deadlines=self.missed,
            return_timed_out=logic.return_timed_out,
            samples=samples,
        )
        for src in self.inputs:
            src.end_trial()
        self.mode = "idle"
        self.logic = None
        self.partner = None
        self.setup = None
        self.samples = []
        return done
