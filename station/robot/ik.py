r"""Damped-least-squares inverse kinematics of one LWR 4+ with the tool pointing down.

The task is the flange pose: position :math:`p^*` (the target) and the fixed tool-down
rotation :math:`R^*` (flange z axis = -base z; by default ``TOOL_DOWN`` = diag(-1, 1, -1),
the flange x axis pointing back at the base). One call of :meth:`IKSolver.solve` runs a
few Newton iterations warm-started from the previous solution :math:`q_{prev}`:

.. math::
    e = \begin{bmatrix} p^* - p(q) \\ w \,\log(R^* R(q)^T)^\vee \end{bmatrix},\qquad
    J_w = \begin{bmatrix} J_v \\ w J_\omega \end{bmatrix}

    \Delta q = J_w^T (J_w J_w^T + \lambda^2 I)^{-1} \operatorname{clamp}(e)
             + (I - J_w^{\#} J_w)\, k_n (q_{rest} - q),
    \qquad J_w^{\#} = J_w^T (J_w J_w^T + \lambda^2 I)^{-1}

with the log map of SO(3) as orientation error (axis times angle, base frame), the weight
``w`` [m/rad] making radians commensurate with metres, the error clamped per iteration
(``max_step_m``, ``max_step_rad``: the linearisation holds only nearby), and the
redundancy (7 joints, 6 task rows) spent on a pull towards the rest posture in the null
space (first iteration of a call only: the damped projector leaks a little into the task,
and the later, pure DLS iterations remove that). After every iteration q is clipped into
the joint limits less ``limit_margin_rad``. A target outside the reach shell is first
projected onto the shell shrunk by ``reach_margin_m`` (:func:`project_into_reach`), so
the arm stretches towards it without reaching the singular straight-arm pose.

Rate limit: the whole step :math:`\Delta = q - q_{prev}` is scaled uniformly by
:math:`s = \min(1, \min_i \dot q_{max,i}\, dt / |\Delta_i|)`, so no joint ever moves more than
its maximum speed times dt in one call, whatever the target does; the direction of the
step is kept. A target that is too far or moves too fast is followed at the speed limit
and the result says ``saturated``; a target outside the arm's reach (see
:func:`in_reach`) or one that cannot be met inside the joint limits says
``reachable=False``. The solver never jumps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from station.robot.kinematics import pose_and_jacobian
from station.robot.lwr import (FOREARM_M, LIMITS_DEG, LIMITS_RAD, MAX_SPEED_RAD_S, N_JOINTS,
                               SHOULDER_HEIGHT_M, UPPER_ARM_M, WRIST_TO_FLANGE_M)

TOOL_DOWN = np.diag([-1.0, 1.0, -1.0])
"""Tool-down flange rotation: z = -base z, x = -base x (what the ready posture gives)."""
READY_Q = np.radians([0.0, -30.0, 0.0, 90.0, 0.0, -60.0, 0.0])
"""Rest posture: elbow up, tool down, flange at (0.538, 0, 0.384) m in the base frame."""
REACH_MAX_M = UPPER_ARM_M + FOREARM_M
REACH_MIN_M = math.sqrt(UPPER_ARM_M ** 2 + FOREARM_M ** 2 - 2.0 * UPPER_ARM_M * FOREARM_M
                        * math.cos(math.pi - math.radians(LIMITS_DEG[3])))
"""Closest shoulder-wrist distance the A3 (elbow) limit allows (0.395 m)."""


@dataclass(frozen=True)
class IKResult:
    """One IK step. ``q`` is always inside the joint limits and within speed*dt of q_prev."""

    q: np.ndarray
    position_error_m: float
    orientation_error_rad: float
    saturated: bool  # the step was speed-limited or the target is not met
    reachable: bool  # the target is inside the reach of the arm, tool down, within limits
    iterations: int
    rate_limited: bool  # the speed limit scaled this step


def rotation_log(R: np.ndarray) -> tuple[float, float, float]:
    """The log map of SO(3): the rotation vector (axis * angle, angle in [0, pi]) of R."""
    r00, r01, r02 = R[0]
    r10, r11, r12 = R[1]
    r20, r21, r22 = R[2]
    c = 0.5 * (r00 + r11 + r22 - 1.0)
    c = 1.0 if c > 1.0 else (-1.0 if c < -1.0 else c)
    angle = math.acos(c)
    vx, vy, vz = r21 - r12, r02 - r20, r10 - r01  # 2 sin(angle) * axis
    s = math.sin(angle)
    if s > 1e-6:
        k = angle / (2.0 * s)
        return vx * k, vy * k, vz * k
    if angle < 1.0:  # near identity: log R ~ vee(R - R^T) / 2
        return 0.5 * vx, 0.5 * vy, 0.5 * vz
    # near pi: R ~ 2 a a^T - I; take the axis from the largest diagonal entry
    d = (r00, r11, r22)
    i = max(range(3), key=d.__getitem__)
    a = [0.0, 0.0, 0.0]
    a[i] = math.sqrt(max(0.0, 0.5 * (d[i] + 1.0)))
    j, k_ = (i + 1) % 3, (i + 2) % 3
    a[j] = (R[i][j] + R[j][i]) / (4.0 * a[i])
    a[k_] = (R[i][k_] + R[k_][i]) / (4.0 * a[i])
    n = math.sqrt(a[0] ** 2 + a[1] ** 2 + a[2] ** 2)
    if (vx * a[0] + vy * a[1] + vz * a[2]) < 0.0:  # keep the sign consistent with sin > 0
        n = -n
    return a[0] / n * angle, a[1] / n * angle, a[2] / n * angle


_SHOULDER = np.array((0.0, 0.0, SHOULDER_HEIGHT_M))


def in_reach(position_m, tool_rotation: np.ndarray = TOOL_DOWN, margin_m: float = 0.005) -> bool:
    """True when the wrist centre of a flange at ``position_m`` with ``tool_rotation`` lies in
    the shell the arm can reach: REACH_MIN_M + margin <= |wrist - shoulder| <= REACH_MAX_M -
    margin (shoulder = A2 at SHOULDER_HEIGHT_M on the base axis)."""
    w = np.asarray(position_m, dtype=float) - WRIST_TO_FLANGE_M * tool_rotation[:, 2]
    r = float(np.linalg.norm(w - _SHOULDER))
    return REACH_MIN_M + margin_m <= r <= REACH_MAX_M - margin_m


def project_into_reach(position_m, tool_rotation: np.ndarray = TOOL_DOWN,
                       margin_m: float = 0.02) -> np.ndarray:
    """The closest flange position whose wrist centre lies in the reach shell shrunk by
    ``margin_m`` (radially from the shoulder; a target already inside is returned as is).
    The margin keeps the arm off the stretched singularity, where DLS steps chatter."""
    f = WRIST_TO_FLANGE_M * tool_rotation[:, 2]
    w = np.asarray(position_m, dtype=float) - f
    d = w - _SHOULDER
    r = float(np.linalg.norm(d))
    lo, hi = REACH_MIN_M + margin_m, REACH_MAX_M - margin_m
    if lo <= r <= hi:
        return np.asarray(position_m, dtype=float)
    if r < 1e-9:
        d, r = np.array((1.0, 0.0, 0.0)), 1.0
    return _SHOULDER + d * (min(max(r, lo), hi) / r) + f


class IKSolver:
    """Warm-started DLS IK with joint-limit clipping and a per-step rate limit (see module).

    ``dt_s`` is the time between calls (e.g. 1/60 s for a 60 Hz display): joint i moves at
    most ``speed_fraction * MAX_SPEED_RAD_S[i] * dt_s`` per call.
    """

    def __init__(self, dt_s: float, *, tool_rotation: np.ndarray = TOOL_DOWN,
                 max_iterations: int = 6, damping: float = 0.01,
                 orientation_weight_m: float = 0.3, tolerance_m: float = 1e-5,
                 tolerance_rad: float = 1e-4, max_step_m: float = 0.05,
                 max_step_rad: float = 0.3, rest_q=READY_Q, null_gain: float = 0.05,
                 limit_margin_rad: float = math.radians(1.0), speed_fraction: float = 1.0,
                 reach_margin_m: float = 0.02):
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be a finite number > 0 (got {dt_s})")
        if max_iterations < 1:
            raise ValueError("max_iterations must be >= 1")
        if not 0 < speed_fraction <= 1:
            raise ValueError("speed_fraction must be in (0, 1]")
        R = np.asarray(tool_rotation, dtype=float)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-9) \
                or np.linalg.det(R) < 0:
            raise ValueError("tool_rotation must be a 3x3 rotation matrix")
        self.dt_s = float(dt_s)
        self.tool_rotation = R
        self.max_iterations = int(max_iterations)
        self.lambda2 = float(damping) ** 2
        self.w = float(orientation_weight_m)
        self.tol_m, self.tol_rad = float(tolerance_m), float(tolerance_rad)
        self.max_step_m, self.max_step_rad = float(max_step_m), float(max_step_rad)
        self.rest_q = np.array(rest_q, dtype=float)
        self.null_gain = float(null_gain)
        self.reach_margin_m = float(reach_margin_m)
        self.lo = -LIMITS_RAD + limit_margin_rad
        self.hi = LIMITS_RAD - limit_margin_rad
        self.max_step_q = speed_fraction * MAX_SPEED_RAD_S * self.dt_s
        self._eye6 = np.eye(6)
        self._eye7 = np.eye(N_JOINTS)

    def _error(self, target, R, p):
        """(e (6,), position error norm, orientation error angle) at a pose."""
        ox, oy, oz = rotation_log(self.tool_rotation @ R.T)
        ep = target - p
        e = np.array((ep[0], ep[1], ep[2], ox, oy, oz))
        return e, math.sqrt(ep[0] ** 2 + ep[1] ** 2 + ep[2] ** 2), \
            math.sqrt(ox * ox + oy * oy + oz * oz)

    def solve(self, target_position_m, q_prev) -> IKResult:
        """One IK step towards the flange position ``target_position_m`` (base frame, m)."""
        target = np.array(target_position_m, dtype=float).reshape(-1)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            raise ValueError("target_position_m must be 3 finite numbers")
        q0 = np.array(q_prev, dtype=float).reshape(-1)
        if q0.shape != (N_JOINTS,) or not np.all(np.isfinite(q0)):
            raise ValueError(f"q_prev must be {N_JOINTS} finite joint angles")
        if np.any(np.abs(q0) > LIMITS_RAD + 1e-9):
            raise ValueError("q_prev lies outside the joint limits")
        goal = project_into_reach(target, self.tool_rotation, self.reach_margin_m)
        w = self.w
        q = q0.copy()
        iterations = 0
        for iterations in range(1, self.max_iterations + 1):
            R, p, J = pose_and_jacobian(q)
            e, ep, eo = self._error(goal, R, p)
            if ep <= self.tol_m and eo <= self.tol_rad:
                iterations -= 1
                break
            if ep > self.max_step_m:
                e[:3] *= self.max_step_m / ep
            if eo > self.max_step_rad:
                e[3:] *= self.max_step_rad / eo
            e[3:] *= w
            J[3:] *= w
            A = J @ J.T
            A += self.lambda2 * self._eye6
            X = np.linalg.solve(A, np.column_stack((e, J)))  # (J J^T + l^2 I)^-1 [e, J]
            dq = J.T @ X[:, 0]
            if self.null_gain and iterations == 1:
                N = self._eye7 - J.T @ X[:, 1:]
                dq += N @ (self.null_gain * (self.rest_q - q))
            q += dq
            np.clip(q, self.lo, self.hi, out=q)
        step = q - q0
        over = np.abs(step) / self.max_step_q
        worst = float(over.max())
        rate_limited = worst > 1.0
        if rate_limited:
            q = q0 + step / worst
        R, p, _ = pose_and_jacobian(q)
        _, ep, eo = self._error(target, R, p)
        met = ep <= 10 * self.tol_m and eo <= 10 * self.tol_rad
        reachable = in_reach(target, self.tool_rotation) and (met or rate_limited)
        return IKResult(q=q, position_error_m=ep, orientation_error_rad=eo,
                        saturated=rate_limited or not met, reachable=reachable,
                        iterations=iterations, rate_limited=rate_limited)
