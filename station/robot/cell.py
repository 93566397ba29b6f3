"""The dual-arm cell: a table with two LWR 4+ facing the participants and a virtual monitor.

World frame (the root of ``dual_lwr_table.urdf``, link ``table``): origin on the floor under
the table centre, x to the participants' right, y from the participants towards the robots,
z up. The participants stand at y < -TABLE_DEPTH_M / 2 facing +y.

Each arm's base sits on the table top at ``BASE_XY_M[side]`` and is turned by
``BASE_YAW_RAD`` = -90 deg about z, so its forward axis (base +x) points at the
participants (world -y) and base +y points to world +x. ``left`` is the arm on the
participants' left (world x < 0).

The monitor stands behind the arms. Its screen link ``monitor_screen`` has its origin at
the centre of the screen's front face, x along world +x (task x, to the right), y along
world +z (task y, up on the screen) and z towards the participants (world -y): a point
(u, v) on the screen in metres is ``monitor_screen_pose() @ (u, v, 0, 1)``.
"""

from __future__ import annotations

import math

import numpy as np

SIDES = ("left", "right")
TABLE_WIDTH_M = 1.6  # along x
TABLE_DEPTH_M = 1.0  # along y
TABLE_HEIGHT_M = 0.60  # floor -> table top (the arm bases stand on it)
TABLE_TOP_THICKNESS_M = 0.04
TABLE_LEG_SIZE_M = 0.06
TABLE_MASS_KG = 40.0
BASE_XY_M = {"left": (-0.45, 0.30), "right": (0.45, 0.30)}
BASE_YAW_RAD = -math.pi / 2

MONITOR_CENTRE_M = (0.0, 0.75, 1.45)  # centre of the monitor body (world)
MONITOR_SIZE_M = (0.66, 0.04, 0.40)  # body: width (x), depth (y), height (z)
SCREEN_SIZE_M = (0.60, 0.34)  # visible screen: width, height (16:9, ~27 inch)
SCREEN_DEPTH_M = 0.002
MONITOR_STAND_SIZE_M = (0.08, 0.08)  # the post from the floor to the monitor (x, y)
MONITOR_MASS_KG = 6.0
MONITOR_STAND_MASS_KG = 8.0


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def base_pose(side: str) -> np.ndarray:
    """World pose (4x4) of an arm's base frame (base bottom, on the table top)."""
    if side not in BASE_XY_M:
        raise ValueError(f"side must be one of {SIDES} (got {side!r})")
    T = np.eye(4)
    T[:3, :3] = _rz(BASE_YAW_RAD)
    T[0, 3], T[1, 3] = BASE_XY_M[side]
    T[2, 3] = TABLE_HEIGHT_M
    return T


def monitor_screen_pose() -> np.ndarray:
    """World pose (4x4) of the screen frame (see the module docstring)."""
    T = np.eye(4)
    T[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # Rx(+90 deg)
    x, y, z = MONITOR_CENTRE_M
    T[:3, 3] = (x, y - 0.5 * MONITOR_SIZE_M[1] - SCREEN_DEPTH_M, z)
    return T
