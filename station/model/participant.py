r"""The simulated participant: a virtual human for `station simulate`, tests and demos.

It has its own OA plan (true parameters drawn per participant) and executes it as an
impedance around that plan. The mechanisms are the ones the paper names for its
collisions (a partner "pushing them in a different direction", partners whose "plans of
action" differ, people who "might not have been able to course-correct fast enough");
docs/simulated_participant.md gives the distributions and the calibration.

Per trial:

1. **Reaction time.** The plan starts RT after target onset (RT ~ N(rt_i, sd_i) per trial,
   floored at 0.1 s); until then the arm holds the handle at the start with its impedance
   (K_arm, B_arm below), so a partner who starts at once drags it only part of the way.
   The robot partner has no reaction time.
2. **Side choice.** The participant passes on their preferred side (``oa.side``) except
   with probability :math:`q_i \min(1, o_{ref}/o)` (``other_side_probability`` at
   o_ref = 2.5 cm, the protocol's nearest obstacle), o the start-obstacle distance: the
   nearer the obstacle, the less time to prepare the movement and the less consistent the
   choice. Under ``show_partner_plan`` the participant adopts the shown robot side with
   probability ``adopt_shown_side_probability``.
3. **The plan** is the noise-free OA rollout (:class:`~station.model.oa.OAPlanner`) from
   the start at rest on the chosen side, executed on time from the reaction time on
   (plan time = time since RT), like the robot's plan from target onset. If a partner has
   already moved the point by then, the plan starts at the step where its progress along
   the start-target axis equals the point's (the side stays the chosen one).
4. **Execution: impedance around the plan** with feed-forward of the plan's dynamics
   (the arm drives the point as the plan needs: plant mass times plan acceleration plus
   plant damping times plan velocity; anticipatory, i.e. not delayed by the muscle lag,
   which acts on the hold only):

   .. math::  F_h = M a_p + B v_p
                    + K_{arm} (x_p - x) + B_{arm} (v_p - v) + (\sigma_0 + \sigma_1 |F_{ff}|)\,n(t)

   with :math:`B_{arm} = 2 \zeta \sqrt{K_{arm} M}`. K_arm is drawn per participant
   (log-normal): low K_arm yields to a partner's force, high K_arm resists it. n(t) is
   unit-variance first-order low-pass Gaussian noise (Harris & Wolpert 1998:
   signal-dependent noise).
5. **Plan correction after a delay.** The participant sees the point ``correction_delay_s``
   late. When the seen deviation from where the plan was at that moment exceeds
   ``correction_threshold_m``, they correct the plan: if the point was on the other side
   of the start-target line (by more than a point radius) before reaching the obstacle,
   they switch to the mirror image of their plan (the same path on the side they were
   pushed to; the obstacle is symmetric about that line); and they re-time the plan to
   where the point is expected now (seen position extrapolated by the delay at the seen
   velocity, matched by progress along the start-target axis), so that a partner who is
   ahead drags the plan along. No new correction for one delay after a correction.

Collisions follow from these dynamics only (no collision probability anywhere): a robot
pushing to the other side near the start drags the point across the participant's plan,
and before the correction arrives the point can cross the obstacle.

Between trials and in the return phase the arm is a critically-damped spring to the start
(state feedback), as before. In a human dyad two of them act on one point,
:math:`F = F_{h1} + F_{h2}`; each takes on its ``effort_share`` of the feed-forward and of
the impedance, so that two partners with the same plan move the point as one alone. The
shares of a pair follow from the two people's ``strength`` (:func:`dyad_effort_shares`,
``s_i / (s_1 + s_2)``): a stronger partner puts in more force towards their own plan and a
weaker one yields sooner, so who does the work and whose side wins come out of the
dynamics, not from a rule.
"""

from __future__ import annotations

import dataclasses
import math
import random
import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from station.model.geometry import TrialGeometry
from station.model.oa import OAParams, OAPlanner
from station.model.trial import DWELL, REACH, RETURN

NEAREST_OBSTACLE_M = 0.025  # o_ref of the side-choice probability (protocol's nearest)


