"""Task-plane geometry as the participant sees it, and the metre -> scene mapping.

Task coordinates are metres in the task plane (x right, y up on the screen).
The viser scene uses ``SCENE_UNITS_PER_M`` scene units per metre, so a 25 cm
reach is 2.5 scene units: large enough for viser's default near plane and
gizmo sizes, small enough for a comfortable camera distance. The task plane is
the scene's z = 0 plane, world up is +y and the camera looks down -z, so task
x maps to screen right and task y to screen up. Stacked items sit at small
positive z (:data:`LAYER_Z`) so the later ones are drawn on top.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

SCENE_UNITS_PER_M = 10.0
"""Scene units per metre of the task plane."""

LAYER_Z = {
    "screen": -0.02,
    "start": 0.002,
    "target": 0.004,
    "obstacle": 0.006,
    "plan": 0.008,
    "point": 0.010,
    "handle": 0.012,
}
"""Height of each layer above the task plane, in scene units (higher is drawn on top)."""

XY = tuple[float, float]


@dataclass(frozen=True)
class TaskGeometry:
    """What one trial shows, in metres in the task plane.

    ``target_radius_m`` is half the target width; ``obstacle_a``/``obstacle_b``
    are the ends of the obstacle segment; ``point_radius_m`` is the radius of
    the controlled point (and of the start dot).
    """

    start_xy: XY
    target_xy: XY
    target_radius_m: float
    obstacle_a: XY
    obstacle_b: XY
    point_radius_m: float = 0.004

    def __post_init__(self) -> None:
        if not self.target_radius_m > 0 or not self.point_radius_m > 0:
            raise ValueError("target_radius_m and point_radius_m must be > 0")


@dataclass(frozen=True)
class TaskViewport:
    """The part of the task plane that must always be visible, in metres.

    The camera is fitted so that this rectangle fits the canvas whatever its
    aspect ratio; the dark task screen extends beyond it to fill the canvas.
    The default covers the design's conditions (start at the origin, targets up
    to 25 cm straight up, 4 cm obstacles) with a margin. The handle is kept
    inside it.
    """

    center_xy: XY = (0.0, 0.125)
    size_m: XY = (0.30, 0.32)

    def __post_init__(self) -> None:
        if not (self.size_m[0] > 0 and self.size_m[1] > 0):
            raise ValueError("TaskViewport.size_m must be positive")

    def clamp(self, xy: XY) -> XY:
        """``xy`` moved to the nearest point inside the viewport."""
        half_w, half_h = 0.5 * self.size_m[0], 0.5 * self.size_m[1]
        cx, cy = self.center_xy
        return (
            min(max(xy[0], cx - half_w), cx + half_w),
            min(max(xy[1], cy - half_h), cy + half_h),
        )


def to_scene(xy: XY, layer: str) -> tuple[float, float, float]:
    """Task-plane point (m) -> scene position on ``layer`` (scene units)."""
    return (xy[0] * SCENE_UNITS_PER_M, xy[1] * SCENE_UNITS_PER_M, LAYER_Z[layer])


def from_scene(position: tuple[float, float, float] | list[float]) -> XY:
    """Scene position -> task-plane point (m), dropping the height."""
    return (float(position[0]) / SCENE_UNITS_PER_M, float(position[1]) / SCENE_UNITS_PER_M)


def camera_distance(viewport: TaskViewport, fov_rad: float, aspect: float) -> float:
    """Camera height (scene units) at which ``viewport`` just fits the canvas.

    With vertical field of view ``fov_rad`` the visible height at distance d is
    ``2 d tan(fov/2)`` and the width ``aspect`` times that; both must cover the
    viewport.
    """
    if not aspect > 0:
        aspect = 1.0
    width = viewport.size_m[0] * SCENE_UNITS_PER_M
    height = viewport.size_m[1] * SCENE_UNITS_PER_M
    needed_height = max(height, width / aspect)
    return needed_height / (2.0 * math.tan(0.5 * fov_rad))


def obstacle_pose(a: XY, b: XY) -> tuple[XY, float, float]:
    """Midpoint (m), length (m) and angle (rad, about +z) of the segment a-b."""
    mid = (0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]))
    return mid, math.hypot(b[0] - a[0], b[1] - a[1]), math.atan2(b[1] - a[1], b[0] - a[0])
