"""The participant screen on the screens a lab uses: tablets and a phone with touch (Playwright
device emulation in real Chromium), and a keyboard alone; viser's own controls are not on it.

The three devices: a landscape tablet (1024 x 768), a portrait tablet (768 x 1024) and a
phone (390 x 844), all ``has_touch`` and ``is_mobile``. Touches are real touch events sent
through the Chrome DevTools protocol (``Input.dispatchTouchEvent``).
"""

from __future__ import annotations

import math
import queue

import pytest
from conftest import wait_until
from playwright.sync_api import expect

from station.session.commands import Create, StartBlock
from station.tlx import SCALES
from station.ui.layout import TaskGeometry
from station.ui.page_chrome import TOO_SMALL_TEXT
from station.ui.participant import CONFIRM_DECLINE_LABEL, GO_BACK_LABEL
from station.ui.task_view import HANDLE_RADIUS_M, OBSTACLE_THICKNESS_M
from station.ui.tlx_form import SUBMIT_LABEL
from station.vocabulary import InputSource, Phase

from .conftest import (TIMEOUT_MS, canvas_point, close_notice, log_in, save_screenshot,
                       screenshot_dir, tlx_button, wait_for_text)

pytestmark = [pytest.mark.browser, pytest.mark.slow]
WAIT_S = TIMEOUT_MS / 1000
DEVICES = {
    "tablet_landscape": {"viewport": {"width": 1024, "height": 768}},
    "tablet_portrait": {"viewport": {"width": 768, "height": 1024}},
    "phone": {"viewport": {"width": 390, "height": 844}},
}
for _d in DEVICES.values():
    _d.update(has_touch=True, is_mobile=True)
DESKTOP = {"viewport": {"width": 1280, "height": 800}}

# Every element a person could press or focus that is visible on the page now, with its
# box, whether Tab reaches it, and whether it is the station's own (inside the GUI the
# station builds: the panel's generated content, not viser's header, dock or settings).
CONTROLS_JS = """() => {
  const sel = 'button, input, select, textarea, a[href], [tabindex], [role=button], [role=radio],'
            + '[role=switch], [role=checkbox], [role=tab], [data-dock-region-collapse]';
  const out = [];
  for (const e of document.querySelectorAll(sel)) {
    const r = e.getBoundingClientRect();
    const s = getComputedStyle(e);
    const shown = r.width > 0 && r.height > 0 && s.visibility !== 'hidden' && !e.closest('[inert]');
    const focusable = e.tabIndex >= 0 && !e.disabled && !e.closest('[inert]') && shown;
    if (!shown && !focusable) continue;
    out.push({text: (e.innerText || e.value || e.getAttribute('aria-label') || '').trim().slice(0, 40),
              role: e.getAttribute('role') || e.tagName.toLowerCase(),
              x: r.x, y: r.y, w: r.width, h: r.height, focusable,
              notice: !!e.closest('.mantine-Notification-root'),
              station: !!e.closest('[data-station-panel]') && !e.closest('[data-dock-header]')
                       && !e.closest('[data-station-sheet-handle]')});
  }
  return out;
}"""
# Which element is at each page point (the topmost that takes pointer events).
AT_POINTS_JS = """(points) => points.map(([x, y]) => {
  const e = document.elementFromPoint(x, y);
  return e ? (e.tagName === 'CANVAS' && !!e.closest('[data-station-canvasbox]') ? 'canvas'
              : e.tagName + '.' + e.className) : null;
})"""
VIEWPORT_SCALE_JS = "() => window.visualViewport.scale"
# Label and box of each element, y measured from the top of the panel's scrolled content.
IN_PANEL_JS = """(bs) => bs.map((b) => {
  const r = b.getBoundingClientRect();
  const top = b.closest('.mantine-ScrollArea-content').getBoundingClientRect().y;
  return {t: b.textContent, x: r.x, y: r.y - top, width: r.width, height: r.height};
})"""
# Phrases of viser's own controls (its settings panel, scene tree, dock): none may show.
VISER_TEXTS = ("Save Canvas", "Reset View", "Dev Settings", "Scene tree", "Reset Panel Layout",
               "Orbit Origin Tool", "ws://")


