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
  collision test, the hold at the start) is one kernel, :func:`_run_trial`, written with the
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
from station.model.field import P_FLOOR, V_EPS
from station.model.oa import OAPlanner
from station.model.participant import _GAUSS_BLOCK, ParticipantTraits
from station.model.plant import REST_SPEED_M_PER_S
from station.model.trial import (ABORTED, COLLISION, DONE, DWELL, REACH, RETURN,
                                 RETURN_SETTLE_SPEED_M_PER_S, SUCCESS, TIMEOUT)

try:  # the optional compiled kernel
    import numba as _numba

    def _jit(f):
        return _numba.njit(cache=True, nogil=True, error_model="numpy")(f)

    COMPILED = True
except ImportError:  # pragma: no cover - exercised where numba is absent
    def _jit(f):
        return f

    COMPILED = False

PLAN_HORIZON_S = 8.0  # as _Rollout's default horizon
MAX_HOLD_S = 60.0  # a hold longer than this (never seen) goes to the scalar path

# --- column indices of the per-trial array (tp) ------------------------------------------
(T_DT, T_SX, T_SY, T_TX, T_TY, T_RT2, T_OAX, T_OAY, T_OBX, T_OBY, T_OBST, T_DWELL,
 T_REACH_TO, T_RETURN_TO, T_ONSET2, T_RADIUS, T_START_R2, T_HOLD, T_EVERY, T_MASS, T_DAMP,
 T_PARTNER, T_KL, T_KP, T_KD, T_PDELAY, T_PGAIN, T_PK, T_PD, T_PLAM, T_PBETA, T_PSHX,
 T_PSHY, T_PINV, T_NDRV, T_SUX, T_SUY, T_HALF, T_RAWUX, T_RAWUY, T_MAXHOLD, T_HOLD_SPEED2,
 T_SETTLE2, T_DWELL_EPS, T_HOLD_EPS, T_KEY0, T_KEY1, T_KEYP) = range(48)
N_TP = 48
# --- column indices of the per-driver array (dp) -----------------------------------------
(D_SHARE, D_ONSET, D_SIDE, D_K, D_D, D_LAM, D_BETA, D_SHX, D_SHY, D_MAXSTEPS, D_KARM,
 D_BARM, D_TAU, D_NA, D_NS, D_NFLOOR, D_NFRAC, D_RETDELAY, D_REST_K, D_REST_D, D_RET_K,
 D_RET_D, D_CDELAY, D_THR2, D_LAG, D_PUX, D_PUY, D_PLEN, D_OPROG) = range(29)
N_DP = 29
# phases in the kernel
_HOLD, _REACH, _DWELL, _RETURN, _DONE = 0, 1, 2, 3, 4
_PHASE_NAMES = {_REACH: REACH, _DWELL: DWELL, _RETURN: RETURN}
# outcomes / status codes
_O_NONE, _O_SUCCESS, _O_COLLISION, _O_TIMEOUT = 0, 1, 2, 3
_OUTCOMES = {_O_SUCCESS: SUCCESS, _O_COLLISION: COLLISION, _O_TIMEOUT: TIMEOUT}
ST_OK, ST_NOISE, ST_OVERFLOW = 0, 1, 2
# result columns (res)
(R_STATUS, R_OUTCOME, R_MT, R_ONSET, R_ENTRY, R_DUR, R_MINC, R_SIDE, R_RTO, R_NREC,
 R_STEPS) = range(11)
N_RES = 11
N_SAMPLE_COLS = 14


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
# the kernel (numba nopython subset: floats, ints, arrays)

@_jit
def _seg_dist(px, py, ax, ay, bx, by):
    # station.model.geometry.point_segment_distance
    dx = bx - ax
    dy = by - ay
    den = dx * dx + dy * dy
    t = 0.0 if den == 0.0 else ((px - ax) * dx + (py - ay) * dy) / den
    t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
    ex = ax + t * dx - px
    ey = ay + t * dy - py
    return math.sqrt(ex * ex + ey * ey)


