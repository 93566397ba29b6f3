"""The participant's task view as rendered by headless Chromium (a page of the real app,
whose participant screen the test drives itself)."""

from __future__ import annotations

import math
import threading
import time

import pytest
from conftest import wait_until

from station.ui.layout import LAYER_Z, SCENE_UNITS_PER_M, TaskGeometry
from station.ui.task_view import OBSTACLE_RGB, POINT_RGB, START_RGB, TARGET_RGB

from .conftest import (TIMEOUT_MS, canvas_point, hex_of, rendered_meshes, save_screenshot,
                       wait_for_text)

pytestmark = pytest.mark.browser
GEOMETRY = TaskGeometry(
    start_xy=(0.0, -0.12),
    target_xy=(0.0, 0.13),
    target_radius_m=0.015,
    obstacle_a=(-0.02, 0.005),
    obstacle_b=(0.02, 0.005),
    point_radius_m=0.004,
)
"""The longest reach of the demo protocol (start, 25 cm target, 4 cm obstacle half-way),
inside the app's viewport for it."""
OBSTACLE_MID = (
    (GEOMETRY.obstacle_a[0] + GEOMETRY.obstacle_b[0]) / 2,
    (GEOMETRY.obstacle_a[1] + GEOMETRY.obstacle_b[1]) / 2,
)
CIRCLE_CENTER, CIRCLE_RADIUS_M, CIRCLE_PERIOD_S = (0.0, 0.005), 0.06, 4.0


def point_on_circle(t: float) -> tuple[float, float]:
    """A moving point (m) at time ``t`` (s): once round the circle per CIRCLE_PERIOD_S."""
    phase = 2 * math.pi * t / CIRCLE_PERIOD_S
    return (CIRCLE_CENTER[0] + CIRCLE_RADIUS_M * math.cos(phase),
            CIRCLE_CENTER[1] + CIRCLE_RADIUS_M * math.sin(phase))


def find_mesh(meshes: list[dict], rgb: tuple[int, int, int], xy_m: tuple[float, float]) -> dict | None:
    """The visible mesh of colour ``rgb`` at task point ``xy_m`` (1 mm tolerance)."""
    x, y = (c * SCENE_UNITS_PER_M for c in xy_m)
    tol = 0.001 * SCENE_UNITS_PER_M
    for mesh in meshes:
        if mesh["color"] == hex_of(rgb) and abs(mesh["x"] - x) < tol and abs(mesh["y"] - y) < tol:
            return mesh
    return None


def rendered_until(page, condition) -> list[dict]:
    """Poll the rendered meshes until ``condition(meshes)`` holds; return them."""
    deadline = time.monotonic() + TIMEOUT_MS / 1000
    while True:
        meshes = rendered_meshes(page)
        if condition(meshes):
            return meshes
        if time.monotonic() > deadline:
            raise AssertionError(f"rendered scene never matched; last meshes: {meshes}")
        page.wait_for_timeout(30)


