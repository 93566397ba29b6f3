"""Fixtures for the browser tests: a real headless Chromium against the real station.

Every page talks to `station serve`'s own app: :class:`~station.ui.app.StationApp` with a
:class:`~station.session.controller.StationController`, a real SQLite store and, once a
session runs, the loop process. :func:`station_factory` builds one such station per test;
the session-wide :func:`idle_station` (no session is ever created on it) serves the tests
of the participant's building blocks, which drive a page's
:class:`~station.ui.participant.ParticipantScreen` directly.

Chromium is Debian's package (``.ci/install_browser.sh``), driven by Playwright
with ``executable_path``; Playwright's own browser download is never used. On a
developer machine without Chromium the tests skip; on CI (``CI=true``) they fail.

Screenshots go to a temporary folder; ``STATION_REFRESH_SCREENSHOTS=1`` writes them to
``docs/screenshots/`` instead (to refresh the tracked ones), so the suite leaves the
checkout as it found it.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import sqlite3
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

import pytest
from conftest import LiveStation, wait_until

from station.session.controller import StationController
from station.session.view import Screen
from station.store.db import Store
from station.ui.app import StationApp
from station.ui.layout import SCENE_UNITS_PER_M
from station.ui.participant import ParticipantScreen
from station.ui.task_view import (FOV_RAD, OBSTACLE_RGB, POINT_RGB, SCREEN_RGB, START_RGB,
                                  TARGET_RGB)

CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-unsafe-swiftshader",
]
VIEWPORT = {"width": 1280, "height": 800}
"""A landscape tablet-sized window."""
TIMEOUT_MS = 30_000
"""Upper bound of every wait for a page state (a loaded 2-CPU machine renders slowly)."""
DOCS_SCREENSHOTS = Path(__file__).resolve().parents[2] / "docs" / "screenshots"
REFRESH_SCREENSHOTS = os.environ.get("STATION_REFRESH_SCREENSHOTS") == "1"
"""Write the screenshots into docs/screenshots (else into a temporary folder)."""

# Runs before any page script: viser's three.js announces its scene to the devtools
# hook, which lets a test read what is really rendered.
THREE_HOOK = """
window.__THREE_DEVTOOLS__ = new EventTarget();
window.__stationScenes = [];
window.__THREE_DEVTOOLS__.addEventListener('observe', (event) => {
  const obj = event.detail;
  if (obj && obj.isScene && !window.__stationScenes.includes(obj)) window.__stationScenes.push(obj);
});
// Visible meshes of the given colours (hex, e.g. "ff0000"), with positions in the
// frame of their lowest common ancestor. viser rotates its three.js world root (for
// +y up: 180 degrees about y); the task's items all hang under "/task", which sits at
// the origin of viser's world, so this frame is viser's world frame.
window.__stationMeshes = (colors) => {
  const found = [];
  for (const scene of window.__stationScenes) {
    scene.updateMatrixWorld(true);
    scene.traverseVisible((o) => {
      if (o.isMesh && o.material && o.material.color && colors.includes(o.material.color.getHexString())) found.push(o);
    });
  }
  if (found.length === 0) return [];
  const chain = (o) => { const out = []; for (let a = o.parent; a; a = a.parent) out.unshift(a); return out; };
  let common = chain(found[0]);
  for (const o of found.slice(1)) {
    const other = chain(o);
    let i = 0;
    while (i < common.length && i < other.length && common[i] === other[i]) i++;
    common = common.slice(0, i);
  }
  const inv = common[common.length - 1].matrixWorld.clone().invert();
  return found.map((o) => {
    const p = o.getWorldPosition(new o.position.constructor()).applyMatrix4(inv);
    const s = o.getWorldScale(new o.position.constructor());
    return {
      color: o.material.color.getHexString(),
      geometry: o.geometry.type,
      radius: o.geometry.parameters ? o.geometry.parameters.radiusTop ?? null : null,
      x: p.x, y: p.y, z: p.z, sx: s.x, sy: s.y,
    };
  });
};
"""


@pytest.fixture(scope="session")
def chromium_path() -> str:
    """Path of the system Chromium; skip without it, except on CI where that is a failure."""
    path = shutil.which("chromium")
    if path is None:
        if os.environ.get("CI") == "true":
            pytest.fail(
                "chromium is not installed but CI=true: run `bash .ci/install_browser.sh` "
                "before the tests (Debian packages chromium + chromium-driver)",
                pytrace=False,
            )
        pytest.skip("chromium not installed (run .ci/install_browser.sh)")
    return path


@pytest.fixture(scope="session")
def browser(chromium_path: str) -> Iterator[object]:
    """One headless Chromium for the whole session."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        instance = playwright.chromium.launch(
            executable_path=chromium_path, headless=True, args=CHROMIUM_ARGS
        )
        yield instance
        instance.close()


