"""The `demo` protocol walked end to end as a lab runs it, in real browsers on the station
`station serve` builds (the real console, the loop process, a SQLite file), with the
browser-drag input moved by real mouse drags over the participant's task canvas.

The walk: the operator logs in (masked token, Enter); a session of purpose *test* is tried
for one trial and aborted; the study session: consent, the individual block with one
deliberate collision (so the fit, which needs all 9 successes, is short and the repeat path
is the way on), the live get-ready and break countdowns, a NASA-TLX with 50 on one scale and
the 15 pairs, the repeated individual block, the fit and Accept, the three robot blocks (a
participant reload and a wrong-token lockout during one TLX), the results, the Data folder
and the downloads. What the pages showed is compared with what the database stored.

The participant's hand (:class:`Hand`) steers by what the page renders: it waits for the
red target and the black line, drags the handle past the line's end into the target, holds
it there, and brings it back to the start dot.
"""

from __future__ import annotations

import csv
import io
import math
import re
import sqlite3
import zipfile

import pytest
from conftest import assert_block_trials_intact, wait_until
from playwright.sync_api import expect

from station.tlx import SCALES
from station.ui.layout import SCENE_UNITS_PER_M
from station.ui.participant import TASK_PANEL_WIDTH_PX
from station.ui.task_view import OBSTACLE_RGB, POINT_RGB, START_RGB, TARGET_RGB
from station.ui.tlx_form import SUBMIT_LABEL, TITLES
from station.vocabulary import Phase, SessionStatus

from .conftest import (TIMEOUT_MS, VIEWPORT, canvas_point, choose, close_notice, download,
                       enter_token, hex_of, rendered_meshes, save_screenshot, scene_xy_m,
                       stored_events, tlx_button, wait_connected, wait_for_text)

pytestmark = [pytest.mark.browser, pytest.mark.slow]
WAIT_S = TIMEOUT_MS / 1000
STAMP = r"\d{4}-\d{2}-\d{2}T\d{4}"
SIDE_CLEARANCE_M = 0.025
"""How far past the black line's end the hand goes: the point's radius (4 mm) and its lag
behind the handle fit in it."""
NEAR_M = 0.006
REACHING_WINDOW = {"width": 760, "height": 460}
"""The participant's window while reaching: a mouse event during a drag waits for a frame
of the software-rendered page, which at 1280 x 800 takes a second or two on a loaded
2-core machine, and a reach has 6 s for two moves; this window renders about five times
faster (its canvas, beside the 420 px panel, is still 1.2 px per mm). The forms and most
screenshots use the full window."""
REACHING = (Phase.REACH, Phase.DWELL)
"""A rendered point this close to where the hand wants it is there."""
#: The NASA-TLX forms the participant gives, one per block: two-digit values, distinct in
#: a form (each scale's "your answer: V" is its own); the first has the midpoint 50.
TLX_FORMS = [dict(zip(SCALES, (50, 15, 25, 35, 45, 65)))] + [
    dict(zip(SCALES, (10 + 5 * ((3 * k + 2 * i) % 17) for i in range(6)))) for k in range(1, 8)]


def _near(a, b, tol: float = NEAR_M) -> bool:
    return a is not None and math.dist(a, b) <= tol


