"""Consent, NASA-TLX and pairwise screens driven through a real browser."""

from __future__ import annotations

import queue
from itertools import combinations

import numpy as np
import pytest
from playwright.sync_api import expect

from station.tlx import SCALES, presentation_order, weights
from conftest import wait_until

from station.ui.participant import CONFIRM_DECLINE_LABEL, GO_BACK_LABEL
from station.ui.tlx_form import PAIR_QUESTION, SUBMIT_LABEL, TITLES

from .conftest import TIMEOUT_MS, save_screenshot, tlx_button, wait_for_text

pytestmark = [pytest.mark.browser, pytest.mark.slow]  # each over 5 s under software WebGL
WAIT_S = TIMEOUT_MS / 1000


@pytest.mark.parametrize("button, expected", [("I agree", "agree"), ("I do not agree", "decline")])
def test_consent_buttons_call_their_callback_once(page_factory, button: str, expected: str) -> None:
    participant = page_factory("participant")
    page, screen = participant.page, participant.screen
    calls: queue.Queue[str] = queue.Queue()
    screen.show_consent(
        "## Consent\nYou may stop at any time.",
        on_agree=lambda: calls.put("agree"),
        on_decline=lambda: calls.put("decline"),
    )
    wait_for_text(page, "You may stop at any time.")
    page.get_by_role("button", name=button, exact=True).click()
    if expected == "decline":  # a decline asks once more
        page.get_by_role("button", name=CONFIRM_DECLINE_LABEL, exact=True).click()
    assert calls.get(timeout=WAIT_S) == expected
    # The buttons that answered are disabled after the answer; nothing else arrives.
    shown = ("I agree", "I do not agree") if expected == "agree" else (
        CONFIRM_DECLINE_LABEL, GO_BACK_LABEL)
    for label in shown:
        expect(page.get_by_role("button", name=label, exact=True)).to_be_disabled()
    assert calls.empty()


def test_tlx_midpoint_counts_and_submit_waits_for_all_six(page_factory) -> None:
    participant = page_factory("participant")
    page, screen = participant.page, participant.screen
    submitted: queue.Queue[dict] = queue.Queue()
    screen.show_tlx(submitted.put)
    submit = page.get_by_role("button", name=SUBMIT_LABEL)
    submit.wait_for(state="visible")
    # 21 buttons per scale, nothing preset: no scale shows an answer
    assert page.get_by_role("radio", name="50", exact=True).count() == 6
    assert page.get_by_role("radio", name="100", exact=True).count() == 6
    expect(page.get_by_role("radio", checked=True)).to_have_count(0)
    assert page.get_by_text("not answered yet", exact=True).count() == 6
    assert submit.is_disabled()
    wait_for_text(page, "Not answered yet: Mental Demand, Physical Demand")
    # Anchors: performance runs Good .. Poor, the others Low .. High.
    assert page.get_by_text("100 = Poor").count() == 1
    assert page.get_by_text("100 = High").count() == 5

    # The midpoint is an answer like any other: a real mouse click on 50.
    tlx_button(page, 0, 50).click()
    wait_for_text(page, "your answer: 50")
    chosen = page.get_by_role("radio", checked=True)
    expect(chosen).to_have_count(1)
    expect(chosen).to_have_text("50")
    expected = {"mental": 50}
    for index, (key, value) in enumerate(zip(SCALES[1:5], (0, 35, 100, 75)), start=1):
        tlx_button(page, index, value).click()
        wait_for_text(page, f"your answer: {value}")
        expected[key] = value
    wait_for_text(page, "Not answered yet: Frustration")
    assert submit.is_disabled()  # refused: one scale has no received value
    assert screen.screen == "tlx"
    assert submitted.empty()
    # a changed mind: the newest received value is the answer, and only it is marked
    tlx_button(page, 0, 55).click()
    wait_for_text(page, "your answer: 55")
    expected["mental"] = 55
    expect(tlx_button(page, 0, 50)).to_have_attribute("aria-checked", "false")
    expect(tlx_button(page, 0, 55)).to_have_attribute("aria-checked", "true")
    save_screenshot(page, "participant_tlx")

    tlx_button(page, 5, 20).click()
    expected["frustration"] = 20
    wait_for_text(page, "All six scales answered.")
    expect(submit).to_be_enabled()
    submit.click()
    ratings = submitted.get(timeout=WAIT_S)
    assert ratings == expected
    assert submitted.empty()


