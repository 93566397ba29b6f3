"""Task plane <-> flange position of an arm (base frame), and the home configuration.

The participant moves the handle on the flange in a horizontal plane; the point on the
screen follows it 1:1. A task-plane point (x, y) [m] maps to the flange position

.. math::  p_{base} = (X_0 - y,\\; Y_0 + x,\\; Z_0)

in the arm's base frame (base +x points at the participant, so task +y, "up" on the screen,
is a push away from the participant towards the robot, and task +x is the participant's
right, base +y). Defaults: ``X0 = 0.55`` m in front of the base, ``Y0 = 0``, flange height
``Z0 = 0.50`` m above the base bottom. The start (0, -0.12) then lies 0.67 m in front of
the base and the farthest default target (0, 0.13) 0.42 m. Chosen by a scan: over the task
region x in [-0.05, 0.05], y in [-0.135, 0.145] the tool-down IK keeps every joint at least
15 deg inside its limits and the smallest singular value of J above 0.11 (no near-singular
pose); closer or lower the A3 elbow runs into its 120 deg limit, farther the arm stretches.
The map is a rotation by +90 deg plus an offset, so it keeps handedness and distances.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from station.robot.ik import READY_Q, IKSolver

DEFAULT_START_XY = (0.0, -0.12)


@dataclass(frozen=True)
class TaskPlaneMapping:
    """Task plane (x, y) [m] <-> flange position in an arm's base frame [m]."""

    reach_m: float = 0.55  # X0: base x of the task origin
    lateral_m: float = 0.0  # Y0: base y of the task origin
    height_m: float = 0.50  # Z0: flange height above the base bottom

    def to_base(self, x: float, y: float) -> np.ndarray:
        """Flange position (3,) in the base frame for the task point (x, y)."""
        return np.array((self.reach_m - y, self.lateral_m + x, self.height_m))

    def to_base_many(self, xy) -> np.ndarray:
        """Vectorised :meth:`to_base`: (n, 2) task points -> (n, 3) flange positions."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        out = np.empty((len(xy), 3))
        out[:, 0] = self.reach_m - xy[:, 1]
        out[:, 1] = self.lateral_m + xy[:, 0]
        out[:, 2] = self.height_m
        return out

    def to_task(self, p_base) -> tuple[float, float]:
        """The inverse: task (x, y) of a flange position (its height is ignored)."""
        p = np.asarray(p_base, dtype=float)
        return float(p[1] - self.lateral_m), float(self.reach_m - p[0])


DEFAULT_MAPPING = TaskPlaneMapping()


@lru_cache(maxsize=16)
def home_configuration(mapping: TaskPlaneMapping = DEFAULT_MAPPING,
                       xy: tuple[float, float] = DEFAULT_START_XY) -> np.ndarray:
    """Joint angles (7,) with the flange tool-down over the task point ``xy`` (the start),
    solved from :data:`~station.robot.ik.READY_Q` without a rate limit. Read-only copy."""
    solver = IKSolver(1.0, max_iterations=20)
    q = READY_Q.copy()
    target = mapping.to_base(*xy)
    for _ in range(200):
        r = solver.solve(target, q)
        q = r.q
        if not r.saturated and r.iterations == 0:
            break
    if r.saturated:
        raise ValueError(f"task point {xy} is not reachable tool-down with {mapping}")
    q.setflags(write=False)
    return q
