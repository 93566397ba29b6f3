r"""The robot partner: an impedance around the OA model's online plan.

.. math::  F_r = K_l \left(K_p (p_t - p) + K_d (v_t - v)\right)

The paper prints ``K_l (K_p (p - p_t) + K_d (v - v_t))``; with positive gains that pushes the
point *away* from the plan, so station uses the sign above (a spring-damper pulling towards
the plan). ``p_t, v_t`` come from an :class:`~station.model.oa.OAPlanner` run online for the
live trial with the participant's fitted parameters; it starts ``start_delay_s`` after
target onset (protocol ``partner.start_delay_s``, default 0: the robot tracks the target
from its onset and has no reaction time, so it leads the human in time).
K_l < 1 robot follows, = 1 equal, > 1 leads; K_l = 0 is no partner.

Plan timing. By default (as in the paper) the plan runs on time from its start. With a
phase-stopping gain :math:`\alpha_e > 0` (protocol ``partner.phase_stop_gain_per_m2``) the
plan's time runs slower while the point lags behind it (DMP phase stopping, Ijspeert et
al. 2013, Neural Computation 25: :math:`\tau \dot s = -\alpha_s s / (1 + \alpha_e
\|\tilde y - y\|^2)`; the OA plan here is autonomous, so its time step is scaled instead):

.. math::  \mathrm{d}t_{plan} = \mathrm{d}t / (1 + \alpha_e \|p - p_t\|^2), \qquad
           v_t \leftarrow v_t\, \mathrm{d}t_{plan} / \mathrm{d}t

so that a plan which is already past the obstacle does not pull a lagging point straight
towards it across the obstacle.
"""

from __future__ import annotations

from station.model.geometry import TrialGeometry
from station.model.oa import OAParams, OAPlanner


class RobotPartner:
    """Online plan plus impedance force for one trial."""

    __slots__ = ("plan", "leader_coefficient", "kp", "kd", "delay_s", "phase_gain", "rate")

    def __init__(self, params: OAParams, geom: TrialGeometry, leader_coefficient: float,
                 kp_n_per_m: float, kd_n_s_per_m: float, point_radius_m: float = 0.004,
                 start_delay_s: float = 0.0, phase_stop_gain_per_m2: float = 0.0):
        self.plan = OAPlanner(params, geom, point_radius_m=point_radius_m)
        self.leader_coefficient = leader_coefficient
        self.kp = kp_n_per_m
        self.kd = kd_n_s_per_m
        self.delay_s = start_delay_s
        self.phase_gain = phase_stop_gain_per_m2
        self.rate = 1.0  # d t_plan / d t of the last step

    def force(self, t: float, dt: float, x: float, y: float, vx: float,
              vy: float) -> tuple[float, float]:
        """Advance the plan to trial time t and return F_r [N] for the point state."""
        plan = self.plan
        if not plan.running and t >= self.delay_s:
            plan.running = True
        rate = 1.0
        if self.phase_gain > 0.0 and plan.running:
            ex, ey = plan.x - x, plan.y - y
            rate = 1.0 / (1.0 + self.phase_gain * (ex * ex + ey * ey))
        self.rate = rate
        plan.step(dt * rate)
        k = self.leader_coefficient
        return (k * (self.kp * (plan.x - x) + self.kd * (rate * plan.vx - vx)),
                k * (self.kp * (plan.y - y) + self.kd * (rate * plan.vy - vy)))