@_jit
def _orient(ax, ay, bx, by, cx, cy):
    v = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    return (1 if v > 0 else 0) - (1 if v < 0 else 0)


@_jit
def _on_seg(ax, ay, bx, by, cx, cy):
    return min(ax, bx) <= cx <= max(ax, bx) and min(ay, by) <= cy <= max(ay, by)


@_jit
def _segseg(p1x, p1y, p2x, p2y, q1x, q1y, q2x, q2y):
    # station.model.geometry.segment_segment_distance
    o1 = _orient(p1x, p1y, p2x, p2y, q1x, q1y)
    o2 = _orient(p1x, p1y, p2x, p2y, q2x, q2y)
    o3 = _orient(q1x, q1y, q2x, q2y, p1x, p1y)
    o4 = _orient(q1x, q1y, q2x, q2y, p2x, p2y)
    cross = o1 != o2 and o3 != o4
    if not cross:
        cross = ((o1 == 0 and _on_seg(p1x, p1y, p2x, p2y, q1x, q1y))
                 or (o2 == 0 and _on_seg(p1x, p1y, p2x, p2y, q2x, q2y))
                 or (o3 == 0 and _on_seg(q1x, q1y, q2x, q2y, p1x, p1y))
                 or (o4 == 0 and _on_seg(q1x, q1y, q2x, q2y, p2x, p2y)))
    if cross:
        return 0.0
    return min(_seg_dist(p1x, p1y, q1x, q1y, q2x, q2y), _seg_dist(p2x, p2y, q1x, q1y, q2x, q2y),
               _seg_dist(q1x, q1y, p1x, p1y, p2x, p2y), _seg_dist(q2x, q2y, p1x, p1y, p2x, p2y))


@_jit
def _oa_acc(x, y, vx, vy, K, D, gx, gy, obst, ax, ay, dx, dy, inv_den, shx, shy, lam, beta,
            radius):
    """OAPlanner.acceleration with park_xy inlined (same operations, same order)."""
    accx = K * (gx - x) - D * vx
    accy = K * (gy - y) - D * vy
    if obst:
        t = ((x - ax) * dx + (y - ay) * dy) * inv_den
        t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
        w = 1.0 - abs(2.0 * t - 1.0)
        cx = ax + t * dx + w * shx
        cy = ay + t * dy + w * shy
        rx = x - cx
        ry = y - cy
        p = math.sqrt(rx * rx + ry * ry)
        speed = math.sqrt(vx * vx + vy * vy)
        if speed < V_EPS or p == 0.0:  # park_xy's (0, 0) is added, as the scalar code does
            return accx + 0.0, accy + 0.0
        q = p - radius
        if q < P_FLOOR:
            q = P_FLOOR
        vr = vx * rx + vy * ry
        cos = vr / (speed * p)
        if cos >= 0.0:
            return accx + 0.0, accy + 0.0
        if cos < -1.0:
            cos = -1.0
        inv_sp = 1.0 / (speed * p)
        k = vr * inv_sp / (p * p)
        gcx = vx * inv_sp - k * rx
        gcy = vy * inv_sp - k * ry
        amp = lam * (-cos) ** (beta - 1.0) * speed / q
        cp = cos / (q * p)
        accx += amp * (beta * gcx - cp * rx)
        accy += amp * (beta * gcy - cp * ry)
    return accx, accy