@dataclass(frozen=True)
class ParticipantTraits:
    """One simulated participant's traits (SI units)."""

    oa: OAParams
    muscle_tau_s: float = 0.03
    reaction_time_s: float = 0.25
    reaction_time_sd_s: float = 0.03
    noise_floor_n: float = 0.05
    noise_signal_fraction: float = 0.08
    noise_tau_s: float = 0.05
    return_delay_s: float = 0.2
    arm_stiffness_n_per_m: float = 300.0
    arm_damping_ratio: float = 0.7
    other_side_probability: float = 0.2  # at the nearest obstacle (o_ref = 2.5 cm)
    correction_delay_s: float = 0.2
    correction_threshold_m: float = 0.006
    adopt_shown_side_probability: float = 0.8
    #: relative force a person puts in when sharing the point with a partner [-] (only the
    #: ratio within a pair matters, :func:`dyad_effort_shares`; alone it has no effect)
    strength: float = 1.0
    workload_base: tuple[float, ...] = (50, 30, 45, 35, 50, 30)  # per TLX scale
    robot_attitude: float = 0.0  # >0: robot partner raises workload, <0: lowers it
    scale_importance: tuple[float, ...] = (3, 1, 2, 2, 3, 1)  # drives pairwise choices
    consents: bool = True

    def other_side_chance(self, obstacle_distance_m: float) -> float:
        """P(not the preferred side) = q min(1, o_ref / o) (module docstring, item 2)."""
        return self.other_side_probability * min(
            1.0, NEAREST_OBSTACLE_M / max(obstacle_distance_m, 1e-9))

    def truth(self) -> dict[str, float]:
        """The generator's parameters (for the synthetic_truth table): OA and mechanisms."""
        d = {f"oa.{k}": v for k, v in self.oa.to_dict().items()}
        for f in dataclasses.fields(self):
            if f.name in ("oa", "workload_base", "scale_importance", "consents"):
                continue
            d[f.name] = getattr(self, f.name)
        return d


@dataclass(frozen=True)
class PopulationDefaults:
    """The population the participants are drawn from (documented, calibrated defaults;
    docs/simulated_participant.md). Ranges are uniform unless named otherwise."""

    reaction_time_mean_s: float = 0.19       # normal, SD below, clipped to [0.17, 0.40]
    reaction_time_between_sd_s: float = 0.02
    reaction_time_within_sd_s: float = 0.03
    arm_stiffness_median_n_per_m: float = 650.0   # log-normal
    arm_stiffness_log_sd: float = 0.15
    other_side_beta: tuple[float, float] = (6.0, 34.0)  # Beta(a, b): mean 0.15
    correction_delay_s: tuple[float, float] = (0.15, 0.30)
    correction_threshold_m: tuple[float, float] = (0.004, 0.008)
    adopt_shown_side_beta: tuple[float, float] = (8.0, 2.0)  # mean 0.8
    strength_log_sd: float = 0.35  # log-normal, median 1 (an assumption, not calibrated)


POPULATION = PopulationDefaults()