class Touch:
    """Real touch events on a page through the DevTools protocol."""

    def __init__(self, page) -> None:
        self.page = page
        self.cdp = page.context.new_cdp_session(page)

    def _send(self, kind: str, points) -> None:
        self.cdp.send("Input.dispatchTouchEvent", {"type": kind, "touchPoints": [
            {"x": x, "y": y, "id": i} for i, (x, y) in enumerate(points)]})

    def drag(self, a, b, steps: int = 10) -> None:
        """One finger from ``a`` to ``b`` (page px)."""
        self._send("touchStart", [a])
        for k in range(1, steps + 1):
            self._send("touchMove", [(a[0] + (b[0] - a[0]) * k / steps,
                                      a[1] + (b[1] - a[1]) * k / steps)])
            self.page.wait_for_timeout(25)
        self._send("touchEnd", [])

    def pinch(self, centre, steps: int = 10) -> None:
        """Two fingers that land together at ``centre`` +- 20 px and spread apart."""
        cx, cy = centre
        self._send("touchStart", [(cx - 20, cy), (cx + 20, cy)])
        for k in range(1, steps + 1):
            self._send("touchMove", [(cx - 20 - 8 * k, cy - 3 * k), (cx + 20 + 8 * k, cy + 3 * k)])
            self.page.wait_for_timeout(25)
        self._send("touchEnd", [])


def controls(page) -> list[dict]:
    return [c for c in page.evaluate(CONTROLS_JS) if not c["notice"]]


def assert_no_viser_control(page) -> None:
    """Nothing of viser's own controls is visible or focusable; every control is the
    station's; each is at least 24 x 24 CSS px (WCAG 2.5.8)."""
    found = controls(page)
    assert found, "no control at all on the page"
    foreign = [c for c in found if not c["station"]]
    assert foreign == [], f"viser's controls on the participant page: {foreign}"
    small = [c for c in found if c["w"] < 24 or c["h"] < 24]
    assert small == [], f"controls under 24 x 24 px: {small}"
    for text in VISER_TEXTS:
        assert page.get_by_text(text).filter(visible=True).count() == 0, text
    assert page.locator("[data-scene-node]").filter(visible=True).count() == 0


def box_points(box: tuple[float, float, float, float]) -> list[tuple[float, float]]:
    """Centre and the four corners of a box (x0, y0, x1, y1), corners 1 px inside."""
    x0, y0, x1, y1 = box
    return [((x0 + x1) / 2, (y0 + y1) / 2), (x0 + 1, y0 + 1), (x1 - 1, y0 + 1),
            (x0 + 1, y1 - 1), (x1 - 1, y1 - 1)]


def item_box(page, screen, centre_m, half_w_m, half_h_m, canvas) -> tuple:
    """Page-px bounding box of a task item (centre and half sizes in metres)."""
    x0, y0 = canvas_point(page, screen, (centre_m[0] - half_w_m, centre_m[1] + half_h_m), canvas)
    x1, y1 = canvas_point(page, screen, (centre_m[0] + half_w_m, centre_m[1] - half_h_m), canvas)
    return (min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1))


def wait_camera_fitted(page, screen) -> dict:
    """The canvas box once the station's camera is fitted to the page's canvas size."""
    lock, camera = screen.task.camera_lock, screen.client.camera
    canvas = page.locator("canvas[data-engine]")

    def fitted():
        box = canvas.bounding_box()
        if not box or abs(camera.image_width - box["width"]) > 2 or \
                abs(camera.image_height - box["height"]) > 2:
            return None
        position, _, _ = lock.wanted_pose(camera.image_width / camera.image_height)
        return box if camera.position == pytest.approx(position, abs=1e-3) else None

    return wait_until(fitted, WAIT_S, "the camera fitted to the canvas")


