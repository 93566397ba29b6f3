"""Task-plane geometry: conditions, the obstacle segment and exact crossing tests.

All coordinates are metres in the task plane. The obstacle is a line segment a-b
perpendicular to the start-target line, centred on its midpoint.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from station.model.fitts import index_of_difficulty

DEFAULT_DISTANCES_M = (0.05, 0.15, 0.25)
DEFAULT_WIDTHS_M = (0.01, 0.02, 0.03)


@dataclass(frozen=True)
class TrialGeometry:
    """Where things are in one trial (metres, task plane)."""

    start_x: float
    start_y: float
    target_x: float
    target_y: float
    target_width_m: float
    obstacle_ax: float
    obstacle_ay: float
    obstacle_bx: float
    obstacle_by: float
    has_obstacle: bool = True

    @property
    def target_distance_m(self) -> float:
        return math.hypot(self.target_x - self.start_x, self.target_y - self.start_y)

    @property
    def index_of_difficulty(self) -> float:
        return index_of_difficulty(self.target_distance_m, self.target_width_m)

    @property
    def obstacle_distance_m(self) -> float:
        """o: distance from the start to the obstacle's midpoint [m]."""
        mx = 0.5 * (self.obstacle_ax + self.obstacle_bx)
        my = 0.5 * (self.obstacle_ay + self.obstacle_by)
        return math.hypot(mx - self.start_x, my - self.start_y)

    @property
    def obstacle_length_m(self) -> float:
        return math.hypot(self.obstacle_bx - self.obstacle_ax, self.obstacle_by - self.obstacle_ay)


def make_geometry(
    distance_m: float,
    width_m: float,
    *,
    start_xy: tuple[float, float] = (0.0, 0.0),
    direction_deg: float = 90.0,
    obstacle_length_m: float = 0.04,
    has_obstacle: bool = True,
) -> TrialGeometry:
    """Geometry of one condition: target at ``distance_m`` along ``direction_deg`` from the
    start, obstacle of ``obstacle_length_m`` perpendicular to that line at its midpoint.

    The obstacle's end ``b`` lies on the left of the start->target direction (positive
    side, see :func:`side_of`), ``a`` on the right.
    """
    if distance_m <= 0 or width_m <= 0 or obstacle_length_m <= 0:
        raise ValueError("distance_m, width_m and obstacle_length_m must be > 0")
    ux, uy = _unit(direction_deg)
    nx, ny = -uy, ux  # left normal
    sx, sy = start_xy
    mx, my = sx + 0.5 * distance_m * ux, sy + 0.5 * distance_m * uy
    h = 0.5 * obstacle_length_m
    return TrialGeometry(
        start_x=sx, start_y=sy,
        target_x=sx + distance_m * ux, target_y=sy + distance_m * uy,
        target_width_m=width_m,
        obstacle_ax=mx - h * nx, obstacle_ay=my - h * ny,
        obstacle_bx=mx + h * nx, obstacle_by=my + h * ny,
        has_obstacle=has_obstacle,
    )


def _unit(direction_deg: float) -> tuple[float, float]:
    """Unit vector of a direction; exact for multiples of 90 degrees (keeps symmetry exact)."""
    exact: dict[float, tuple[float, float]] = {0: (1.0, 0.0), 90: (0.0, 1.0),
                                                180: (-1.0, 0.0), 270: (0.0, -1.0)}
    key = direction_deg % 360
    if key in exact:
        return exact[key]
    return math.cos(math.radians(direction_deg)), math.sin(math.radians(direction_deg))


def default_conditions(
    distances_m: Sequence[float] = DEFAULT_DISTANCES_M,
    widths_m: Sequence[float] = DEFAULT_WIDTHS_M, *,
    start_xy: tuple[float, float] = (0.0, 0.0),
    direction_deg: float = 90.0,
    obstacle_length_m: float = 0.04,
    has_obstacle: bool = True,
) -> list[TrialGeometry]:
    """The 9 default conditions (3 distances x 3 widths), distance-major order; the keywords
    are :func:`make_geometry`'s."""
    return [make_geometry(d, w, start_xy=start_xy, direction_deg=direction_deg,
                          obstacle_length_m=obstacle_length_m, has_obstacle=has_obstacle)
            for d in distances_m for w in widths_m]


def point_segment_distance(px: float, py: float, ax: float, ay: float, bx: float,
                           by: float) -> float:
    """Euclidean distance from point p to segment a-b [m]."""
    dx, dy = bx - ax, by - ay
    den = dx * dx + dy * dy
    t = 0.0 if den == 0.0 else ((px - ax) * dx + (py - ay) * dy) / den
    t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
    ex, ey = ax + t * dx - px, ay + t * dy - py
    return math.sqrt(ex * ex + ey * ey)


