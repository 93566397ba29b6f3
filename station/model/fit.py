r"""Identify a participant's OA parameters from their individual block (scipy, bounded).

Data: the successful trials' paths (reach and dwell phases). The model is the noise-free
OA plan (:mod:`station.model.oa`) started at rest at the start at the trial's measured
movement onset; the residuals are model minus measured positions every ``stride_s`` from
onset to the end of the dwell. The trajectory RMSE is ``sqrt(mean(residual^2))`` over both
coordinates and all compared samples [m].

Parametrisation (all box-bounded, on interpretable quantities so that the protocol's
``[fit]`` ranges apply directly and beta > 1 holds by construction):

* K at the block's lowest and highest ID, D at the highest ID (-> a_K, b_K, a_D),
* lambda at the nearest and farthest obstacle distance (-> l1, l2),
* beta at the nearest, middle and farthest obstacle distance (-> c0, c1, c2; exact
  quadratic through three points; with fewer distinct distances beta is constant or linear),
* side_bias_m.

The side preference is not optimised: it is the side on which the participant passed most
often (ties: +1). The movement onset latency is the median measured onset.

Identifiability (checked by the recovery test, tests/test_fit.py): the DMP gains
(a_K, b_K, a_D) and lambda are identifiable from 45 trials; beta and side_bias_m shape the
path only near the obstacle and are weakly identifiable (they trade off against lambda);
l1 and l2 separately are poorly identified when lambda hardly varies with o.

The simulation is vectorised over trials *and* parameter sets (numpy), so one batch gives
the residuals and the finite-difference Jacobian for ``scipy.optimize.least_squares``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from station.errors import FitError
from station.model.field import P_FLOOR, V_EPS
from station.model.geometry import TrialGeometry
from station.model.oa import BETA_FLOOR, OAParams


@dataclass(frozen=True)
class ObservedTrial:
    """One successful trial: geometry and the measured path from target onset.

    t : (n,) s from target onset; x, y : (n,) m; onset_s : movement onset [s];
    end_s : end of the dwell [s]; side : side passed (+1/-1) or None.
    """

    geom: TrialGeometry
    obstacle: bool
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    onset_s: float
    end_s: float
    side: int | None = None


@dataclass(frozen=True)
class FitBounds:
    """Box bounds on interpretable quantities (protocol ``[fit]``)."""

    stiffness_range_s2: tuple[float, float] = (10.0, 600.0)
    damping_range_s: tuple[float, float] = (1.0, 80.0)
    lam_range: tuple[float, float] = (0.0, 0.2)
    beta_range: tuple[float, float] = (1.2, 8.0)
    side_bias_range_m: tuple[float, float] = (0.0005, 0.012)

    def __post_init__(self):
        if not self.beta_range[0] > 1.0:
            raise FitError(f"beta_range lower bound must be > 1 (got {self.beta_range[0]})")


@dataclass
class FitResult:
    """Fitted parameters plus fit quality."""

    params: OAParams
    rmse_m: float
    rmse_initial_m: float
    n_trials: int
    n_evaluations: int
    fit_seconds: float
    detail: dict = field(default_factory=dict)


class _Batch:
    """The trial set laid out for the vectorised simulation."""

    def __init__(self, trials: list[ObservedTrial], dt: float, stride_s: float,
                 point_radius_m: float):
        self.dt = dt
        self.stride = max(1, int(round(stride_s / dt)))
        self.radius = point_radius_m
        # The noise-free model's path depends only on the geometry (and the obstacle flag):
        # trials of one condition share one simulated path, compared with each trial's data
        # in time since its own onset. Unique paths are ordered longest window first.
        n_obs_t = [int((tr.end_s - tr.onset_s) / (self.stride * dt)) + 1 for tr in trials]
        groups: dict = {}
        for j, tr in enumerate(trials):
            key = (tr.geom, tr.obstacle)
            groups[key] = max(groups.get(key, 0), n_obs_t[j])
        keys = sorted(groups, key=lambda k: groups[k], reverse=True)
        slot = {k: i for i, k in enumerate(keys)}
        self.unique_of_trial = np.array([slot[(tr.geom, tr.obstacle)] for tr in trials])
        g = [k[0] for k in keys]
        self.sx = np.array([q.start_x for q in g])
        self.sy = np.array([q.start_y for q in g])
        self.gx = np.array([q.target_x for q in g])
        self.gy = np.array([q.target_y for q in g])
        self.ax = np.array([q.obstacle_ax for q in g])
        self.ay = np.array([q.obstacle_ay for q in g])
        self.bx = np.array([q.obstacle_bx for q in g])
        self.by = np.array([q.obstacle_by for q in g])
        L = np.hypot(self.bx - self.ax, self.by - self.ay)
        self.ux, self.uy = (self.bx - self.ax) / L, (self.by - self.ay) / L
        self.obst = np.array([k[1] for k in keys])
        self.ID = np.array([q.index_of_difficulty for q in g])
        self.o = np.array([q.obstacle_distance_m for q in g])
        # observation grid per trial: model time k*stride*dt after onset, up to end_s
        self.n_obs_max = max(n_obs_t)
        self.mask = np.zeros((self.n_obs_max, len(trials)), bool)
        self.ox = np.zeros((self.n_obs_max, len(trials)))
        self.oy = np.zeros((self.n_obs_max, len(trials)))
        for j, tr in enumerate(trials):
            tq = tr.onset_s + np.arange(n_obs_t[j]) * self.stride * dt
            self.ox[: n_obs_t[j], j] = np.interp(tq, tr.t, tr.x)
            self.oy[: n_obs_t[j], j] = np.interp(tq, tr.t, tr.y)
            self.mask[: n_obs_t[j], j] = True
        self.n_steps = (self.n_obs_max - 1) * self.stride
        # active[step]: how many unique paths (longest first) still need this step
        need = np.array([groups[k] for k in keys]) - 1
        self.active = np.array([int(np.sum(need * self.stride >= k))
                                for k in range(self.n_steps + 1)])

    def simulate(self, K, D, lam, beta, shift):
        """Positions on the observation grid for P parameter sets: (n_obs, P, N) x2.

        K, D, lam, beta, shift: arrays (P, N). Same update as OAPlanner.step. Trials are
        ordered by window length (longest first), so a trial whose window has ended is
        dropped from the arrays by slicing; entries past a trial's window are not defined.
        """
        P, N = K.shape
        x = np.broadcast_to(self.sx, (P, N)).copy()
        y = np.broadcast_to(self.sy, (P, N)).copy()
        vx = np.zeros((P, N))
        vy = np.zeros((P, N))
        out_x = np.zeros((self.n_obs_max, P, N))
        out_y = np.zeros((self.n_obs_max, P, N))
        out_x[0], out_y[0] = x, y
        ax, ay, gx, gy = self.ax, self.ay, self.gx, self.gy
        dx, dy = self.bx - ax, self.by - ay
        inv_den = 1.0 / (dx * dx + dy * dy)
        shx, shy = -shift * self.ux, -shift * self.uy
        lam = np.where(self.obst, lam, 0.0)
        dt, radius, bm1 = self.dt, self.radius, beta - 1.0
        na = N
        k_obs = 1
        for step in range(1, self.n_steps + 1):
            n_now = self.active[step]
            if n_now < na:  # trials whose window ended drop out
                na = n_now
                x, y, vx, vy = x[:, :na], y[:, :na], vx[:, :na], vy[:, :na]
                K, D, lam, beta, bm1 = K[:, :na], D[:, :na], lam[:, :na], beta[:, :na], bm1[:, :na]
                shx, shy = shx[:, :na], shy[:, :na]
                ax, ay, gx, gy = ax[:na], ay[:na], gx[:na], gy[:na]
                dx, dy, inv_den = dx[:na], dy[:na], inv_den[:na]
            accx = K * (gx - x) - D * vx
            accy = K * (gy - y) - D * vy
            t = np.clip(((x - ax) * dx + (y - ay) * dy) * inv_den, 0.0, 1.0)
            w = 1.0 - np.abs(2.0 * t - 1.0)
            rx = x - (ax + t * dx + w * shx)
            ry = y - (ay + t * dy + w * shy)
            p = np.sqrt(rx * rx + ry * ry)
            speed = np.sqrt(vx * vx + vy * vy)
            vr = vx * rx + vy * ry
            sp = speed * p
            act = (vr < 0.0) & (speed >= V_EPS) & (p > 0.0) & (lam > 0.0)
            if act.any():
                sp = np.where(act, sp, 1.0)
                ps = np.where(act, p, 1.0)
                cos = np.maximum(np.where(act, vr / sp, -1.0), -1.0)
                q = np.maximum(ps - radius, P_FLOOR)
                kk = vr / (sp * ps * ps)
                amp = np.where(act, lam * np.power(-cos, bm1) * speed / q, 0.0)
                cp = cos / (q * ps)
                accx = accx + amp * (beta * (vx / sp - kk * rx) - cp * rx)
                accy = accy + amp * (beta * (vy / sp - kk * ry) - cp * ry)
            vx = vx + dt * accx
            vy = vy + dt * accy
            x = x + dt * vx
            y = y + dt * vy
            if step % self.stride == 0:
                out_x[k_obs, :, :na] = x
                out_y[k_obs, :, :na] = y
                k_obs += 1
        return out_x, out_y

    def residuals(self, out_x, out_y):
        """Residuals model - data per parameter set, x then y: (P, 2 n_valid)."""
        u = self.unique_of_trial
        rx = _per_set(out_x[:, :, u] - self.ox[:, None, :], self.mask)
        ry = _per_set(out_y[:, :, u] - self.oy[:, None, :], self.mask)
        return np.concatenate([rx, ry], axis=1), int(self.mask.sum())


def _per_set(diff, mask):
    """diff: (n_obs, P, N); mask: (n_obs, N) -> (P, n_valid)."""
    d = np.moveaxis(diff, 1, 0)  # (P, n_obs, N)
    return d[:, mask]


class _Param:
    """Maps the bounded vector theta <-> OAParams for one trial set."""

    def __init__(self, trials: list[ObservedTrial], bounds: FitBounds, side: int, onset: float):
        self.side, self.onset = side, onset
        ids = np.array([tr.geom.index_of_difficulty for tr in trials])
        os_ = np.unique(np.round([tr.geom.obstacle_distance_m for tr in trials], 9))
        self.id_lo, self.id_hi = float(ids.min()), float(ids.max())
        self.o_pts = [float(os_[0]), float(os_[len(os_) // 2]), float(os_[-1])] if len(os_) >= 3 \
            else [float(v) for v in os_]
        self.n_beta = len(self.o_pts)
        self.n_lam = 2 if len(os_) >= 2 else 1
        b = bounds
        lo = [b.stiffness_range_s2[0], b.stiffness_range_s2[0], b.damping_range_s[0]]
        hi = [b.stiffness_range_s2[1], b.stiffness_range_s2[1], b.damping_range_s[1]]
        lo += [b.lam_range[0]] * self.n_lam + [b.beta_range[0]] * self.n_beta + [b.side_bias_range_m[0]]
        hi += [b.lam_range[1]] * self.n_lam + [b.beta_range[1]] * self.n_beta + [b.side_bias_range_m[1]]
        self.lo, self.hi = np.array(lo, float), np.array(hi, float)

    def theta0(self, p: OAParams) -> np.ndarray:
        th = [p.stiffness(self.id_lo), p.stiffness(self.id_hi), p.damping(self.id_hi)]
        lam_pts = [self.o_pts[0], self.o_pts[-1]][: self.n_lam]
        th += [p.lam(o) for o in lam_pts] + [p.beta(o) for o in self.o_pts] + [p.side_bias_m]
        return np.clip(np.array(th, float), self.lo, self.hi)

    def to_params(self, th: np.ndarray) -> OAParams:
        k_lo, k_hi, d_hi = th[0], th[1], th[2]
        a_k = (k_hi - k_lo) / (self.id_hi - self.id_lo) if self.id_hi > self.id_lo else 0.0
        b_k = k_lo - a_k * self.id_lo
        a_d = d_hi / self.id_hi
        i = 3
        if self.n_lam == 2:
            lam_n, lam_f = th[i], th[i + 1]
            o_n, o_f = self.o_pts[0], self.o_pts[-1]
            l1 = (lam_n - lam_f) / (1.0 / o_n - 1.0 / o_f)
            l2 = lam_f - l1 / o_f
        else:
            l1, l2 = 0.0, th[i]
        i += self.n_lam
        betas = th[i: i + self.n_beta]
        coef = np.polyfit(self.o_pts, betas, self.n_beta - 1)  # highest power first
        coef = np.concatenate([np.zeros(3 - len(coef)), coef])
        c2, c1, c0 = (float(v) for v in coef)
        return OAParams(a_k=float(a_k), b_k=float(b_k), a_d=float(a_d), l1=float(l1),
                        l2=float(l2), c0=c0, c1=c1, c2=c2, side=self.side,
                        side_bias_m=float(th[-1]), onset_delay_s=self.onset)


def _arrays(params_list: list[OAParams], batch: _Batch):
    K = np.array([[p.stiffness(i) for i in batch.ID] for p in params_list])
    D = np.array([[p.damping(i) for i in batch.ID] for p in params_list])
    lam = np.array([[p.lam(o) for o in batch.o] for p in params_list])
    beta = np.array([[p.beta(o) for o in batch.o] for p in params_list])
    beta = np.maximum(beta, BETA_FLOOR)
    shift = np.array([[p.side * p.side_bias_m] * len(batch.o) for p in params_list])
    return K, D, lam, beta, shift


def trajectory_rmse(params: OAParams, trials: list[ObservedTrial], *, dt: float = 1e-3,
                    stride_s: float = 0.01, point_radius_m: float = 0.004) -> float:
    """RMSE [m] between the model with ``params`` and the measured paths (see module doc)."""
    batch = _Batch(trials, dt, stride_s, point_radius_m)
    ox, oy = batch.simulate(*_arrays([params], batch))
    r, _ = batch.residuals(ox, oy)
    return float(np.sqrt(np.mean(r[0] ** 2)))


def fit_oa_params(trials: list[ObservedTrial], *, bounds: FitBounds | None = None,
                  initial: OAParams | None = None, dt: float = 1e-3, stride_s: float = 0.01,
                  point_radius_m: float = 0.004, max_evaluations: int = 400) -> FitResult:
    """Fit OA parameters to successful trials (scipy least_squares, trust-region, bounded).

    Raises FitError when there are too few usable trials.
    """
    t_start = time.perf_counter()
    trials = [tr for tr in trials if tr.end_s > tr.onset_s + 0.05 and len(tr.t) >= 2]
    if len(trials) < 3:
        raise FitError(f"need at least 3 successful trials to fit the OA model (got {len(trials)})")
    bounds = bounds or FitBounds()
    sides = [tr.side for tr in trials if tr.side in (1, -1)]
    side = 1 if sum(sides) >= 0 else -1
    onset = float(np.median([tr.onset_s for tr in trials]))
    pm = _Param(trials, bounds, side, onset)
    init = initial or OAParams()
    th0 = pm.theta0(init)
    batch = _Batch(trials, dt, stride_s, point_radius_m)
    span = pm.hi - pm.lo
    h = 1e-3 * span
    n_eval = [0]
    cache: dict = {}

    def evaluate(th):
        key = th.tobytes()
        if key in cache:
            return cache[key]
        # one batch: theta plus one forward-difference step per parameter
        thetas = [th]
        for i in range(len(th)):
            tj = th.copy()
            step = h[i] if th[i] + h[i] <= pm.hi[i] else -h[i]
            tj[i] += step
            thetas.append(tj)
        plist = [pm.to_params(t) for t in thetas]
        ox, oy = batch.simulate(*_arrays(plist, batch))
        r, _ = batch.residuals(ox, oy)
        n_eval[0] += len(thetas)
        J = np.empty((r.shape[1], len(th)))
        for i in range(len(th)):
            J[:, i] = (r[i + 1] - r[0]) / (thetas[i + 1][i] - th[i])
        cache.clear()
        cache[key] = (r[0], J)
        return cache[key]

    r0, _ = evaluate(th0)
    rmse0 = float(np.sqrt(np.mean(r0 ** 2)))
    max_nfev = max(3, max_evaluations // (len(th0) + 1))
    sol = least_squares(lambda t: evaluate(t)[0], th0, jac=lambda t: evaluate(t)[1],
                        bounds=(pm.lo, pm.hi), method="trf", x_scale=span,
                        max_nfev=max_nfev, xtol=1e-4, ftol=1e-5)
    params = pm.to_params(sol.x)
    rmse = float(np.sqrt(np.mean(sol.fun ** 2)))
    return FitResult(
        params=params, rmse_m=rmse, rmse_initial_m=rmse0, n_trials=len(trials),
        n_evaluations=n_eval[0], fit_seconds=time.perf_counter() - t_start,
        detail={"status": int(sol.status), "message": str(sol.message), "side_votes":
                {"left": sides.count(1), "right": sides.count(-1)},
                "theta": [float(v) for v in sol.x]},
    )
