"""The participant's fixed top-down task view in one client's viser scene.

The look follows the paper: a dark-grey task screen, the start as a black dot,
the target as a red disc, the obstacle as a black line and the controlled point
as a white dot. The participant moves a translucent handle.

Drag handle. viser 1.1.1 reports a drag on any scene node that has an
``on_drag`` binding, with the pointer projected onto the camera-aligned plane
through the grab point. The camera looks straight down on the task plane, so
that plane *is* the task plane: the handle stays in the plane by construction.
The handle and the whole task screen carry the binding, so a drag anywhere on
the screen moves the handle by the pointer's displacement (grabbing the handle
itself keeps it under the finger) and never orbits the camera. The handle is
clamped to the :class:`~station.ui.layout.TaskViewport`. The browser throttles
drag reports to about 20 Hz; :meth:`TaskView.handle_position` returns the last
one with its arrival time, and the session loop holds or interpolates it.

Camera. viser has no camera lock, so :class:`CameraLock` fixes zoom through
the orbit-distance limits and puts position, look-at and up direction back
whenever the client reports a different pose (and refits on canvas resizes).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Literal, TypedDict

import numpy as np
import viser

from station.ui.layout import (
    LAYER_Z,
    SCENE_UNITS_PER_M,
    XY,
    TaskGeometry,
    TaskViewport,
    camera_distance,
    from_scene,
    obstacle_pose,
    to_scene,
)

SCREEN_RGB = (64, 64, 64)
START_RGB = (0, 0, 0)
TARGET_RGB = (220, 0, 0)
OBSTACLE_RGB = (0, 0, 0)
POINT_RGB = (255, 255, 255)
PLAN_RGB = (80, 160, 255)
HANDLE_RGB = (150, 200, 255)

OBSTACLE_THICKNESS_M = 0.002
"""Drawn width of the obstacle line (the model treats it as a zero-width segment)."""
PLAN_RADIUS_M = 0.003
"""Radius of the marker of the partner's planned position."""
HANDLE_RADIUS_M = 0.012
"""Radius of the drag handle: big enough for a finger on a tablet."""
FOV_RAD = math.radians(30.0)
_DISC_HEIGHT = 0.001  # scene units: discs are flat cylinders


class _Flat(TypedDict):
    """The unlit, shadowless look of every shape (viser's add_box / add_cylinder keywords)."""

    cast_shadow: bool
    receive_shadow: bool
    material: Literal["standard", "toon3", "toon5"]


class _Disc(_Flat):
    height: float
    radial_segments: int
_BASE_RADIUS = 0.1  # scene units: discs are made this size and scaled per trial
_MOVE_EPS_M = 1e-5  # smaller point moves are not sent
_UNSET = object()


@dataclass(frozen=True)
class HandleSample:
    """The handle position (m, task plane) and when it arrived (``time.monotonic()`` s)."""

    xy: XY
    t: float
    dragging: bool


class CameraLock:
    """Keeps one client's camera looking straight down on the task viewport.

    The first camera report of a client carries its canvas size; from then on
    every report that differs from the wanted pose is answered by restoring it.
    """

    def __init__(self, client: viser.ClientHandle, viewport: TaskViewport) -> None:
        self._client = client
        self._viewport = viewport
        self.enabled = True
        """While True, every camera move is undone; set False to free the camera."""
        self.restores = 0
        self.distance = camera_distance(viewport, FOV_RAD, 16 / 10)
        """Camera height above the task plane (scene units), as last fitted."""
        """How many times the pose was put back (for tests and diagnostics)."""
        client.camera.on_update(self._on_camera)

    def wanted_pose(self, aspect: float) -> tuple[np.ndarray, np.ndarray, float]:
        """Camera position, look-at point (scene units) and distance for ``aspect``."""
        cx, cy = (c * SCENE_UNITS_PER_M for c in self._viewport.center_xy)
        distance = camera_distance(self._viewport, FOV_RAD, aspect)
        return np.array([cx, cy, distance]), np.array([cx, cy, 0.0]), distance

    async def _on_camera(self, camera: viser.CameraHandle) -> None:
        if not self.enabled:
            return
        height = camera.image_height
        aspect = camera.image_width / height if height > 0 else 1.0
        position, look_at, distance = self.wanted_pose(aspect)
        self.distance = distance
        tol = 1e-3 * distance
        if (
            np.allclose(camera.position, position, atol=tol)
            and np.allclose(camera.look_at, look_at, atol=tol)
            and abs(camera.fov - FOV_RAD) < 1e-4
            and np.allclose(camera.up_direction, (0.0, 1.0, 0.0), atol=1e-3)
        ):
            return
        self.restores += 1
        with self._client.atomic():
            self._set_orbit_limits(camera, distance)
            camera.fov = FOV_RAD
            camera.up_direction = (0.0, 1.0, 0.0)
            camera.position = position
            camera.look_at = look_at
        self._client.flush()

    @staticmethod
    def _set_orbit_limits(camera: viser.CameraHandle, distance: float) -> None:
        """Pin the orbit distance (no zoom); the order keeps min <= max at each step."""
        low, high = 0.999 * distance, 1.001 * distance
        if low > camera.max_orbit_distance:
            camera.max_orbit_distance = high
            camera.min_orbit_distance = low
        else:
            camera.min_orbit_distance = low
            camera.max_orbit_distance = high