class Hand:
    """The participant's mouse on the task canvas of their page.

    It holds the handle down for a whole block, as a participant who never lets go, and
    moves in few, large steps: a mouse event during a drag takes the software-rendered page
    about a second to answer here (more on a loaded machine), and a reach has 6 s. The
    point follows the handle through its own dynamics, not the mouse's path."""

    def __init__(self, station, role_page):
        self.station = station
        self.page = role_page.page
        self.client_id = role_page.client_id
        self._box = None

    def reloaded(self) -> None:
        """Reload the page; it is a new client of the app from then on."""
        before = set(self.station.app.clients)
        self.page.reload()
        wait_connected(self.page)
        new = wait_until(lambda: set(self.station.app.clients) - before, WAIT_S,
                         "the reloaded page's client")
        self.client_id = max(new)

    @property
    def screen(self):
        return self.station.app.clients[self.client_id].screen

    def look(self) -> dict:
        """What the task canvas renders now (task-plane metres)."""
        seen = {"target": None, "obstacle": None, "point": None, "start": None}
        for m in rendered_meshes(self.page):
            colour = m["color"]
            if colour == hex_of(TARGET_RGB):
                seen["target"] = (scene_xy_m(m), m["radius"] * m["sx"] / SCENE_UNITS_PER_M)
            elif colour == hex_of(POINT_RGB):
                seen["point"] = scene_xy_m(m)
            elif colour == hex_of(OBSTACLE_RGB) and m["geometry"] == "BoxGeometry":
                seen["obstacle"] = (scene_xy_m(m), m["sx"] / SCENE_UNITS_PER_M)
            elif colour == hex_of(START_RGB) and m["geometry"] == "CylinderGeometry":
                seen["start"] = scene_xy_m(m)
        return seen

    def _until(self, what: str, condition, timeout_s: float = WAIT_S) -> dict:
        return wait_until(lambda: (lambda s: s if condition(s) else None)(self.look()),
                          timeout_s, what, poll_s=0.03)

    def _move(self, xy) -> None:
        """Move the mouse (held down: the handle under it) to ``xy``."""
        self.page.mouse.move(*canvas_point(self.page, self.screen, xy, self._box))

    def grab(self) -> None:
        """Once the task is on the page (a block starts): shrink the window to
        :data:`REACHING_WINDOW`, press on the handle and start the drag: viser starts it
        once the pointer has travelled a few pixels (that move may not reach the handle),
        so a centimetre aside and back to where it was pressed."""
        self._until("the task (start dot and point)",
                    lambda s: s["start"] is not None and s["point"] is not None, 2 * WAIT_S)
        self.page.set_viewport_size(REACHING_WINDOW)
        canvas = self.page.locator("canvas").first
        self._box = wait_until(lambda: (lambda b: b if b and b["width"] < VIEWPORT["width"]
                                        - TASK_PANEL_WIDTH_PX else None)(canvas.bounding_box()),
                               WAIT_S, "the smaller canvas")
        camera = self.screen.client.camera  # the pixels map through the size it reported
        wait_until(lambda: abs(camera.image_width - self._box["width"]) <= 2 and
                   abs(camera.image_height - self._box["height"]) <= 2, WAIT_S,
                   "the camera of the smaller canvas")
        close_notice(self.page)  # now: a screenshot during the drag must not click
        hx, hy = self.screen.handle_position().xy  # where the page shows the handle
        self._move((hx, hy))
        self.page.mouse.down()
        self._move((hx + 0.01, hy))  # a centimetre: past viser's drag threshold
        wait_until(lambda: self.screen.handle_position().dragging, WAIT_S, "the drag to start")
        self._move((hx, hy))  # back: the handle is under the mouse from now on
        wait_until(lambda: _near(self.screen.handle_position().xy, (hx, hy), 0.003), WAIT_S,
                   "the handle back on the start dot")

    def let_go(self) -> None:
        """After a block's last trial: once the task has left the page, release and give
        the page its full window back."""
        self._until("the task to leave the page", lambda s: s["point"] is None, 2 * WAIT_S)
        self.page.mouse.up()
        self.page.set_viewport_size(VIEWPORT)

    def reach(self, *, through_obstacle: bool = False, on_sight=None, stop=None) -> dict | None:
        """One trial: wait for the target, drag into it (past the line's end, or straight
        through the line), hold until the target goes, head back to the start (the next
        trial's target appears once the point rests there). ``on_sight()`` runs when the
        target is seen, before the hand moves. Returns what the page showed at the onset, or
        None when ``stop()`` (e.g. the block has ended) came true before a target showed."""
        seen = self._until("the red target and the black line",
                           lambda s: None not in (s["target"], s["obstacle"], s["start"])
                           or (stop is not None and stop()), 60)
        if None in (seen["target"], seen["obstacle"], seen["start"]):
            return None  # stop() came first
        if on_sight is not None:
            on_sight()
        (tx, ty), _ = seen["target"]
        (mx, my), length = seen["obstacle"]
        sx, sy = seen["start"]
        d = math.dist((sx, sy), (tx, ty))
        ux, uy = (tx - sx) / d, (ty - sy) / d
        off = length / 2 + SIDE_CLEARANCE_M
        side = (mx + uy * off, my - ux * off)  # right of the line, seen from the start
        loop = self.station.controller.loop
        if not through_obstacle:
            self._move(side)
            # beside the line, or the reach ended (a robot partner may pull the point away).
            # The loop's point, not the page's: a look at the page waits for a frame, and
            # the reach has 6 s for both moves
            wait_until(lambda: (lambda p: p.phase not in REACHING or _near(
                (p.x, p.y), side, 2 * NEAR_M) or (p.x - mx) * ux + (p.y - my) * uy > 0.01)(
                    loop.snapshot), 20, "the point beside the line")
        self._move((tx, ty))
        self._until("the end of the reach (the target goes)", lambda s: s["target"] is None, 30)
        self._move((sx, sy))
        return seen


