r"""Forward kinematics and the geometric Jacobian of one KUKA LWR 4+ (pure, no I/O).

Built from the constants of :mod:`station.robot.lwr` (the URDF generator uses the same
ones). Joint i sits ``d_i`` along the z axis of frame i-1 and turns about the fixed local
axis ``a_i``:

.. math::  T_i = T_{i-1}\, \mathrm{Trans}(0, 0, d_i)\, \mathrm{Rot}(a_i, q_i), \qquad T_0 = I

and the flange frame is :math:`T_7` (the A6 frame lies in the flange plane). With
:math:`o_i` the origin of joint i and :math:`z_i = R_{i-1} a_i` its axis in the base frame,
the geometric Jacobian at the flange origin :math:`p_e` is

.. math::  J_{:,i} = \begin{bmatrix} z_i \times (p_e - o_i) \\ z_i \end{bmatrix}
           \quad (6 \times 7;\ \text{rows: linear velocity, then angular velocity})

All poses are in the base frame (origin at the base bottom, z up). The chain runs on Python
floats: seven 3x3 column updates are cheaper that way than as numpy calls.
"""

from __future__ import annotations

import math

import numpy as np

from station.robot.lwr import AXIS_CODES, DH_ALPHA, DH_D, N_JOINTS, OFFSETS_M

_CHAIN = tuple(zip(OFFSETS_M, AXIS_CODES))


def _chain(q, frames: list | None = None):
    """Walk the chain. Returns (origins, axes, R columns, flange position) as float tuples;
    appends each frame's (R columns, origin) to ``frames`` when given."""
    if len(q) != N_JOINTS:
        raise ValueError(f"q must have {N_JOINTS} joint angles (got {len(q)})")
    x0, x1, x2 = 1.0, 0.0, 0.0  # columns of R (x, y, z axes of the current frame)
    y0, y1, y2 = 0.0, 1.0, 0.0
    z0, z1, z2 = 0.0, 0.0, 1.0
    px = py = pz = 0.0
    origins, axes = [], []
    for (d, code), qi in zip(_CHAIN, q):
        qi = float(qi)
        px += d * z0
        py += d * z1
        pz += d * z2
        origins.append((px, py, pz))
        c, s = math.cos(qi), math.sin(qi)
        if code == "z":
            axes.append((z0, z1, z2))
            x0, x1, x2, y0, y1, y2 = (c * x0 + s * y0, c * x1 + s * y1, c * x2 + s * y2,
                                      c * y0 - s * x0, c * y1 - s * x1, c * y2 - s * x2)
        else:
            if code == "y":
                axes.append((y0, y1, y2))
            else:  # "-y": a turn by q about -y is a turn by -q about +y
                axes.append((-y0, -y1, -y2))
                s = -s
            x0, x1, x2, z0, z1, z2 = (c * x0 - s * z0, c * x1 - s * z1, c * x2 - s * z2,
                                      s * x0 + c * z0, s * x1 + c * z1, s * x2 + c * z2)
        if frames is not None:
            frames.append((((x0, x1, x2), (y0, y1, y2), (z0, z1, z2)), (px, py, pz)))
    return origins, axes, ((x0, x1, x2), (y0, y1, y2), (z0, z1, z2)), (px, py, pz)


def _pose(cols, p) -> np.ndarray:
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = cols
    T[:3, 3] = p
    return T


def flange_pose(q) -> np.ndarray:
    """The flange pose (4x4 homogeneous transform) in the base frame at joint angles q [rad]."""
    _, _, cols, p = _chain(q)
    return _pose(cols, p)


def joint_frames(q) -> np.ndarray:
    """All frames T_1..T_7 (shape (7, 4, 4)); T_i is the frame of the body moved by joint i,
    with its origin on joint i's axis. T_7 is the flange."""
    frames: list = []
    _chain(q, frames)
    return np.stack([_pose(cols, p) for cols, p in frames])


def forward(q, all_frames: bool = False):
    """Flange pose (4x4); with ``all_frames=True`` returns ``(flange, frames)`` where frames
    is :func:`joint_frames` (7, 4, 4)."""
    T = flange_pose(q)
    return (T, joint_frames(q)) if all_frames else T


def jacobian(q) -> np.ndarray:
    """Geometric Jacobian (6x7) at the flange origin in the base frame: [v; omega] = J dq."""
    return pose_and_jacobian(q)[2]


def pose_and_jacobian(q):
    """``(R, p, J)``: flange rotation (3x3), position (3,) and Jacobian (6x7) in one pass."""
    origins, axes, cols, p = _chain(q)
    ex, ey, ez = p
    J = np.empty((6, N_JOINTS))
    for i, ((ox, oy, oz), (ax, ay, az)) in enumerate(zip(origins, axes)):
        rx, ry, rz = ex - ox, ey - oy, ez - oz
        J[0, i] = ay * rz - az * ry
        J[1, i] = az * rx - ax * rz
        J[2, i] = ax * ry - ay * rx
        J[3, i] = ax
        J[4, i] = ay
        J[5, i] = az
    R = np.array(cols).T
    return R, np.array(p), J


def dh_flange_pose(q) -> np.ndarray:
    """Flange pose from the standard DH parameters (an independent check of the chain):
    ``T = prod_i Rz(q_i) Trans(0, 0, d_i) Rx(alpha_i)`` with a = 0."""
    T = np.eye(4)
    for qi, alpha, d in zip(q, DH_ALPHA, DH_D):
        c, s = math.cos(qi), math.sin(qi)
        ca, sa = math.cos(alpha), math.sin(alpha)
        T = T @ np.array([[c, -s * ca, s * sa, 0.0],
                          [s, c * ca, -c * sa, 0.0],
                          [0.0, sa, ca, d],
                          [0.0, 0.0, 0.0, 1.0]])
    return T