@dataclass
class RolePage:
    """A page opened for one role, with every URL it requested.

    ``client_id`` is the page's viser client and ``screen`` its participant screen in the
    app (the operator's page keeps the screen object, closed, after logging in).
    """

    role: str
    page: object
    client_id: int
    screen: ParticipantScreen
    context: object = None
    requests: list[str] = field(default_factory=list)

    def hosts(self) -> set[str]:
        """``host:port`` of every network request and websocket of this page.

        In-page URLs (``data:``, ``blob:``) reach no host; any other scheme is
        reported with its whole URL so a test comparing hosts fails on it.
        """
        hosts = set()
        for url in self.requests:
            parts = urlsplit(url)
            if parts.scheme in ("data", "blob"):
                continue
            hosts.add(parts.netloc if parts.scheme in ("http", "https", "ws", "wss") else url)
        return hosts


def wait_connected(page: object) -> None:
    """Wait until viser's page is connected to the server (its status says so)."""
    page.get_by_text("Connected", exact=True).first.wait_for(state="visible",
                                                             timeout=2 * TIMEOUT_MS)


def wait_for_text(page: object, text: str) -> object:
    """Wait for a visible GUI element containing ``text``; return its locator."""
    locator = page.get_by_text(text).first
    locator.wait_for(state="visible", timeout=TIMEOUT_MS)
    return locator


def log_in(page, token: str) -> None:
    """Open the Operator folder, type ``token`` and press the button."""
    field = token_field(page)
    field.fill(token)
    field.press("Tab")  # commit the value before the click is sent
    page.get_by_role("button", name="Log in as operator").click()


def token_field(page):
    """Open the Operator folder; the token field, found as a password input."""
    from playwright.sync_api import expect

    button = page.get_by_role("button", name="Log in as operator")
    if not button.is_visible():
        page.get_by_text("Operator", exact=True).click()
    button.wait_for(state="visible")
    field = page.locator("input[type=password]")
    expect(field).to_have_count(1)  # masked: the page script made it a password field
    return field


def enter_token(page, token: str) -> None:
    """Type ``token`` into the masked field and press Enter (no click); return once the
    station took the try: it empties the field (or removes it, on a login). Two tries
    typed faster than that could reach the station as one click."""
    field = token_field(page)
    field.fill(token)
    handle = field.element_handle()
    field.press("Enter")
    page.wait_for_function("el => !el.isConnected || el.value === ''", arg=handle,
                           timeout=TIMEOUT_MS)


def stored_events(db, kind: str) -> list[dict]:
    """The ``detail`` of every stored event of ``kind``, oldest first (own connection)."""
    conn = sqlite3.connect(db)
    try:
        rows = conn.execute("SELECT detail FROM events WHERE kind = ? ORDER BY id", (kind,)).fetchall()
    finally:
        conn.close()
    return [json.loads(r[0]) if r[0] else {} for r in rows]


def gui_input(page, label: str):
    """The input in the row of a viser label (the label's ``for`` does not name it)."""
    return page.locator("label", has_text=label).first.locator(
        "xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]//input").first


def choose(page, current: str, option: str) -> None:
    """In the dropdown that now shows ``current``, pick ``option`` (a real click on each)."""
    from playwright.sync_api import expect

    boxes = page.get_by_role("combobox")
    box = next(boxes.nth(i) for i in range(boxes.count())
               if boxes.nth(i).input_value() == current)
    box.click()
    page.get_by_role("option", name=option, exact=True).click()
    expect(box).to_have_value(option)