def _texts(page, pattern: str) -> list[str]:
    """The parts of the page's texts matching ``pattern`` now (no waiting: a count may
    move on; only the match, since the element around it may change for other reasons)."""
    return [m.group(0) for t in page.get_by_text(re.compile(pattern)).all_inner_texts()
            for m in [re.search(pattern, t, re.M)] if m]


def _changes_on_screen(page, pattern: str, what: str, timeout_s: float = 15) -> set[str]:
    """Wait until the text matching ``pattern`` has shown two different values."""
    seen: set[str] = set()
    wait_until(lambda: seen.update(_texts(page, pattern)) or len(seen) >= 2, timeout_s, what)
    return seen


def _fill_tlx(page, values: dict[str, int]) -> None:
    """Answer the six scales with real clicks, each waited for (its heading shows what the
    station received); Submit is refused until the last one is in."""
    submit = page.get_by_role("button", name=SUBMIT_LABEL)
    submit.wait_for(state="visible", timeout=2 * TIMEOUT_MS)
    for i, scale in enumerate(SCALES):
        if i == len(SCALES) - 1:
            expect(submit).to_be_disabled(timeout=TIMEOUT_MS)
        tlx_button(page, i, values[scale]).click()
        wait_for_text(page, f"your answer: {values[scale]}")
    expect(submit).to_be_enabled(timeout=TIMEOUT_MS)
    submit.click()


def _pairs(page) -> list[tuple[str, str, str]]:
    """The 15 pairwise choices, read off the page and clicked (first, second, first, ...)."""
    chosen = []
    titles = {v: k for k, v in TITLES.items()}
    for index in range(15):
        wait_for_text(page, f"Pair {index + 1} of 15")
        buttons = [b for b in page.get_by_role("button").all_inner_texts() if b in titles]
        assert len(buttons) == 2, buttons
        pick = buttons[index % 2]
        page.get_by_role("button", name=pick, exact=True).click()
        chosen.append((titles[buttons[0]], titles[buttons[1]], titles[pick]))
    return chosen


def _table(page, header: str) -> list[list[str]]:
    """The rows (cell texts) of the rendered markdown table whose header has ``header``."""
    table = page.locator("table", has_text=header).first
    table.wait_for(state="visible", timeout=TIMEOUT_MS)
    return [[c.strip() for c in row.locator("td").all_inner_texts()]
            for row in table.locator("tbody tr").all()]


def _fit_successes(db, session_id: int) -> int:
    """The stored successes of the session's individual blocks that a fit can use."""
    conn = sqlite3.connect(db)
    try:
        return conn.execute(
            "SELECT COUNT(*) FROM trials t JOIN blocks b ON b.id = t.block_id WHERE "
            "b.session_id = ? AND b.kind = 'individual' AND t.outcome = 'success' AND "
            "t.onset_s IS NOT NULL", (session_id,)).fetchone()[0]
    finally:
        conn.close()


def _stored_fit_accepted(db, fit_id: int):
    """The stored ``fits.accepted`` of a fit (None while undecided)."""
    conn = sqlite3.connect(db)
    try:
        return conn.execute("SELECT accepted FROM fits WHERE id = ?", (fit_id,)).fetchone()[0]
    finally:
        conn.close()


