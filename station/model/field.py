r"""Park et al. (2008) dynamic potential field around a line-segment obstacle.

The obstacle is the segment a-b. ``c`` is the point of the segment closest to ``x``; it is
held fixed when the gradient is taken (the field of a point obstacle at c). With
``r = x - c``, ``p = |r|`` and ``cos(theta) = v.r / (|v| p)``, the potential is

.. math::

    U(x, v) = \lambda (-\cos\theta)^{\beta} \frac{\|v\|}{p}  \quad (\cos\theta < 0),\ 0 \text{ otherwise}

and the repelling acceleration is its negative gradient in x (the paper's Eq. for phi):

.. math::

    \varphi = \lambda (-\cos\theta)^{\beta-1} \frac{\|v\|}{p}
              \left(\beta \nabla_x \cos\theta - \frac{\cos\theta}{p} \nabla_x p\right),
    \quad \nabla_x p = r / p,
    \quad \nabla_x \cos\theta = \frac{v}{\|v\| p} - \frac{(v\cdot r)\, r}{\|v\| p^3}.

Head-on (cos = -1) this is ``lam |v| / p^2`` along ``r``: pure braking, no sideways part,
which is why the OA model adds a side preference (see :mod:`station.model.oa`).

Guards: for ``|v| < V_EPS`` the field is zero (it is proportional to |v|); the distance in
the amplitude is floored at P_FLOOR so the result stays finite as p -> 0 (and is zero at
p = 0 exactly, where r has no direction).
``beta`` must be > 1: for beta <= 1 the field jumps at theta = pi/2.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from station.model.geometry import closest_point_on_segment as closest_point

V_EPS = 1e-9  # m/s
P_FLOOR = 1e-4  # m


def park_xy(px: float, py: float, vx: float, vy: float, cx: float, cy: float, lam: float,
            beta: float, radius: float = 0.0) -> tuple[float, float]:
    """Scalar core of :func:`park_acceleration` with the closest point ``c`` given.

    Pure floats in and out (the 1 kHz loop calls this); returns ``(phi_x, phi_y)`` [m/s^2
    per unit tau]. ``radius`` > 0 measures the distance to the edge of a disc of that radius
    (the controlled point) instead of its centre: ``q = p - radius`` replaces p in
    ``|v| / p`` and in ``(cos / p) grad_p`` (the gradient of ``U = lam (-cos)^beta |v| / q``);
    ``radius = 0`` is Park's field exactly.
    """
    rx, ry = px - cx, py - cy
    p = math.sqrt(rx * rx + ry * ry)
    speed = math.sqrt(vx * vx + vy * vy)
    if speed < V_EPS:
        return 0.0, 0.0
    if p == 0.0:
        return 0.0, 0.0  # direction undefined: no repulsion can be assigned
    q = p - radius
    if q < P_FLOOR:
        q = P_FLOOR
    vr = vx * rx + vy * ry
    cos = vr / (speed * p)
    if cos >= 0.0:
        return 0.0, 0.0
    if cos < -1.0:
        cos = -1.0
    # grad_cos = v/(|v| p) - (v.r) r / (|v| p^3);  grad_p = r / p
    inv_sp = 1.0 / (speed * p)
    k = vr * inv_sp / (p * p)
    gcx = vx * inv_sp - k * rx
    gcy = vy * inv_sp - k * ry
    amp = lam * (-cos) ** (beta - 1.0) * speed / q
    cp = cos / (q * p)  # (cos / q) * grad_p with grad_p = r / p
    return amp * (beta * gcx - cp * rx), amp * (beta * gcy - cp * ry)


def park_acceleration(x: ArrayLike, v: ArrayLike, seg_a: ArrayLike, seg_b: ArrayLike,
                      lam: float, beta: float) -> NDArray[np.float64]:
    """Repelling acceleration phi of the Park dynamic potential field of segment a-b.

    Parameters
    ----------
    x : (2,) position of the point [m].
    v : (2,) velocity of the point [m/s].
    seg_a, seg_b : (2,) end points of the obstacle segment [m].
    lam : field strength lambda (>= 0).
    beta : angular exponent beta (> 1).

    Returns
    -------
    phi : (2,) ndarray, the acceleration term added to the DMP, see the module docstring.
    """
    x = _vec2(x, "x")
    v = _vec2(v, "v")
    a = _vec2(seg_a, "seg_a")
    b = _vec2(seg_b, "seg_b")
    if not beta > 1.0:
        raise ValueError(f"beta must be > 1 (got {beta}): the field is discontinuous otherwise")
    if lam < 0:
        raise ValueError(f"lam must be >= 0 (got {lam})")
    cx, cy = closest_point(x[0], x[1], a[0], a[1], b[0], b[1])
    return np.array(park_xy(x[0], x[1], v[0], v[1], cx, cy, float(lam), float(beta)))


def park_potential(x: ArrayLike, v: ArrayLike, c: ArrayLike, lam: float, beta: float) -> float:
    """U(x, v) with the closest point ``c`` held fixed (see module docstring)."""
    x, v, c = _vec2(x, "x"), _vec2(v, "v"), _vec2(c, "c")
    r = x - c
    p = float(np.hypot(*r))
    speed = float(np.hypot(*v))
    if speed < V_EPS or p == 0.0:
        return 0.0
    cos = float(v @ r) / (speed * p)
    if cos >= 0.0:
        return 0.0
    return float(lam * (-cos) ** beta * speed / p)


def _vec2(value: ArrayLike, name: str) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (2,):
        raise ValueError(f"{name} must have shape (2,), got {arr.shape}")
    return arr
