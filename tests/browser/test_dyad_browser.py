"""A human dyad session in real browsers: one operator page and two participant pages,
each participant dragging their handle with a real mouse.

The operator creates a two-participant session (both inputs browser drags) and assigns
each page to participant A or B from the console; each page shows its letter. Both
consent on their own screens. In the individual set both drag **at the same time**, each
their own point (two lanes of the one loop); in the coupled set both drag the one point.
The stored samples show both forces: each individual block its own participant's, the
coupled block both (``fh2x``/``fh2y``), and the trials of the two individual blocks
overlap in time.
"""

from __future__ import annotations

import math
import sqlite3
import time

import pytest
from conftest import wait_until
from playwright.sync_api import expect

from station.vocabulary import Phase, SessionStatus

from test_dyad_live import small_dyad_text
from station.ui.participant import TASK_PANEL_WIDTH_PX
from station.ui.task_view import POINT_RGB, START_RGB

from .conftest import (TIMEOUT_MS, canvas_point, close_notice, enter_token, gui_input, hex_of,
                       rendered_meshes, save_screenshot, scene_xy_m, wait_for_text)

pytestmark = [pytest.mark.browser, pytest.mark.slow]
WAIT_S = TIMEOUT_MS / 1000
WINDOW = {"width": 760, "height": 460}
"""A small window renders fast enough in software WebGL for a drag to keep up."""


def choose_by_label(page, label: str, option: str) -> None:
    """Pick ``option`` in the console dropdown labelled ``label`` (real clicks)."""
    box = gui_input(page, label)
    box.click()
    page.get_by_role("option", name=option, exact=True).click()
    expect(box).to_have_value(option)


class Hand:
    """A participant's mouse, held down on their handle for a whole block."""

    def __init__(self, station, role_page, slot: int):
        self.st, self.page, self.slot = station, role_page.page, slot
        self.client_id = role_page.client_id
        self.box = None

    @property
    def screen(self):
        return self.st.app.clients[self.client_id].screen

    def look(self) -> dict[str, tuple[float, float]]:
        """Where the page renders the start dot and the point now (task-plane metres)."""
        seen = {}
        for m in rendered_meshes(self.page):
            if m["color"] == hex_of(POINT_RGB):
                seen["point"] = scene_xy_m(m)
            elif m["color"] == hex_of(START_RGB) and m["geometry"] == "CylinderGeometry":
                seen["start"] = scene_xy_m(m)
        return seen

    def move(self, xy) -> None:
        self.page.mouse.move(*canvas_point(self.page, self.screen, xy, self.box))

    def grab(self) -> None:
        """Press on the handle (where the page shows it) and start the drag."""
        wait_until(lambda: {"start", "point"} <= set(self.look()), 2 * WAIT_S,
                   f"the task on participant {'AB'[self.slot]}'s page")
        self.page.set_viewport_size(WINDOW)
        canvas = self.page.locator("canvas").first
        camera = self.screen.client.camera

        def settled():
            # the canvas beside the task's narrow panel, and the camera reporting its size
            # (the panel changes width between screens: measure once both agree)
            b = canvas.bounding_box()
            return b if b and b["width"] < WINDOW["width"] - TASK_PANEL_WIDTH_PX + 5 and \
                abs(camera.image_width - b["width"]) <= 2 and \
                abs(camera.image_height - b["height"]) <= 2 else None

        self.box = wait_until(settled, 2 * WAIT_S, "the smaller canvas and its camera")
        close_notice(self.page)
        hx, hy = self.screen.handle_position().xy
        self.move((hx, hy))
        self.page.mouse.down()
        self.move((hx + 0.01, hy))
        wait_until(lambda: self.screen.handle_position().dragging, WAIT_S, "the drag to start")

    def release(self) -> None:
        self.page.mouse.up()


def _slot(c, slot: int):
    s = c.view.session
    return None if s is None or not s.slots else s.slots[slot]