def draw_population(n: int, seed: int, population: PopulationDefaults = POPULATION
                    ) -> list[ParticipantTraits]:
    """n participants with seeded individual differences (different seeds differ).

    The OA and TLX traits come from the first stream (unchanged draws); the interaction
    mechanisms from a second stream, so that tuning them leaves the OA plans as they were.
    """
    rng = np.random.default_rng([seed, 7919])
    mech = np.random.default_rng([seed, 7919, 2])
    # strength has a stream of its own: adding it left every earlier trait as it was
    dyad = np.random.default_rng([seed, 7919, 3])
    pop = population
    people = []
    for _ in range(n):
        rt = float(np.clip(rng.normal(pop.reaction_time_mean_s, pop.reaction_time_between_sd_s),
                           0.17, 0.40))
        oa = OAParams(
            a_k=float(rng.uniform(25.0, 35.0)),
            b_k=float(rng.uniform(0.0, 10.0)),
            a_d=float(rng.uniform(7.2, 8.8)),
            l1=float(rng.uniform(0.00005, 0.0002)),
            l2=float(rng.uniform(0.016, 0.024)),
            c0=float(rng.uniform(3.3, 4.7)),
            c1=float(rng.uniform(-3.0, 3.0)),
            c2=0.0,
            side=int(rng.choice([1, -1], p=[0.6, 0.4])),
            side_bias_m=float(rng.uniform(0.0022, 0.0035)),
            onset_delay_s=rt,
        )
        muscle = float(rng.uniform(0.02, 0.04))
        floor = float(rng.uniform(0.03, 0.08))
        frac = float(rng.uniform(0.05, 0.10))
        base = tuple(float(v) for v in rng.uniform(20, 70, size=6))
        attitude = float(rng.choice([-1.0, 1.0]) * rng.uniform(5, 15))
        importance = tuple(float(v) for v in rng.permutation(6) + rng.uniform(0, 0.5, 6))
        people.append(ParticipantTraits(
            oa=oa, muscle_tau_s=muscle, reaction_time_s=rt,
            reaction_time_sd_s=pop.reaction_time_within_sd_s,
            noise_floor_n=floor, noise_signal_fraction=frac,
            arm_stiffness_n_per_m=float(pop.arm_stiffness_median_n_per_m
                                        * math.exp(pop.arm_stiffness_log_sd * mech.normal())),
            other_side_probability=float(mech.beta(*pop.other_side_beta)),
            correction_delay_s=float(mech.uniform(*pop.correction_delay_s)),
            correction_threshold_m=float(mech.uniform(*pop.correction_threshold_m)),
            adopt_shown_side_probability=float(mech.beta(*pop.adopt_shown_side_beta)),
            strength=float(math.exp(pop.strength_log_sd * dyad.normal())),
            workload_base=base, robot_attitude=attitude, scale_importance=importance,
        ))
    return people


def dyad_effort_shares(strengths: "list[float] | tuple[float, ...]") -> tuple[float, ...]:
    """Each driver's ``effort_share`` of the commanded force: ``s_i / sum_j s_j``.

    One driver (alone) gets 1 whatever its strength; two partners of strengths s_1, s_2
    get s_1/(s_1+s_2) and s_2/(s_1+s_2), which sum to 1 (two partners with the same plan
    then move the point as one person alone would)."""
    total = float(sum(strengths))
    if not strengths or not total > 0 or any(not s > 0 for s in strengths):
        raise ValueError(f"strengths must be positive (got {list(strengths)})")
    return tuple(float(s) / total for s in strengths)


_GAUSS_BLOCK = 8192  # even: two normals per step
_Step = tuple[float, float, float, float, float, float]  # x, y, vx, vy, ax, ay (or px, py)
_PLAN_CHUNK = 256  # plan steps computed ahead at a time


class _PlanSteps:
    """The noise-free OA rollout of one (plan parameters, geometry, obstacle, radius, dt,
    horizon) from the start at rest: the steps computed so far (``buf``), the progress of
    each along the start-target axis (``prog``) and the planner that continues them.

    It is deterministic, so every trial with the same key reads the same steps: they are
    computed once and shared (:func:`_plan_steps`) instead of once per trial (a trial
    whose correction re-times the plan past its end computes the whole horizon)."""

    __slots__ = ("planner", "dt", "buf", "prog", "max_steps", "sx", "sy", "ux", "uy",
                 "length", "lock")

    def __init__(self, oa: OAParams, geom: TrialGeometry, obstacle: bool, radius: float,
                 dt: float, horizon_s: float):
        self.planner = p = OAPlanner(oa, geom, obstacle=obstacle, point_radius_m=radius)
        p.running = True
        self.dt = dt
        self.sx, self.sy = geom.start_x, geom.start_y
        L = math.hypot(geom.target_x - geom.start_x, geom.target_y - geom.start_y)
        self.ux, self.uy = (geom.target_x - geom.start_x) / L, (geom.target_y - geom.start_y) / L
        self.length = L
        self.max_steps = int(horizon_s / dt)
        self.buf = [(p.x, p.y, 0.0, 0.0) + p.acceleration(p.x, p.y, 0.0, 0.0)]
        self.prog = [self._progress(p.x, p.y)]
        self.lock = threading.Lock()

    def _progress(self, x: float, y: float) -> float:
        # the same expression as _Rollout.frame()[0]
        rx, ry = x - self.sx, y - self.sy
        return (rx * self.ux + ry * self.uy) / self.length

    def extend(self, k: int) -> None:
        with self.lock:
            p, dt, buf, prog = self.planner, self.dt, self.buf, self.prog
            sx, sy, ux, uy, L = self.sx, self.sy, self.ux, self.uy, self.length
            while len(buf) <= k and len(buf) <= self.max_steps:
                for _ in range(_PLAN_CHUNK):
                    ax, ay = buf[-1][4], buf[-1][5]
                    p.vx += dt * ax
                    p.vy += dt * ay
                    p.x += dt * p.vx
                    p.y += dt * p.vy
                    buf.append((p.x, p.y, p.vx, p.vy) + p.acceleration(p.x, p.y, p.vx, p.vy))
                    rx, ry = p.x - sx, p.y - sy
                    prog.append((rx * ux + ry * uy) / L)