def tlx_button(page, index: int, value: int):
    """The button ``value`` of the ``index``-th NASA-TLX scale: each scale is a radio group
    of 21 buttons (``role=radio``, checked once it is that scale's received answer)."""
    return page.get_by_role("radio", name=str(value), exact=True).nth(index)


def download(page, label: str, folder: Path, timeout_ms: float = 2 * TIMEOUT_MS) -> tuple[str, Path]:
    """Press the console button ``label``; the file the browser downloads, saved into
    ``folder``: (its suggested name, its path)."""
    with page.expect_download(timeout=timeout_ms) as info:
        page.get_by_role("button", name=label).click()
    got = info.value
    path = folder / got.suggested_filename
    got.save_as(path)
    return got.suggested_filename, path


# -- the task canvas: what it renders and where a task point is on the page --------------
def hex_of(rgb: tuple[int, int, int]) -> str:
    return "".join(f"{c:02x}" for c in rgb)


TASK_COLOURS = [hex_of(c) for c in (SCREEN_RGB, START_RGB, TARGET_RGB, OBSTACLE_RGB, POINT_RGB)]
"""The task view's mesh colours; asking for all of them puts every position in the frame of
``/task`` (their common ancestor), which is viser's world frame."""


def rendered_meshes(page) -> list[dict]:
    """The task's visible meshes as the page renders them now (THREE_HOOK)."""
    return page.evaluate("(c) => window.__stationMeshes(c)", TASK_COLOURS)


def scene_xy_m(mesh: dict) -> tuple[float, float]:
    """A rendered mesh's position in the task plane [m]."""
    return mesh["x"] / SCENE_UNITS_PER_M, mesh["y"] / SCENE_UNITS_PER_M


def canvas_point(page, screen, xy_m: tuple[float, float],
                 box: dict | None = None) -> tuple[float, float]:
    """Page pixel of task point ``xy_m`` under the locked top-down camera (``box``: the
    canvas's bounding box, if known; else it is asked for)."""
    box = box or page.locator("canvas").first.bounding_box()
    lock = screen.task.camera_lock
    camera = screen.client.camera
    position, _, distance = lock.wanted_pose(camera.image_width / camera.image_height)
    px_per_unit = camera.image_height / (2 * distance * math.tan(FOV_RAD / 2))
    x = box["x"] + box["width"] / 2 + (xy_m[0] * SCENE_UNITS_PER_M - position[0]) * px_per_unit
    y = box["y"] + box["height"] / 2 - (xy_m[1] * SCENE_UNITS_PER_M - position[1]) * px_per_unit
    return x, y


_screenshot_tmp: Path | None = None


def screenshot_dir() -> Path:
    """``docs/screenshots`` with ``STATION_REFRESH_SCREENSHOTS=1``, else a temporary folder."""
    global _screenshot_tmp
    if REFRESH_SCREENSHOTS:
        return DOCS_SCREENSHOTS
    if _screenshot_tmp is None:
        _screenshot_tmp = Path(tempfile.mkdtemp(prefix="station-screenshots-"))
    return _screenshot_tmp


def close_notice(page: object) -> None:
    """Close the notices: the software-WebGL one (a headless-Chromium artefact) and any a
    download left (a click each: not in the middle of a drag)."""
    # every notice: downloads add their own, and ``.first`` then names the next one. A
    # finished download's notice closes itself (viser: autoClose); while it slides out its
    # button is never "stable", so a click on it waits in vain: try briefly, then look again.
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    closes = page.locator(".mantine-Notification-root button")
    end = time.monotonic() + 2 * TIMEOUT_MS / 1000
    while (n := closes.count()) > 0:
        assert time.monotonic() < end, f"{n} notice(s) did not close"
        try:
            closes.first.click(timeout=2_000)
        except PlaywrightTimeout:
            continue  # leaving by itself, or not clickable yet: count again
        wait_until(lambda: closes.count() < n, TIMEOUT_MS / 1000, "the notice to close")


def save_screenshot(page: object, name: str) -> Path:
    """Write ``<name>.png`` into :func:`screenshot_dir` and return its path."""
    folder = screenshot_dir()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.png"
    close_notice(page)
    page.screenshot(path=str(path))
    assert path.stat().st_size > 0
    return path