def _drive(c, hands, until, timeout_s: float) -> None:
    """Both hands at once, a move each in turn: into the target of their lane's armed
    trial while it reaches (past the line's end when it has one), back to the start
    otherwise; until ``until()``."""
    end = time.monotonic() + timeout_s
    while not until():
        assert time.monotonic() < end, "the block did not end while both participants dragged"
        for hand in hands:
            slot = _slot(c, hand.slot)
            if slot is None or slot.lane is None or slot.setup is None:
                continue
            snap = c.loop.snapshot_of(slot.lane)
            g = slot.setup.geom
            if snap is not None and snap.phase in (Phase.REACH, Phase.DWELL):
                if g.has_obstacle:
                    # past the line's end, on its right, then into the target
                    mx, my = (g.obstacle_ax + g.obstacle_bx) / 2, (g.obstacle_ay + g.obstacle_by) / 2
                    half = math.dist((g.obstacle_ax, g.obstacle_ay), (g.obstacle_bx, g.obstacle_by)) / 2
                    beside = snap.y < my
                    hand.move((mx + half + 0.03, my) if beside else (g.target_x, g.target_y))
                else:
                    hand.move((g.target_x, g.target_y))
            else:
                hand.move((g.start_x, g.start_y))


def _forces(db, session_id: int) -> dict[str, tuple]:
    """Per block kind + slot: trial count, max |F_h1|, max |F_h2|, the trials' time span."""
    conn = sqlite3.connect(db)
    try:
        out = {}
        for block_id, kind, pid in conn.execute(
                "SELECT id, kind, participant_id FROM blocks WHERE session_id = ? ORDER BY "
                "ordinal", (session_id,)).fetchall():
            f1, f2 = conn.execute(
                "SELECT MAX(fhx * fhx + fhy * fhy), MAX(fh2x * fh2x + fh2y * fh2y) FROM "
                "samples s JOIN trials t ON t.id = s.trial_id WHERE t.block_id = ?",
                (block_id,)).fetchone()
            n, t0, t1 = conn.execute("SELECT COUNT(*), MIN(started_at), MAX(ended_at) FROM "
                                     "trials WHERE block_id = ?", (block_id,)).fetchone()
            out[f"{kind}:{pid}"] = (n, math.sqrt(f1 or 0.0), None if f2 is None
                                    else math.sqrt(f2), t0, t1)
        return out
    finally:
        conn.close()


