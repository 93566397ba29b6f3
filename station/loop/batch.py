r"""Batched simulation of whole cohorts: many simulated people's trials in one compiled call.

The scalar path (:class:`~station.loop.core.StationCore` driving
:class:`~station.model.participant.SimulatedParticipant`, :class:`~station.model.partner.RobotPartner`,
:class:`~station.model.plant.PointMass` and :class:`~station.model.trial.TrialLogic`) is the
reference and the live loop's core. This module runs the same model on a batch of trials
(any mix of people, blocks and conditions) and returns the same
:class:`~station.loop.core.FinishedTrial` objects.

How it stays the same model:

- **Parameters and random draws** are made in Python by the scalar code's own rules: each
  driver of each trial gets its own ``random.Random(seed)`` and numpy generator, drawn at the
  same points (``getrandbits(63)`` at construction; the reaction time and the side choices
  at target onset, :meth:`SimulatedParticipant.begin_trial`; unit normals in blocks of
  8192, two per step, from the first step of the hold at the start on). Planner gains,
  field constants and geometry constants come from the scalar objects
  (:class:`~station.model.oa.OAPlanner`) so that every derived float is the same.
- **The stepping** (arm impedance around the plan, the plan's rollout and its delayed
  correction, the partner's online OA plan, the plant, the trial rules with the swept-disc
  collision test, the hold at the start) is one kernel,
  :func:`station.loop.batch_kernel._run_trial` (its own module), written with the
  same floating-point operations in the same order as the scalar code. The batch's
  parameters are arrays (trials x drivers); the kernel steps each trial's state machine
  (phase, dwell, hold, reaction time, plan index, correction timer) over them.

With numba installed (``pip install 'station[batch]'``) the kernel is compiled; without it
the same code runs interpreted (identical results, slower than the scalar path). IEEE
arithmetic (+, -, *, /, sqrt) is correctly rounded in both; ``pow`` goes to the C library
in both. docs/power.md gives the measured equivalence and every difference found.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

import numpy as np

from station.loop.core import HOLD_SPEED_M_PER_S, FinishedTrial, TrialSetup
from station.loop.batch_kernel import (
    COMPILED, D_BARM, D_BETA, D_CDELAY, D_D, D_K, D_KARM, D_LAG, D_LAM, D_MAXSTEPS, D_NA,
    D_NFLOOR, D_NFRAC, D_NS, D_ONSET, D_OPROG, D_PLEN, D_PUX, D_PUY, D_REST_D, D_REST_K,
    D_RET_D, D_RET_K, D_RETDELAY, D_SHARE, D_SHX, D_SHY, D_SIDE, D_TAU, D_THR2, N_DP, N_RES,
    N_SAMPLE_COLS, N_TP, R_DUR, R_ENTRY, R_MINC, R_MT, R_NREC, R_ONSET, R_OUTCOME, R_RTO,
    R_SIDE, R_STATUS, ST_NOISE, ST_OK, T_DAMP, T_DT, T_DWELL, T_DWELL_EPS, T_EVERY, T_HALF,
    T_HOLD, T_HOLD_EPS, T_HOLD_SPEED2, T_KD, T_KEY0, T_KEYP, T_KL, T_KP, T_MASS, T_MAXHOLD,
    T_NDRV, T_OAX, T_OAY, T_OBST, T_OBX, T_OBY, T_ONSET2, T_PARTNER, T_PBETA, T_PD, T_PDELAY,
    T_PGAIN, T_PINV, T_PK, T_PLAM, T_PSHX, T_PSHY, T_RADIUS, T_RAWUX, T_RAWUY, T_REACH_TO,
    T_RETURN_TO, T_RT2, T_SETTLE2, T_START_R2, T_SUX, T_SUY, T_SX, T_SY, T_TX, T_TY, _DWELL,
    _O_COLLISION, _O_SUCCESS, _O_TIMEOUT, _REACH, _RETURN, run_many, run_one)
from station.model.geometry import TrialGeometry
from station.model.oa import OAParams, OAPlanner
from station.model.participant import _GAUSS_BLOCK, ParticipantTraits
from station.model.trial import (ABORTED, COLLISION, DWELL, REACH, RETURN,
                                 RETURN_SETTLE_SPEED_M_PER_S, SUCCESS, TIMEOUT)

__all__ = ["COMPILED", "TrialJob", "simulate_trials"]

PLAN_HORIZON_S = 8.0  # as _Rollout's default horizon
MAX_HOLD_S = 60.0  # a hold longer than this (never seen) goes to the scalar path
_PHASE_NAMES = {_REACH: REACH, _DWELL: DWELL, _RETURN: RETURN}
_OUTCOMES = {_O_SUCCESS: SUCCESS, _O_COLLISION: COLLISION, _O_TIMEOUT: TIMEOUT}
#: one recorded sample as the scalar core records it (SAMPLE_COLUMNS order; None: no value)
SampleRow = tuple[float, str, float, float, float, float, float, float, float, float,
                  float | None, float | None, float | None, float | None]
#: the distinct plans of a call, numbered (what the scalar plan cache keys a plan by)
_PlanKeys = dict[tuple[object, ...], int]



@dataclass(frozen=True)
class TrialJob:
    """One trial to simulate: what :func:`station.session.simulate._run_block` gives the
    scalar core (the setup, each driver's traits, seed, effort share and shown side)."""

    setup: TrialSetup
    traits: tuple[ParticipantTraits, ...]
    seeds: tuple[int, ...]
    shares: tuple[float, ...]
    shown_partner_side: int | None
    mass_kg: float
    damping_n_s_per_m: float
    dt: float
    record_every: int = 1



# ------------------------------------------------------------------------------------------
# Python side: parameters and draws, by the scalar code's rules

def _begin_draws(traits: ParticipantTraits, seed: int, obstacle: bool, geom: TrialGeometry,
                 shown: int | None) -> tuple[np.random.Generator, float, int]:
    """SimulatedParticipant(seed) then begin_trial's draws: (noise generator, RT onset,
    side)."""
    rng = random.Random(seed)
    np_rng = np.random.default_rng(rng.getrandbits(63))
    onset = max(0.1, rng.gauss(traits.reaction_time_s, traits.reaction_time_sd_s))
    side = traits.oa.side
    if obstacle and rng.random() < traits.other_side_chance(geom.obstacle_distance_m):
        side = -side
    if shown in (1, -1) and side != shown and rng.random() < traits.adopt_shown_side_probability:
        side = shown
    return np_rng, onset, side


def _trial_arrays(job: TrialJob, keys: _PlanKeys
                  ) -> tuple[np.ndarray, np.ndarray, list[np.random.Generator]]:
    """(tp, dp, noise generators) of one job; ``keys`` numbers the distinct plans (a
    plan's key: what the scalar code's plan cache keys it by, :func:`_plan_steps`)."""
    s = job.setup
    g, rules, dt = s.geom, s.rules, job.dt
    tp = np.zeros(N_TP)
    tp[T_DT] = dt
    tp[T_SX], tp[T_SY], tp[T_TX], tp[T_TY] = g.start_x, g.start_y, g.target_x, g.target_y
    tp[T_RT2] = (0.5 * g.target_width_m) ** 2
    tp[T_OAX], tp[T_OAY], tp[T_OBX], tp[T_OBY] = (g.obstacle_ax, g.obstacle_ay, g.obstacle_bx,
                                                  g.obstacle_by)
    tp[T_OBST] = 1.0 if s.obstacle else 0.0
    tp[T_DWELL] = rules.dwell_s
    tp[T_DWELL_EPS] = rules.dwell_s - 1e-12
    tp[T_REACH_TO], tp[T_RETURN_TO] = rules.reach_timeout_s, rules.return_timeout_s
    tp[T_ONSET2] = rules.onset_speed_m_per_s ** 2
    tp[T_RADIUS] = rules.point_radius_m
    tp[T_START_R2] = rules.start_radius_m ** 2
    tp[T_HOLD] = s.hold_at_start_s
    tp[T_HOLD_EPS] = s.hold_at_start_s - 1e-12
    tp[T_HOLD_SPEED2] = HOLD_SPEED_M_PER_S ** 2
    tp[T_SETTLE2] = RETURN_SETTLE_SPEED_M_PER_S ** 2
    tp[T_EVERY] = job.record_every
    tp[T_MASS], tp[T_DAMP] = job.mass_kg, job.damping_n_s_per_m
    tp[T_MAXHOLD] = int(MAX_HOLD_S / dt)
    if s.partner_params is not None and s.leader_coefficient > 0:
        pp = OAPlanner(s.partner_params, g, point_radius_m=rules.point_radius_m)
        if pp.obstacle != s.obstacle:  # the kernel shares one obstacle flag
            raise ValueError("the partner's obstacle flag differs from the trial's")
        tp[T_PARTNER] = 1.0
        tp[T_KL], tp[T_KP], tp[T_KD] = s.leader_coefficient, s.kp_n_per_m, s.kd_n_s_per_m
        tp[T_PDELAY], tp[T_PGAIN] = s.partner_start_delay_s, s.partner_phase_stop_gain_per_m2
        tp[T_PK], tp[T_PD], tp[T_PLAM], tp[T_PBETA] = pp.K, pp.D, pp.lam, pp.beta
        tp[T_PSHX], tp[T_PSHY] = pp.shx, pp.shy
    # the obstacle's 1 / |b - a|^2 as OAPlanner has it (shared by every planner of the trial)
    ddx, ddy = g.obstacle_bx - g.obstacle_ax, g.obstacle_by - g.obstacle_ay
    den = ddx * ddx + ddy * ddy
    tp[T_PINV] = 1.0 / den if den > 0 else 0.0
    tp[T_NDRV] = len(job.traits)
    # side_passed's frame (station.model.geometry.side_passed)
    ux, uy = g.target_x - g.start_x, g.target_y - g.start_y
    L = math.hypot(ux, uy)
    tp[T_RAWUX], tp[T_RAWUY] = ux, uy
    tp[T_SUX], tp[T_SUY], tp[T_HALF] = ux / L, uy / L, 0.5 * L
    dp = np.zeros((3, N_DP))
    if tp[T_PARTNER] > 0:
        d = dp[2]
        d[D_K], d[D_D], d[D_LAM], d[D_BETA], d[D_SHX], d[D_SHY] = (pp.K, pp.D, pp.lam, pp.beta,
                                                                   pp.shx, pp.shy)
        d[D_MAXSTEPS] = int(PLAN_HORIZON_S / dt)
        d[D_PUX], d[D_PUY], d[D_PLEN] = tp[T_SUX], tp[T_SUY], L
        tp[T_KEYP] = keys.setdefault(("partner", repr(s.partner_params), repr(g),
                                      repr(rules.point_radius_m), repr(dt)), len(keys))
    gens = []
    # the participant's plan frame (_PlanSteps)
    Lp = math.hypot(g.target_x - g.start_x, g.target_y - g.start_y)
    for j, tr in enumerate(job.traits):
        np_rng, onset, side = _begin_draws(tr, job.seeds[j], s.obstacle, g,
                                           job.shown_partner_side)
        gens.append(np_rng)
        oa = tr.oa if side == tr.oa.side else _replace_side(tr.oa, side)
        pl = OAPlanner(oa, g, obstacle=s.obstacle, point_radius_m=rules.point_radius_m)
        d = dp[j]
        d[D_SHARE], d[D_ONSET], d[D_SIDE] = job.shares[j], onset, side
        d[D_K], d[D_D], d[D_LAM], d[D_BETA], d[D_SHX], d[D_SHY] = (pl.K, pl.D, pl.lam, pl.beta,
                                                                   pl.shx, pl.shy)
        d[D_MAXSTEPS] = int(PLAN_HORIZON_S / dt)
        k = tr.arm_stiffness_n_per_m
        d[D_KARM] = k
        d[D_BARM] = 2.0 * tr.arm_damping_ratio * math.sqrt(k * job.mass_kg)
        d[D_TAU] = tr.muscle_tau_s
        d[D_NA] = a = math.exp(-dt / tr.noise_tau_s)
        d[D_NS] = math.sqrt(1.0 - a ** 2)
        d[D_NFLOOR], d[D_NFRAC] = tr.noise_floor_n, tr.noise_signal_fraction
        d[D_RETDELAY] = tr.return_delay_s
        d[D_REST_K], d[D_REST_D] = tr.oa.b_k, tr.oa.a_d * 2.0
        ID = g.index_of_difficulty
        d[D_RET_K], d[D_RET_D] = tr.oa.stiffness(ID), tr.oa.damping(ID)
        d[D_CDELAY] = tr.correction_delay_s
        d[D_THR2] = tr.correction_threshold_m ** 2
        d[D_LAG] = int(round(tr.correction_delay_s / dt))
        d[D_PUX], d[D_PUY] = (g.target_x - g.start_x) / Lp, (g.target_y - g.start_y) / Lp
        d[D_PLEN] = Lp
        d[D_OPROG] = g.obstacle_distance_m / Lp
        tp[T_KEY0 + j] = keys.setdefault((repr(oa), repr(g), bool(s.obstacle),
                                          repr(float(rules.point_radius_m)), repr(float(dt))),
                                         len(keys))
    return tp, dp, gens


def _replace_side(oa: OAParams, side: int) -> OAParams:
    import dataclasses

    return dataclasses.replace(oa, side=side)


class _Buffers:
    """Work arrays shared by the trials of one call (the kernel is sequential)."""

    def __init__(self, dt: float) -> None:
        n = int(PLAN_HORIZON_S / dt) + 1
        self.plans = np.zeros((3, n, 6))
        self.progs = np.zeros((3, n))
        self.pstate = np.full((3, 2), -1, np.int64)
        self.hist = np.zeros((2, n, 6))


def _noise(gens: list[np.random.Generator], blocks: int
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The drivers' unit normals, ``blocks`` blocks each, in one flat array: (normals,
    offsets (2,), counts (2,))."""
    n = blocks * _GAUSS_BLOCK
    flat = np.empty(max(1, len(gens)) * n)
    for j, g in enumerate(gens):
        for b in range(blocks):  # block by block, as the scalar code draws them
            g.standard_normal(_GAUSS_BLOCK, out=flat[j * n + b * _GAUSS_BLOCK:
                                                   j * n + (b + 1) * _GAUSS_BLOCK])
    offs = np.array([0, n if len(gens) > 1 else 0], np.int64)
    lens = np.array([n, n if len(gens) > 1 else 0], np.int64)
    return flat, offs, lens


def _finished(job: TrialJob, r: np.ndarray, samples: list[SampleRow]) -> FinishedTrial:
    s = job.setup
    outcome = _OUTCOMES.get(int(r[R_OUTCOME]), ABORTED)

    def opt(v: float) -> float | None:
        return None if v != v else float(v)

    side = int(r[R_SIDE])
    return FinishedTrial(
        setup=s, outcome=outcome, movement_time_s=opt(r[R_MT]), onset_s=opt(r[R_ONSET]),
        target_entry_s=opt(r[R_ENTRY]), duration_s=float(r[R_DUR]),
        min_clearance_m=None if r[R_MINC] == math.inf else float(r[R_MINC]),
        side_passed=(side if side != 0 else None) if s.obstacle else None,
        missed_deadlines=0, return_timed_out=bool(r[R_RTO]), samples=samples)


def _sample_tuples(arr: np.ndarray, n: int, reach_only: bool = False) -> list[SampleRow]:
    """Kernel sample rows as the core's tuples (phase names; None for NaN); ``reach_only``:
    the reach and dwell rows only (what the fit reads)."""
    out: list[SampleRow] = []
    names = _PHASE_NAMES
    rows = arr[:n]
    if reach_only:
        rows = rows[rows[:, 1] != _RETURN]
    for row in rows.tolist():
        ref = None if row[10] != row[10] else row[10]
        refy = None if row[11] != row[11] else row[11]
        f2x = None if row[12] != row[12] else row[12]
        f2y = None if row[13] != row[13] else row[13]
        out.append((row[0], names[int(row[1])], row[2], row[3], row[4], row[5], row[6],
                    row[7], row[8], row[9], ref, refy, f2x, f2y))
    return out


def _scalar(job: TrialJob) -> FinishedTrial:
    """The reference path for one job (used for what the kernel hands back)."""
    from station.loop.core import StationCore
    from station.model.participant import SimulatedParticipant
    from station.model.plant import PointMass

    inputs = [SimulatedParticipant(tr, seed=job.seeds[j], mass_kg=job.mass_kg,
                                   damping_n_s_per_m=job.damping_n_s_per_m,
                                   effort_share=job.shares[j],
                                   shown_partner_side=job.shown_partner_side)
              for j, tr in enumerate(job.traits)]
    plant = PointMass(job.mass_kg, job.damping_n_s_per_m)
    plant.place(job.setup.geom.start_x, job.setup.geom.start_y)
    core = StationCore(plant, job.dt, inputs, record_every=job.record_every)
    core.arm(job.setup)
    while (done := core.step()) is None:
        pass
    return done


def simulate_trials(jobs: "list[TrialJob]", *, keep_samples: bool = False,
                    noise_blocks: int = 1, fit_samples_only: bool = False
                    ) -> list[FinishedTrial]:
    """Run the jobs in the batch kernel; the FinishedTrials in the jobs' order.

    ``keep_samples``: the recorded samples as the scalar core records them (else an empty
    list: outcomes, MT, onset, side passed, clearance only). ``fit_samples_only`` (with
    ``keep_samples``): only what the fit reads, the reach and dwell samples of successful
    trials. A trial that needs more noise
    than drawn is run again with more (the draws are a stream: the same numbers plus the
    next); one the kernel cannot hold (a hold at the start over MAX_HOLD_S, a reach past the
    plan's horizon) runs on the scalar path."""
    if not jobs:
        return []
    dts = {j.dt for j in jobs}
    if len(dts) != 1:
        raise ValueError("one step length per batch")
    buf = _Buffers(dts.pop())
    if len(jobs) > CHUNK_TRIALS:
        # the noise of a chunk is drawn at once (64 KiB per trial and driver): chunks keep
        # the memory bounded; the plan buffers carry over (plans ordered across chunks)
        keys: _PlanKeys = {}
        order = sorted(range(len(jobs)), key=lambda i: _plan_order_key(jobs[i], keys))
        out: list[FinishedTrial | None] = [None] * len(jobs)
        for a in range(0, len(order), CHUNK_TRIALS):
            part = order[a:a + CHUNK_TRIALS]
            for i, done in zip(part, _simulate_chunk([jobs[i] for i in part], buf,
                                                     keep_samples, noise_blocks,
                                                     fit_samples_only, keys)):
                out[i] = done
        return _all_done(out)
    return _simulate_chunk(jobs, buf, keep_samples, noise_blocks, fit_samples_only, {})


CHUNK_TRIALS = 2048


def _plan_order_key(job: TrialJob, keys: _PlanKeys) -> int:
    # person, condition, partner: the trials of one plan end up in one chunk (the side is
    # drawn later; each chunk is then ordered by the exact plan key)
    s = job.setup
    return keys.setdefault(("order", id(job.traits[0]), repr(s.geom), bool(s.obstacle),
                            repr(s.partner_params)), len(keys))


def _simulate_chunk(jobs: list[TrialJob], buf: _Buffers, keep_samples: bool, noise_blocks: int,
                    fit_samples_only: bool, keys: _PlanKeys) -> list[FinishedTrial]:
    """simulate_trials on one chunk; ``keys``: the plan numbers of the whole call (the plan
    buffers in ``buf`` are labelled with them)."""
    out: list[FinishedTrial | None] = [None] * len(jobs)
    prepared_all = [_trial_arrays(j, keys) for j in jobs]
    # trials of one plan one after the other: they read the rows it computed (any order
    # gives the same trials; each is independent of the others)
    order = sorted(range(len(jobs)), key=lambda i: (prepared_all[i][0][T_KEY0],
                                                    prepared_all[i][0][T_KEYP]))
    todo = [(i, noise_blocks) for i in order]
    first = True
    while todo:
        retry = []
        prepared = ([prepared_all[i] for i, _ in todo] if first
                    else [_trial_arrays(jobs[i], keys) for i, _ in todo])
        first = False
        noises = [_noise(gens, blocks) for (_, blocks), (_, _, gens) in zip(todo, prepared)]
        if keep_samples:
            for (i, blocks), (tp, dp, _), (flat, offs, lens) in zip(todo, prepared, noises):
                n_rec = int(lens[0] // 2) // jobs[i].record_every + 2
                samples = np.zeros((n_rec, N_SAMPLE_COLS))
                res = np.zeros(N_RES)
                run_one(tp, dp, flat, offs, lens, buf.plans, buf.progs, buf.pstate, buf.hist,
                           samples,
                           True, res)
                if res[R_STATUS] == ST_OK:
                    if fit_samples_only and int(res[R_OUTCOME]) != _O_SUCCESS:
                        kept = []
                    else:
                        kept = _sample_tuples(samples, int(res[R_NREC]), fit_samples_only)
                    out[i] = _finished(jobs[i], res, kept)
                else:
                    retry.append((i, blocks, int(res[R_STATUS])))
        else:
            tps = np.stack([p[0] for p in prepared])
            dps = np.stack([p[1] for p in prepared])
            sizes = np.array([len(f) for f, _, _ in noises], np.int64)
            starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
            flat = np.concatenate([f for f, _, _ in noises])
            offs = np.stack([o for _, o, _ in noises]) + starts[:, None]
            lens = np.stack([n for _, _, n in noises])
            res = np.zeros((len(todo), N_RES))
            run_many(tps, dps, flat, offs, lens, buf.plans, buf.progs, buf.pstate, buf.hist,
                        res)
            for r, (i, blocks) in enumerate(todo):
                if res[r, R_STATUS] == ST_OK:
                    out[i] = _finished(jobs[i], res[r], [])
                else:
                    retry.append((i, blocks, int(res[r, R_STATUS])))
        todo = []
        for i, blocks, status in retry:
            if status == ST_NOISE and blocks < 64:
                todo.append((i, max(1, 2 * blocks)))  # the same stream, drawn further
            else:
                done = _scalar(jobs[i])
                if not keep_samples or (fit_samples_only and done.outcome != SUCCESS):
                    done.samples = []
                elif fit_samples_only:
                    done.samples = [r for r in done.samples if r[1] != RETURN]
                out[i] = done
    return _all_done(out)


def _all_done(out: list[FinishedTrial | None]) -> list[FinishedTrial]:
    """The chunk's trials, every one of them run (in the kernel or on the scalar path)."""
    done = [d for d in out if d is not None]
    assert len(done) == len(out), "a job was not run"
    return done
