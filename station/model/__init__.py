"""Pure numerics of station: no I/O, no UI, no SQL.

Notation (SI units): x, v position [m] and velocity [m/s] of the controlled point in the
task plane; g the goal (target centre); tau = 1 s the DMP time constant; ID the Shannon
index of difficulty [bit]; o the distance start -> obstacle midpoint [m]; K_l the robot
partner's leader coefficient.
"""

from station.model.field import park_acceleration, park_potential, park_xy
from station.model.fitts import index_of_difficulty, index_of_performance
from station.model.geometry import TrialGeometry, default_conditions, make_geometry
from station.model.oa import OAParams, OAPlanner, rollout
from station.model.partner import RobotPartner
from station.model.plant import PointMass

__all__ = [
    "park_acceleration", "park_potential", "park_xy", "index_of_difficulty",
    "index_of_performance", "TrialGeometry", "default_conditions", "make_geometry",
    "OAParams", "OAPlanner", "rollout", "RobotPartner", "PointMass",
]
