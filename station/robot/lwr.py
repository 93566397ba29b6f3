"""KUKA LWR 4+ constants: the single source of truth for the URDF generator and the kinematics.

Public kinematics of the LWR 4+ (joints A1 A2 E1 A3 A4 A5 A6, all revolute). Every joint
frame sits ``OFFSETS_M[i]`` along the previous frame's z axis and turns about
``AXES[i]`` (expressed in that frame). At q = 0 the arm stands straight up and all frames
are parallel to the base frame, whose origin is the bottom of the base:

==========  ======  ===========  ============  ============
joint       axis    offset [m]   limit [deg]   speed [deg/s]
==========  ======  ===========  ============  ============
A1          +z      0.11         +-170         110
A2          -y      0.2005       +-120         110
E1          +z      0.20         +-170         128
A3          +y      0.20         +-120         128
A4          +z      0.20         +-170         204
A5          -y      0.19         +-120         184
A6          +z      0.078        +-170         184
==========  ======  ===========  ============  ============

so base->A2 is 0.3105 m, the upper arm (A2->A3) 0.40 m, the forearm (A3->A5) 0.39 m and
A5->flange 0.078 m: the flange (the A6 frame; the flange plane) is 1.1785 m above the
base bottom at q = 0. The equivalent standard Denavit-Hartenberg parameters are
``DH_ALPHA``, ``DH_D`` (a = 0, theta = q), used by the tests as an independent check.
"""

from __future__ import annotations

import math

import numpy as np

JOINT_NAMES = ("A1", "A2", "E1", "A3", "A4", "A5", "A6")
N_JOINTS = 7
AXES = ((0.0, 0.0, 1.0), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0), (0.0, 1.0, 0.0),
        (0.0, 0.0, 1.0), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0))
OFFSETS_M = (0.11, 0.2005, 0.20, 0.20, 0.20, 0.19, 0.078)
LIMITS_DEG = (170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 170.0)
MAX_SPEED_DEG_S = (110.0, 110.0, 128.0, 128.0, 204.0, 184.0, 184.0)

LIMITS_RAD = np.radians(LIMITS_DEG)
"""Symmetric position limits: -LIMITS_RAD[i] <= q[i] <= LIMITS_RAD[i]."""
MAX_SPEED_RAD_S = np.radians(MAX_SPEED_DEG_S)
FLANGE_HEIGHT_M = math.fsum(OFFSETS_M)  # 1.1785
SHOULDER_HEIGHT_M = OFFSETS_M[0] + OFFSETS_M[1]  # A2 above the base bottom, 0.3105
UPPER_ARM_M = OFFSETS_M[2] + OFFSETS_M[3]  # A2 -> A3, 0.40
FOREARM_M = OFFSETS_M[4] + OFFSETS_M[5]  # A3 -> A5, 0.39
WRIST_TO_FLANGE_M = OFFSETS_M[6]  # A5 -> flange, 0.078

DH_ALPHA = (math.pi / 2, -math.pi / 2, -math.pi / 2, math.pi / 2, math.pi / 2, -math.pi / 2, 0.0)
DH_D = (0.3105, 0.0, 0.4, 0.0, 0.39, 0.0, 0.078)

# Axis codes used by the fast kinematics: 'z' turns about +z, 'y' about +y, '-y' about -y.
AXIS_CODES = tuple({(0.0, 0.0, 1.0): "z", (0.0, 1.0, 0.0): "y", (0.0, -1.0, 0.0): "-y"}[a]
                   for a in AXES)

# Plausible rigid-body data of the primitive geometry (the real arm weighs about 16 kg).
# Per link: (mass kg, radius m of the link cylinder). Link i (1..7) is the body moved by
# joint i; link 0 is the base.
LINK_MASS_KG = (2.7, 2.7, 2.7, 2.5, 2.5, 1.7, 1.6, 0.3)
LINK_RADIUS_M = (0.07, 0.06, 0.06, 0.06, 0.06, 0.055, 0.055, 0.04)
JOINT_RADIUS_M = 0.068
"""Radius of the grey joint housings (spheres at A2, A3, A5; rings at A1, E1, A4, A6)."""
FLANGE_RADIUS_M = 0.04
FLANGE_THICKNESS_M = 0.015