def assert_items_clear(page, screen, items: dict[str, tuple]) -> None:
    """Each item's box is on the canvas and the canvas is what is under its centre and
    corners (no panel, sheet or notice over it)."""
    canvas = wait_camera_fitted(page, screen)
    boxes = {name: item_box(page, screen, *spec, canvas) for name, spec in items.items()}
    for name, (x0, y0, x1, y1) in boxes.items():
        assert canvas["x"] <= x0 and x1 <= canvas["x"] + canvas["width"] and \
            canvas["y"] <= y0 and y1 <= canvas["y"] + canvas["height"], (name, boxes[name], canvas)
        under = page.evaluate(AT_POINTS_JS, box_points(boxes[name]))
        assert under == ["canvas"] * 5, (name, boxes[name], under)


def viewport_items(app) -> dict[str, tuple]:
    """The task viewport (every target, obstacle, start and the partner's plan lie in it;
    the handle is kept in it) as one item."""
    vp = app.viewport
    return {"viewport": (vp.center_xy, vp.size_m[0] / 2, vp.size_m[1] / 2)}


@pytest.mark.parametrize("device", list(DEVICES))
def test_task_is_clear_of_the_panel_and_touch_moves_only_with_one_finger(
        station_factory, device: str) -> None:
    """A real browser session: consent by taps, then get-ready and a trial. Every task item
    is on the canvas, none under the panel; a one-finger drag moves the point; a pinch
    neither zooms the page nor moves the point; no viser control is on the page."""
    st = station_factory("demo")
    c = st.controller
    role_page = st.open_page("participant", device=DEVICES[device])
    page = role_page.page
    close_notice(page)
    c.post(Create(code="P-TOUCH", protocol="demo", input_source=InputSource.BROWSER, seed=3))
    agree = page.get_by_role("button", name="I agree", exact=True)
    agree.wait_for(state="visible")
    assert_no_viser_control(page)
    save_screenshot(page, f"screen_{device}_1_consent")
    agree.tap()
    wait_until(lambda: c.engine is not None and c.view.session.status != "registered", WAIT_S,
               "the consent")
    c.post(StartBlock())
    wait_for_text(page, "Get ready")
    screen = st.app.clients[role_page.client_id].screen
    g = wait_until(lambda: c.view.session.setup, WAIT_S, "the block's first trial").geom
    start, r = (g.start_x, g.start_y), c.view.session.setup.rules.point_radius_m
    assert_items_clear(page, screen, {"start": (start, r, r), "point": (start, r, r),
                                      "handle": (start, HANDLE_RADIUS_M, HANDLE_RADIUS_M),
                                      **viewport_items(st.app)})
    assert_no_viser_control(page)
    save_screenshot(page, f"screen_{device}_2_get_ready")

    # the trial: the target and the line are shown
    wait_until(lambda: c.loop.snapshot.phase == Phase.REACH, 2 * WAIT_S, "the reach")
    g = c.view.session.setup.geom
    target, obstacle = (g.target_x, g.target_y), ((g.obstacle_ax + g.obstacle_bx) / 2,
                                                  (g.obstacle_ay + g.obstacle_by) / 2)
    half_len = math.dist((g.obstacle_ax, g.obstacle_ay), (g.obstacle_bx, g.obstacle_by)) / 2
    w = g.target_width_m / 2
    items = {"start": (start, r, r), "target": (target, w, w),
             "obstacle": (obstacle, half_len, OBSTACLE_THICKNESS_M / 2),
             **viewport_items(st.app)}
    assert_items_clear(page, screen, items)
    save_screenshot(page, f"screen_{device}_3_trial")

    # a one-finger drag moves the point, without zooming the page or a console complaint
    messages: list[str] = []
    page.on("console", lambda m: messages.append(m.text))
    canvas = wait_camera_fitted(page, screen)
    touch = Touch(page)
    hx, hy = screen.handle_position().xy
    goal = (hx + 0.04, hy + 0.05)
    touch.drag(canvas_point(page, screen, (hx, hy), canvas), canvas_point(page, screen, goal, canvas))
    moved = wait_until(lambda: (lambda s: s if not s.dragging and math.dist(s.xy, (hx, hy)) > 0.03
                                else None)(screen.handle_position()), WAIT_S, "the dragged handle")
    assert moved.xy == pytest.approx(goal, abs=0.004)
    wait_until(lambda: math.dist((c.loop.snapshot.x, c.loop.snapshot.y), start) > 0.02, WAIT_S,
               "the point to follow the drag")
    assert page.evaluate(VIEWPORT_SCALE_JS) == 1

    # a pinch on the canvas and one on the panel: no zoom, and the handle stays
    before = screen.handle_position()
    touch.pinch(canvas_point(page, screen, obstacle, canvas))
    panel = page.locator("[data-station-panel]").bounding_box()
    touch.pinch((panel["x"] + panel["width"] / 2, panel["y"] + panel["height"] / 2))
    page.wait_for_timeout(500)  # nothing is expected to arrive; give it the chance
    page.evaluate("() => new Promise((done) => requestAnimationFrame(() => done()))")
    assert page.evaluate(VIEWPORT_SCALE_JS) == 1
    after = screen.handle_position()
    assert after.xy == before.xy and after.t == before.t, (before, after)
    assert [m for m in messages if "preventDefault" in m] == []


