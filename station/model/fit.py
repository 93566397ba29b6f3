r"""Identify a participant's OA parameters from their individual block (scipy, bounded).

Data: the successful trials' paths (reach and dwell phases). The model is the noise-free
OA plan (:mod:`station.model.oa`) started at rest at the start. Model and data are aligned
at their movement onsets, both defined as in the trial rules (the first moment the speed
reaches ``onset_speed_m_per_s``): the data's measured onset and the model path's own
(so the time the plan needs to reach that speed is not mistaken for a faster start). The
residuals are model minus measured positions every ``stride_s`` from onset to the end of
the dwell. The trajectory RMSE is ``sqrt(mean(residual^2))`` over both coordinates and
all compared samples [m].

Sides. The task is symmetric about the start-target line (the obstacle is centred on it),
so a trial passed on the other side than most is mirrored about that line before fitting:
it tells as much about K, D, lambda and beta as one on the usual side. The side is the
side passed most often (ties: +1).

Parametrisation (all box-bounded, on interpretable quantities so that the protocol's
``[fit]`` ranges apply directly and beta > 1 holds by construction):

* K at the block's lowest and highest ID, D at the highest ID (-> a_K, b_K, a_D),
* lambda at the nearest and farthest obstacle distance (-> l1, l2),
* beta at the nearest, middle and farthest obstacle distance (-> c0, c1, c2; exact
  quadratic through three points; with fewer distinct distances beta is constant or linear),
* side_bias_m.

The movement onset latency is the median measured onset.

Start: the best of the given start and four seeded random points of the box by initial
RMSE (one batched simulation), then trust-region least squares from there.

Uncertainty (docs/fit.md "Uncertainty"): every reported quantity (K and D at each ID
level, lambda and beta at each obstacle distance, a_K ... c_2, side_bias_m) gets a
standard error ``se`` and the 95 % interval value +- 1.96 se. ``se`` is
``PERSON_LEVEL_FACTOR`` times the SD over ``BOOTSTRAP_REPLICATES`` trial-bootstrap refits
(trials drawn with replacement, Levenberg-Marquardt from the optimum, all replicates in
batched simulations): whole trials are resampled because the residuals of one trial are
strongly correlated (a smooth path sampled every 10 ms), and the factor covers the error
all trials of a person share, which no resampling of their trials sees (calibrated and
checked on simulated people of seeds that took no part in any other calibration). The
cluster-robust ("sandwich") covariance, clustered by trial,
:math:`\mathrm{cov} = (J^T J)^{-1} \big(\sum_c J_c^T r_c r_c^T J_c\big) (J^T J)^{-1}
\cdot G/(G-1)` (G trials) with the delta method, is kept as ``se_sandwich`` and is the
interval with ``n_bootstrap=0``. A quantity is *not pinned down* by the data when its 95 %
interval is wider than its absolute value (3.92 se > |value|); the fits table and
``station fit``-style output mark it instead of printing it as known.

The simulation is vectorised over trials *and* parameter sets (numpy), so one batch gives
the residuals and the finite-difference Jacobian for ``scipy.optimize.least_squares``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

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

    def __post_init__(self) -> None:
        if not self.beta_range[0] > 1.0:
            raise FitError(f"beta_range lower bound must be > 1 (got {self.beta_range[0]})")


Z95 = 1.959963984540054  # two-sided 95 % normal quantile
#: trial-bootstrap replicates of every fit (docs/fit.md "Uncertainty"); 0 or 1: sandwich only
BOOTSTRAP_REPLICATES = 32
#: the factor on the bootstrap standard error for the person-level error the trial
#: bootstrap cannot see (all of a person's trials share it); calibrated on simulated people
#: of seeds 7001-7002, checked on seeds 7101-7103 (docs/fit.md "Uncertainty")
PERSON_LEVEL_FACTOR = 1.5


@dataclass(frozen=True)
class Estimate:
    """One fitted quantity with its standard error and 95 % interval (module doc:
    ``se`` is the bootstrap standard error when the fit ran a bootstrap, else the
    sandwich one; the interval is ``value ± 1.96 se``)."""

    value: float
    se: float
    #: the cluster-robust (sandwich, delta-method) standard error, kept for comparison
    se_sandwich: float = math.nan
    #: the SD over the trial-bootstrap replicates (before PERSON_LEVEL_FACTOR), or nan
    se_bootstrap: float = math.nan

    @property
    def ci95_low(self) -> float:
        return self.value - Z95 * self.se

    @property
    def ci95_high(self) -> float:
        return self.value + Z95 * self.se

    @property
    def pinned_down(self) -> bool:
        """False when the 95 % interval is wider than |value| (or the SE is unknown)."""
        return bool(np.isfinite(self.se)) and 2 * Z95 * self.se <= abs(self.value)

    def stored(self) -> dict[str, float | bool | None]:
        """The form kept in ``fits.detail.estimates`` and ``station fit`` JSON."""
        def num(v: float) -> float | None:  # strict JSON: no NaN
            return float(v) if math.isfinite(v) else None

        return {"value": self.value, "se": num(self.se), "ci95_low": num(self.ci95_low),
                "ci95_high": num(self.ci95_high), "se_sandwich": num(self.se_sandwich),
                "se_bootstrap": num(self.se_bootstrap), "pinned_down": self.pinned_down}

    def text(self, digits: int = 4) -> str:
        """``value ± 1.96 SE`` or ``not pinned down (value ± ...)``."""
        core = f"{self.value:.{digits}g} ± {Z95 * self.se:.{digits}g}"
        return core if self.pinned_down else f"not pinned down ({core})"


@dataclass
class FitResult:
    """Fitted parameters plus fit quality."""

    params: OAParams
    rmse_m: float
    rmse_initial_m: float
    n_trials: int
    n_evaluations: int
    fit_seconds: float
    detail: dict[str, Any] = field(default_factory=dict)
    #: every reported quantity (see :func:`quantities`) with its standard error
    estimates: dict[str, Estimate] = field(default_factory=dict)
    #: the uncertainty's raw material (not stored): theta, the sandwich covariance of
    #: theta, the bootstrap replicates of theta (or None) and the parametrisation
    internals: dict[str, Any] = field(default_factory=dict, repr=False)


class _Batch:
    """The trial set laid out for the vectorised simulation."""

    def __init__(self, trials: list[ObservedTrial], dt: float, stride_s: float,
                 point_radius_m: float, onset_speed_m_per_s: float = 0.05,
                 onset_margin_s: float = 0.3):
        self.dt = dt
        self.v_on = onset_speed_m_per_s
        self.margin = int(round(onset_margin_s / dt))  # room for the model's own onset
        self.stride = max(1, int(round(stride_s / dt)))
        self.radius = point_radius_m
        # The noise-free model's path depends only on the geometry (and the obstacle flag):
        # trials of one condition share one simulated path, compared with each trial's data
        # in time since its own onset. Unique paths are ordered longest window first.
        n_obs_t = [int((tr.end_s - tr.onset_s) / (self.stride * dt)) + 1 for tr in trials]
        groups: dict[tuple[TrialGeometry, bool], int] = {}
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
        self.n_steps = (self.n_obs_max - 1) * self.stride + self.margin
        # active[step]: how many unique paths (longest first) still need this step
        need = (np.array([groups[k] for k in keys]) - 1) * self.stride + self.margin
        self.active = np.array([int(np.sum(need >= k)) for k in range(self.n_steps + 1)])
        # residual -> trial (cluster) index, in the order of _per_set
        self.cluster = np.nonzero(self.mask)[1]

    def simulate(self, K: np.ndarray, D: np.ndarray, lam: np.ndarray, beta: np.ndarray,
                 shift: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions on the observation grid for P parameter sets: (n_obs, P, N) x2,
        sampled from the model's own movement onset on (module doc).

        K, D, lam, beta, shift: arrays (P, N). Same update as OAPlanner.step. Trials are
        ordered by window length (longest first), so a trial whose window has ended is
        dropped from the arrays by slicing; entries past a trial's window are not defined.
        """
        P, N = K.shape
        x = np.broadcast_to(self.sx, (P, N)).copy()
        y = np.broadcast_to(self.sy, (P, N)).copy()
        vx = np.zeros((P, N))
        vy = np.zeros((P, N))
        all_x = np.zeros((self.n_steps + 1, P, N))
        all_y = np.zeros((self.n_steps + 1, P, N))
        all_x[0], all_y[0] = x, y
        ax, ay, gx, gy = self.ax, self.ay, self.gx, self.gy
        dx, dy = self.bx - ax, self.by - ay
        inv_den = 1.0 / (dx * dx + dy * dy)
        shx, shy = -shift * self.ux, -shift * self.uy
        lam = np.where(self.obst, lam, 0.0)
        dt, radius, bm1 = self.dt, self.radius, beta - 1.0
        na = N
        from station.model import fit_kernel

        if fit_kernel.COMPILED:  # the same floats from a compiled loop (fit_kernel's doc)
            f = np.ascontiguousarray
            fit_kernel._steps(x, y, vx, vy, f(K, float), f(D, float), f(lam, float),
                              f(beta, float), f(bm1, float), f(shx, float), f(shy, float),
                              f(ax, float), f(ay, float), f(gx, float), f(gy, float),
                              f(dx, float), f(dy, float), f(inv_den, float),
                              np.asarray(self.active, np.int64), float(dt), float(radius),
                              all_x, all_y)
        for step in range(1, self.n_steps + 1) if not fit_kernel.COMPILED else ():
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
            all_x[step, :, :na] = x
            all_y[step, :, :na] = y
        # the model's onset: the first step whose velocity (x_k - x_{k-1}) / dt, exact for
        # semi-implicit Euler) reaches the onset speed; searched within the margin only
        m = self.margin + 1
        sx, sy = np.diff(all_x[:m], axis=0), np.diff(all_y[:m], axis=0)
        moving = sx * sx + sy * sy >= (self.v_on * dt) ** 2
        onset = np.where(moving.any(axis=0), moving.argmax(axis=0) + 1, 0)
        idx = onset[None] + self.stride * np.arange(self.n_obs_max)[:, None, None]
        idx = np.minimum(idx, self.n_steps)
        return (np.take_along_axis(all_x, idx, axis=0),
                np.take_along_axis(all_y, idx, axis=0))

    def residuals(self, out_x: np.ndarray, out_y: np.ndarray) -> tuple[np.ndarray, int]:
        """Residuals model - data per parameter set, x then y: (P, 2 n_valid)."""
        u = self.unique_of_trial
        rx = _per_set(out_x[:, :, u] - self.ox[:, None, :], self.mask)
        ry = _per_set(out_y[:, :, u] - self.oy[:, None, :], self.mask)
        return np.concatenate([rx, ry], axis=1), int(self.mask.sum())


