r"""The batch kernel: one simulated trial from arming to its end, in the numba nopython subset.

:func:`run_one` (samples kept) and :func:`run_many` (outcomes only) step the scalar model
(:class:`~station.loop.core.StationCore` with its participants, partner, plant and trial
rules) on the arrays that :mod:`station.loop.batch` builds: a trial's values ``tp`` and
its drivers' values ``dp``, indexed by the column constants below. The operations are the
scalar code's, in its order (module doc of :mod:`station.loop.batch`); the Park field is
:func:`station.model.field.park_xy` itself, compiled.

With numba installed the functions are compiled (``cache=True``); without it they run
interpreted (identical results).
"""

from __future__ import annotations

import math
from typing import Callable, ParamSpec, TypeVar

import numpy as np
import numpy.typing as npt

from station.model.field import park_xy
from station.model.geometry import point_segment_distance
from station.model.plant import REST_SPEED_M_PER_S

_P = ParamSpec("_P")
_R = TypeVar("_R")
FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

try:  # the optional compiled kernel
    import numba as _numba

    def _jit(f: Callable[_P, _R]) -> Callable[_P, _R]:
        return _numba.njit(cache=True, nogil=True, error_model="numpy")(f)

    COMPILED = True
except ImportError:  # pragma: no cover - exercised where numba is absent
    def _jit(f: Callable[_P, _R]) -> Callable[_P, _R]:
        return f

    COMPILED = False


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
# outcomes / status codes
_O_NONE, _O_SUCCESS, _O_COLLISION, _O_TIMEOUT = 0, 1, 2, 3
ST_OK, ST_NOISE, ST_OVERFLOW = 0, 1, 2
# result columns (res)
(R_STATUS, R_OUTCOME, R_MT, R_ONSET, R_ENTRY, R_DUR, R_MINC, R_SIDE, R_RTO, R_NREC,
 R_STEPS) = range(11)
N_RES = 11
N_SAMPLE_COLS = 14


# the scalar code's own functions, compiled (one definition each; the scalar path keeps
# calling the Python ones)
_park_xy = _jit(park_xy)
_seg_dist = _jit(point_segment_distance)


@_jit
def _orient(ax: float, ay: float, bx: float, by: float, cx: float, cy: float) -> int:
    v = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    return (1 if v > 0 else 0) - (1 if v < 0 else 0)


@_jit
def _on_seg(ax: float, ay: float, bx: float, by: float, cx: float, cy: float) -> bool:
    return min(ax, bx) <= cx <= max(ax, bx) and min(ay, by) <= cy <= max(ay, by)


@_jit
def _segseg(p1x: float, p1y: float, p2x: float, p2y: float, q1x: float, q1y: float,
            q2x: float, q2y: float) -> float:
    # station.model.geometry.segment_segment_distance, restated: the scalar one calls
    # segments_intersect and its nested helpers, plain Python functions numba cannot call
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
def _oa_acc(x: float, y: float, vx: float, vy: float, K: float, D: float, gx: float,
            gy: float, obst: bool, ax: float, ay: float, dx: float, dy: float,
            inv_den: float, shx: float, shy: float, lam: float, beta: float,
            radius: float) -> tuple[float, float]:
    """OAPlanner.acceleration (same operations, same order; the field is park_xy)."""
    accx = K * (gx - x) - D * vx
    accy = K * (gy - y) - D * vy
    if obst:
        t = ((x - ax) * dx + (y - ay) * dy) * inv_den
        t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
        w = 1.0 - abs(2.0 * t - 1.0)
        px, py = _park_xy(x, y, vx, vy, ax + t * dx + w * shx, ay + t * dy + w * shy, lam,
                          beta, radius)
        accx += px
        accy += py
    return accx, accy


@_jit
def _plan_extend(plan: FloatArray, prog: FloatArray, n_have: int, k: int, d: FloatArray,
                 tp: FloatArray) -> int:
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
def _index_at_progress(plan: FloatArray, prog: FloatArray, n_have: int, k: int,
                       progress: float, d: FloatArray, tp: FloatArray) -> tuple[int, int]:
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
def _run_trial(tp: FloatArray, dp: FloatArray, noise: FloatArray, noff: IntArray,
               nlen: IntArray, plans: FloatArray, progs: FloatArray, pstate: IntArray,
               hist: FloatArray, samples: FloatArray, keep: bool, res: FloatArray) -> None:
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
                                sgn = 1.0 if lateral > 0 else -1.0
                                if sgn != side[j]:
                                    mirrored[j] = not mirrored[j]
                                    side[j] = sgn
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



@_jit
def _init_plan(tp: FloatArray, d: FloatArray, plan: FloatArray, prog: FloatArray) -> None:
    """Plan row 0: the start at rest and its acceleration (_PlanSteps.__init__)."""
    sx, sy = tp[T_SX], tp[T_SY]
    a0, a1 = _oa_acc(sx, sy, 0.0, 0.0, d[D_K], d[D_D], tp[T_TX], tp[T_TY], tp[T_OBST] > 0.5,
                     tp[T_OAX], tp[T_OAY], tp[T_OBX] - tp[T_OAX], tp[T_OBY] - tp[T_OAY],
                     tp[T_PINV], d[D_SHX], d[D_SHY], d[D_LAM], d[D_BETA], tp[T_RADIUS])
    plan[0, 0], plan[0, 1], plan[0, 2] = sx, sy, 0.0
    plan[0, 3], plan[0, 4], plan[0, 5] = 0.0, a0, a1
    prog[0] = ((sx - sx) * d[D_PUX] + (sy - sy) * d[D_PUY]) / d[D_PLEN]


@_jit
def run_one(tp: FloatArray, dp: FloatArray, noise: FloatArray, noff: IntArray,
            nlen: IntArray, plans: FloatArray, progs: FloatArray, pstate: IntArray,
            hist: FloatArray, samples: FloatArray, keep: bool, res: FloatArray) -> None:
    """One trial, its samples kept when ``keep`` (:func:`_run_trial`)."""
    _run_trial(tp, dp, noise, noff, nlen, plans, progs, pstate, hist, samples, keep, res)


@_jit
def run_many(tps: FloatArray, dps: FloatArray, noise: FloatArray, offs: IntArray,
             lens: IntArray, plans: FloatArray, progs: FloatArray, pstate: IntArray,
             hist: FloatArray, res: FloatArray) -> None:
    """Outcomes only: trial i of the batch with its own noise (no samples kept)."""
    dummy = np.zeros((1, N_SAMPLE_COLS))
    for i in range(tps.shape[0]):
        _run_trial(tps[i], dps[i], noise, offs[i], lens[i], plans, progs, pstate, hist, dummy,
                   False, res[i])