_PlanKey = tuple[str, str, bool, str, str, str]
_PLAN_CACHE: "OrderedDict[_PlanKey, _PlanSteps]" = OrderedDict()
_PLAN_CACHE_SIZE = 24  # a session's conditions x sides; a plan of 8 s is ~2 MB
_PLAN_CACHE_LOCK = threading.Lock()


def _plan_steps(oa: OAParams, geom: TrialGeometry, obstacle: bool, radius: float, dt: float,
                horizon_s: float) -> _PlanSteps:
    """The shared steps of this plan (least recently used ones are dropped)."""
    # repr: exact floats (and -0.0 apart from 0.0), so equal keys give the same rollout
    key = (repr(oa), repr(geom), bool(obstacle), repr(float(radius)), repr(float(dt)),
           repr(float(horizon_s)))
    with _PLAN_CACHE_LOCK:
        steps = _PLAN_CACHE.get(key)
        if steps is None:
            steps = _PLAN_CACHE[key] = _PlanSteps(oa, geom, obstacle, radius, dt, horizon_s)
            while len(_PLAN_CACHE) > _PLAN_CACHE_SIZE:
                _PLAN_CACHE.popitem(last=False)
        else:
            _PLAN_CACHE.move_to_end(key)
    return steps


class _Rollout:
    """The participant's plan: the noise-free OA rollout from the start at rest, read at
    plan step k, optionally mirrored about the start-target line (item 5). Computed in
    chunks as far as it is read (shared between trials with the same plan, see
    :class:`_PlanSteps`); it holds its last state once ``reach_timeout`` worth of steps is
    reached."""

    __slots__ = ("steps", "dt", "k", "mirrored", "buf", "prog", "sx", "sy", "ux", "uy",
                 "length", "obstacle_progress", "max_steps")

    def __init__(self, oa: OAParams, geom: TrialGeometry, obstacle: bool, radius: float,
                 dt: float, horizon_s: float = 8.0):
        self.steps = steps = _plan_steps(oa, geom, obstacle, radius, dt, horizon_s)
        self.dt = dt
        self.k = 0
        self.mirrored = False
        self.buf, self.prog = steps.buf, steps.prog
        self.sx, self.sy = steps.sx, steps.sy
        self.ux, self.uy = steps.ux, steps.uy
        self.length = steps.length
        self.obstacle_progress = geom.obstacle_distance_m / steps.length
        self.max_steps = steps.max_steps

    def _extend(self, k: int) -> None:
        self.steps.extend(k)

    def state(self) -> _Step:
        """(x, y, vx, vy, ax, ay) of the plan at step k (mirrored if so)."""
        k = min(self.k, self.max_steps)
        if k >= len(self.buf):
            self._extend(k)
        x, y, vx, vy, ax, ay = self.buf[min(k, len(self.buf) - 1)]
        if not self.mirrored:
            return x, y, vx, vy, ax, ay
        ux, uy = self.ux, self.uy
        nx, ny = -uy, ux  # unit normal of the start-target line
        d = (x - self.sx) * nx + (y - self.sy) * ny
        dv = vx * nx + vy * ny
        da = ax * nx + ay * ny
        return (x - 2 * d * nx, y - 2 * d * ny, vx - 2 * dv * nx, vy - 2 * dv * ny,
                ax - 2 * da * nx, ay - 2 * da * ny)

    def frame(self, x: float, y: float) -> tuple[float, float]:
        """(progress 0..1 along the start-target axis, lateral offset [m], + left)."""
        rx, ry = x - self.sx, y - self.sy
        return ((rx * self.ux + ry * self.uy) / self.length, self.ux * ry - self.uy * rx)

    def index_at_progress(self, progress: float) -> int:
        """The first plan step at which the plan's progress reaches ``progress`` (searched
        from the current step on)."""
        k, prog, max_steps = self.k, self.prog, self.max_steps
        while True:
            n = len(prog)
            if k >= n:
                if n > max_steps:
                    return min(k, max_steps)
                self._extend(k)
                n = len(prog)
                if k >= n:  # k past the horizon (the last step is held)
                    return k
            # the first step j in k..min(n - 1, max_steps) with prog[j] >= progress
            end = min(n - 1, max_steps)
            for j in range(k, end + 1):
                if prog[j] >= progress:
                    return j
            if end >= max_steps:
                return max(k, max_steps)
            k = end + 1