def test_a_pinch_zooms_the_operator_page_only(station_factory) -> None:
    """The control of the pinch check above: the same pinch zooms viser's page as it is,
    which the operator's page is again after the login."""
    st = station_factory("demo")
    role_page = st.open_page("operator", device=DEVICES["phone"])
    page = role_page.page
    close_notice(page)
    Touch(page).pinch((195, 744))  # over the panel (the canvas takes its own touches)
    page.wait_for_timeout(500)
    assert page.evaluate(VIEWPORT_SCALE_JS) == 1  # a participant page until the login
    log_in(page, st.app.token)
    page.get_by_role("button", name="Create session").wait_for(state="visible")
    wait_until(lambda: page.evaluate("() => document.documentElement.dataset.stationPage")
               is None, WAIT_S, "the page to be the operator's")
    Touch(page).pinch((195, 744))  # over the panel (the canvas takes its own touches)
    wait_until(lambda: page.evaluate(VIEWPORT_SCALE_JS) > 1.5, WAIT_S, "the operator's zoom")


def test_operator_gets_viser_controls_back(station_factory) -> None:
    """The participant page hides viser's settings and dock controls; after the login the
    same page is the operator's and has them again."""
    st = station_factory("demo")
    page = st.open_page("operator").page
    close_notice(page)
    sliders = page.locator("button:has(.tabler-icon-adjustments)")
    expect(sliders).to_be_hidden()
    expect(page.locator("[data-dock-region-collapse]")).to_be_hidden()
    assert_no_viser_control(page)
    log_in(page, st.app.token)
    page.get_by_role("button", name="Create session").wait_for(state="visible")
    expect(sliders).to_be_visible()
    expect(page.locator("[data-dock-region-collapse]")).to_be_visible()
    sliders.click()
    expect(page.get_by_role("button", name="Reset View")).to_be_visible()


