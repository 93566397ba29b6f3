"""The fit in the real console after a simulated participant's individual block: the
overlay at the panel's full width above Accept / Reject, and the RMSE with its guide."""

from __future__ import annotations

import pytest
from conftest import wait_until

from station.session.commands import Consent, Create, StartBlock, TlxPairs, TlxRatings
from station.tlx import SCALES

from .conftest import log_in, save_screenshot, wait_for_text

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def test_fit_overlay_fills_the_panel_with_the_rmse_guide(station_factory) -> None:
    station = station_factory("demo")
    c = station.controller
    operator = station.open_page("operator")
    log_in(operator.page, station.app.token)
    page = operator.page
    page.get_by_role("button", name="Create session").wait_for(state="visible")
    c.post(Create(code="P-FIT", protocol="demo", input_source="simulated", seed=3))
    c.post(Consent(agreed=True))
    c.post(StartBlock())
    wait_until(lambda: c.view.session is not None and c.view.session.tlx_due, 180,
               "the end of the individual block")
    c.post(TlxRatings(ratings={k: 50 for k in SCALES}))
    wait_until(lambda: c.view.session.pairs is not None and c.view.session.ratings, 30, "the pairs")
    c.post(TlxPairs(choices=[(a, b, a) for a, b in c.view.session.pairs]))
    fit = wait_until(lambda: c.view.session.fit, 120, "the fit")
    wait_for_text(page, f"Fit {fit.fit_id}")
    wait_for_text(page, "rule of thumb")
    image = page.locator("img").last
    image.scroll_into_view_if_needed()
    accept = page.get_by_role("button", name="Accept fit, allow robot blocks")
    img_box, accept_box = image.bounding_box(), accept.bounding_box()
    assert img_box["width"] >= 0.95 * accept_box["width"]  # the panel's full width
    assert img_box["y"] + img_box["height"] <= accept_box["y"]  # above Accept
    save_screenshot(page, "console_fit")
