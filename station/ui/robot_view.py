"""The operator's 3D view: the dual KUKA LWR table with the task on a virtual monitor.

The left arm's flange follows the controlled point in its horizontal plane (the task
plane mapped into the workspace by :mod:`station.robot.workspace`), solved by the
rate-limited IK of :mod:`station.robot.tracker` once per display frame. In HRC blocks the
participant's arm shows the combined motion of the point (human + robot partner forces)
and the other arm rests over the start. In a two-participant session each arm follows its
participant's point: in the individual set each their own, in the coupled set both the one
point.
The monitor shows the live task (start, target, obstacle, point) on its screen.

Only the operator's clients build this view; it runs in the UI thread at the display rate
and never touches the 1 kHz loop. The robot is updated at ``ROBOT_RATE_HZ`` (viser's
``update_cfg`` costs ~3 ms per call), the monitor items every frame.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TypedDict

import numpy as np
import viser
from viser.extras import ViserUrdf

from station.robot.cell import SCREEN_SIZE_M, monitor_screen_pose
from station.robot.tracker import DualArmTracker
from station.robot.urdf import DUAL_JOINT_NAMES, DUAL_URDF, revolute_joint_rotations
from station.ui.layout import TaskViewport

ROBOT_RATE_HZ = 32.0  # >= 30 Hz after frame jitter
# The clients' scenes are +y up (the task view's convention); the cell is modelled z-up, so
# it hangs under a frame rotated -90 deg about x: cell (x, y, z) -> scene (x, z, -y).
CELL_WXYZ = (math.sqrt(0.5), -math.sqrt(0.5), 0.0, 0.0)
OPERATOR_CAMERA_CELL = {"position": (1.6, -2.6, 2.2), "look_at": (0.0, 0.4, 0.95)}


class _Flat(TypedDict):
    """Shadowless shapes (viser's add_box / add_cylinder keywords)."""

    cast_shadow: bool
    receive_shadow: bool


class _Disc(_Flat):
    height: float
    radial_segments: int


def cell_to_scene(p) -> tuple[float, float, float]:
    """A point of the (z-up) cell in the client's (+y-up) scene coordinates."""
    return (float(p[0]), float(p[2]), float(-p[1]))


def _wxyz(R: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation matrix -> unit quaternion (w, x, y, z)."""
    w = math.sqrt(max(0.0, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2.0
    x = math.copysign(math.sqrt(max(0.0, 1.0 + R[0, 0] - R[1, 1] - R[2, 2])) / 2.0, R[2, 1] - R[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1.0 - R[0, 0] + R[1, 1] - R[2, 2])) / 2.0, R[0, 2] - R[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1.0 - R[0, 0] - R[1, 1] + R[2, 2])) / 2.0, R[1, 0] - R[0, 1])
    return (w, x, y, z)


def _moving_joint_frames(urdf: ViserUrdf):
    """The scene frames of the 14 actuated joints, in DUAL_JOINT_NAMES order, or None.

    ViserUrdf keeps one frame per URDF joint (private ``_joint_map_values`` and
    ``_joint_frames`` in viser 1.1). Every revolute joint of our URDF has an origin without
    rotation, so its frame's position never changes and its rotation is
    :func:`~station.robot.urdf.revolute_joint_rotations` (tested against the URDF). If a
    viser version lacks these attributes, ``update_cfg`` is used instead.
    """
    joints = getattr(urdf, "_joint_map_values", None)
    frames = getattr(urdf, "_joint_frames", None)
    if not joints or not frames:
        return None
    by_name: dict[str, list] = {}
    for joint, frame in zip(joints, frames):
        by_name.setdefault(joint.name, []).append(frame)
    if any(name not in by_name for name in DUAL_JOINT_NAMES):
        return None
    return [by_name[name] for name in DUAL_JOINT_NAMES]


class RobotView:
    """Per-client 3D scene of the operator."""

    def __init__(self, client: viser.ClientHandle, viewport: TaskViewport):
        self.client = client
        scene = client.scene
        scene.configure_default_lights(enabled=True)
        scene.add_frame("/cell", wxyz=CELL_WXYZ, show_axes=False)
        self.urdf = ViserUrdf(client, Path(DUAL_URDF), root_node_name="/cell/robots")
        self.tracker = DualArmTracker(dt_s=1.0 / ROBOT_RATE_HZ)
        self.saturated = False
        self.robot_updates = 0  # arm poses sent (the 3D view's update rate, for benchmarks)
        self._last_robot = -1.0
        self._cx, self._cy = viewport.center_xy
        w, h = viewport.size_m
        self._s = 0.95 * min(SCREEN_SIZE_M[0] / w, SCREEN_SIZE_M[1] / h)
        T = monitor_screen_pose()
        scene.add_frame("/cell/monitor", position=tuple(T[:3, 3]), wxyz=_wxyz(T[:3, :3]),
                        show_axes=False)
        flat = _Flat(cast_shadow=False, receive_shadow=False)
        scene.add_box("/cell/monitor/screen", dimensions=(SCREEN_SIZE_M[0], SCREEN_SIZE_M[1], 0.001),
                      color=(50, 50, 50), position=(0.0, 0.0, 0.002), **flat)
        disc = _Disc(height=0.002, radial_segments=32, **flat)
        self.start = scene.add_cylinder("/cell/monitor/start", radius=0.004 * self._s,
                                        color=(0, 0, 0), **disc)
        self.target = scene.add_cylinder("/cell/monitor/target", radius=0.01 * self._s,
                                         color=(230, 0, 0), visible=False, **disc)
        self.obstacle = scene.add_box("/cell/monitor/obstacle", dimensions=(0.04 * self._s, 0.004, 0.002),
                                      color=(0, 0, 0), visible=False, **flat)
        self.point = scene.add_cylinder("/cell/monitor/point", radius=0.004 * self._s,
                                        color=(240, 240, 240), **disc)
        self._geom_key: int | None = None
        self._flags: dict[str, bool] = {}
        self.urdf.update_cfg(self.tracker.configuration())  # home pose, tool down
        self._moving_frames = _moving_joint_frames(self.urdf)
        cam = client.camera
        cam.min_orbit_distance, cam.max_orbit_distance = 0.05, 50.0
        cam.up_direction = (0.0, 1.0, 0.0)
        cam.position = cell_to_scene(OPERATOR_CAMERA_CELL["position"])
        cam.look_at = cell_to_scene(OPERATOR_CAMERA_CELL["look_at"])

    def _uv(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        return ((x - self._cx) * self._s, (y - self._cy) * self._s, z)

    def update(self, setup, snap, now_s: float, arms=None) -> None:
        """Move the point (and the arm at ROBOT_RATE_HZ) to the loop's latest snapshot.

        ``arms``: a two-participant session's (left, right) snapshots, the point each
        participant's arm follows (None: that arm rests over the start); without it the
        left arm follows ``snap`` and the right one rests."""
        if snap is None:
            return
        if setup is not None and self._geom_key != id(setup):
            self._geom_key = id(setup)
            g = setup.geom
            self.start.position = self._uv(g.start_x, g.start_y, 0.004)
            self.target.position = self._uv(g.target_x, g.target_y, 0.005)
            self.target.scale = (0.5 * g.target_width_m / 0.01, 0.5 * g.target_width_m / 0.01, 1.0)
            mx, my = 0.5 * (g.obstacle_ax + g.obstacle_bx), 0.5 * (g.obstacle_ay + g.obstacle_by)
            ang = math.atan2(g.obstacle_by - g.obstacle_ay, g.obstacle_bx - g.obstacle_ax)
            self.obstacle.position = self._uv(mx, my, 0.006)
            self.obstacle.wxyz = (math.cos(ang / 2), 0.0, 0.0, math.sin(ang / 2))
            self.obstacle.scale = (g.obstacle_length_m / 0.04, 1.0, 1.0)
        live = setup is not None and snap.tag is setup.tag and snap.phase in ("reach", "dwell")
        self._flag("target", self.target, live)
        self._flag("obstacle", self.obstacle, live and setup.obstacle)
        self.point.position = self._uv(snap.x, snap.y, 0.008)
        # a few ms of tolerance: display frames jitter, and a strict test would skip every
        # third frame at a 60 Hz display rate
        if now_s - self._last_robot >= 1.0 / ROBOT_RATE_HZ - 0.004:
            self._last_robot = now_s
            rest = (setup.geom.start_x, setup.geom.start_y) if setup is not None else (snap.x, snap.y)
            if arms is None:
                res = self.tracker.update((snap.x, snap.y), rest)
            else:
                left, right = ((a.x, a.y) if a is not None else rest for a in arms)
                res = self.tracker.update(left, right)
            self.saturated = any(r.saturated for r in res.values())
            q = self.tracker.configuration()
            if self._moving_frames is None:
                self.urdf.update_cfg(q)
            else:  # only the 14 joint rotations change: ~10x cheaper than update_cfg
                with self.client.atomic():
                    for frames, wxyz in zip(self._moving_frames, revolute_joint_rotations(q)):
                        for frame in frames:
                            frame.wxyz = tuple(wxyz)
            self.robot_updates += 1

    def _flag(self, key, node, visible: bool) -> None:
        if self._flags.get(key) != visible:
            self._flags[key] = visible
            node.visible = visible
