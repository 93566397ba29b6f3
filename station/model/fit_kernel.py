"""The fit's forward simulation (:meth:`station.model.fit._Batch.simulate`) as a compiled loop.

Optional (numba, ``pip install 'station[batch]'``): the same element-wise operations in the
same order as the numpy version, including its masked branch (``np.where`` with the
inactive elements' placeholder values), so the positions are the same floats; the fit then
gives the same parameters with or without numba. ``tests/test_batch.py`` compares the two.
"""

from __future__ import annotations

import numpy as np

Arr = np.ndarray  # float64 arrays ((P, N), (N,) or (n_steps + 1, P, N)); active: int64

from station.model.field import P_FLOOR, V_EPS

try:
    import numba as _numba

    COMPILED = True
except ImportError:  # pragma: no cover - without the extra the numpy loop runs
    COMPILED = False


def _steps(x: Arr, y: Arr, vx: Arr, vy: Arr, K: Arr, D: Arr, lam: Arr, beta: Arr, bm1: Arr,
           shx: Arr, shy: Arr, ax: Arr, ay: Arr, gx: Arr, gy: Arr, dx: Arr, dy: Arr,
           inv_den: Arr, active: Arr, dt: float, radius: float, all_x: Arr, all_y: Arr) -> None:
    """Steps 1..n_steps of the OA rollouts of (P, N) parameter sets x trials (in place)."""
    P, N = K.shape
    n_steps = all_x.shape[0] - 1
    accx = np.empty((P, N))
    accy = np.empty((P, N))
    act = np.zeros((P, N), np.bool_)
    rxs = np.empty((P, N))
    rys = np.empty((P, N))
    ps = np.empty((P, N))
    spd = np.empty((P, N))
    vrs = np.empty((P, N))
    for step in range(1, n_steps + 1):
        na = active[step]
        if na > N:
            na = N
        any_act = False
        for i in range(P):
            for n in range(na):
                xi, yi, vxi, vyi = x[i, n], y[i, n], vx[i, n], vy[i, n]
                accx[i, n] = K[i, n] * (gx[n] - xi) - D[i, n] * vxi
                accy[i, n] = K[i, n] * (gy[n] - yi) - D[i, n] * vyi
                t = ((xi - ax[n]) * dx[n] + (yi - ay[n]) * dy[n]) * inv_den[n]
                t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)  # np.clip
                w = 1.0 - abs(2.0 * t - 1.0)
                rx = xi - (ax[n] + t * dx[n] + w * shx[i, n])
                ry = yi - (ay[n] + t * dy[n] + w * shy[i, n])
                p = np.sqrt(rx * rx + ry * ry)
                speed = np.sqrt(vxi * vxi + vyi * vyi)
                vr = vxi * rx + vyi * ry
                a = (vr < 0.0) and (speed >= V_EPS) and (p > 0.0) and (lam[i, n] > 0.0)
                act[i, n] = a
                any_act = any_act or a
                rxs[i, n], rys[i, n], ps[i, n], spd[i, n], vrs[i, n] = rx, ry, p, speed, vr
        for i in range(P):
            for n in range(na):
                ax_, ay_ = accx[i, n], accy[i, n]
                if any_act:
                    a = act[i, n]
                    rx, ry, speed, vr = rxs[i, n], rys[i, n], spd[i, n], vrs[i, n]
                    sp = speed * ps[i, n] if a else 1.0
                    pp = ps[i, n] if a else 1.0
                    cos = vr / sp if a else -1.0
                    if cos < -1.0:  # np.maximum(..., -1.0)
                        cos = -1.0
                    q = pp - radius
                    if q < P_FLOOR:
                        q = P_FLOOR
                    kk = vr / (sp * pp * pp)
                    amp = lam[i, n] * (-cos) ** bm1[i, n] * speed / q if a else 0.0
                    cp = cos / (q * pp)
                    vxi, vyi = vx[i, n], vy[i, n]
                    b = beta[i, n]
                    ax_ = ax_ + amp * (b * (vxi / sp - kk * rx) - cp * rx)
                    ay_ = ay_ + amp * (b * (vyi / sp - kk * ry) - cp * ry)
                vx[i, n] = vx[i, n] + dt * ax_
                vy[i, n] = vy[i, n] + dt * ay_
                x[i, n] = x[i, n] + dt * vx[i, n]
                y[i, n] = y[i, n] + dt * vy[i, n]
                all_x[step, i, n] = x[i, n]
                all_y[step, i, n] = y[i, n]


if COMPILED:
    _steps = _numba.njit(cache=True, nogil=True, error_model="numpy")(_steps)