@_jit
def _plan_extend(plan, prog, n_have, k, d, tp):
    """Extend driver d's plan buffer (rows x, y, vx, vy, ax, ay) to index k (as
    _PlanSteps.extend; the values do not depend on the chunking)."""
    dt = tp[T_DT]
    sx, sy = tp[T_SX], tp[T_SY]
    ux, uy, L = d[D_PUX], d[D_PUY], d[D_PLEN]
    obst = tp[T_OBST] > 0.5
    ax, ay = tp[T_OAX], tp[T_OAY]
    ddx, ddy = tp[T_OBX] - ax, tp[T_OBY] - ay
    inv = tp[T_PINV]
    n = n_have
    while n <= k:
        x, y, vx, vy = plan[n - 1, 0], plan[n - 1, 1], plan[n - 1, 2], plan[n - 1, 3]
        vx += dt * plan[n - 1, 4]
        vy += dt * plan[n - 1, 5]
        x += dt * vx
        y += dt * vy
        a1, a2 = _oa_acc(x, y, vx, vy, d[D_K], d[D_D], tp[T_TX], tp[T_TY], obst, ax, ay, ddx,
                         ddy, inv, d[D_SHX], d[D_SHY], d[D_LAM], d[D_BETA], tp[T_RADIUS])
        plan[n, 0], plan[n, 1], plan[n, 2], plan[n, 3] = x, y, vx, vy
        plan[n, 4], plan[n, 5] = a1, a2
        rx, ry = x - sx, y - sy
        prog[n] = (rx * ux + ry * uy) / L
        n += 1
    return n


@_jit
def _index_at_progress(plan, prog, n_have, k, progress, d, tp):
    """_Rollout.index_at_progress: the first plan step j in k..max_steps with
    prog[j] >= progress, else max_steps (returns (index, plan length now))."""
    max_steps = int(d[D_MAXSTEPS])
    if k > max_steps:
        return max_steps, n_have
    j = k
    while j <= max_steps:
        if j >= n_have:
            n_have = _plan_extend(plan, prog, n_have, j, d, tp)
        if prog[j] >= progress:
            return j, n_have
        j += 1
    return max_steps, n_have