def test_tlx_a_click_the_station_never_received_shows_no_answer(page_factory) -> None:
    """Three clicks within the browser's 50 ms message throttle (which sends the first at
    once and only the newest after 50 ms): the middle one, on Effort, never reaches the
    station. Effort shows no answer and submit stays refused until it is given again."""
    participant = page_factory("participant")
    page, screen = participant.page, participant.screen
    submitted: queue.Queue[dict] = queue.Queue()
    screen.show_tlx(submitted.put)
    submit = page.get_by_role("button", name=SUBMIT_LABEL)
    submit.wait_for(state="visible")
    for index in range(4):
        tlx_button(page, index, 30).click()
        wait_for_text(page, "Not answered yet: " + TITLES[SCALES[index + 1]])
    # clicked in one task: Frustration 10, Effort 60, Frustration 60
    page.evaluate("""() => {
        const row = (v) => [...document.querySelectorAll('button')].filter(e => e.textContent === v);
        row('10')[5].click(); row('60')[4].click(); row('60')[5].click();
    }""")
    wait_until(lambda: screen._form.received.get("frustration") == 60, WAIT_S, "the last click")
    wait_for_text(page, "Not answered yet: Effort")
    assert "effort" not in screen._form.received
    assert page.get_by_text("not answered yet", exact=True).count() == 1
    assert submit.is_disabled()
    tlx_button(page, 4, 60).click()
    wait_for_text(page, "All six scales answered.")
    submit.click()
    assert submitted.get(timeout=WAIT_S) == {k: (30 if i < 4 else 60) for i, k in enumerate(SCALES)}


def test_pairs_screen_shows_the_stored_ratings_once_first(page_factory) -> None:
    participant = page_factory("participant")
    page, screen = participant.page, participant.screen
    pairs = presentation_order(np.random.default_rng(3))
    stored = dict(zip(SCALES, (50, 0, 35, 100, 75, 20)))
    done: queue.Queue[list] = queue.Queue()
    screen.show_pairs(pairs, done.put, stored_ratings=stored)
    wait_for_text(page, "Your ratings")
    for key, value in stored.items():
        wait_for_text(page, f"{TITLES[key]}: {value}")
    save_screenshot(page, "participant_tlx_stored")
    assert page.get_by_text(PAIR_QUESTION).count() == 0
    page.get_by_role("button", name="Continue", exact=True).click()
    wait_for_text(page, "Pair 1 of 15")
    assert page.get_by_text("Your ratings").count() == 0


def test_pairwise_screen_delivers_fifteen_choices_in_order(page_factory) -> None:
    participant = page_factory("participant")
    page, screen = participant.page, participant.screen
    pairs = presentation_order(np.random.default_rng(7))
    done: queue.Queue[list] = queue.Queue()
    screen.show_pairs(pairs, done.put)
    wait_for_text(page, PAIR_QUESTION)

    expected = []
    for index, (a, b) in enumerate(pairs):
        wait_for_text(page, f"Pair {index + 1} of 15")
        chosen = a if index % 3 else b
        page.get_by_role("button", name=TITLES[chosen], exact=True).click()
        expected.append((a, b, chosen))
    choices = done.get(timeout=WAIT_S)
    assert choices == expected
    assert len(choices) == 15
    assert {frozenset(c[:2]) for c in choices} == {frozenset(p) for p in combinations(SCALES, 2)}
    assert sum(weights(choices).values()) == 15  # what the TLX scoring accepts


def test_break_countdown_updates_in_place(page_factory) -> None:
    participant = page_factory("participant")
    page, screen = participant.page, participant.screen
    screen.show_break(299)
    wait_for_text(page, "4:59")
    screen.show_break(61.2)
    wait_for_text(page, "1:01")
    screen.show_thanks()
    wait_for_text(page, "Thank you!")
    screen.show_waiting("Please wait for the experimenter.")
    wait_for_text(page, "Please wait for the experimenter.")
    assert page.get_by_text("Thank you!").count() == 0