@pytest.mark.parametrize("device", list(DEVICES))
def test_tlx_scales_read_as_one_scale_by_touch(page_factory, device: str) -> None:
    """Each scale's 21 buttons share one row (or, on the phone, one column) in value order,
    every control is at least 24 x 24 (44 px high on touch), text is at least 16 px on the
    phone; the chosen button is filled without moving any button, and Submit stays put."""
    participant = page_factory("participant", device=DEVICES[device])
    page, screen = participant.page, participant.screen
    close_notice(page)
    submitted: queue.Queue[dict] = queue.Queue()
    screen.show_tlx(submitted.put)
    submit = page.get_by_role("button", name=SUBMIT_LABEL)
    submit.wait_for(state="visible")
    groups = page.get_by_role("radiogroup")
    expect(groups).to_have_count(6)

    def layout() -> list[list[dict]]:
        """Each scale's buttons: label and box, y relative to the scrolled panel content."""
        return [groups.nth(i).get_by_role("radio").evaluate_all(IN_PANEL_JS) for i in range(6)]

    before = layout()
    shapes = set()
    for buttons in before:
        assert [b["t"] for b in buttons] == [str(v) for v in range(0, 101, 5)]
        xs, ys = [b["x"] for b in buttons], [b["y"] for b in buttons]
        row = max(ys) - min(ys) < 1 and all(a < b for a, b in zip(xs, xs[1:]))
        column = max(xs) - min(xs) < 1 and all(a < b for a, b in zip(ys, ys[1:]))
        assert row or column, buttons
        shapes.add("row" if row else "column")
        for b in buttons:
            assert b["width"] >= 24 and b["height"] >= 44, b
    assert shapes == ({"column"} if device == "phone" else {"row"})
    if device == "phone":
        sizes = page.locator("[data-station-panel]").evaluate(
            """(panel) => [...panel.querySelectorAll('*')].filter((e) => [...e.childNodes].some(
                 (n) => n.nodeType === 3 && n.textContent.trim()) && e.getBoundingClientRect().width > 0
                 && !e.closest('[inert]') && !e.closest('[data-station-sheet-handle]'))
               .map((e) => [e.textContent.trim().slice(0, 30), parseFloat(getComputedStyle(e).fontSize)])""")
        assert sizes and [s for s in sizes if s[1] < 16] == []

    values = dict(zip(SCALES, (50, 0, 35, 100, 75, 20)))
    submit_y = submit.evaluate(IN_PANEL_JS.replace("bs.map", "[bs].map"))[0]["y"]
    for index, key in enumerate(SCALES):
        button = tlx_button(page, index, values[key])
        button.scroll_into_view_if_needed()
        button.tap()
        expect(button).to_have_attribute("aria-checked", "true")
    wait_for_text(page, "All six scales answered.")
    # the fill marks the chosen buttons; no button moved
    after = layout()
    assert [[(b["t"], b["x"], b["y"], b["width"]) for b in g] for g in after] == \
        [[(b["t"], b["x"], b["y"], b["width"]) for b in g] for g in before]
    colours = groups.nth(0).get_by_role("radio").evaluate_all(
        "(bs) => bs.map((b) => getComputedStyle(b).backgroundColor)")
    chosen = [str(v) for v in range(0, 101, 5)].index("50")
    assert len({c for i, c in enumerate(colours) if i != chosen}) == 1
    assert colours[chosen] not in colours[:chosen] + colours[chosen + 1:]
    # Submit did not move while the status line shrank from five names to none
    assert submit.evaluate(IN_PANEL_JS.replace("bs.map", "[bs].map"))[0]["y"] == \
        pytest.approx(submit_y, abs=0.5)
    assert_no_viser_control(page)
    save_screenshot(page, f"screen_{device}_4_tlx")
    submit.tap()
    assert submitted.get(timeout=WAIT_S) == values


