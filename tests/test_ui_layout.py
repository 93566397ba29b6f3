"""Pure geometry of the task view (station.ui.layout)."""

from __future__ import annotations

import math

import pytest

from station.ui.layout import (
    SCENE_UNITS_PER_M,
    TaskGeometry,
    TaskViewport,
    camera_distance,
    from_scene,
    obstacle_pose,
    to_scene,
)


def test_metres_round_trip_through_the_scene() -> None:
    position = to_scene((0.05, -0.12), "point")
    assert position[:2] == pytest.approx((0.05 * SCENE_UNITS_PER_M, -0.12 * SCENE_UNITS_PER_M))
    assert from_scene(position) == pytest.approx((0.05, -0.12))


@pytest.mark.parametrize("aspect", [0.6, 1.0, 1.6, 2.4])
def test_camera_distance_fits_the_viewport_at_any_aspect(aspect: float) -> None:
    viewport = TaskViewport(center_xy=(0.0, 0.1), size_m=(0.3, 0.32))
    fov = math.radians(30)
    d = camera_distance(viewport, fov, aspect)
    visible_h = 2 * d * math.tan(fov / 2)
    visible_w = aspect * visible_h
    w, h = (s * SCENE_UNITS_PER_M for s in viewport.size_m)
    assert visible_h >= h - 1e-9 and visible_w >= w - 1e-9
    # ...and it is tight in one direction: no more zoomed out than needed.
    assert min(visible_h - h, visible_w - w) == pytest.approx(0.0, abs=1e-9)


def test_viewport_clamps_into_its_rectangle() -> None:
    viewport = TaskViewport(center_xy=(0.0, 0.1), size_m=(0.2, 0.1))
    assert viewport.clamp((0.5, 0.5)) == pytest.approx((0.1, 0.15))
    assert viewport.clamp((-0.5, -0.5)) == pytest.approx((-0.1, 0.05))
    assert viewport.clamp((0.01, 0.12)) == pytest.approx((0.01, 0.12))


def test_obstacle_pose() -> None:
    mid, length, angle = obstacle_pose((-0.02, 0.125), (0.02, 0.125))
    assert mid == pytest.approx((0.0, 0.125))
    assert length == pytest.approx(0.04)
    assert angle == pytest.approx(0.0)
    _, _, angle = obstacle_pose((0.0, 0.0), (0.0, 1.0))
    assert angle == pytest.approx(math.pi / 2)


@pytest.mark.parametrize("kwargs", [{"target_radius_m": 0.0}, {"point_radius_m": -1.0}])
def test_geometry_rejects_non_positive_radii(kwargs: dict) -> None:
    base = dict(start_xy=(0, 0), target_xy=(0, 0.1), target_radius_m=0.01,
                obstacle_a=(-0.01, 0.05), obstacle_b=(0.01, 0.05))
    base.update(kwargs)
    with pytest.raises(ValueError):
        TaskGeometry(**base)


def test_viewport_rejects_empty_size() -> None:
    with pytest.raises(ValueError):
        TaskViewport(size_m=(0.0, 0.1))
