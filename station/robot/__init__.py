"""The KUKA LWR 4+ arms of the station: constants, kinematics, IK, task-plane mapping.

Pure numpy except :func:`station.robot.urdf.load_urdf`. See :mod:`station.robot.lwr` for
the kinematic facts, :mod:`station.robot.ik` for the solver and
:mod:`station.robot.tracker` for what the 3D view calls once per frame.
"""

from station.robot.ik import IKResult, IKSolver
from station.robot.kinematics import flange_pose, jacobian, joint_frames
from station.robot.tracker import ArmTracker, DualArmTracker
from station.robot.urdf import DUAL_JOINT_NAMES, DUAL_URDF, SINGLE_URDF, load_urdf
from station.robot.workspace import DEFAULT_MAPPING, TaskPlaneMapping, home_configuration

__all__ = ["IKResult", "IKSolver", "flange_pose", "jacobian", "joint_frames", "ArmTracker",
           "DualArmTracker", "DUAL_JOINT_NAMES", "DUAL_URDF", "SINGLE_URDF", "load_urdf",
           "DEFAULT_MAPPING", "TaskPlaneMapping", "home_configuration"]
