"""Fixtures for the browser tests: a real headless Chromium against a real viser server.

Chromium is Debian's package (``.ci/install_browser.sh``), driven by Playwright
with ``executable_path``; Playwright's own browser download is never used. On a
developer machine without Chromium the tests skip; on CI (``CI=true``) they fail.
"""

from __future__ import annotations

import os
import queue
import secrets
import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

import pytest

from station.ui.demo_app import DemoApp
from station.ui.participant import ParticipantScreen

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
TIMEOUT_MS = 15_000
SCREENSHOT_DIR = Path(__file__).resolve().parents[2] / "docs" / "screenshots"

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


@pytest.fixture(scope="session")
def operator_token() -> str:
    return secrets.token_urlsafe(16)


@pytest.fixture(scope="session")
def app(operator_token: str, browser: object) -> Iterator[DemoApp]:
    """The demo app on 127.0.0.1; its real port comes from ``server.get_port()``.

    The demo's circling point is paused: under software WebGL a 60 Hz moving
    scene slows every page interaction several times. Tests that need the
    motion switch ``app.moving`` on themselves.
    """
    demo = DemoApp(operator_token, host="127.0.0.1", port=18_470)
    demo.moving = False
    yield demo
    demo.stop()


@dataclass
class RolePage:
    """A page opened for one role, with every URL it requested."""

    role: str
    page: object
    screen: ParticipantScreen | None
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
    page.get_by_text("Connected", exact=True).first.wait_for(state="visible", timeout=TIMEOUT_MS)


def wait_for_text(page: object, text: str) -> object:
    """Wait for a visible GUI element containing ``text``; return its locator."""
    locator = page.get_by_text(text).first
    locator.wait_for(state="visible", timeout=TIMEOUT_MS)
    return locator


def save_screenshot(page: object, name: str) -> Path:
    """Write ``docs/screenshots/<name>.png`` (creating the folder) and return its path."""
    SCREENSHOT_DIR.mkdir(parents=True, exist_ok=True)
    path = SCREENSHOT_DIR / f"{name}.png"
    # The software-WebGL notice is only a headless-Chromium artefact: close it first.
    close = page.locator(".mantine-Notification-root button").first
    if close.count():
        close.click()
        close.wait_for(state="detached", timeout=TIMEOUT_MS)
    page.screenshot(path=str(path))
    return path


@pytest.fixture
def page_factory(browser: object, app: DemoApp) -> Iterator[object]:
    """Open pages, each in its own context: ``page_factory("participant")``.

    The returned :class:`RolePage` is connected; for each page the matching
    :class:`ParticipantScreen` of the app is attached. All contexts close at the
    end of the test, before the server would have to wait for them.
    """
    opened: list[tuple[object, RolePage]] = []

    def open_page(role: str) -> RolePage:
        context = browser.new_context(viewport=VIEWPORT)
        context.set_default_timeout(TIMEOUT_MS)
        context.add_init_script(THREE_HOOK)
        page = context.new_page()
        role_page = RolePage(role, page, None)
        page.on("request", lambda request: role_page.requests.append(request.url))
        page.on("websocket", lambda ws: role_page.requests.append(ws.url))
        while True:  # forget screens of pages from earlier tests
            try:
                app.new_screens.get_nowait()
            except queue.Empty:
                break
        page.goto(app.url)
        wait_connected(page)
        role_page.screen = app.new_screens.get(timeout=TIMEOUT_MS / 1000)
        opened.append((context, role_page))
        return role_page

    yield open_page
    for context, _ in opened:
        context.close()