@_jit
def _run_trial(tp, dp, noise, noff, nlen, plans, progs, pstate, hist, samples, keep, res):
    """One trial from arming to its end: StationCore.step() repeated (module doc).

    tp: (N_TP,) trial values; dp: (3, N_DP) the drivers and the partner's plan; noise: unit
    normals, driver j's from noff[j] on, nlen[j] of them; plans: (3, max_steps + 1, 6) and
    progs (3, max_steps + 1) plan buffers, pstate (3, 2) each buffer's plan key and rows
    computed (kept from trial to trial: trials of the same plan read the same rows); hist: (2, n_hist, 6) perception history; samples: (n_rec, 14) output (NaN for None;
    phase code in column 1) when keep; res: (N_RES,) results."""
    dt = tp[T_DT]
    nd = int(tp[T_NDRV])
    mass, damp = tp[T_MASS], tp[T_DAMP]
    sx, sy, tx, ty = tp[T_SX], tp[T_SY], tp[T_TX], tp[T_TY]
    oax, oay, obx, oby = tp[T_OAX], tp[T_OAY], tp[T_OBX], tp[T_OBY]
    obst = tp[T_OBST] > 0.5
    radius = tp[T_RADIUS]
    every = int(tp[T_EVERY])
    max_hold = int(tp[T_MAXHOLD])
    n_rec_max = samples.shape[0]
    n_hist_max = hist.shape[1]
    # plant
    x, y, vx, vy = sx, sy, 0.0, 0.0
    # drivers' state
    fx = np.zeros(2)
    fy = np.zeros(2)
    nsx = np.zeros(2)
    nsy = np.zeros(2)
    gi = np.zeros(2, np.int64)
    rest_gx = np.full(2, sx)
    rest_gy = np.full(2, sy)
    rest_k = np.zeros(2)
    rest_d = np.zeros(2)
    reaching = np.zeros(2, np.bool_)
    returning = np.zeros(2, np.bool_)
    return_at = np.full(2, np.inf)
    has_plan = np.zeros(2, np.bool_)
    pk = np.zeros(2, np.int64)
    mirrored = np.zeros(2, np.bool_)
    side = np.zeros(2)
    next_check = np.zeros(2)
    n_hist = np.zeros(2, np.int64)
    partner_cached = tp[T_PARTNER] > 0.5 and tp[T_PGAIN] == 0.0
    for s in range(3):
        if s < nd or (s == 2 and partner_cached):
            key = int(tp[T_KEY0 + s])
            if pstate[s, 0] != key:
                _init_plan(tp, dp[s], plans[s], progs[s])
                pstate[s, 0] = key
                pstate[s, 1] = 1
    p_m = 0
    for j in range(nd):
        rest_k[j] = dp[j, D_REST_K]
        rest_d[j] = dp[j, D_REST_D]
    # partner state
    partner = tp[T_PARTNER] > 0.5
    px_, py_, pvx, pvy = sx, sy, 0.0, 0.0
    p_running = False
    # trial logic state
    mode_trial = False
    phase = _HOLD
    hold_s = 0.0
    hold_steps = 0
    lt = 0.0
    outcome = _O_NONE
    onset = np.nan
    dwell_start = np.nan
    entry = np.nan
    mt = np.nan
    return_start = np.nan
    minc = np.inf
    rto = False
    step_index = 0
    n_rec = 0
    side_passed = 0
    side_done = False
    total = 0
    f_out = np.zeros((2, 2))
    while True:
        total += 1
        x0, y0, vx0, vy0 = x, y, vx, vy
        if mode_trial:
            ph = phase
            t = lt + dt
        else:
            ph = _HOLD  # "idle" for the inputs
            t = 0.0
        fhx = 0.0
        fhy = 0.0
        for j in range(nd):
            share = dp[j, D_SHARE]
            i = gi[j]
            if i + 2 > nlen[j]:
                res[R_STATUS] = ST_NOISE
                return
            hold = False
            if ph == _RETURN or not reaching[j]:
                if ph == _RETURN:
                    if not returning[j]:
                        returning[j] = True
                        return_at[j] = t + dp[j, D_RETDELAY]
                        rest_gx[j], rest_gy[j] = x0, y0
                    if t >= return_at[j] and reaching[j]:
                        rest_gx[j], rest_gy[j] = sx, sy
                        rest_k[j], rest_d[j] = dp[j, D_RET_K], dp[j, D_RET_D]
                        reaching[j] = False
                        has_plan[j] = False
                hold = True
            elif ph != _REACH and ph != _DWELL:
                hold = True
            if hold:
                ax = rest_k[j] * (rest_gx[j] - x0) - rest_d[j] * vx0
                ay = rest_k[j] * (rest_gy[j] - y0) - rest_d[j] * vy0
                cx = share * (mass * ax + damp * vx0)
                cy = share * (mass * ay + damp * vy0)
                a = dt / (dp[j, D_TAU] + dt)
                fx[j] += a * (cx - fx[j])
                fy[j] += a * (cy - fy[j])
                sigx, sigy = fx[j], fy[j]
                bx, by = fx[j], fy[j]
            elif t < dp[j, D_ONSET]:
                bx = share * (dp[j, D_KARM] * (sx - x0) - dp[j, D_BARM] * vx0)
                by = share * (dp[j, D_KARM] * (sy - y0) - dp[j, D_BARM] * vy0)
                sigx, sigy = 0.0, 0.0
            else:
                d = dp[j]
                plan, prog = plans[j], progs[j]
                ux, uy, L = d[D_PUX], d[D_PUY], d[D_PLEN]
                if not has_plan[j]:
                    has_plan[j] = True
                    mirrored[j] = False
                    pk[j] = 0
                    rx, ry = x0 - sx, y0 - sy
                    k, npl = _index_at_progress(plan, prog, pstate[j, 1], 0,
                                                (rx * ux + ry * uy) / L, d, tp)
                    pstate[j, 1] = npl
                    pk[j] = k
                    next_check[j] = t + d[D_CDELAY]
                elif t >= next_check[j]:
                    lag = int(d[D_LAG])
                    if n_hist[j] > lag:
                        h = n_hist[j] - 1 - lag
                        hsx, hsy = hist[j, h, 0], hist[j, h, 1]
                        hvx, hvy = hist[j, h, 2], hist[j, h, 3]
                        hpx, hpy = hist[j, h, 4], hist[j, h, 5]
                        if (hsx - hpx) ** 2 + (hsy - hpy) ** 2 > d[D_THR2]:
                            rx, ry = hsx - sx, hsy - sy
                            progress = (rx * ux + ry * uy) / L
                            lateral = ux * ry - uy * rx
                            if obst and progress < d[D_OPROG] and abs(lateral) > radius:
                                s = 1.0 if lateral > 0 else -1.0
                                if s != side[j]:
                                    mirrored[j] = not mirrored[j]
                                    side[j] = s
                            cd = d[D_CDELAY]
                            rx, ry = hsx + hvx * cd - sx, hsy + hvy * cd - sy
                            k, npl = _index_at_progress(plan, prog, pstate[j, 1], pk[j],
                                                        (rx * ux + ry * uy) / L, d, tp)
                            pstate[j, 1] = npl
                            if k > pk[j]:
                                pk[j] = k
                            next_check[j] = t + cd
                kk = pk[j]
                ms = int(d[D_MAXSTEPS])
                if kk > ms:
                    kk = ms
                if kk >= pstate[j, 1]:
                    pstate[j, 1] = _plan_extend(plan, prog, pstate[j, 1], kk, d, tp)
                ppx, ppy, ppvx, ppvy = plan[kk, 0], plan[kk, 1], plan[kk, 2], plan[kk, 3]
                pax, pay = plan[kk, 4], plan[kk, 5]
                if mirrored[j]:
                    nx, ny = -uy, ux
                    dd = (ppx - sx) * nx + (ppy - sy) * ny
                    dv = ppvx * nx + ppvy * ny
                    da = pax * nx + pay * ny
                    ppx, ppy = ppx - 2 * dd * nx, ppy - 2 * dd * ny
                    ppvx, ppvy = ppvx - 2 * dv * nx, ppvy - 2 * dv * ny
                    pax, pay = pax - 2 * da * nx, pay - 2 * da * ny
                cx = share * (mass * pax + damp * ppvx)
                cy = share * (mass * pay + damp * ppvy)
                kx = share * (d[D_KARM] * (ppx - x0) + d[D_BARM] * (ppvx - vx0))
                ky = share * (d[D_KARM] * (ppy - y0) + d[D_BARM] * (ppvy - vy0))
                h = n_hist[j]
                if h >= n_hist_max:
                    res[R_STATUS] = ST_OVERFLOW
                    return
                hist[j, h, 0], hist[j, h, 1], hist[j, h, 2] = x0, y0, vx0
                hist[j, h, 3], hist[j, h, 4], hist[j, h, 5] = vy0, ppx, ppy
                n_hist[j] = h + 1
                pk[j] += 1
                fx[j], fy[j] = cx, cy
                sigx, sigy = cx, cy
                bx, by = cx + kx, cy + ky
            # the noise (SimulatedParticipant._noise)
            na, ns = dp[j, D_NA], dp[j, D_NS]
            nsx[j] = na * nsx[j] + ns * noise[noff[j] + i]
            nsy[j] = na * nsy[j] + ns * noise[noff[j] + i + 1]
            gi[j] = i + 2
            sd = dp[j, D_NFLOOR] + dp[j, D_NFRAC] * math.sqrt(sigx * sigx + sigy * sigy)
            ffx, ffy = bx + sd * nsx[j], by + sd * nsy[j]
            f_out[j, 0], f_out[j, 1] = ffx, ffy
            fhx += ffx
            fhy += ffy
        frx = 0.0
        fry = 0.0
        ref = False
        if partner and (ph == _REACH or ph == _DWELL):
            if not p_running and t >= tp[T_PDELAY]:
                p_running = True
            rate = 1.0
            gain = tp[T_PGAIN]
            if gain > 0.0 and p_running:
                ex, ey = px_ - x0, py_ - y0
                rate = 1.0 / (1.0 + gain * (ex * ex + ey * ey))
            if p_running and partner_cached:
                # the partner's plan on time (no phase stopping): rollout row p_m, shared by
                # the trials with this plan (the same floats as stepping it online)
                p_m += 1
                if p_m > int(dp[2, D_MAXSTEPS]):
                    res[R_STATUS] = ST_OVERFLOW
                    return
                if p_m >= pstate[2, 1]:
                    pstate[2, 1] = _plan_extend(plans[2], progs[2], pstate[2, 1], p_m, dp[2], tp)
                px_, py_ = plans[2, p_m, 0], plans[2, p_m, 1]
                pvx, pvy = plans[2, p_m, 2], plans[2, p_m, 3]
            elif p_running:
                pdt = dt * rate
                a1, a2 = _oa_acc(px_, py_, pvx, pvy, tp[T_PK], tp[T_PD], tx, ty, obst, oax, oay,
                                 obx - oax, oby - oay, tp[T_PINV], tp[T_PSHX], tp[T_PSHY],
                                 tp[T_PLAM], tp[T_PBETA], radius)
                pvx += pdt * a1
                pvy += pdt * a2
                px_ += pdt * pvx
                py_ += pdt * pvy
            kl = tp[T_KL]
            frx = kl * (tp[T_KP] * (px_ - x0) + tp[T_KD] * (rate * pvx - vx0))
            fry = kl * (tp[T_KP] * (py_ - y0) + tp[T_KD] * (rate * pvy - vy0))
            ref = True
        # the plant (PointMass.step)
        inv_m = 1.0 / mass
        vx += dt * ((fhx + frx) - damp * vx) * inv_m
        vy += dt * ((fhy + fry) - damp * vy) * inv_m
        if abs(vx) < REST_SPEED_M_PER_S:
            vx = 0.0
        if abs(vy) < REST_SPEED_M_PER_S:
            vy = 0.0
        x += dt * vx
        y += dt * vy
        step_index += 1
        if mode_trial:
            # TrialLogic.update
            lt += dt
            if phase == _REACH or phase == _DWELL:
                ended = False
                if obst:
                    dd = _seg_dist(x, y, oax, oay, obx, oby)
                    if dd < minc:
                        minc = dd
                    if dd <= radius + abs(x - x0) + abs(y - y0):
                        dd = _segseg(x0, y0, x, y, oax, oay, obx, oby)
                        if dd < minc:
                            minc = dd
                        if dd <= radius:
                            outcome = _O_COLLISION
                            phase = _RETURN
                            return_start = lt
                            ended = True
                if not ended:
                    if onset != onset and vx * vx + vy * vy >= tp[T_ONSET2]:
                        onset = lt
                    ddx, ddy = x - tx, y - ty
                    inside = ddx * ddx + ddy * ddy <= tp[T_RT2]
                    if phase == _REACH:
                        if inside:
                            phase = _DWELL
                            dwell_start = lt
                            if entry != entry:
                                entry = lt
                        elif lt >= tp[T_REACH_TO]:
                            outcome = _O_TIMEOUT
                            phase = _RETURN
                            return_start = lt
                    else:
                        if not inside:
                            phase = _REACH
                        elif lt - dwell_start >= tp[T_DWELL_EPS]:
                            mt = dwell_start
                            outcome = _O_SUCCESS
                            phase = _RETURN
                            return_start = lt
            elif phase == _RETURN:
                ex, ey = x - sx, y - sy
                if ex * ex + ey * ey <= tp[T_START_R2] and vx * vx + vy * vy <= tp[T_SETTLE2]:
                    phase = _DONE
                elif lt - return_start >= tp[T_RETURN_TO]:
                    rto = True
                    phase = _DONE
            if step_index % every == 0:
                if ph != _RETURN and not side_done:
                    if (x - sx) * tp[T_SUX] + (y - sy) * tp[T_SUY] >= tp[T_HALF]:
                        cr = tp[T_RAWUX] * (y - sy) - tp[T_RAWUY] * (x - sx)
                        side_passed = (1 if cr > 0 else 0) - (1 if cr < 0 else 0)
                        side_done = True
                if keep:
                    if n_rec >= n_rec_max:
                        res[R_STATUS] = ST_OVERFLOW
                        return
                    r = samples[n_rec]
                    r[0], r[1], r[2], r[3], r[4], r[5] = lt, ph, x, y, vx, vy
                    r[6], r[7], r[8], r[9] = f_out[0, 0], f_out[0, 1], frx, fry
                    if ref:
                        r[10], r[11] = px_, py_
                    else:
                        r[10], r[11] = np.nan, np.nan
                    if nd > 1:
                        r[12], r[13] = f_out[1, 0], f_out[1, 1]
                    else:
                        r[12], r[13] = np.nan, np.nan
                n_rec += 1
            if phase == _DONE:
                break
        else:
            # the hold at the start (StationCore.step, mode "hold")
            hold_steps += 1
            if hold_steps > max_hold:
                res[R_STATUS] = ST_OVERFLOW
                return
            ex, ey = x - sx, y - sy
            if ex * ex + ey * ey <= tp[T_START_R2] and vx * vx + vy * vy <= tp[T_HOLD_SPEED2]:
                hold_s += dt
                if hold_s >= tp[T_HOLD_EPS]:
                    # _start_trial: TrialLogic, RobotPartner, begin_trial of each driver
                    mode_trial = True
                    phase = _REACH
                    lt = 0.0
                    step_index = 0
                    px_, py_, pvx, pvy = sx, sy, 0.0, 0.0
                    p_running = False
                    p_m = 0
                    for j in range(nd):
                        reaching[j] = True
                        has_plan[j] = False
                        side[j] = dp[j, D_SIDE]
                        n_hist[j] = 0
                        return_at[j] = np.inf
                        returning[j] = False
                    if keep:
                        if n_rec >= n_rec_max:
                            res[R_STATUS] = ST_OVERFLOW
                            return
                        r = samples[0]
                        r[0], r[1], r[2], r[3], r[4], r[5] = 0.0, _REACH, x, y, vx, vy
                        r[6], r[7], r[8], r[9] = 0.0, 0.0, 0.0, 0.0
                        r[10], r[11] = np.nan, np.nan
                        f2 = 0.0 if nd > 1 else np.nan
                        r[12], r[13] = f2, f2
                    n_rec = 1
            else:
                hold_s = 0.0
    res[R_STATUS] = ST_OK
    res[R_OUTCOME] = outcome
    res[R_MT] = mt
    res[R_ONSET] = onset
    res[R_ENTRY] = entry
    res[R_DUR] = lt
    res[R_MINC] = minc
    res[R_SIDE] = side_passed if (obst and side_done) else 0
    res[R_RTO] = 1.0 if rto else 0.0
    res[R_NREC] = n_rec
    res[R_STEPS] = total


