"""The arms following the task point at the display rate (what the 3D view calls).

:class:`ArmTracker` keeps one arm's joint state and runs one IK step per display frame
(``dt_s``, e.g. 1/60 s): ``update(x, y)`` maps the task point to the flange position
(:mod:`station.robot.workspace`) and returns the :class:`~station.robot.ik.IKResult`.
:class:`DualArmTracker` does this for both arms and gives the 14 joint angles in the order
of :data:`~station.robot.urdf.DUAL_JOINT_NAMES`, ready for ``ViserUrdf.update_cfg``.
"""

from __future__ import annotations

import numpy as np

from station.robot.cell import SIDES
from station.robot.ik import IKResult, IKSolver
from station.robot.workspace import DEFAULT_MAPPING, TaskPlaneMapping, home_configuration


class ArmTracker:
    """One arm: joint state + rate-limited IK towards the mapped task point."""

    def __init__(self, dt_s: float = 1.0 / 60.0, mapping: TaskPlaneMapping = DEFAULT_MAPPING,
                 q0=None, **solver_options):
        self.mapping = mapping
        self.solver = IKSolver(dt_s, **solver_options)
        self.home = home_configuration(mapping)
        self.q = np.array(self.home if q0 is None else q0, dtype=float)
        self.last: IKResult | None = None

    def update(self, x: float, y: float) -> IKResult:
        """One display frame: step towards the flange position of task point (x, y)."""
        self.last = self.solver.solve(self.mapping.to_base(x, y), self.q)
        self.q = self.last.q
        return self.last

    def reset(self, q=None) -> None:
        """Put the arm back at ``q`` (default: the home configuration over the start)."""
        self.q = np.array(self.home if q is None else q, dtype=float)
        self.last = None


class DualArmTracker:
    """Both arms of the cell; ``update(left_xy, right_xy)`` once per display frame."""

    def __init__(self, dt_s: float = 1.0 / 60.0, mapping: TaskPlaneMapping = DEFAULT_MAPPING,
                 **solver_options):
        self.arms = {side: ArmTracker(dt_s, mapping, **solver_options) for side in SIDES}

    def update(self, left_xy, right_xy=None) -> dict[str, IKResult]:
        """Step both arms (``right_xy`` defaults to ``left_xy``: both hold the one point)."""
        right_xy = left_xy if right_xy is None else right_xy
        return {"left": self.arms["left"].update(*left_xy),
                "right": self.arms["right"].update(*right_xy)}

    def configuration(self) -> np.ndarray:
        """The 14 joint angles [rad], left A1..A6 then right A1..A6."""
        return np.concatenate([self.arms[side].q for side in SIDES])

    def reset(self) -> None:
        for arm in self.arms.values():
            arm.reset()