def _per_set(diff: np.ndarray, mask: np.ndarray) -> np.ndarray:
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
        theta: np.ndarray = np.clip(np.array(th, float), self.lo, self.hi)
        return theta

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


def _arrays(params_list: list[OAParams], batch: _Batch
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    K = np.array([[p.stiffness(i) for i in batch.ID] for p in params_list])
    D = np.array([[p.damping(i) for i in batch.ID] for p in params_list])
    lam = np.array([[p.lam(o) for o in batch.o] for p in params_list])
    beta = np.array([[p.beta(o) for o in batch.o] for p in params_list])
    beta = np.maximum(beta, BETA_FLOOR)
    shift = np.array([[p.side * p.side_bias_m] * len(batch.o) for p in params_list])
    return K, D, lam, beta, shift


def mirrored(trial: ObservedTrial) -> ObservedTrial:
    """The trial reflected about its start-target line (the side passed flips)."""
    g = trial.geom
    ux, uy = g.target_x - g.start_x, g.target_y - g.start_y
    L = float(np.hypot(ux, uy))
    nx, ny = -uy / L, ux / L
    d = (trial.x - g.start_x) * nx + (trial.y - g.start_y) * ny
    side = None if trial.side is None else -trial.side
    return ObservedTrial(g, trial.obstacle, trial.t, trial.x - 2 * d * nx, trial.y - 2 * d * ny,
                         trial.onset_s, trial.end_s, side)


def _symmetric(g: TrialGeometry, tol_m: float = 1e-6) -> bool:
    """True if the obstacle is centred on the start-target line (mirroring is exact)."""
    mx, my = 0.5 * (g.obstacle_ax + g.obstacle_bx), 0.5 * (g.obstacle_ay + g.obstacle_by)
    ux, uy = g.target_x - g.start_x, g.target_y - g.start_y
    L = float(np.hypot(ux, uy))
    return abs(ux * (my - g.start_y) - uy * (mx - g.start_x)) / L <= tol_m


def to_one_side(trials: list[ObservedTrial], side: int) -> list[ObservedTrial]:
    """Trials passed on the other side than ``side`` mirrored onto it (module doc)."""
    return [mirrored(tr) if tr.side == -side and tr.obstacle and _symmetric(tr.geom) else tr
            for tr in trials]


def majority_side(trials: list[ObservedTrial]) -> int:
    sides = [tr.side for tr in trials if tr.side in (1, -1)]
    return 1 if sum(sides) >= 0 else -1


def quantities(params: OAParams, ids: list[float], distances: list[float]) -> dict[str, float]:
    """The reported quantities: K and D at each ID level [s^-2, s^-1], lambda and beta at
    each obstacle distance, the paper's coefficients and side_bias_m (SI units)."""
    q = {f"K@ID={i:.3f}": params.stiffness(i) for i in ids}
    q.update({f"D@ID={i:.3f}": params.damping(i) for i in ids})
    q.update({f"lambda@o={o:.3f}": params.lam(o) for o in distances})
    q.update({f"beta@o={o:.3f}": params.beta(o) for o in distances})
    for k in ("a_k", "b_k", "a_d", "l1", "l2", "c0", "c1", "c2", "side_bias_m"):
        q[k] = float(getattr(params, k))
    return q


def trajectory_rmse(params: OAParams, trials: list[ObservedTrial], *, dt: float = 1e-3,
                    stride_s: float = 0.01, point_radius_m: float = 0.004,
                    onset_speed_m_per_s: float = 0.05) -> float:
    """RMSE [m] between the model with ``params`` and the measured paths (see module doc;
    trials on the other side than ``params.side`` are mirrored first)."""
    trials = to_one_side(list(trials), params.side)
    batch = _Batch(trials, dt, stride_s, point_radius_m, onset_speed_m_per_s)
    ox, oy = batch.simulate(*_arrays([params], batch))
    r, _ = batch.residuals(ox, oy)
    return float(np.sqrt(np.mean(r[0] ** 2)))


def _robust_cov(J: np.ndarray, r: np.ndarray, cluster: np.ndarray) -> np.ndarray:
    """Cluster-robust covariance of theta (module doc)."""
    JtJ = J.T @ J
    inv = np.linalg.pinv(JtJ)
    n_c = int(cluster.max()) + 1
    g = np.zeros((n_c, J.shape[1]))
    np.add.at(g, cluster, J * r[:, None])
    meat = g.T @ g
    scale = n_c / (n_c - 1) if n_c > 1 else 1.0
    return scale * inv @ meat @ inv


def _bootstrap_thetas(batch: "_Batch", pm: "_Param", theta: np.ndarray, h: np.ndarray,
                      n_boot: int, seed: int, n_iter: int = 4, chunk: int = 16) -> np.ndarray:
    """Trial-level (cluster) bootstrap refits of theta: (n_boot, len(theta)).

    Each replicate draws the person's G trials with replacement (multinomial counts
    w_bc) and minimises sum_c w_bc |r_c(theta)|^2 by Levenberg-Marquardt steps from the
    fit's optimum (forward-difference Jacobian, steps clipped to the box). The replicates
    of a chunk are simulated in one batch, like the fit's own Jacobian."""
    p = len(theta)
    n_trials = batch.mask.shape[1]
    cl = np.concatenate([batch.cluster, batch.cluster])
    rng = np.random.default_rng([seed, 24])
    counts = rng.multinomial(n_trials, np.full(n_trials, 1.0 / n_trials), size=n_boot)
    out = np.empty((n_boot, p))
    for start in range(0, n_boot, chunk):
        w = counts[start:start + chunk][:, cl].astype(float)  # (b, n_res)
        nb = len(w)
        th = np.repeat(theta[None], nb, axis=0)
        best = th.copy()
        best_cost = np.full(nb, np.inf)
        best_r: np.ndarray | None = None
        best_J: np.ndarray | None = None
        mu = np.full(nb, 1e-3)
        for it in range(n_iter + 1):
            sets = np.repeat(th[:, None, :], p + 1, axis=1)  # (b, p+1, p)
            dh = np.where(th + h <= pm.hi, h, -h)  # (b, p)
            idx = np.arange(p)
            sets[:, idx + 1, idx] += dh
            flat = sets.reshape(-1, p)
            ox, oy = batch.simulate(*_arrays([pm.to_params(t) for t in flat], batch))
            r, _ = batch.residuals(ox, oy)
            r = r.reshape(nb, p + 1, -1)
            r0 = r[:, 0]
            J = (r[:, 1:] - r0[:, None]) / dh[:, :, None]  # (b, p, n_res)
            cost = np.einsum("bn,bn->b", w, r0 * r0)
            better = cost < best_cost
            if best_r is None or best_J is None:  # the first iteration
                best_r, best_J = r0.copy(), J.copy()
            best[better], best_cost[better] = th[better], cost[better]
            best_r[better], best_J[better] = r0[better], J[better]
            mu = np.where(better, mu / 3.0, mu * 4.0)
            if it == n_iter:
                break
            A = np.einsum("bpn,bn,bqn->bpq", best_J, w, best_J)
            g = np.einsum("bpn,bn->bp", best_J, w * best_r)
            A = A + mu[:, None, None] * np.einsum("bpp->bp", A)[:, :, None] * np.eye(p)
            # pinv: a replicate may hold no trial of some level, leaving a direction flat
            delta = -np.einsum("bpq,bq->bp", np.linalg.pinv(A), g)
            th = np.clip(best + delta, pm.lo, pm.hi)
        out[start:start + nb] = best
    return out


def fit_oa_params(trials: list[ObservedTrial], *, bounds: FitBounds | None = None,
                  initial: OAParams | None = None, dt: float = 1e-3, stride_s: float = 0.01,
                  point_radius_m: float = 0.004, max_evaluations: int = 400,
                  onset_speed_m_per_s: float = 0.05, n_random_starts: int = 4,
                  seed: int = 0, n_bootstrap: int = BOOTSTRAP_REPLICATES) -> FitResult:
    """Fit OA parameters to successful trials (scipy least_squares, trust-region, bounded),
    with standard errors of every reported quantity (module doc).

    Raises FitError when there are too few usable trials.
    """
    t_start = time.perf_counter()
    trials = [tr for tr in trials if tr.end_s > tr.onset_s + 0.05 and len(tr.t) >= 2]
    if len(trials) < 3:
        raise FitError(f"need at least 3 successful trials to fit the OA model (got {len(trials)})")
    bounds = bounds or FitBounds()
    sides = [tr.side for tr in trials if tr.side in (1, -1)]
    side = majority_side(trials)
    n_mirrored = sum(1 for tr in trials if tr.side == -side and tr.obstacle)
    trials = to_one_side(trials, side)
    onset = float(np.median([tr.onset_s for tr in trials]))
    pm = _Param(trials, bounds, side, onset)
    init = initial or OAParams()
    batch = _Batch(trials, dt, stride_s, point_radius_m, onset_speed_m_per_s)
    span = pm.hi - pm.lo
    h = 1e-3 * span
    n_eval = [0]
    cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
    # multi-start: the given start and random points of the box, by initial RMSE
    rng = np.random.default_rng(seed)
    starts = [pm.theta0(init)] + [pm.lo + rng.uniform(0.05, 0.6, len(span)) * span
                                  for _ in range(n_random_starts)]
    ox, oy = batch.simulate(*_arrays([pm.to_params(t) for t in starts], batch))
    r_starts, _ = batch.residuals(ox, oy)
    n_eval[0] += len(starts)
    rms = np.sqrt(np.mean(r_starts ** 2, axis=1))
    th0 = starts[int(np.argmin(rms))]

    def evaluate(th: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
        # a few recent points: the standard errors below re-read the solution's, which is
        # often not the last point evaluated (a rejected trial step comes after it)
        while len(cache) >= 4:
            del cache[next(iter(cache))]
        cache[key] = (r[0], J)
        return cache[key]

    rmse0 = float(rms[0])
    max_nfev = max(3, max_evaluations // (len(th0) + 1))

    def residual(th: np.ndarray) -> np.ndarray:
        return evaluate(th)[0]

    def jacobian(th: np.ndarray) -> np.ndarray:
        return evaluate(th)[1]

    sol = least_squares(residual, th0, jac=jacobian,
                        bounds=(pm.lo, pm.hi), method="trf", x_scale=span,
                        max_nfev=max_nfev, xtol=1e-4, ftol=1e-5)
    params = pm.to_params(sol.x)
    rmse = float(np.sqrt(np.mean(sol.fun ** 2)))
    r_opt, J_opt = evaluate(sol.x)
    cluster = np.concatenate([batch.cluster, batch.cluster])
    cov = _robust_cov(J_opt, r_opt, cluster)
    boot = (_bootstrap_thetas(batch, pm, sol.x, h, n_bootstrap, seed)
            if n_bootstrap >= 2 else None)
    estimates = _estimates(pm, sol.x, cov, trials, boot)
    internals = {"theta": sol.x.copy(), "cov": cov, "boot": boot, "param": pm}
    return FitResult(
        params=params, rmse_m=rmse, rmse_initial_m=rmse0, n_trials=len(trials),
        n_evaluations=n_eval[0], fit_seconds=time.perf_counter() - t_start,
        detail={"status": int(sol.status), "message": str(sol.message), "side_votes":
                {"left": sides.count(1), "right": sides.count(-1)},
                "mirrored_trials": n_mirrored,
                "theta": [float(v) for v in sol.x],
                "at_bound": [bool(v) for v in (np.isclose(sol.x, pm.lo) | np.isclose(sol.x, pm.hi))],
                "uncertainty": {"method": "trial bootstrap" if boot is not None
                                else "cluster-robust sandwich",
                                "replicates": 0 if boot is None else len(boot),
                                "interval": "value ± 1.96 se" if boot is None else
                                f"value ± 1.96 se, se = {PERSON_LEVEL_FACTOR:g} x bootstrap SD"},
                "estimates": {k: e.stored() for k, e in estimates.items()}},
        estimates=estimates, internals=internals,
    )


def _estimates(pm: "_Param", theta: np.ndarray, cov: np.ndarray,
               trials: list[ObservedTrial], boot: np.ndarray | None = None
               ) -> dict[str, Estimate]:
    """Standard errors of :func:`quantities`: the delta method on the sandwich covariance
    of theta, and, with bootstrap replicates of theta, the SD of each quantity over them
    (each replicate mapped through the exact, nonlinear quantities)."""
    ids = sorted({round(tr.geom.index_of_difficulty, 6) for tr in trials})
    dists = sorted({round(tr.geom.obstacle_distance_m, 6) for tr in trials if tr.obstacle})
    base = quantities(pm.to_params(theta), ids, dists)
    names = list(base)
    A = np.zeros((len(names), len(theta)))
    for i in range(len(theta)):
        step = 1e-6 * max(1.0, abs(theta[i]), pm.hi[i] - pm.lo[i])
        tj = theta.copy()
        tj[i] += step
        qj = quantities(pm.to_params(tj), ids, dists)
        A[:, i] = [(qj[n] - base[n]) / step for n in names]
    var = np.einsum("ij,jk,ik->i", A, cov, A)
    se_s = np.sqrt(np.maximum(var, 0.0))
    if boot is None:
        return {n: Estimate(float(base[n]), float(v), float(v)) for n, v in zip(names, se_s)}
    reps = [quantities(pm.to_params(t), ids, dists) for t in boot]
    se_b = [float(np.std([q[n] for q in reps], ddof=1)) for n in names]
    return {n: Estimate(float(base[n]), PERSON_LEVEL_FACTOR * b, float(v), b)
            for n, b, v in zip(names, se_b, se_s)}
