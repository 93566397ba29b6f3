"""The robot's plan timing: time-driven (the paper, default) or phase stopping."""

from station.model.geometry import default_conditions
from station.model.oa import OAParams, rollout
from station.model.partner import RobotPartner


def _geom():
    return [g for g in default_conditions() if g.obstacle_distance_m > 0.1][0]


def test_default_plan_runs_on_time():
    g, p = _geom(), OAParams()
    robot = RobotPartner(p, g, 1.0, 150.0, 12.0)
    for i in range(1, 401):
        robot.force(i * 1e-3, 1e-3, g.start_x, g.start_y, 0.0, 0.0)  # the point never moves
    _, xs, ys, _, _ = rollout(p, g, 0.4)
    assert (robot.plan.x, robot.plan.y) == (xs[-1], ys[-1])
    assert robot.rate == 1.0


def test_phase_stopping_waits_for_a_lagging_point_and_not_for_a_tracking_one():
    g, p = _geom(), OAParams()
    waiting = RobotPartner(p, g, 1.0, 150.0, 12.0, phase_stop_gain_per_m2=1e4)
    for i in range(1, 401):
        fx, fy = waiting.force(i * 1e-3, 1e-3, g.start_x, g.start_y, 0.0, 0.0)
    _, xs, ys, _, _ = rollout(p, g, 0.4)
    done_on_time = ys[-1] - g.start_y
    done_waiting = waiting.plan.y - g.start_y
    assert 0 < done_waiting < 0.5 * done_on_time
    assert waiting.rate < 0.7
    # a point exactly on the plan: no error, so the same plan as on time
    tracking = RobotPartner(p, g, 1.0, 150.0, 12.0, phase_stop_gain_per_m2=1e4)
    x, y = g.start_x, g.start_y
    for i in range(1, 401):
        tracking.force(i * 1e-3, 1e-3, x, y, 0.0, 0.0)
        x, y = tracking.plan.x, tracking.plan.y
    assert abs(tracking.plan.y - ys[-1]) < 0.05 * done_on_time
