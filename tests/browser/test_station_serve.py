"""End to end in real browsers: `station serve`'s app with an operator and a participant page.

The operator logs in with the token, creates a `demo` session with the simulated participant
as input, the participant agrees to the consent on their own page, the first block runs to
the end at real time, the participant submits the NASA-TLX and the 15 pairwise choices, and
the database then holds all of it with correct scores.
"""

from __future__ import annotations

import sqlite3
import time
from urllib.parse import urlsplit

import pytest
from conftest import wait_until
from playwright.sync_api import expect

from station.session.view import Screen
from station.tlx import SCALE_INFO, SCALES

from .conftest import choose, log_in, save_screenshot, tlx_button, wait_for_text

pytestmark = pytest.mark.browser


@pytest.mark.slow
def test_operator_and_participant_run_a_demo_block(station_factory):
    station = station_factory("demo")
    app, controller, db = station.app, station.controller, station.db
    operator_page, participant_page = station.open_page("operator"), station.open_page()
    operator, participant = operator_page.page, participant_page.page
    op_requests, p_requests = operator_page.requests, participant_page.requests

    # a wrong token is refused; the right one opens the console on that page only
    log_in(operator, "wrong-token")
    wait_for_text(operator, "Wrong token. Access refused.")
    log_in(operator, app.token)
    create = operator.get_by_role("button", name="Create session")
    create.wait_for(state="visible")
    assert participant.get_by_role("button", name="Create session").count() == 0

    choose(operator, "browser drag", "simulated participant (demo)")  # the input dropdown
    create.click()
    wait_until(lambda: controller.view.session is not None, 10, "the session")
    code = controller.view.session.code
    assert code.startswith("P-")  # a generated pseudonym by default
    wait_for_text(operator, code)

    # the participant agrees on their own screen
    wait_for_text(participant, controller.engine.protocol.consent.text.splitlines()[0][:40])
    participant.get_by_role("button", name="I agree").click()
    wait_until(lambda: controller.engine.status == "consented", 10, "consent")
    operator.get_by_role("button", name="Start next block").click()
    wait_for_text(participant, "Reach the red target")
    wait_until(lambda: controller.view.session.trial is not None, 10, "a trial")
    time.sleep(1.0)  # the screenshots show the point on its way
    save_screenshot(participant, "serve_participant_task")
    save_screenshot(operator, "serve_operator_console")

    # the block runs to its end at real time (9 trials)
    wait_until(lambda: controller.engine.status == "break", 120, "the end of the block")
    # one real click per scale (the first is the midpoint), each waited for: the heading
    # shows the value the station received
    submit = participant.get_by_role("button", name="Submit ratings")
    submit.wait_for(state="visible")
    shown_values = {}
    for i, scale in enumerate(SCALES):
        value = 50 + 5 * i
        tlx_button(participant, i, value).click()
        wait_until(lambda: participant.get_by_text(f"your answer: {value}").count() > 0, 20,
                   f"the answer on {scale}")
        shown_values[scale] = value
    expect(submit).to_be_enabled()
    submit.click()
    # the stored ratings are shown back once, then the pairs
    wait_for_text(participant, "Your ratings")
    participant.get_by_role("button", name="Continue", exact=True).click()
    chosen = []
    for index in range(15):
        wait_for_text(participant, f"Pair {index + 1} of 15")
        pair = controller.view.session.pairs[index]
        pick = pair[index % 2]
        participant.get_by_role("button", name=SCALE_INFO[pick].title, exact=True).click()
        chosen.append((pair[0], pair[1], pick))
    wait_until(lambda: not controller.view.session.tlx_due, 20, "the TLX to be stored")
    wait_until(lambda: controller.view.screen in (Screen.BREAK, Screen.WAITING), 20, "the break screen")

    conn = sqlite3.connect(db)
    assert conn.execute("SELECT agreed FROM consents").fetchall() == [(1,)]
    trials = conn.execute("SELECT id, n_samples, outcome FROM trials").fetchall()
    assert len(trials) >= 9
    for tid, n, _ in trials:
        assert n > 100
        assert conn.execute("SELECT COUNT(*) FROM samples WHERE trial_id = ?", (tid,)).fetchone()[0] == n
    row = conn.execute(f"SELECT {', '.join(SCALES)}, raw_score, weighted_score FROM tlx").fetchone()
    ratings = dict(zip(SCALES, row[:6]))
    assert ratings == shown_values
    w = {s: sum(c[2] == s for c in chosen) for s in SCALES}
    assert row[6] == pytest.approx(sum(ratings.values()) / 6)
    assert row[7] == pytest.approx(sum(w[s] * ratings[s] for s in SCALES) / 15)
    stored_pairs = conn.execute("SELECT scale_a, scale_b, chosen FROM tlx_pairs ORDER BY "
                                "presented_index").fetchall()
    assert stored_pairs == chosen
    kinds = {r[0] for r in conn.execute("SELECT kind FROM events")}
    assert {"operator_login", "session_registered", "session_consented", "block_completed",
            "tlx_submitted"} <= kinds
    conn.close()

    # the participant never saw operator controls; no page talked to another host
    for label in ("Create session", "Start next block", "Abort session", "Download database"):
        assert participant.get_by_role("button", name=label).count() == 0
    station_host = urlsplit(app.url).netloc
    for reqs in (op_requests, p_requests):
        hosts = {urlsplit(u).netloc for u in reqs if urlsplit(u).scheme in ("http", "https", "ws", "wss")}
        assert hosts == {station_host}, hosts
        assert all(urlsplit(u).scheme in ("http", "https", "ws", "wss", "data", "blob") for u in reqs)
