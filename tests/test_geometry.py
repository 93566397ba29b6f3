"""Task geometry, Fitts quantities and the exact swept-disc crossing test."""

import math

import pytest

from station.model.fitts import index_of_difficulty, index_of_performance
from station.model.geometry import (default_conditions, make_geometry, path_touches_obstacle,
                                    segment_segment_distance, side_of, side_passed,
                                    step_touches_obstacle)


def test_nine_default_conditions_with_shannon_id():
    conds = default_conditions()
    assert len(conds) == 9
    assert {(round(c.target_distance_m, 9), c.target_width_m) for c in conds} == {
        (d, w) for d in (0.05, 0.15, 0.25) for w in (0.01, 0.02, 0.03)}
    for c in conds:
        assert c.index_of_difficulty == pytest.approx(math.log2(c.target_distance_m / c.target_width_m + 1))


def test_obstacle_is_perpendicular_at_the_midpoint():
    g = make_geometry(0.15, 0.02, start_xy=(0.1, -0.1), direction_deg=30, obstacle_length_m=0.05)
    ux, uy = g.target_x - g.start_x, g.target_y - g.start_y
    ox, oy = g.obstacle_bx - g.obstacle_ax, g.obstacle_by - g.obstacle_ay
    assert abs(ux * ox + uy * oy) < 1e-12
    assert g.obstacle_distance_m == pytest.approx(0.075)
    assert g.obstacle_length_m == pytest.approx(0.05)
    assert side_of(g.obstacle_bx, g.obstacle_by, g) == 1 and side_of(g.obstacle_ax, g.obstacle_ay, g) == -1


def test_fitts_values_and_errors():
    assert index_of_difficulty(0.25, 0.01) == pytest.approx(math.log2(26))
    assert index_of_performance(3.0, 0.5) == 6.0
    with pytest.raises(ValueError):
        index_of_difficulty(0.0, 0.01)
    with pytest.raises(ValueError):
        index_of_performance(3.0, 0.0)


def test_a_step_that_jumps_over_the_obstacle_is_a_crossing():
    g = make_geometry(0.15, 0.02)  # obstacle at y = 0.075, x in [-0.02, 0.02]
    # both samples are 2 cm away from the line, the step between them crosses it
    assert step_touches_obstacle(0.0, 0.055, 0.0, 0.095, g, 0.0)
    assert path_touches_obstacle([0.0, 0.0], [0.055, 0.095], g, 0.004)


@pytest.mark.parametrize("x,touch", [(0.0235, True), (0.0241, False), (-0.0239, True)])
def test_point_radius_is_considered(x, touch):
    g = make_geometry(0.15, 0.02)  # ends at x = +-0.02
    assert step_touches_obstacle(x, 0.05, x, 0.10, g, 0.004) is touch


def test_segment_distance_parallel_and_disjoint():
    assert segment_segment_distance(0, 0, 1, 0, 0, 1, 1, 1) == pytest.approx(1.0)
    assert segment_segment_distance(0, 0, 1, 0, 2, 0, 3, 0) == pytest.approx(1.0)
    assert segment_segment_distance(0, 0, 1, 1, 0, 1, 1, 0) == 0.0


def test_side_passed():
    g = make_geometry(0.15, 0.02)
    assert side_passed([0.0, -0.03, 0.0], [0.0, 0.08, 0.15], g) == 1  # x < 0 is left of +y
    assert side_passed([0.0, 0.03], [0.0, 0.08], g) == -1
    assert side_passed([0.0, 0.0], [0.0, 0.01], g) is None
