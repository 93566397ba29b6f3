r"""The Obstacle Avoidance (OA) model: a linear DMP plus the Park field, with a side preference.

.. math::

    \tau \dot v = K (g - x) - D v + \varphi(x, v), \qquad \tau \dot x = v,

    K = a_K\,ID + b_K, \quad D = a_D\,ID, \quad
    \lambda = l_1 / o + l_2, \quad \beta = c_2 o^2 + c_1 o + c_0,

with ID the Shannon index of difficulty of the trial and o the distance start -> obstacle.
tau is fixed at 1 s (K, D and lambda absorb any time scaling).

Symmetry breaker (side preference). The obstacle sits on the start-target line, so a
point heading straight at it sees cos(theta) = -1 and phi has no sideways part: a noise-free
model brakes and stalls. People pass on a side they prefer. The model therefore evaluates
the field from a *virtual closest point* displaced along the obstacle by ``side_bias_m``
towards the side the participant does not pass:

.. math::

    c' = c - s\,\delta\,\hat u_{ab}, \qquad s = \pm 1 \ (\text{side}),\ \delta = \text{side\_bias\_m},

where c is the true closest point and u_ab the unit vector from obstacle end a to end b
(b lies on the left, side +1). Head-on, r = x - c' then has a sideways part that turns the
velocity towards side s. ``side`` is fitted as the side on which the participant passed
most often; ``side_bias_m`` is fitted with the other parameters. Collisions are always
judged on the true segment.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

from station.model.field import park_xy
from station.model.geometry import TrialGeometry

BETA_FLOOR = 1.01  # beta(o) is clamped here: the fit keeps it above the protocol bound (> 1)


@dataclass(frozen=True)
class OAParams:
    """Parameters of one participant's OA model (SI units, tau = 1 s).

    a_k : K slope [s^-2 / bit];  b_k : K offset [s^-2]  (K = a_k ID + b_k)
    a_d : D slope [s^-1 / bit]  (D = a_d ID)
    l1 : [m] and l2 : [-]  field strength ``lam = l1 / o + l2`` (units of lam: m^2/s * s/m)
    c0, c1, c2 : ``beta = c2 o^2 + c1 o + c0`` with o in metres
    side : +1 pass left of the start->target line (towards obstacle end b), -1 right
    side_bias_m : displacement of the virtual closest point (symmetry breaker) [m]
    onset_delay_s : the participant's median latency target onset -> movement onset [s]
        (the fit aligns model and data with it; the robot partner does not wait for it)
    """

    a_k: float = 30.0
    b_k: float = 5.0
    a_d: float = 8.0
    l1: float = 0.0001
    l2: float = 0.018
    c0: float = 4.0
    c1: float = 0.0
    c2: float = 0.0
    side: int = 1
    side_bias_m: float = 0.003
    onset_delay_s: float = 0.25

    def stiffness(self, index_of_difficulty: float) -> float:
        """K = a_K ID + b_K [s^-2]."""
        return self.a_k * index_of_difficulty + self.b_k

    def damping(self, index_of_difficulty: float) -> float:
        """D = a_D ID [s^-1]."""
        return self.a_d * index_of_difficulty

    def lam(self, obstacle_distance_m: float) -> float:
        """lambda = l1 / o + l2, floored at 0."""
        return max(0.0, self.l1 / obstacle_distance_m + self.l2)

    def beta(self, obstacle_distance_m: float) -> float:
        """beta = c2 o^2 + c1 o + c0, clamped at BETA_FLOOR (> 1)."""
        o = obstacle_distance_m
        return max(BETA_FLOOR, self.c2 * o * o + self.c1 * o + self.c0)

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, float]) -> "OAParams":
        names = cls.__dataclass_fields__
        unknown = set(d) - set(names)
        if unknown:
            raise ValueError(f"unknown OA parameter(s): {sorted(unknown)}")
        values: dict[str, Any] = {k: (int(v) if k == "side" else float(v)) for k, v in d.items()}
        return cls(**values)


class OAPlanner:
    """Integrates the OA model for one trial (semi-implicit Euler, fixed dt).

    Plain floats only: it runs inside the 1 kHz loop (twice per step with a partner).
    The plan rests at the start until ``start(t)`` is called, then moves to the goal.
    """

    __slots__ = ("x", "y", "vx", "vy", "gx", "gy", "K", "D", "lam", "beta",
                 "ax", "ay", "bx", "by", "shx", "shy", "radius", "obstacle", "running",
                 "dx", "dy", "inv_den")

    def __init__(self, params: OAParams, geom: TrialGeometry, *, obstacle: bool | None = None,
                 x0: tuple[float, float] | None = None, point_radius_m: float = 0.004):
        ID = geom.index_of_difficulty
        o = geom.obstacle_distance_m
        self.K = params.stiffness(ID)
        self.D = params.damping(ID)
        self.lam = params.lam(o)
        self.beta = params.beta(o)
        self.x, self.y = (geom.start_x, geom.start_y) if x0 is None else x0
        self.vx = self.vy = 0.0
        self.gx, self.gy = geom.target_x, geom.target_y
        self.ax, self.ay, self.bx, self.by = (geom.obstacle_ax, geom.obstacle_ay,
                                              geom.obstacle_bx, geom.obstacle_by)
        L = geom.obstacle_length_m
        ux, uy = (self.bx - self.ax) / L, (self.by - self.ay) / L
        self.shx = -params.side * params.side_bias_m * ux
        self.shy = -params.side * params.side_bias_m * uy
        self.radius = point_radius_m
        self.obstacle = geom.has_obstacle if obstacle is None else obstacle
        self.running = False
        self.dx, self.dy = self.bx - self.ax, self.by - self.ay
        self.inv_den = 1.0 / (self.dx * self.dx + self.dy * self.dy)

    @classmethod
    def towards(cls, x0: tuple[float, float], goal: tuple[float, float], K: float,
                D: float) -> "OAPlanner":
        """A running DMP without obstacle from x0 (at rest) to goal with gains K, D."""
        plan = cls.__new__(cls)
        plan.x, plan.y = x0
        plan.vx = plan.vy = 0.0
        plan.gx, plan.gy = goal
        plan.K, plan.D = K, D
        plan.lam, plan.beta, plan.radius = 0.0, 2.0, 0.0
        plan.ax = plan.ay = plan.bx = plan.by = plan.shx = plan.shy = 0.0
        plan.obstacle = False
        plan.running = True
        plan.dx = plan.dy = 0.0
        plan.inv_den = 0.0
        return plan

    def acceleration(self, x: float, y: float, vx: float, vy: float) -> tuple[float, float]:
        """DMP + field acceleration ``K (g - x) - D v + phi(x, v)`` at the given state."""
        accx = self.K * (self.gx - x) - self.D * vx
        accy = self.K * (self.gy - y) - self.D * vy
        if self.obstacle:
            ax, ay, dx, dy = self.ax, self.ay, self.dx, self.dy
            t = ((x - ax) * dx + (y - ay) * dy) * self.inv_den
            t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
            w = 1.0 - abs(2.0 * t - 1.0)  # side shift: full at the centre, zero at the ends
            px, py = park_xy(x, y, vx, vy, ax + t * dx + w * self.shx,
                             ay + t * dy + w * self.shy, self.lam, self.beta, self.radius)
            accx += px
            accy += py
        return accx, accy

    def step(self, dt: float) -> None:
        """Advance the plan by dt [s]: v += dt * a(x, v); x += dt * v (semi-implicit Euler)."""
        if not self.running:
            return
        accx, accy = self.acceleration(self.x, self.y, self.vx, self.vy)
        self.vx += dt * accx
        self.vy += dt * accy
        self.x += dt * self.vx
        self.y += dt * self.vy


def rollout(params: OAParams, geom: TrialGeometry, duration_s: float, dt: float = 1e-3,
            obstacle: bool | None = None, point_radius_m: float = 0.004
            ) -> tuple[list[float], list[float], list[float], list[float], list[float]]:
    """Noise-free plan from the start, beginning to move at t = 0.

    Returns lists ``(t, x, y, vx, vy)`` sampled every step (t = 0 included).
    """
    plan = OAPlanner(params, geom, obstacle=obstacle, point_radius_m=point_radius_m)
    plan.running = True
    n = int(round(duration_s / dt))
    ts, xs, ys, vxs, vys = [0.0], [plan.x], [plan.y], [0.0], [0.0]
    for i in range(1, n + 1):
        plan.step(dt)
        ts.append(i * dt)
        xs.append(plan.x)
        ys.append(plan.y)
        vxs.append(plan.vx)
        vys.append(plan.vy)
    return ts, xs, ys, vxs, vys