class TaskView:
    """Task screen, trial items and drag handle of one participant client.

    Scene nodes live under ``/task``; nothing is shared with other clients.
    """

    def __init__(self, client: viser.ClientHandle, viewport: TaskViewport) -> None:
        self._client = client
        self._viewport = viewport
        scene = client.scene
        scene.set_up_direction("+y")
        scene.configure_default_lights(enabled=False, cast_shadow=False)
        scene.configure_environment_map(None)
        # Unlit look: with no other light, an ambient light of intensity pi makes a
        # standard material show its base colour (three.js's diffuse term is albedo / pi).
        scene.add_light_ambient("/task_light", intensity=math.pi)
        # A client-scoped "/WorldAxes" shadows the server's axes for this client only.
        scene.add_frame("/WorldAxes", show_axes=False)
        self.camera_lock = CameraLock(client, viewport)
        scene.add_frame("/task", show_axes=False)
        self._items = scene.add_frame("/task/items", show_axes=False, visible=False)
        flat = _Flat(cast_shadow=False, receive_shadow=False, material="standard")
        self._screen = scene.add_box(
            "/task/screen",
            dimensions=(
                20 * viewport.size_m[0] * SCENE_UNITS_PER_M,
                20 * viewport.size_m[1] * SCENE_UNITS_PER_M,
                0.001,
            ),
            color=SCREEN_RGB,
            position=to_scene(viewport.center_xy, "screen"),
            **flat,
        )
        # viser's cylinders have their axis along z: flat discs facing the camera.
        disc = _Disc(height=_DISC_HEIGHT, radial_segments=48, **flat)
        self._start = scene.add_cylinder("/task/items/start", radius=_BASE_RADIUS, color=START_RGB, **disc)
        self._target = scene.add_cylinder(
            "/task/items/target", radius=_BASE_RADIUS, color=TARGET_RGB, visible=False, **disc
        )
        self._obstacle = scene.add_box(
            "/task/items/obstacle", dimensions=(1.0, 1.0, _DISC_HEIGHT), color=OBSTACLE_RGB,
            visible=False, **flat,
        )
        self._plan = scene.add_cylinder(
            "/task/items/plan", radius=PLAN_RADIUS_M * SCENE_UNITS_PER_M, color=PLAN_RGB,
            opacity=0.8, visible=False, **disc,
        )
        self._point = scene.add_cylinder("/task/items/point", radius=_BASE_RADIUS, color=POINT_RGB, **disc)
        self._handle = scene.add_cylinder(
            "/task/items/handle",
            radius=HANDLE_RADIUS_M * SCENE_UNITS_PER_M,
            color=HANDLE_RGB,
            opacity=0.35,
            **disc,
        )
        self._lock = threading.Lock()
        self._handle_sample = HandleSample(viewport.center_xy, time.monotonic(), False)
        self._drag_origin: tuple[XY, XY] | None = None  # (handle xy, pointer xy) at start
        self._shown: dict[str, object] = {}
        self._screen.on_drag(self._on_drag)
        self._handle.on_drag(self._on_drag)

    # -- showing ---------------------------------------------------------------------
    def hide(self) -> None:
        """Take the whole task view (screen and items) off this client's scene."""
        self.set_visible(False)
        self._screen.visible = False

    def set_visible(self, visible: bool) -> None:
        """Show or hide the trial items (the dark screen stays as the backdrop)."""
        self._set_flag("items", self._items, visible)

    def show(self, geometry: TaskGeometry, reset_handle: bool = True) -> None:
        """Lay out a new trial: start, target, obstacle; target and obstacle hidden.

        ``reset_handle`` puts the handle on the start dot (the first trial of a block);
        later trials leave it where the participant holds it."""
        s = SCENE_UNITS_PER_M
        with self._client.atomic():
            self._start.position = to_scene(geometry.start_xy, "start")
            self._start.scale = geometry.point_radius_m * s / _BASE_RADIUS
            self._target.position = to_scene(geometry.target_xy, "target")
            self._target.scale = geometry.target_radius_m * s / _BASE_RADIUS
            mid, length, angle = obstacle_pose(geometry.obstacle_a, geometry.obstacle_b)
            self._obstacle.position = to_scene(mid, "obstacle")
            self._obstacle.wxyz = (math.cos(0.5 * angle), 0.0, 0.0, math.sin(0.5 * angle))
            self._obstacle.scale = (max(length, 1e-6) * s, OBSTACLE_THICKNESS_M * s, 1.0)
            self._point.scale = geometry.point_radius_m * s / _BASE_RADIUS
            for key in ("point", "plan"):
                self._shown.pop(key, None)
            if reset_handle:
                self.update(geometry.start_xy, False, False, None)
                self.move_handle(geometry.start_xy)
            self.set_visible(True)
        self._client.flush()

    def update(
        self,
        point_xy: XY,
        target_visible: bool,
        obstacle_visible: bool,
        partner_plan_xy: XY | None = None,
    ) -> None:
        """Move the point and toggle items; only what changed is sent."""
        shown = self._shown
        last = shown.get("point")
        if not isinstance(last, tuple) or max(abs(point_xy[0] - last[0]),
                                              abs(point_xy[1] - last[1])) > _MOVE_EPS_M:
            shown["point"] = (float(point_xy[0]), float(point_xy[1]))
            self._point.position = to_scene(point_xy, "point")
        self._set_flag("target", self._target, target_visible)
        self._set_flag("obstacle", self._obstacle, obstacle_visible)
        plan = None if partner_plan_xy is None else (float(partner_plan_xy[0]), float(partner_plan_xy[1]))
        if plan != shown.get("plan", _UNSET):
            shown["plan"] = plan
            if plan is not None:
                self._plan.position = to_scene(plan, "plan")
            self._set_flag("plan_visible", self._plan, plan is not None)

    def _set_flag(self, key: str, node: viser.SceneNodeHandle, visible: bool) -> None:
        """Send a visibility change only when it differs from what was sent."""
        if self._shown.get(key) != visible:
            self._shown[key] = visible
            node.visible = visible

    def set_partner_plan_radius(self, radius_m: float) -> None:
        """Size of the partner-plan marker (m)."""
        self._plan.scale = radius_m / PLAN_RADIUS_M

    # -- the handle ------------------------------------------------------------------
    def move_handle(self, xy: XY) -> None:
        """Put the handle at ``xy`` (m), e.g. back to the start between trials."""
        xy = self._viewport.clamp(xy)
        with self._lock:
            self._handle_sample = HandleSample(xy, time.monotonic(), False)
            self._drag_origin = None
        self._handle.position = to_scene(xy, "handle")

    def handle_position(self) -> HandleSample:
        """The last handle position reported by the browser, with its arrival time."""
        with self._lock:
            return self._handle_sample

    def _to_handle_layer(self, position: tuple[float, float, float]) -> XY:
        """Pointer on the drag plane -> task point (m) under it on the handle's layer.

        The drag plane passes through the grab point (the screen or the handle),
        whose height differs slightly from the handle's; rescaling about the
        camera axis makes the mapping exact for the perspective camera.
        """
        distance = self.camera_lock.distance
        cx, cy = (c * SCENE_UNITS_PER_M for c in self._viewport.center_xy)
        factor = (distance - LAYER_Z["handle"]) / (distance - float(position[2]))
        return from_scene((cx + (position[0] - cx) * factor, cy + (position[1] - cy) * factor, 0.0))

    async def _on_drag(self, event: viser.SceneNodeDragEvent) -> None:
        if not self._shown.get("items"):
            return  # no task on screen: drags mean nothing
        pointer = self._to_handle_layer(event.end_position)
        with self._lock:
            if event.phase == "start" or self._drag_origin is None:
                self._drag_origin = (self._handle_sample.xy, pointer)
            (hx, hy), (px, py) = self._drag_origin
            xy = self._viewport.clamp((hx + pointer[0] - px, hy + pointer[1] - py))
            dragging = event.phase != "end"
            self._handle_sample = HandleSample(xy, time.monotonic(), dragging)
            if not dragging:
                self._drag_origin = None
        self._handle.position = to_scene(xy, "handle")
        self._client.flush()