def _trials(conn, block_id: int) -> list[tuple]:
    return conn.execute("SELECT ordinal, outcome FROM trials WHERE block_id = ? ORDER BY "
                        "ordinal", (block_id,)).fetchall()


def test_demo_walk_end_to_end(station_factory, tmp_path) -> None:
    st = station_factory("demo")
    c, app = st.controller, st.app
    operator = st.open_page("operator").page
    participant_page = st.open_page()
    participant = participant_page.page
    hand = Hand(st, participant_page)
    shot = save_screenshot

    # -- the operator logs in: masked token, Enter ------------------------------------------
    enter_token(operator, app.token)
    create = operator.get_by_role("button", name="Create session")
    expect(create).to_be_visible(timeout=TIMEOUT_MS)
    wait_until(lambda: stored_events(st.db, "operator_login"), WAIT_S, "the login event")
    start = operator.get_by_role("button", name="Start next block")
    abort = operator.get_by_role("button", name="Abort session")
    shot(operator, "walk_01_operator_logged_in")

    # -- a test session: the lab tries the station for one trial, then aborts ---------------
    choose(operator, "study", "test")
    create.click()
    wait_until(lambda: c.view.session is not None, WAIT_S, "the test session")
    test_id = c.view.session.id
    wait_for_text(participant, "by dragging it with the mouse")  # the browser's consent text
    participant.get_by_role("button", name="I agree").click()
    expect(start).to_be_enabled(timeout=TIMEOUT_MS)
    start.click()
    wait_for_text(operator, "until the first trial")  # the get-ready, on the console too
    shot(operator, "walk_02_operator_get_ready")
    hand.grab()
    hand.reach()
    abort.click()
    operator.get_by_role("button", name="Press again to confirm: Abort session").click()
    wait_for_text(participant, "The session has ended")
    hand.let_go()
    wait_for_text(operator, f"Results of session {test_id}")
    wait_for_text(operator, "leave this session out: aborted, purpose test") \
        .scroll_into_view_if_needed()
    shot(operator, "walk_03_operator_test_session_aborted")

    # -- the study session: consent ----------------------------------------------------------
    # the purpose was chosen for that one session: the dropdown is back on study
    boxes = operator.get_by_role("combobox")
    wait_until(lambda: [boxes.nth(i).input_value() for i in range(boxes.count())].count("study")
               == 1 and "test" not in [boxes.nth(i).input_value() for i in range(boxes.count())],
               20, "the Purpose dropdown back on study")
    expect(create).to_be_enabled(timeout=TIMEOUT_MS)
    create.click()
    wait_until(lambda: c.view.session is not None and c.view.session.id != test_id, WAIT_S,
               "the study session")
    sid, code = c.view.session.id, c.view.session.code
    wait_for_text(operator, code)
    wait_for_text(participant, "by dragging it with the mouse")
    assert participant.get_by_text("emergency").count() == 0  # no device: no e-stop promised
    shot(participant, "walk_04_participant_consent")
    participant.get_by_role("button", name="I agree").click()
    wait_for_text(operator, "consent given; ready for the first block")

    # -- block 1, individual: the get-ready counts down on screen, then one collision --------
    start.click()
    wait_for_text(participant, "Get ready")
    _changes_on_screen(participant, r"The first target appears in \d+ s",
                       "the participant's get-ready count to change")
    shot(participant, "walk_05_participant_get_ready")
    hand.grab()
    first = hand.reach(through_obstacle=True)  # straight at the target: through the line
    wait_for_text(operator, "Last trial 1: collision")
    for _ in range(8):
        hand.reach()
    hand.let_go()
    wait_until(lambda: c.view.session.status == SessionStatus.BREAK, WAIT_S, "the first break")

    # the break: the collision leaves the fit short; the operator gives more time to rest
    have = _fit_successes(st.db, sid)
    assert have < 9
    wait_for_text(operator, "The fit needs 9 successful trials of the individual block; "
                            f"it has {have}.")
    _changes_on_screen(operator, r"Break: \d+:\d\d left", "the operator's break countdown")
    extend = operator.get_by_role("button", name="Extend break by 1 min")
    extend.click()  # twice: the TLX and the 15 pairs take their time, then the rest
    wait_until(lambda: (c.view.session.break_left_s or 0) > 60, WAIT_S, "the extended break")
    extend.click()
    wait_until(lambda: (c.view.session.break_left_s or 0) > 120, WAIT_S, "the extended break")
    repeat = operator.get_by_role("button", name="Repeat the individual block")
    expect(repeat).to_be_disabled(timeout=TIMEOUT_MS)  # the participant's TLX comes first
    wait_for_text(operator, "waiting for the participant's NASA-TLX")

    # the NASA-TLX: 50 on Mental Demand, the stored form shown back, the 15 pairs
    forms = iter(TLX_FORMS)
    given = [next(forms)]
    _fill_tlx(participant, given[0])
    wait_for_text(participant, "Your ratings")
    for key, value in given[0].items():
        wait_for_text(participant, f"{TITLES[key]}: {value}")
    shot(participant, "walk_06_participant_tlx_stored")
    participant.get_by_role("button", name="Continue", exact=True).click()
    chosen = _pairs(participant)
    breaks = _changes_on_screen(participant, r"^\d:\d\d$", "the participant's break countdown")
    shot(participant, "walk_07_participant_break")

    # too few successes: Start is refused with the reason, the repeat is offered
    expect(repeat).to_be_enabled(timeout=TIMEOUT_MS)
    expect(start).to_be_disabled(timeout=TIMEOUT_MS)
    wait_for_text(operator, f"the fit needs 9 successful trials and has {have}: repeat the "
                            "individual block")
    shot(operator, "walk_08_operator_fit_short")

    # -- the repeated individual block: nine reaches past the line; the fit follows --------
    repeats = 0
    while True:  # once, unless a loaded machine made the hand miss (then the lab repeats again)
        repeat.click()
        repeats += 1
        wait_for_text(operator, f"block {1 + repeats} repeats the individual block (9 new "
                                "trials)")
        if repeats == 1:
            operator.get_by_role("button", name="End break now").click()
            wait_for_text(participant, "The operator is preparing the next step")
            shot(operator, "walk_09_operator_repeat")
        expect(start).to_be_enabled(timeout=TIMEOUT_MS)
        start.click()
        wait_for_text(participant, "Get ready")
        hand.grab()
        for _ in range(9):
            hand.reach()
        hand.let_go()
        given.append(next(forms))
        _fill_tlx(participant, given[-1])  # the pairs were once per session
        outcome = wait_until(lambda: c.view.session.fit or (
            c.view.session.fit_progress is not None and c.view.session.fit_progress.short
            and "short"), 300, "the fit (or a shortfall again)")
        if outcome != "short":
            fit = outcome
            break
        assert repeats < 3, "the hand missed the targets again and again"

    # the fit over the individual blocks' successes, its RMSE in plain words; Accept says so
    have = _fit_successes(st.db, sid)
    wait_for_text(operator, f"Fit {fit.fit_id}")
    wait_for_text(operator, "rule of thumb")
    wait_for_text(operator, f"RMSE {1000 * fit.rmse_m:.1f} mm over {have} successful trials")
    expect(start).to_be_disabled(timeout=TIMEOUT_MS)
    operator.locator("img").last.scroll_into_view_if_needed()
    shot(operator, "walk_10_operator_fit")
    operator.get_by_role("button", name="Accept fit, allow robot blocks").click()
    if fit.rmse_guide.startswith("**poor**"):  # a poor fit is accepted on a second press
        confirm = operator.get_by_role("button", name="Press again to confirm: Accept fit, "
                                       "allow robot blocks of a POOR fit", exact=False)
        expect(confirm).to_be_visible(timeout=TIMEOUT_MS)
        assert _stored_fit_accepted(st.db, fit.fit_id) is None  # not yet
        confirm.click()
    wait_for_text(operator, f"fit {fit.fit_id} accepted: the robot blocks use it")
    shot(operator, "walk_11_operator_fit_accepted")

    # -- the robot blocks; during the second one's TLX a reload and a lockout -----------------
    for k in range(3):
        expect(start).to_be_enabled(timeout=TIMEOUT_MS)
        start.click()
        wait_for_text(participant, "Get ready")
        if k == 0:  # not during the drag: a screenshot of the page can end it
            shot(participant, "walk_12_participant_robot_get_ready")
        hand.grab()
        # reach until the block has ended (its trial count is checked against the database
        # below): a robot that pulls the point into a collision can end a trial quickly
        block_over = (lambda: st.controller.view.session is None or
                      st.controller.view.session.status != SessionStatus.RUNNING)
        i = 0
        while not block_over():
            snap = (lambda: (operator.get_by_text("Station", exact=True).first
                             .scroll_into_view_if_needed(),
                             shot(operator, "walk_13_operator_robot_block"))) \
                if (k, i) == (0, 1) else None  # this trial's outcome is no matter then
            hand.reach(on_sight=snap, stop=block_over)
            i += 1
        hand.let_go()
        if k == 1:
            participant.get_by_role("button", name=SUBMIT_LABEL).wait_for(state="visible")
            half = TLX_FORMS[-1]["mental"]  # one answer given, then ...
            tlx_button(participant, 0, half).click()
            wait_for_text(participant, f"your answer: {half}")
            # ... someone at the participant's page tries the console (the lockout itself,
            # per page, is tests/browser/test_login_security.py's)
            enter_token(participant, "guess-0")
            wait_for_text(participant, "Wrong token. Access refused.")
            assert hand.client_id not in st.operators()
            shot(participant, "walk_14_participant_locked")
            hand.reloaded()
            # back on the TLX (a reload is a new page: not locked), the half-given answer kept
            # by the station (a draft, not a result) and nothing of the console on the page
            participant.get_by_role("button", name=SUBMIT_LABEL).wait_for(state="visible")
            wait_for_text(participant, f"your answer: {half}")
            assert participant.get_by_text("not answered yet", exact=True).count() == 5
            assert st.operators() != [] and hand.client_id not in st.operators()
            shot(participant, "walk_15_participant_reloaded_tlx")
        given.append(next(forms))
        _fill_tlx(participant, given[-1])

    # -- the end: the participant is thanked, the results show ---------------------------------
    wait_for_text(participant, "The session is complete")
    shot(participant, "walk_16_participant_thanks")
    wait_for_text(operator, f"Results of session {sid}")
    wait_for_text(operator, "The study's results (report) use this session.")
    results = _table(operator, "IP from movement onset")
    operator.get_by_text(f"Results of session {sid}").first.scroll_into_view_if_needed()
    shot(operator, "walk_17_operator_results")
    # the Data folder lists the session as used as soon as it completed (no stale "unfinished")
    sessions = wait_until(lambda: (lambda rows: rows if rows and rows[0][4] == "yes" else None)(
        _table(operator, "in results")), WAIT_S, "the Data folder to list the session as used")
    operator.get_by_text("in results").first.scroll_into_view_if_needed()
    shot(operator, "walk_18_operator_data_folder")

    # -- downloads arrive as files, named for what and when ---------------------------------
    name, db_copy = download(operator, "Download database", tmp_path)
    assert re.fullmatch(rf"station-database-{STAMP}\.db", name), name
    name, export = download(operator, "Download export (CSV, zip)", tmp_path)
    assert re.fullmatch(rf"station-export-{STAMP}\.zip", name), name
    name, report = download(operator, "Download the report (HTML, zip)", tmp_path,
                            timeout_ms=6 * TIMEOUT_MS)
    assert re.fullmatch(rf"station-report-{STAMP}\.zip", name), name
    shot(operator, "walk_19_operator_downloads")

    # == what the screens showed against what the database stored ============================
    conn = sqlite3.connect(st.db)
    try:
        rows = conn.execute("SELECT id, status, purpose FROM sessions ORDER BY id").fetchall()
        assert rows == [(test_id, "aborted", "test"), (sid, "completed", "study")]
        assert conn.execute("SELECT session_id, agreed FROM consents ORDER BY id").fetchall() \
            == [(test_id, 1), (sid, 1)]
        blocks = conn.execute("SELECT id, ordinal, kind, status FROM blocks WHERE session_id = ? "
                              "ORDER BY ordinal", (sid,)).fetchall()
        n_ind = 1 + repeats
        assert [b[2] for b in blocks[:n_ind]] == ["individual"] * n_ind
        assert sorted(b[2] for b in blocks[n_ind:]) == ["robot_equal", "robot_follower",
                                                        "robot_leader"]
        assert all(b[3] == "completed" for b in blocks)
        for block_id, *_ in blocks:
            assert_block_trials_intact(conn, block_id, 9, samples_required=True)
        # block 1 begins with the deliberate collision
        assert _trials(conn, blocks[0][0])[0] == (0, "collision")
        target = conn.execute("SELECT target_x, target_y, target_width_m FROM trials WHERE "
                              "block_id = ? AND ordinal = 0", (blocks[0][0],)).fetchone()
        (tx, ty), radius = first["target"]
        assert (tx, ty, 2 * radius) == pytest.approx(target, abs=1e-4)  # drawn where stored
        # the results table: one row per block with the stored collisions
        assert [r[0] for r in results] == [f"{o + 1} {k}" for _, o, k, _ in blocks]
        for (block_id, *_), row in zip(blocks, results):
            n, k = conn.execute("SELECT COUNT(*), SUM(outcome = 'collision') FROM trials WHERE "
                                "block_id = ? AND outcome != 'aborted'", (block_id,)).fetchone()
            assert row[3] == f"{k}/{n}", row
        # the TLX forms as given on the screen, the pairs as clicked, once
        tlx = conn.execute(f"SELECT {', '.join(SCALES)} FROM tlx t JOIN blocks b ON "
                           "b.id = t.block_id WHERE b.session_id = ? ORDER BY b.ordinal",
                           (sid,)).fetchall()
        assert tlx == [tuple(form[s] for s in SCALES) for form in given]
        assert tlx[0][0] == 50
        stored_pairs = conn.execute("SELECT scale_a, scale_b, chosen FROM tlx_pairs ORDER BY "
                                    "presented_index").fetchall()
        assert stored_pairs == chosen
        # the fit: the one shown, accepted, over the 17 successes
        fits = conn.execute("SELECT id, n_trials, rmse_m, accepted FROM fits WHERE "
                            "session_id = ?", (sid,)).fetchall()
        assert fits == [(fit.fit_id, have, pytest.approx(fit.rmse_m), 1)]
        kinds = [r[0] for r in conn.execute("SELECT kind FROM events WHERE session_id = ?",
                                            (sid,))]
        assert kinds.count("individual_block_repeated") == repeats
        assert kinds.count("break_extended") == 2 and "break_skipped" in kinds
        n_trials = conn.execute("SELECT COUNT(*) FROM trials").fetchone()[0]
    finally:
        conn.close()
    ready = [e for e in stored_events(st.db, "get_ready_started")]
    assert len(ready) == 1 + len(blocks) and all(e["page_rendered"] for e in ready)
    assert len(breaks) >= 2
    # the wrong token: one row, reported when its page went away (the reload)
    failed = stored_events(st.db, "operator_login_failed")
    assert [(f["reason"], f["count"]) for f in failed] == [("wrong token", 1)]
    # the Data folder said which sessions the results use
    assert [r[0] for r in sessions[:2]] == [str(sid), str(test_id)]
    assert sessions[0][4] == "yes" and sessions[1][4] == "no: aborted, test"

    # the downloads hold what the database holds; the report leaves the test session out
    copy = sqlite3.connect(db_copy)
    assert copy.execute("SELECT COUNT(*) FROM trials").fetchone()[0] == n_trials
    copy.close()
    with zipfile.ZipFile(export) as z:
        assert len(list(csv.DictReader(io.StringIO(z.read("trials.csv").decode())))) == n_trials
    with zipfile.ZipFile(report) as z:
        html = z.read("report.html").decode()
        left_out = list(csv.DictReader(io.StringIO(z.read("sessions_left_out.csv").decode())))
    assert "1 session left out" in html
    assert [(int(r["session_id"]), r["why"]) for r in left_out] == [
        (test_id, "aborted; purpose test")]