class SimulatedParticipant:
    """Input source: computes F_h every loop step from the point's state."""

    def __init__(self, traits: ParticipantTraits, seed: int, mass_kg: float = 2.0,
                 damping_n_s_per_m: float = 8.0, effort_share: float = 1.0,
                 shown_partner_side: int | None = None):
        if not 0.0 < effort_share <= 1.0:
            raise ValueError(f"effort_share must be in (0, 1] (got {effort_share})")
        self.traits = traits
        self.effort_share = float(effort_share)
        #: the robot's side shown on screen (show_partner_plan), else None
        self.shown_partner_side = shown_partner_side
        self.rng = random.Random(seed)
        self._np_rng = np.random.default_rng(self.rng.getrandbits(63))
        self._gauss: list[float] = []
        self._gauss_i = 0
        self._noise_dt: float | None = None
        self._noise_a = self._noise_s = 0.0  # set with _noise_dt on the first step
        self.mass_kg = mass_kg
        self.damping = damping_n_s_per_m
        self.plan: _Rollout | None = None
        self.geom: TrialGeometry | None = None
        self.obstacle = False
        self.point_radius_m = 0.004
        self.onset_s = 0.0
        self.return_at_s = math.inf
        self.noise_x = self.noise_y = 0.0
        self.fx = self.fy = 0.0  # muscle-filtered feed-forward force
        self.rest = OAPlanner.towards((0.0, 0.0), (0.0, 0.0), traits.oa.b_k,
                                      traits.oa.a_d * 2.0)
        self._returning = False
        self._reaching = False
        #: this trial's side (+1/-1), the number of plan corrections, and the history the
        #: delayed perception reads (x, y, vx, vy, plan x, plan y per step since the start)
        self.trial_side = self.chosen_side = traits.oa.side
        self.replans = 0
        self.first_correction_s: float | None = None
        self._hist: list[_Step] = []
        self._next_check_s = 0.0
        k = traits.arm_stiffness_n_per_m
        self._k_arm = k
        self._b_arm = 2.0 * traits.arm_damping_ratio * math.sqrt(k * mass_kg)

    # -- trial hooks --------------------------------------------------------------------
    def begin_trial(self, geom: TrialGeometry, obstacle: bool, point_radius_m: float) -> None:
        """Target onset: choose the side; the reach starts after this trial's reaction time."""
        tr = self.traits
        self.geom = geom
        self.obstacle = obstacle
        self.point_radius_m = point_radius_m
        self.plan = None
        self._reaching = True
        self.onset_s = max(0.1, self.rng.gauss(tr.reaction_time_s, tr.reaction_time_sd_s))
        side = tr.oa.side
        if obstacle and self.rng.random() < tr.other_side_chance(geom.obstacle_distance_m):
            side = -side
        if (self.shown_partner_side in (1, -1) and side != self.shown_partner_side
                and self.rng.random() < tr.adopt_shown_side_probability):
            side = self.shown_partner_side
        self.trial_side = self.chosen_side = side
        self.replans = 0
        self.first_correction_s = None
        self._hist = []
        self.return_at_s = math.inf
        self._returning = False

    def end_trial(self) -> None:
        self.plan = None
        self._reaching = False
        if self.geom is not None:
            self.set_rest(self.geom.start_x, self.geom.start_y)

    def set_rest(self, x: float, y: float) -> None:
        """Where to hold the point between trials (before the reaction time, and idle)."""
        self.rest.gx, self.rest.gy = x, y

    # -- the force ----------------------------------------------------------------------
    def force(self, t: float, dt: float, phase: str, x: float, y: float, vx: float,
              vy: float) -> tuple[float, float]:
        """F_h [N] for this step (t: s since target onset; phase of the trial or 'idle')."""
        tr = self.traits
        share = self.effort_share
        if phase == RETURN or not self._reaching:
            if phase == RETURN:
                if not self._returning:
                    self._returning = True
                    self.return_at_s = t + tr.return_delay_s
                    self.rest.gx, self.rest.gy = x, y  # pause where the reach ended
                if t >= self.return_at_s and self._reaching:
                    g = self.geom
                    assert g is not None  # a reach follows begin_trial
                    ID = g.index_of_difficulty
                    self.rest.gx, self.rest.gy = g.start_x, g.start_y
                    self.rest.K, self.rest.D = tr.oa.stiffness(ID), tr.oa.damping(ID)
                    self._reaching = False
                    self.plan = None
            return self._hold(dt, x, y, vx, vy, share)
        if phase not in (REACH, DWELL):
            return self._hold(dt, x, y, vx, vy, share)
        g = self.geom
        assert g is not None  # a reach follows begin_trial
        if t < self.onset_s:  # before moving the arm holds the handle at the start
            nx, ny = self._noise(dt, 0.0, 0.0)
            return (share * (self._k_arm * (g.start_x - x) - self._b_arm * vx) + nx,
                    share * (self._k_arm * (g.start_y - y) - self._b_arm * vy) + ny)
        plan = self.plan
        if plan is None:  # movement start: the plan from the start, on the chosen side
            oa = tr.oa if self.trial_side == tr.oa.side else dataclasses.replace(
                tr.oa, side=self.trial_side)
            plan = self.plan = _Rollout(oa, g, self.obstacle, self.point_radius_m, dt)
            # joining a movement the partner already began: start the plan where the point
            # has got to (by progress; the side stays the chosen one)
            plan.k = plan.index_at_progress(plan.frame(x, y)[0])
            self._next_check_s = t + tr.correction_delay_s
        elif t >= self._next_check_s:
            self._maybe_correct(t, dt)
        px, py, pvx, pvy, pax, pay = plan.state()
        cx = share * (self.mass_kg * pax + self.damping * pvx)
        cy = share * (self.mass_kg * pay + self.damping * pvy)
        kx = share * (self._k_arm * (px - x) + self._b_arm * (pvx - vx))
        ky = share * (self._k_arm * (py - y) + self._b_arm * (pvy - vy))
        self._hist.append((x, y, vx, vy, px, py))
        plan.k += 1
        # the feed-forward is anticipatory (the planned command leads the muscle by its own
        # lag), so it reaches the point unfiltered; the filter state follows it so that the
        # hold after the reach starts from the force the arm produces
        self.fx, self.fy = cx, cy
        nx, ny = self._noise(dt, cx, cy)
        return cx + kx + nx, cy + ky + ny

    def _hold(self, dt: float, x: float, y: float, vx: float, vy: float,
              share: float) -> tuple[float, float]:
        """Spring to the rest point (state feedback), through the muscle lag, with noise."""
        ax, ay = self.rest.acceleration(x, y, vx, vy)
        cx = share * (self.mass_kg * ax + self.damping * vx)
        cy = share * (self.mass_kg * ay + self.damping * vy)
        a = dt / (self.traits.muscle_tau_s + dt)
        self.fx += a * (cx - self.fx)
        self.fy += a * (cy - self.fy)
        nx, ny = self._noise(dt, self.fx, self.fy)
        return self.fx + nx, self.fy + ny

    def _maybe_correct(self, t: float, dt: float) -> None:
        """Item 5 of the module docstring: mirror and re-time the plan when the seen
        deviation is too large."""
        tr = self.traits
        lag = int(round(tr.correction_delay_s / dt))
        if len(self._hist) <= lag:
            return
        sx, sy, svx, svy, px, py = self._hist[-1 - lag]
        if (sx - px) ** 2 + (sy - py) ** 2 <= tr.correction_threshold_m ** 2:
            return
        plan = self.plan
        assert plan is not None  # called with a plan (force)
        progress, lateral = plan.frame(sx, sy)
        if (self.obstacle and progress < plan.obstacle_progress
                and abs(lateral) > self.point_radius_m):
            side = 1 if lateral > 0 else -1
            if side != self.trial_side:
                plan.mirrored = not plan.mirrored
                self.trial_side = side
        d = tr.correction_delay_s
        ahead, _ = plan.frame(sx + svx * d, sy + svy * d)
        plan.k = max(plan.k, plan.index_at_progress(ahead))  # never re-timed backwards
        self.replans += 1
        if self.first_correction_s is None:
            self.first_correction_s = t
        self._next_check_s = t + d

    def _noise(self, dt: float, fx: float, fy: float) -> tuple[float, float]:
        """The signal-dependent, low-pass force noise (see the module docstring)."""
        if dt != self._noise_dt:  # OU coefficients for this step length
            self._noise_dt = dt
            self._noise_a = math.exp(-dt / self.traits.noise_tau_s)
            self._noise_s = math.sqrt(1.0 - self._noise_a ** 2)
        i = self._gauss_i
        if i >= len(self._gauss):  # unit normals drawn in blocks (cheaper than per step)
            self._gauss = self._np_rng.standard_normal(_GAUSS_BLOCK).tolist()
            i = 0
        self._gauss_i = i + 2
        a, s = self._noise_a, self._noise_s
        self.noise_x = nx = a * self.noise_x + s * self._gauss[i]
        self.noise_y = ny = a * self.noise_y + s * self._gauss[i + 1]
        tr = self.traits
        sd = tr.noise_floor_n + tr.noise_signal_fraction * math.sqrt(fx * fx + fy * fy)
        return sd * nx, sd * ny

    # -- questionnaires -----------------------------------------------------------------
    def consent(self) -> bool:
        return self.traits.consents

    def tlx_ratings(self, leader_coefficient: float, collisions: int,
                    n_trials: int) -> dict[str, int]:
        """Synthetic NASA-TLX ratings (0..100, steps of 5) after a block.

        A model, not a finding (docs/simulated_participant.md): rating_i = base_i +
        attitude * K_l + (40 collisions / n_trials for performance and frustration) +
        N(0, 6), rounded to the scale's steps and clipped to 0..100.
        """
        from station.tlx import SCALES

        tr = self.traits
        out = {}
        for i, scale in enumerate(SCALES):
            v = tr.workload_base[i] + tr.robot_attitude * leader_coefficient
            if scale in ("performance", "frustration"):
                v += 40.0 * collisions / max(1, n_trials)
            v += self.rng.gauss(0.0, 6.0)
            out[scale] = int(min(100, max(0, 5 * round(v / 5))))
        return out

    def choose_pair(self, scale_a: str, scale_b: str) -> str:
        """Pairwise TLX choice: mostly the scale this participant finds more important."""
        from station.tlx import SCALES

        imp = dict(zip(SCALES, self.traits.scale_importance))
        p_a = 1.0 / (1.0 + math.exp(-2.0 * (imp[scale_a] - imp[scale_b])))
        return scale_a if self.rng.random() < p_a else scale_b
