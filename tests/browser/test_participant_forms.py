"""Consent, NASA-TLX and pairwise screens driven through a real browser."""

from __future__ import annotations

import queue
from itertools import combinations

import numpy as np
import pytest
from playwright.sync_api import expect

from station.tlx import SCALES, presentation_order, weights
from station.ui.tlx_form import PAIR_QUESTION, TITLES

from .conftest import TIMEOUT_MS, save_screenshot, wait_for_text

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
    assert calls.get(timeout=WAIT_S) == expected
    # Both buttons are disabled after the answer; nothing else arrives.
    expect(page.get_by_role("button", name="I agree", exact=True)).to_be_disabled()
    expect(page.get_by_role("button", name="I do not agree", exact=True)).to_be_disabled()
    assert calls.empty()


def test_tlx_submits_only_after_all_six_sliders_moved(page_factory) -> None:
    participant = page_factory("participant")
    page, screen = participant.page, participant.screen
    submitted: queue.Queue[dict] = queue.Queue()
    screen.show_tlx(submitted.put)
    submit = page.get_by_role("button", name="Submit ratings")
    submit.wait_for(state="visible")
    sliders = page.get_by_role("slider")
    assert sliders.count() == 6
    assert submit.is_disabled()
    wait_for_text(page, "Not yet rated: Mental Demand, Physical Demand")
    # Anchors: performance runs Good .. Poor, the others Low .. High.
    assert page.get_by_text("Good", exact=True).count() == 1
    assert page.get_by_text("Poor", exact=True).count() == 1
    assert page.get_by_text("High", exact=True).count() == 5

    # Move five sliders with the keyboard (each arrow press is one step of 5).
    moves = {"mental": ("ArrowRight", 1), "physical": ("ArrowRight", 2), "temporal": ("ArrowLeft", 1),
             "performance": ("ArrowLeft", 2), "effort": ("ArrowRight", 1)}
    expected = {}
    for index, key in enumerate(SCALES[:5]):
        slider = sliders.nth(index)
        key_name, steps = moves[key]
        for _ in range(steps):
            slider.press(key_name)
        expected[key] = 50 + (5 if key_name == "ArrowRight" else -5) * steps
    wait_for_text(page, "Not yet rated: Frustration")
    assert submit.is_disabled()
    assert screen.screen == "tlx"
    save_screenshot(page, "participant_tlx")

    sliders.nth(5).press("End")
    expected["frustration"] = 100
    wait_for_text(page, "All six scales rated.")
    expect(submit).to_be_enabled()
    submit.click()
    ratings = submitted.get(timeout=WAIT_S)
    assert ratings == expected
    assert set(ratings) == set(SCALES)
    assert submitted.empty()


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