# ------------------------------------------------------------------------------------------
# Python side: parameters and draws, by the scalar code's rules

def _begin_draws(traits: ParticipantTraits, seed: int, obstacle: bool, geom,
                 shown: int | None):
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


def _trial_arrays(job: TrialJob, keys: dict):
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


def _replace_side(oa, side):
    import dataclasses

    return dataclasses.replace(oa, side=side)


class _Buffers:
    """Work arrays shared by the trials of one call (the kernel is sequential)."""

    def __init__(self, dt: float):
        n = int(PLAN_HORIZON_S / dt) + 1
        self.plans = np.zeros((3, n, 6))
        self.progs = np.zeros((3, n))
        self.pstate = np.full((3, 2), -1, np.int64)
        self.hist = np.zeros((2, n, 6))


def _noise(gens, blocks: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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


def _finished(job: TrialJob, r: np.ndarray, samples: list) -> FinishedTrial:
    s = job.setup
    outcome = _OUTCOMES.get(int(r[R_OUTCOME]), ABORTED)

    def opt(v):
        return None if v != v else float(v)

    side = int(r[R_SIDE])
    return FinishedTrial(
        setup=s, outcome=outcome, movement_time_s=opt(r[R_MT]), onset_s=opt(r[R_ONSET]),
        target_entry_s=opt(r[R_ENTRY]), duration_s=float(r[R_DUR]),
        min_clearance_m=None if r[R_MINC] == math.inf else float(r[R_MINC]),
        side_passed=(side if side != 0 else None) if s.obstacle else None,
        missed_deadlines=0, return_timed_out=bool(r[R_RTO]), samples=samples)


def _sample_tuples(arr: np.ndarray, n: int, reach_only: bool = False) -> list:
    """Kernel sample rows as the core's tuples (phase names; None for NaN); ``reach_only``:
    the reach and dwell rows only (what the fit reads)."""
    out = []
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
        keys: dict = {}
        order = sorted(range(len(jobs)), key=lambda i: _plan_order_key(jobs[i], keys))
        out: list = [None] * len(jobs)
        for a in range(0, len(order), CHUNK_TRIALS):
            part = order[a:a + CHUNK_TRIALS]
            for i, done in zip(part, _simulate_chunk([jobs[i] for i in part], buf,
                                                     keep_samples, noise_blocks,
                                                     fit_samples_only, keys)):
                out[i] = done
        return out
    return _simulate_chunk(jobs, buf, keep_samples, noise_blocks, fit_samples_only, {})


CHUNK_TRIALS = 2048


def _plan_order_key(job: TrialJob, keys: dict):
    # person, condition, partner: the trials of one plan end up in one chunk (the side is
    # drawn later; each chunk is then ordered by the exact plan key)
    s = job.setup
    return keys.setdefault(("order", id(job.traits[0]), repr(s.geom), bool(s.obstacle),
                            repr(s.partner_params)), len(keys))


def _simulate_chunk(jobs, buf, keep_samples, noise_blocks, fit_samples_only, keys: dict):
    """simulate_trials on one chunk; ``keys``: the plan numbers of the whole call (the plan
    buffers in ``buf`` are labelled with them)."""
    out: list = [None] * len(jobs)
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
                _run_one_k(tp, dp, flat, offs, lens, buf.plans, buf.progs, buf.pstate, buf.hist,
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
            _run_many_k(tps, dps, flat, offs, lens, buf.plans, buf.progs, buf.pstate, buf.hist,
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
    return out


@_jit
def _init_plan(tp, d, plan, prog):
    """Plan row 0: the start at rest and its acceleration (_PlanSteps.__init__)."""
    sx, sy = tp[T_SX], tp[T_SY]
    a0, a1 = _oa_acc(sx, sy, 0.0, 0.0, d[D_K], d[D_D], tp[T_TX], tp[T_TY], tp[T_OBST] > 0.5,
                     tp[T_OAX], tp[T_OAY], tp[T_OBX] - tp[T_OAX], tp[T_OBY] - tp[T_OAY],
                     tp[T_PINV], d[D_SHX], d[D_SHY], d[D_LAM], d[D_BETA], tp[T_RADIUS])
    plan[0, 0], plan[0, 1], plan[0, 2] = sx, sy, 0.0
    plan[0, 3], plan[0, 4], plan[0, 5] = 0.0, a0, a1
    prog[0] = ((sx - sx) * d[D_PUX] + (sy - sy) * d[D_PUY]) / d[D_PLEN]


@_jit
def _run_one_k(tp, dp, noise, noff, nlen, plans, progs, pstate, hist, samples, keep, res):
    _run_trial(tp, dp, noise, noff, nlen, plans, progs, pstate, hist, samples, keep, res)


@_jit
def _run_many_k(tps, dps, noise, offs, lens, plans, progs, pstate, hist, res):
    """Outcomes only: trial i of the batch with its own noise (no samples kept)."""
    dummy = np.zeros((1, N_SAMPLE_COLS))
    for i in range(tps.shape[0]):
        _run_trial(tps[i], dps[i], noise, offs[i], lens[i], plans, progs, pstate, hist, dummy,
                   False, res[i])
