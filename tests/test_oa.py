"""The noise-free OA model reaches every condition around the centred obstacle, never stalls."""

import math

import pytest

from station.model.geometry import (default_conditions, path_touches_obstacle,
                                    segment_segment_distance, side_passed)
from station.model.oa import OAParams, OAPlanner, rollout

POINT_RADIUS_M = 0.004


@pytest.mark.parametrize("side", [1, -1])
@pytest.mark.parametrize("length_m", [0.02, 0.03, 0.04, 0.05, 0.06])
def test_reaches_all_nine_conditions_without_crossing_or_stalling(length_m, side):
    params = OAParams(side=side)
    for g in default_conditions(obstacle_length_m=length_m):
        ts, xs, ys, vxs, vys = rollout(params, g, 3.0, point_radius_m=POINT_RADIUS_M)
        assert not path_touches_obstacle(xs, ys, g, POINT_RADIUS_M), (length_m, side, g)
        r = 0.5 * g.target_width_m
        inside = [math.hypot(x - g.target_x, y - g.target_y) <= r for x, y in zip(xs, ys)]
        entry = inside.index(True) if True in inside else None
        assert entry is not None and ts[entry] < 2.0, f"stalled: {g}"
        # it stays: the last 0.5 s are inside the target and nearly at rest
        assert all(inside[-500:])
        assert math.hypot(vxs[-1], vys[-1]) < 0.01
        assert side_passed(xs, ys, g) == side


def test_without_side_bias_the_head_on_model_stalls():
    """The reason for the symmetry breaker: with no bias the model brakes head-on."""
    g = default_conditions(obstacle_length_m=0.04)[4]
    ts, xs, ys, *_ = rollout(OAParams(side_bias_m=0.0), g, 3.0)
    assert max(abs(x) for x in xs) < 1e-9  # it never moves sideways
    far = math.hypot(xs[-1] - g.target_x, ys[-1] - g.target_y)
    assert far > 0.5 * g.target_width_m


def test_gains_follow_the_paper_relations():
    p = OAParams(a_k=20, b_k=5, a_d=3, l1=0.001, l2=0.01, c0=2.0, c1=3.0, c2=10.0)
    assert p.stiffness(2.0) == 45 and p.damping(2.0) == 6
    assert p.lam(0.05) == pytest.approx(0.03)
    assert p.beta(0.1) == pytest.approx(0.1 + 0.3 + 2.0)
    assert OAParams(c0=0.5).beta(0.1) > 1.0  # clamped above 1
    assert OAParams.from_dict(p.to_dict()) == p
    with pytest.raises(ValueError, match="unknown"):
        OAParams.from_dict({"k1": 1.0})


def test_plan_does_not_move_before_start_and_dmp_converges_without_obstacle():
    g = default_conditions()[8]
    plan = OAPlanner(OAParams(), g, obstacle=False)
    plan.step(0.001)
    assert (plan.x, plan.y) == (g.start_x, g.start_y)
    ts, xs, ys, *_ = rollout(OAParams(), g, 4.0, obstacle=False)
    assert math.hypot(xs[-1] - g.target_x, ys[-1] - g.target_y) < 1e-3
    assert max(abs(x) for x in xs) < 1e-12  # straight line without obstacle