def closest_point_on_segment(px: float, py: float, ax: float, ay: float, bx: float,
                             by: float) -> tuple[float, float]:
    """Closest point c on segment a-b to p."""
    dx, dy = bx - ax, by - ay
    den = dx * dx + dy * dy
    t = 0.0 if den == 0.0 else ((px - ax) * dx + (py - ay) * dy) / den
    t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
    return ax + t * dx, ay + t * dy


def segments_intersect(p1x: float, p1y: float, p2x: float, p2y: float, q1x: float,
                       q1y: float, q2x: float, q2y: float) -> bool:
    """True when closed segments p1-p2 and q1-q2 share a point (orientation test)."""
    def orient(ax: float, ay: float, bx: float, by: float, cx: float, cy: float) -> int:
        v = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        return (v > 0) - (v < 0)

    def on_seg(ax: float, ay: float, bx: float, by: float, cx: float, cy: float) -> bool:
        return min(ax, bx) <= cx <= max(ax, bx) and min(ay, by) <= cy <= max(ay, by)

    o1 = orient(p1x, p1y, p2x, p2y, q1x, q1y)
    o2 = orient(p1x, p1y, p2x, p2y, q2x, q2y)
    o3 = orient(q1x, q1y, q2x, q2y, p1x, p1y)
    o4 = orient(q1x, q1y, q2x, q2y, p2x, p2y)
    if o1 != o2 and o3 != o4:
        return True
    return (
        (o1 == 0 and on_seg(p1x, p1y, p2x, p2y, q1x, q1y))
        or (o2 == 0 and on_seg(p1x, p1y, p2x, p2y, q2x, q2y))
        or (o3 == 0 and on_seg(q1x, q1y, q2x, q2y, p1x, p1y))
        or (o4 == 0 and on_seg(q1x, q1y, q2x, q2y, p2x, p2y))
    )


def segment_segment_distance(p1x: float, p1y: float, p2x: float, p2y: float, q1x: float,
                             q1y: float, q2x: float, q2y: float) -> float:
    """Exact minimum distance between segments p1-p2 and q1-q2 [m] (0 if they cross)."""
    if segments_intersect(p1x, p1y, p2x, p2y, q1x, q1y, q2x, q2y):
        return 0.0
    return min(
        point_segment_distance(p1x, p1y, q1x, q1y, q2x, q2y),
        point_segment_distance(p2x, p2y, q1x, q1y, q2x, q2y),
        point_segment_distance(q1x, q1y, p1x, p1y, p2x, p2y),
        point_segment_distance(q2x, q2y, p1x, p1y, p2x, p2y),
    )


def step_touches_obstacle(x0: float, y0: float, x1: float, y1: float, g: TrialGeometry,
                          point_radius_m: float) -> bool:
    """True when the point (a disc of ``point_radius_m``) moving straight from (x0, y0) to
    (x1, y1) touches the obstacle segment at any time during the step (swept-disc test)."""
    return segment_segment_distance(
        x0, y0, x1, y1, g.obstacle_ax, g.obstacle_ay, g.obstacle_bx, g.obstacle_by
    ) <= point_radius_m


def path_touches_obstacle(xs: Sequence[float], ys: Sequence[float], g: TrialGeometry,
                          point_radius_m: float) -> bool:
    """Swept-disc test over a whole sampled path (consecutive samples joined by segments)."""
    if len(xs) == 1:
        return point_segment_distance(xs[0], ys[0], g.obstacle_ax, g.obstacle_ay,
                                      g.obstacle_bx, g.obstacle_by) <= point_radius_m
    return any(
        step_touches_obstacle(xs[i], ys[i], xs[i + 1], ys[i + 1], g, point_radius_m)
        for i in range(len(xs) - 1)
    )


def side_of(x: float, y: float, g: TrialGeometry) -> int:
    """+1 if (x, y) lies left of the start->target line (towards obstacle end b), -1 right,
    0 on the line."""
    ux, uy = g.target_x - g.start_x, g.target_y - g.start_y
    cross = ux * (y - g.start_y) - uy * (x - g.start_x)
    return int(cross > 0) - int(cross < 0)


def side_passed(xs: Iterable[float], ys: Iterable[float], g: TrialGeometry) -> int | None:
    """Side (+1 left / -1 right) on which a path passed the obstacle line, taken where the
    path first crosses the obstacle's line (the perpendicular through its midpoint);
    None if it never got there."""
    ux, uy = g.target_x - g.start_x, g.target_y - g.start_y
    L = math.hypot(ux, uy)
    ux, uy = ux / L, uy / L
    half = 0.5 * L
    for x, y in zip(xs, ys):
        if (x - g.start_x) * ux + (y - g.start_y) * uy >= half:
            s = side_of(x, y, g)
            return s if s != 0 else None
    return None
