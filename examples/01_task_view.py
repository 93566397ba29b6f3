"""Task view

The participant's task screen on its own: the start dot, the red target, the black obstacle
line and the white point, here moved by the point's own rule (dragging the handle moves
the light circle; the point follows it with a little lag). Open the URL in a browser.

    python examples/01_task_view.py
"""

from __future__ import annotations

import time

import viser

from station.ui.layout import TaskGeometry, TaskViewport
from station.ui.participant import ParticipantScreen

GEOMETRY = TaskGeometry(start_xy=(0.0, -0.12), target_xy=(0.0, 0.13), target_radius_m=0.015,
                        obstacle_a=(-0.02, 0.005), obstacle_b=(0.02, 0.005))
VIEWPORT = TaskViewport(center_xy=(0.0, 0.005), size_m=(0.18, 0.39))
FOLLOW_PER_FRAME = 0.15  # the point moves this fraction of the way to the handle per frame

server = viser.ViserServer()
screens: dict[int, ParticipantScreen] = {}
points: dict[int, tuple[float, float]] = {}


@server.on_client_connect
def _(client: viser.ClientHandle) -> None:
    screen = ParticipantScreen(client, VIEWPORT)
    screen.show_task(GEOMETRY)
    screens[client.client_id] = screen
    points[client.client_id] = GEOMETRY.start_xy


@server.on_client_disconnect
def _(client: viser.ClientHandle) -> None:
    screens.pop(client.client_id, None)


while True:
    for cid, screen in list(screens.items()):
        (px, py), (hx, hy) = points[cid], screen.handle_position().xy
        points[cid] = (px + FOLLOW_PER_FRAME * (hx - px), py + FOLLOW_PER_FRAME * (hy - py))
        screen.update_task(points[cid], target_visible=True, obstacle_visible=True)
    time.sleep(1 / 60)