def test_two_participants_drag_alone_at_once_then_together(station_factory) -> None:
    # a long get-ready: both hands hold their handles before the first targets appear
    st = station_factory("dyad_live.toml",
                         small_dyad_text().replace("get_ready_s = 0.5", "get_ready_s = 20.0")
                         .replace("duration_s = 2.0", "duration_s = 120.0"))
    c, app = st.controller, st.app
    operator = st.open_page("operator").page
    pages = [st.open_page(), st.open_page()]
    enter_token(operator, app.token)
    create = operator.get_by_role("button", name="Create session")
    expect(create).to_be_visible(timeout=TIMEOUT_MS)

    # -- a two-participant session: B's code and input appear for this protocol -------------
    expect(operator.get_by_text("Participant B code")).to_be_visible(timeout=TIMEOUT_MS)
    create.click()
    wait_until(lambda: c.view.session is not None and c.view.session.slots, WAIT_S,
               "the dyad session")
    for p in pages:  # each page says which screen it is, for the operator's choice
        wait_for_text(p.page, f"Screen {p.client_id}")
    wait_for_text(operator, "no screen assigned")
    save_screenshot(pages[0].page, "dyad_00_participant_page_unassigned")
    save_screenshot(operator, "dyad_01_operator_two_slots")
    for slot, (label, p) in enumerate(zip(("Screen of A", "Screen of B"), pages)):
        option = next(o for o in gui_options(operator, label) if o.startswith(
            f"screen {p.client_id} "))
        choose_by_label(operator, label, option)
        wait_until(lambda: _slot(c, slot).page == p.client_id, WAIT_S, "the assignment")
    for letter, p in zip("AB", pages):
        wait_for_text(p.page, f"Participant {letter}")
        wait_for_text(p.page, "by dragging it with the mouse")  # the browser consent text
    save_screenshot(pages[1].page, "dyad_02_participant_b_consent")
    pages[0].page.get_by_role("button", name="I agree").click()
    wait_for_text(pages[0].page, "participant B is reading the consent form")
    save_screenshot(pages[0].page, "dyad_02_participant_a_waits_for_b")
    assert c.view.session.status == SessionStatus.REGISTERED  # one answer is not enough
    pages[1].page.get_by_role("button", name="I agree").click()
    wait_until(lambda: c.view.session.status == SessionStatus.CONSENTED, WAIT_S, "consent")

    # -- set 1: each alone on their own point, at the same time -----------------------------
    start = operator.get_by_role("button", name="Start next block")
    expect(start).to_be_enabled(timeout=TIMEOUT_MS)
    start.click()
    wait_until(lambda: all(_slot(c, k).lane is not None for k in (0, 1)), WAIT_S,
               "both participants on their lanes")
    assert c.loop.lanes == ((0,), (1,))
    hands = [Hand(st, p, k) for k, p in enumerate(pages)]
    for hand in hands:
        hand.grab()
    assert c.view.session.get_ready is not None, "the hands held on before the first target"
    save_screenshot(operator, "dyad_03_operator_individual_set")
    wait_until(lambda: all(c.loop.snapshot_of(k) is not None and c.loop.snapshot_of(k).phase
                           in (Phase.REACH, Phase.DWELL) for k in (0, 1))
               or c.view.session.status != SessionStatus.RUNNING, 2 * WAIT_S,
               "both targets up")
    save_screenshot(pages[0].page, "dyad_03_participant_a_alone")
    save_screenshot(pages[1].page, "dyad_03_participant_b_alone")
    for p in pages:  # set 1 has no obstacle: the instructions do not speak of one
        wait_for_text(p.page, "move into it.")
        assert p.page.get_by_text("black line").count() == 0
    _drive(c, hands, lambda: c.view.session.status == SessionStatus.BREAK, 240)
    for hand in hands:
        hand.release()
    sid = c.view.session.id
    pa, pb = c.engine.participant_ids
    got = _forces(st.db, sid)
    (na, fa, fa2, a0, a1), (nb, fb, fb2, b0, b1) = got[f"individual:{pa}"], got[f"individual:{pb}"]
    assert na >= 2 and nb >= 2
    assert fa > 0.5 and fb > 0.5, "each participant's drag moved their own point"
    assert fa2 is None and fb2 is None  # alone: no second force
    assert a0 < b1 and b0 < a1, "the two individual blocks ran at the same time"

    # -- set 2: both on the one point -------------------------------------------------------
    operator.get_by_role("button", name="End break now").click()
    expect(start).to_be_enabled(timeout=TIMEOUT_MS)
    start.click()
    wait_until(lambda: c.loop.lanes == ((0, 1),), WAIT_S, "the coupled lane")
    for hand in hands:
        hand.grab()
    assert c.view.session.get_ready is not None, "the hands held on before the first target"
    wait_until(lambda: _slot(c, 0).setup is not None, WAIT_S, "the coupled trial")
    wait_until(lambda: c.loop.snapshot is not None and c.loop.snapshot.phase in (
        Phase.REACH, Phase.DWELL) or c.view.session.status != SessionStatus.RUNNING,
        2 * WAIT_S, "the coupled target up")
    save_screenshot(pages[0].page, "dyad_04_participant_a_coupled")
    save_screenshot(pages[1].page, "dyad_04_participant_b_coupled")
    for p in pages:  # set 2 has one
        wait_for_text(p.page, "without touching the black line")
    _drive(c, hands, lambda: c.view.session.status == SessionStatus.COMPLETED, 240)
    for hand in hands:
        hand.release()
    n, f1, f2, _, _ = _forces(st.db, sid)["dyad:None"]
    assert n >= 2 and f1 > 0.5 and f2 is not None and f2 > 0.5, "both forces in the coupled set"
    wait_for_text(pages[0].page, "Thank you")
    wait_for_text(pages[1].page, "Thank you")
    save_screenshot(pages[1].page, "dyad_05_participant_b_thanks")
    save_screenshot(operator, "dyad_05_operator_completed")


def gui_options(page, label: str) -> list[str]:
    """The options of the console dropdown labelled ``label`` (opens and closes it)."""
    box = gui_input(page, label)
    box.click()
    options = page.get_by_role("option").all_inner_texts()
    page.keyboard.press("Escape")
    return options