@dataclass
class Station:
    """A running `station serve` stack: its app, controller, store and database file."""

    live: LiveStation
    browser: object
    pages: list[RolePage] = field(default_factory=list)

    @property
    def app(self) -> StationApp:
        return self.live.app

    @property
    def controller(self) -> StationController:
        return self.live.controller

    @property
    def store(self) -> Store:
        return self.live.store

    @property
    def db(self) -> Path:
        return self.live.db

    def open_page(self, role: str = "participant", device: dict | None = None) -> RolePage:
        """A new connected page in its own browser context, with its client in the app.

        A page starts as a participant's: the app has shown it the waiting screen (with
        no session running) or whatever the session needs, and its login folder.
        ``device``: Playwright context options of an emulated device (``viewport``,
        ``has_touch``, ``is_mobile``, ...); default a 1280 x 800 window with a mouse.
        """
        context = self.browser.new_context(**(device or {"viewport": VIEWPORT}))
        context.set_default_timeout(TIMEOUT_MS)
        context.add_init_script(THREE_HOOK)
        page = context.new_page()
        requests: list[str] = []
        page.on("request", lambda request: requests.append(request.url))
        page.on("websocket", lambda ws: requests.append(ws.url))
        before = set(self.app.clients)
        page.goto(self.app.url)
        wait_connected(page)
        # the page's client is the newest one the app did not have before (pages open one
        # by one; under load an earlier page may also have reconnected as a new client)
        new = wait_until(lambda: set(self.app.clients) - before, TIMEOUT_MS / 1000,
                         "the page's client in the app")
        client_id = max(new)
        state = self.app.clients[client_id]
        if self.controller.view.session is None:
            # the app's first refresh shows the waiting screen: wait for it, so a test that
            # shows a screen itself is not overtaken by it
            wait_until(lambda: state.shown[:1] == (Screen.WAITING,), TIMEOUT_MS / 1000,
                       "the waiting screen")
        role_page = RolePage(role, page, client_id, state.screen, context, requests)
        self.pages.append(role_page)
        return role_page

    def operators(self) -> list[int]:
        """Client ids of the pages that have the console."""
        return [cid for cid, st in list(self.app.clients.items()) if st.role == "operator"]

    def close(self) -> None:
        for p in self.pages:
            try:
                p.context.close()
            except Exception:  # noqa: BLE001 - already closed by the test
                pass
        self.pages.clear()
        self.live.close()


def start_station(browser, db: Path, protocol: str = "demo", port: int = 18_650,
                  protocol_text: str | None = None) -> Station:
    """Store, controller and app as ``station serve`` builds them (tests/conftest.py's
    :class:`LiveStation`), with pages of ``browser`` to open on it."""
    return Station(LiveStation(db, protocol, protocol_text=protocol_text, port=port), browser)


@pytest.fixture
def station_factory(tmp_path, browser) -> Iterator[Callable[..., Station]]:
    """``station_factory(protocol="demo", protocol_text=None)``: a fresh station for this
    test (stopped at its end), as :func:`start_station` builds it."""
    made: list[Station] = []

    def make(protocol: str = "demo", protocol_text: str | None = None) -> Station:
        station = start_station(browser, tmp_path / f"station{len(made)}.db", protocol,
                                18_650 + 10 * len(made), protocol_text)
        made.append(station)
        return station

    yield make
    for station in made:
        station.close()


@pytest.fixture(scope="session")
def idle_station(browser, tmp_path_factory) -> Iterator[Station]:
    """One station for the whole run on which no session is ever created: its pages show
    the waiting screen until a test drives their participant screen itself."""
    station = start_station(browser, tmp_path_factory.mktemp("idle") / "idle.db",
                            port=18_470)
    yield station
    station.close()


@pytest.fixture
def page_factory(idle_station: Station) -> Iterator[Callable[[str], RolePage]]:
    """Open pages on :func:`idle_station`, each in its own context: ``page_factory("participant")``.

    All contexts close at the end of the test, before the server would have to wait for
    them.
    """
    yield idle_station.open_page
    for p in idle_station.pages:
        p.context.close()
    idle_station.pages.clear()