@pytest.mark.slow
def test_task_view_renders_items_and_follows_python(page_factory) -> None:
    participant = page_factory("participant")
    page, screen = participant.page, participant.screen
    screen.show_task(GEOMETRY)
    wait_for_text(page, "Reach the red target")

    def white_point(meshes: list[dict]) -> tuple[float, float] | None:
        return next(((m["x"], m["y"]) for m in meshes if m["color"] == hex_of(POINT_RGB)), None)

    # A thread circles the point at 60 Hz, as the app's UI loop moves it: the rendering
    # moves by itself.
    stop = threading.Event()

    def circle() -> None:
        t0 = time.monotonic()
        while not stop.wait(1 / 60):
            t = time.monotonic() - t0
            screen.update_task(point_on_circle(t), True, True, point_on_circle(t + 0.3))

    mover = threading.Thread(target=circle, daemon=True)
    mover.start()
    try:
        first = white_point(rendered_until(page, lambda m: white_point(m) is not None))
        rendered_until(page, lambda m: white_point(m) not in (None, first))
    finally:
        stop.set()
        mover.join()
    g = GEOMETRY
    screen.show_task(g)
    screen.update_task((0.03, 0.04), True, True)
    meshes = rendered_until(page, lambda m: find_mesh(m, POINT_RGB, (0.03, 0.04)) is not None)
    start = find_mesh(meshes, START_RGB, g.start_xy)
    target = find_mesh(meshes, TARGET_RGB, g.target_xy)
    obstacle = find_mesh(meshes, OBSTACLE_RGB, OBSTACLE_MID)
    point = find_mesh(meshes, POINT_RGB, (0.03, 0.04))
    assert start is not None, "start dot not rendered"
    assert target is not None, "target disc not rendered"
    assert obstacle is not None, "obstacle line not rendered"
    assert point is not None, "controlled point not rendered"
    # Sizes are metres mapped with the documented scale; layers stack as documented.
    assert target["radius"] * target["sx"] == pytest.approx(
        g.target_radius_m * SCENE_UNITS_PER_M, rel=1e-3
    )
    assert obstacle["sx"] == pytest.approx(0.04 * SCENE_UNITS_PER_M, rel=1e-3)
    assert point["z"] == pytest.approx(LAYER_Z["point"], abs=1e-4)
    assert point["z"] > obstacle["z"] > target["z"] > start["z"]

    # Python moves the point and hides the obstacle: the rendering follows.
    screen.update_task((-0.05, 0.15), True, False)
    meshes = rendered_until(
        page,
        lambda m: find_mesh(m, POINT_RGB, (-0.05, 0.15)) is not None
        and find_mesh(m, OBSTACLE_RGB, OBSTACLE_MID) is None,
    )
    assert find_mesh(meshes, POINT_RGB, (0.03, 0.04)) is None
    assert find_mesh(meshes, TARGET_RGB, g.target_xy) is not None

    screen.update_task((0.012, 0.16), True, True, partner_plan_xy=(0.02, 0.17))
    rendered_until(page, lambda m: find_mesh(m, POINT_RGB, (0.012, 0.16)) is not None)
    save_screenshot(page, "participant_task")


def wait_handle(screen, predicate) -> object:
    """Poll the handle sample until ``predicate(sample)``; return it."""
    return wait_until(lambda: (lambda s: s if predicate(s) else None)(screen.handle_position()),
                      TIMEOUT_MS / 1000, "the handle sample")


@pytest.mark.slow
def test_drag_moves_handle_in_task_plane_and_camera_stays(page_factory) -> None:
    participant = page_factory("participant")
    page, screen = participant.page, participant.screen
    screen.show_task(GEOMETRY)
    wait_for_text(page, "Reach the red target")
    wait_handle(screen, lambda s: s.xy == GEOMETRY.start_xy)
    t_before = screen.handle_position().t

    # Grab the handle on the start dot and drag it 6 cm right, 10 cm up.
    x0, y0 = canvas_point(page, screen, GEOMETRY.start_xy)
    x1, y1 = canvas_point(page, screen, (0.06, 0.10))
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move(x1, y1, steps=12)
    page.mouse.up()
    sample = wait_handle(screen, lambda s: not s.dragging and s.t > t_before and s.xy[1] > 0.05)
    assert sample.xy == pytest.approx((0.06, 0.10), abs=0.002)

    # A drag elsewhere on the screen moves the handle by the pointer's displacement (low
    # on the screen: headless Chromium's software-WebGL notice covers the top left).
    xa, ya = canvas_point(page, screen, (-0.08, -0.05))
    xb, yb = canvas_point(page, screen, (-0.10, -0.08))
    page.mouse.move(xa, ya)
    page.mouse.down()
    page.mouse.move(xb, yb, steps=8)
    page.mouse.up()
    sample = wait_handle(screen, lambda s: not s.dragging and s.xy[0] < 0.05)
    assert sample.xy == pytest.approx((0.04, 0.07), abs=0.002)

    # Left drags never moved the camera; a right-drag pans it and the lock undoes that.
    lock = screen.task.camera_lock
    camera = screen.client.camera
    position, look_at, _ = lock.wanted_pose(camera.image_width / camera.image_height)
    restores = lock.restores
    page.mouse.move(x1, y1)
    page.mouse.down(button="right")
    page.mouse.move(x1 + 120, y1 + 60, steps=10)
    page.mouse.up(button="right")
    wait_until(lambda: lock.restores > restores
               and camera.position == pytest.approx(position, abs=1e-3)
               and camera.look_at == pytest.approx(look_at, abs=1e-3),
               TIMEOUT_MS / 1000, "the camera lock to restore the view")