def test_a_participant_rates_their_own_block_beside_a_simulated_partner(station_factory) -> None:
    """A two-participant protocol with the NASA-TLX, participant A on a browser page and a
    simulated B: after the individual set A's page shows A's own form (real clicks on all
    six scales, then the 15 pairs), while B's form is already in; the stored forms are one
    per participant and block."""
    from station.tlx import SCALES

    from .test_demo_walk import _fill_tlx as fill_tlx

    text = small_dyad_text().replace("duration_s = 2.0\ntlx = false",
                                     "duration_s = 30.0\ntlx = true")
    text = text.replace('[tlx]\nenabled = false\npairwise = "never"',
                        '[tlx]\nenabled = true\npairwise = "once_per_session"')
    text = text.replace("reach_timeout_s = 6.0", "reach_timeout_s = 0.8")
    text = text.replace("return_timeout_s = 10.0", "return_timeout_s = 0.5")
    st = station_factory("dyad_live.toml", text)
    c, app = st.controller, st.app
    operator = st.open_page("operator").page
    a = st.open_page()
    enter_token(operator, app.token)
    create = operator.get_by_role("button", name="Create session")
    expect(create).to_be_visible(timeout=TIMEOUT_MS)
    choose_by_label(operator, "Input B", "simulated participant (demo)")
    create.click()
    wait_until(lambda: c.view.session is not None and c.view.session.slots, WAIT_S, "the session")
    option = next(o for o in gui_options(operator, "Screen of A")
                  if o.startswith(f"screen {a.client_id} "))
    choose_by_label(operator, "Screen of A", option)
    wait_for_text(a.page, "Participant A")
    a.page.get_by_role("button", name="I agree").click()
    start = operator.get_by_role("button", name="Start next block")
    expect(start).to_be_enabled(timeout=TIMEOUT_MS)
    start.click()
    # no drag: A's trials time out; B's simulated ones run beside them
    wait_until(lambda: c.view.session.status == SessionStatus.BREAK, 120, "the break")
    assert not _slot(c, 1).tlx_due  # the simulated partner rated their block at once
    values = dict(zip(SCALES, (50, 15, 25, 35, 45, 65)))
    fill_tlx(a.page, values)
    wait_for_text(a.page, "Mental Demand: 50")  # A's own ratings shown back, then the pairs
    save_screenshot(a.page, "dyad_06_participant_a_ratings_back")
    a.page.get_by_role("button", name="Continue").click()
    chosen = pick_pairs(a.page)
    wait_until(lambda: not _slot(c, 0).tlx_due, WAIT_S, "A's form stored")
    save_screenshot(a.page, "dyad_07_participant_a_break_after_tlx")
    conn = sqlite3.connect(st.db)
    try:
        sid = c.view.session.id
        pa, pb = c.engine.participant_ids
        rows = conn.execute("SELECT t.participant_id, t.mental, t.frustration FROM tlx t JOIN "
                            "blocks b ON b.id = t.block_id WHERE b.session_id = ? ORDER BY "
                            "t.participant_id", (sid,)).fetchall()
        pairs = conn.execute("SELECT scale_a, scale_b, chosen FROM tlx_pairs WHERE "
                             "participant_id = ? ORDER BY presented_index", (pa,)).fetchall()
    finally:
        conn.close()
    assert [r[0] for r in rows] == [pa, pb] and rows[0][1:] == (50, 65)
    assert [tuple(p) for p in pairs] == chosen


def pick_pairs(page) -> list[tuple[str, str, str]]:
    """The 15 pairwise choices, read off the page and clicked (first, second, first, ...);
    each pair is read once both of its buttons are on the page."""
    from station.ui.tlx_form import TITLES

    titles = {v: k for k, v in TITLES.items()}
    chosen = []
    for index in range(15):
        wait_for_text(page, f"Pair {index + 1} of 15")
        buttons = wait_until(lambda: (lambda b: b if len(b) == 2 else None)(
            [b for b in page.get_by_role("button").all_inner_texts() if b in titles]),
            WAIT_S, f"the two buttons of pair {index + 1}")
        pick = buttons[index % 2]
        page.get_by_role("button", name=pick, exact=True).click()
        chosen.append((titles[buttons[0]], titles[buttons[1]], titles[pick]))
    return chosen
