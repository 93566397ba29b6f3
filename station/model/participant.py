"""The simulated participant: a virtual human for `station simulate`, tests and demos.

It has its own OA plan (true parameters drawn per participant), an arm impedance that
tracks the plan, a reaction time, signal-dependent motor noise (Harris & Wolpert 1998:
force noise SD grows with the commanded force, low-pass filtered), a side preference,
dwell inside the target (its plan settles there), a return to the start, and synthetic
consent and NASA-TLX answers. Everything it produces is synthetic and labelled so.

Force on the point (reach and dwell):

.. math::  F_h = K_{arm} (x_{plan} - x) + B_{arm} (v_{plan} - v) + (\\sigma_0 + \\sigma_1 |F_{cmd}|)\\, n(t)

with n(t) a unit-variance first-order low-pass Gaussian process (time constant
``noise_tau_s``). Before its reaction time has elapsed and between trials it holds the
point at the start with the same impedance.

In a human dyad two of them act on one point, :math:`F = F_{h1} + F_{h2}`; each then
takes on its ``effort_share`` (0.5) of the commanded force, so that two partners with
the same plan move the point as one would alone.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

import numpy as np

from station.model.geometry import TrialGeometry
from station.model.oa import OAParams, OAPlanner
from station.model.trial import DWELL, REACH, RETURN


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
    workload_base: tuple[float, ...] = (50, 30, 45, 35, 50, 30)  # per TLX scale
    robot_attitude: float = 0.0  # >0: robot partner raises workload, <0: lowers it
    scale_importance: tuple[float, ...] = (3, 1, 2, 2, 3, 1)  # drives pairwise choices
    consents: bool = True


def draw_population(n: int, seed: int) -> list[ParticipantTraits]:
    """n participants with seeded individual differences (different seeds differ)."""
    rng = np.random.default_rng([seed, 7919])
    people = []
    for _ in range(n):
        rt = float(np.clip(rng.normal(0.25, 0.03), 0.17, 0.35))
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
        people.append(ParticipantTraits(
            oa=oa,
            muscle_tau_s=float(rng.uniform(0.02, 0.04)),
            reaction_time_s=rt,
            noise_floor_n=float(rng.uniform(0.03, 0.08)),
            noise_signal_fraction=float(rng.uniform(0.05, 0.10)),
            workload_base=tuple(float(v) for v in rng.uniform(20, 70, size=6)),
            robot_attitude=float(rng.choice([-1.0, 1.0]) * rng.uniform(5, 15)),
            scale_importance=tuple(float(v) for v in rng.permutation(6) + rng.uniform(0, 0.5, 6)),
        ))
    return people


_GAUSS_BLOCK = 8192  # even: two normals per step


class SimulatedParticipant:
    """Input source: computes F_h every loop step from the point's state."""

    def __init__(self, traits: ParticipantTraits, seed: int, mass_kg: float = 2.0,
                 damping_n_s_per_m: float = 8.0, effort_share: float = 1.0):
        if not 0.0 < effort_share <= 1.0:
            raise ValueError(f"effort_share must be in (0, 1] (got {effort_share})")
        self.traits = traits
        self.effort_share = float(effort_share)
        self.rng = random.Random(seed)
        self._np_rng = np.random.default_rng(self.rng.getrandbits(63))
        self._gauss: list[float] = []
        self._gauss_i = 0
        self._noise_dt = self._noise_a = self._noise_s = None
        self.mass_kg = mass_kg
        self.damping = damping_n_s_per_m
        self.intent: OAPlanner | None = None
        self.geom: TrialGeometry | None = None
        self.onset_s = 0.0
        self.return_at_s = math.inf
        self.noise_x = self.noise_y = 0.0
        self.fx = self.fy = 0.0  # muscle-filtered force
        self.rest = OAPlanner.towards((0.0, 0.0), (0.0, 0.0), traits.oa.b_k,
                                      traits.oa.a_d * 2.0)
        self._returning = False

    # -- trial hooks --------------------------------------------------------------------
    def begin_trial(self, geom: TrialGeometry, obstacle: bool, point_radius_m: float) -> None:
        """Target onset: the reach starts after this trial's reaction time."""
        tr = self.traits
        self.geom = geom
        self.intent = OAPlanner(tr.oa, geom, obstacle=obstacle, point_radius_m=point_radius_m)
        self.onset_s = max(0.1, self.rng.gauss(tr.reaction_time_s, tr.reaction_time_sd_s))
        self.return_at_s = math.inf
        self._returning = False

    def end_trial(self) -> None:
        self.intent = None
        if self.geom is not None:
            self.set_rest(self.geom.start_x, self.geom.start_y)

    def set_rest(self, x: float, y: float) -> None:
        """Where to hold the point between trials (before the reaction time, and idle)."""
        self.rest.gx, self.rest.gy = x, y

    # -- the force ----------------------------------------------------------------------
    def force(self, t: float, dt: float, phase: str, x: float, y: float, vx: float, vy: float):
        """F_h [N] for this step (t: s since target onset; phase of the trial or 'idle')."""
        tr = self.traits
        intent = self.intent
        if phase == RETURN:
            if not self._returning:
                self._returning = True
                self.return_at_s = t + tr.return_delay_s
                self.rest.gx, self.rest.gy = x, y  # pause where the reach ended
            if t >= self.return_at_s and intent is not None:
                ID = self.geom.index_of_difficulty
                self.rest.gx, self.rest.gy = self.geom.start_x, self.geom.start_y
                self.rest.K, self.rest.D = tr.oa.stiffness(ID), tr.oa.damping(ID)
                self.intent = intent = None
            ax, ay = self.rest.acceleration(x, y, vx, vy)
        elif intent is not None and t >= self.onset_s:
            ax, ay = intent.acceleration(x, y, vx, vy)
        else:
            ax, ay = self.rest.acceleration(x, y, vx, vy)
        # the arm realises the intended acceleration on the point: M a + B v (its share)
        share = self.effort_share
        cx = share * (self.mass_kg * ax + self.damping * vx)
        cy = share * (self.mass_kg * ay + self.damping * vy)
        a = dt / (tr.muscle_tau_s + dt)  # first-order neuromuscular lag
        self.fx += a * (cx - self.fx)
        self.fy += a * (cy - self.fy)
        return self._noisy(self.fx, self.fy, dt)

    def _noisy(self, fx: float, fy: float, dt: float):
        """Add the signal-dependent, low-pass force noise (see the module docstring)."""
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
        return fx + sd * nx, fy + sd * ny

    # -- questionnaires -----------------------------------------------------------------
    def consent(self) -> bool:
        return self.traits.consents

    def tlx_ratings(self, leader_coefficient: float, collisions: int, n_trials: int) -> dict:
        """Synthetic NASA-TLX ratings (0..100, steps of 5) after a block."""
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
