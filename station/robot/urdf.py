"""Where the LWR URDFs live, and the one function here that reads a file: :func:`load_urdf`.

``station/robot/lwr_urdf/lwr4plus.urdf`` (one arm) and ``dual_lwr_table.urdf`` (the cell
of :mod:`station.robot.cell`) are written by ``assets/lwr_urdf/generate.py`` from the
constants of :mod:`station.robot.lwr` and :mod:`station.robot.cell`: package data, the one
copy, which an installed wheel reads. ``assets/lwr_urdf/*.urdf`` are relative symlinks to
them; a source checkout reads them through that folder (:data:`ASSET_DIR`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from station.robot.cell import SIDES
from station.robot.lwr import AXES, JOINT_NAMES

REPO_ASSET_DIR = Path(__file__).resolve().parents[2] / "assets" / "lwr_urdf"
"""``assets/lwr_urdf/`` of the source checkout (used when it exists beside ``pyproject.toml``)."""
PACKAGE_ASSET_DIR = Path(__file__).resolve().parent / "lwr_urdf"
"""The URDFs shipped inside the package (``assets/lwr_urdf/*.urdf`` link to them)."""


def asset_dir() -> Path:
    """Where the URDFs are read from: the checkout's ``assets/lwr_urdf`` or the package's."""
    if REPO_ASSET_DIR.is_dir() and (REPO_ASSET_DIR.parents[1] / "pyproject.toml").is_file():
        return REPO_ASSET_DIR
    return PACKAGE_ASSET_DIR


ASSET_DIR = asset_dir()
SINGLE_URDF = ASSET_DIR / "lwr4plus.urdf"
DUAL_URDF = ASSET_DIR / "dual_lwr_table.urdf"
DUAL_JOINT_NAMES = tuple(f"{side}_{name}" for side in SIDES for name in JOINT_NAMES)
"""The 14 actuated joints of the dual URDF in file order (the order of
``yourdfpy.URDF.actuated_joint_names`` and of ``ViserUrdf.update_cfg``)."""


def load_urdf(path: str | Path = DUAL_URDF, *, build_scene_graph: bool = True):
    """Parse a URDF with yourdfpy (primitive geometry only, no mesh files to load)."""
    import yourdfpy

    return yourdfpy.URDF.load(str(path), build_scene_graph=build_scene_graph,
                              load_meshes=build_scene_graph)


def revolute_joint_rotations(q) -> np.ndarray:
    """Child-frame rotations of the 14 actuated joints of the dual URDF as quaternions
    (14, 4), (w, x, y, z), for joint angles ``q`` in :data:`DUAL_JOINT_NAMES` order.

    Every revolute joint of our URDFs has an origin without rotation, so its child frame
    relative to the parent is ``Trans(0, 0, d) Rot(axis, q)``: the position is the constant
    joint offset and the rotation ``(cos q/2, sin q/2 * axis)``. A viewer can set these
    directly on the joint frames instead of recomputing every transform of the tree.
    """
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape != (len(DUAL_JOINT_NAMES),):
        raise ValueError(f"q must have {len(DUAL_JOINT_NAMES)} joint angles")
    axes = np.tile(np.asarray(AXES), (len(SIDES), 1))
    out = np.empty((len(q), 4))
    out[:, 0] = np.cos(0.5 * q)
    out[:, 1:] = axes * np.sin(0.5 * q)[:, None]
    return out