def test_tlx_by_keyboard_alone(page_factory) -> None:
    """One Tab stop per scale, arrow keys within it (radio-group convention): the whole form
    takes 7 Tabs to Submit instead of 127, and what was chosen is what is submitted."""
    participant = page_factory("participant", device=DESKTOP)
    page, screen = participant.page, participant.screen
    close_notice(page)
    submitted: queue.Queue[dict] = queue.Queue()
    screen.show_tlx(submitted.put)
    submit = page.get_by_role("button", name=SUBMIT_LABEL)
    submit.wait_for(state="visible")
    expect(page.get_by_role("radiogroup")).to_have_count(6)
    page.locator("body").focus()
    # (scale, key presses): right 10 = 50, none = 0 (Space chooses the first), End = 100, ...
    plan = [("mental", ["ArrowRight"] * 10), ("physical", [" "]), ("temporal", ["End"]),
            ("performance", ["End", "ArrowLeft", "ArrowLeft"]), ("effort", ["ArrowLeft"]),
            ("frustration", ["ArrowDown", "ArrowDown", "ArrowUp"])]
    expected = {"mental": 50, "physical": 0, "temporal": 100, "performance": 90,
                "effort": 100, "frustration": 5}
    tabs = 0
    for index, (key, presses) in enumerate(plan):
        page.keyboard.press("Tab")
        tabs += 1
        focused = page.evaluate("() => [document.activeElement.getAttribute('role'),"
                                " document.activeElement.textContent]")
        assert focused[0] == "radio", focused
        for press in presses:
            page.keyboard.press(press)
        expect(tlx_button(page, index, expected[key])).to_have_attribute("aria-checked", "true")
    wait_for_text(page, "All six scales answered.")
    expect(submit).to_be_enabled()
    page.keyboard.press("Tab")
    tabs += 1
    assert page.evaluate("() => document.activeElement.textContent") == SUBMIT_LABEL
    assert tabs == 7
    page.keyboard.press("Enter")
    assert submitted.get(timeout=WAIT_S) == expected
    save_screenshot(page, "screen_desktop_tlx_keyboard")


@pytest.mark.parametrize("device", ["phone", "tablet_portrait"])
def test_a_decline_needs_a_second_confirmation(page_factory, device: str) -> None:
    participant = page_factory("participant", device=DEVICES[device])
    page, screen = participant.page, participant.screen
    close_notice(page)
    calls: queue.Queue[str] = queue.Queue()
    screen.show_consent("## Consent\nYou may stop at any time.", lambda: calls.put("agree"),
                        lambda: calls.put("decline"))
    decline = page.get_by_role("button", name="I do not agree", exact=True)
    decline.tap()
    confirm = page.get_by_role("button", name=CONFIRM_DECLINE_LABEL, exact=True)
    back = page.get_by_role("button", name=GO_BACK_LABEL, exact=True)
    wait_for_text(page, "End the session?")
    expect(confirm).to_be_visible()
    expect(decline).to_be_hidden()
    assert calls.empty() and screen.screen == "consent"
    assert_no_viser_control(page)
    save_screenshot(page, f"screen_{device}_decline_asked")
    back.tap()
    expect(decline).to_be_visible()
    expect(page.get_by_role("button", name="I agree", exact=True)).to_be_visible()
    expect(confirm).to_be_hidden()
    assert calls.empty()
    decline.tap()
    confirm.tap()
    assert calls.get(timeout=WAIT_S) == "decline"
    expect(confirm).to_be_disabled()
    assert calls.empty()


@pytest.mark.parametrize("size, shown", [((320, 568), True), ((844, 390), True),
                                         ((390, 844), False)])
def test_below_the_supported_size_the_page_says_so(page_factory, size, shown: bool) -> None:
    participant = page_factory("participant", device={
        "viewport": {"width": size[0], "height": size[1]}, "has_touch": True, "is_mobile": True})
    page, screen = participant.page, participant.screen
    screen.show_task(TaskGeometry((0.0, 0.0), (0.0, 0.2), 0.015, (-0.02, 0.1), (0.02, 0.1)))
    wait_for_text(page, "Reach the red target")
    message = page.get_by_role("alert").filter(has_text=TOO_SMALL_TEXT)
    if shown:
        expect(message).to_be_visible()
        centre = page.evaluate(AT_POINTS_JS, [(size[0] / 2, size[1] / 2)])
        assert centre != ["canvas"]
        # (the message covers the headless browser's WebGL notice, which save_screenshot
        # would close with a click)
        folder = screenshot_dir()
        folder.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(folder / f"screen_too_small_{size[0]}x{size[1]}.png"))
    else:
        expect(message).to_be_hidden()
