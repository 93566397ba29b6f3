"""The station's view (station.session.view): the participant's screen, the pure view
builder, and the fit figure the console shows (station.analysis.fit_figure)."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import ROOT, block_row

from station.analysis.fit_figure import DPI, FIGSIZE_IN, fit_overlay_image
from station.model.geometry import TrialGeometry
from station.model.oa import OAParams, rollout
from station.session.view import (
    Screen, SessionFacts, StationView, StorageView, build_view, participant_screen)
from station.vocabulary import SessionStatus


@pytest.mark.parametrize("status, tlx_due, ratings_given, break_running, screen", [
    (None, False, False, False, Screen.WAITING),
    (SessionStatus.REGISTERED, False, False, False, Screen.CONSENT),
    (SessionStatus.CONSENTED, False, False, False, Screen.WAITING),
    (SessionStatus.RUNNING, False, False, False, Screen.TASK),
    (SessionStatus.PAUSED, False, False, False, Screen.WAITING),
    (SessionStatus.BREAK, True, False, True, Screen.TLX),
    (SessionStatus.BREAK, True, True, True, Screen.PAIRS),
    (SessionStatus.FITTING, False, False, True, Screen.BREAK),
    (SessionStatus.BREAK, False, False, False, Screen.WAITING),
    (SessionStatus.COMPLETED, False, False, False, Screen.THANKS),
    (SessionStatus.DECLINED, False, False, False, Screen.ENDED),
    (SessionStatus.ABORTED, False, False, False, Screen.ENDED),
    (SessionStatus.INTERRUPTED, False, False, False, Screen.WAITING),
])
def test_participant_screen(status, tlx_due, ratings_given, break_running, screen):
    assert participant_screen(status, tlx_due=tlx_due, ratings_given=ratings_given,
                              break_running=break_running) is screen



def _facts(**changes) -> SessionFacts:
    condition = SimpleNamespace(distance_m=0.15, width_m=0.02, index_of_difficulty=3.0)
    setup = SimpleNamespace(tag=SimpleNamespace(ordinal=4, condition=condition))
    facts = SessionFacts(
        session_id=7, code="P-TEST1", protocol_name="demo", status=SessionStatus.BREAK,
        block_order=["individual", "robot_equal"], consent_text="consent",
        blocks=[block_row(ordinal=0, kind="individual", status="completed", n_trials_planned=9),
                block_row(ordinal=1, kind="robot_equal", status="pending", n_trials_planned=9)],
        current_block=block_row(ordinal=1, kind="robot_equal", show_partner_plan=1),
        current_n_total=9, current_outcomes={"success": 2, "collision": 1}, setup=setup,
        plan_path=[(0.0, 0.1), (0.01, 0.2)], tlx_due=True,
        pair_order=[("mental", "effort")], ratings_given=False, break_ends_at=110.0,
        fit=None, last_trial=None, paused=False)
    return dataclasses.replace(facts, **changes)


def test_build_view_is_a_pure_function_of_its_facts():
    common = dict(version=3, message="note", now=100.0, input_source="simulated",
                  loop_scheduling=None, device_status=None, interrupted=())
    idle = build_view(storage=StorageView(), storage_message="", session=None, **common)
    assert idle == StationView(version=3, message="note", input_source="simulated")
    assert idle.screen is Screen.WAITING
    failing = build_view(storage=StorageView(False, 2, "disk full"),
                         storage_message="RECORDING STOPPED", session=None, **common)
    assert failing.message == "RECORDING STOPPED | note" and not failing.storage.ok

    view = build_view(storage=StorageView(), storage_message="", session=_facts(), **common)
    s = view.session
    assert view.screen is Screen.TLX
    assert (s.id, s.code, s.status, s.block_order) == (7, "P-TEST1", "break",
                                                      ("individual", "robot_equal"))
    assert [(b.ordinal, b.kind, b.status, b.planned) for b in s.blocks] == [
        (0, "individual", "completed", 9), (1, "robot_equal", "pending", 9)]
    cb = s.current_block
    assert (cb.ordinal, cb.n_total, cb.n_done, cb.show_partner_plan) == (1, 9, 3, True)
    assert (s.trial.ordinal, s.trial.distance_m, s.trial.index_of_difficulty) == (4, 0.15, 3.0)
    assert s.break_left_s == pytest.approx(10.0)
    assert s.plan_path == ((0.0, 0.1), (0.01, 0.2)) and s.pairs == (("mental", "effort"),)
    # the same facts give the same view; the view cannot be changed in place
    assert build_view(storage=StorageView(), storage_message="", session=_facts(),
                      **common) == view
    with pytest.raises(dataclasses.FrozenInstanceError):
        view.session = None
    late = build_view(storage=StorageView(), storage_message="",
                      session=_facts(break_ends_at=90.0, tlx_due=False), **common)
    assert late.session.break_left_s == 0.0 and late.screen is Screen.BREAK


def test_the_fit_figure_is_an_rgb_image_with_measured_and_model_paths():
    params = OAParams()
    geom = TrialGeometry(0.0, -0.12, 0.0, 0.13, 0.03, -0.02, 0.005, 0.02, 0.005)
    _, xs, ys, _, _ = rollout(params, geom, 2.5)
    measured = SimpleNamespace(geom=geom, x=np.asarray(xs) + 0.003, y=np.asarray(ys))
    image = fit_overlay_image([measured, measured], params)
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    assert image.shape[:2] == (round(FIGSIZE_IN[1] * DPI), round(FIGSIZE_IN[0] * DPI))
    red = (image[..., 0] > 180) & (image[..., 1] < 80) & (image[..., 2] < 80)
    assert red.sum() > 50  # the fitted model's path (tab:red) is drawn
    empty = fit_overlay_image([], params)  # no trial: still a figure, saying so in its title
    assert empty.shape == image.shape


def test_the_controller_does_not_load_matplotlib():
    code = ("import sys, station.session.controller, station.ui.console; "
            "sys.exit('matplotlib' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT,
                          env={"PYTHONPATH": str(ROOT), "PATH": ""}).returncode == 0


def test_the_console_status_says_which_model_drives_the_robot():
    from station.session.view import robot_model_view
    from station.ui.console_status import status_markdown

    common = dict(version=1, message="", now=100.0, input_source="simulated",
                  loop_scheduling=None, device_status=None, interrupted=())
    block = block_row(ordinal=1, kind="robot_equal", show_partner_plan=1, fit_id=3)
    facts = _facts(current_block=block,
                   robot_model=robot_model_view(block, None, "P-TEST1"))
    text = status_markdown(build_view(storage=StorageView(), storage_message="",
                                      session=facts, **common), None)
    assert "The robot uses P-TEST1's own fit (fit 3)." in text
    # an individual block has no robot: no line about a robot model
    solo = block_row(ordinal=0, kind="individual", show_partner_plan=0)
    facts = _facts(current_block=solo, robot_model=robot_model_view(solo, None, "P-TEST1"))
    text = status_markdown(build_view(storage=StorageView(), storage_message="",
                                      session=facts, **common), None)
    assert "The robot uses" not in text


def test_an_ended_session_says_where_it_stopped_not_which_trial_is_next():
    from station.ui.console_status import status_markdown

    common = dict(version=1, message="", now=100.0, input_source="simulated",
                  loop_scheduling=None, device_status=None, interrupted=())
    blocks = [block_row(ordinal=0, kind="individual", status="aborted", n_trials_planned=9)]
    facts = _facts(status=SessionStatus.ABORTED, blocks=blocks, tlx_due=False,
                   break_ends_at=None,
                   current_block=block_row(ordinal=0, kind="individual", show_partner_plan=0))
    text = status_markdown(build_view(storage=StorageView(), storage_message="",
                                      session=facts, **common), None)
    assert "3 of 9 trials done when the session ended" in text
    assert "trial **" not in text and "Next block" not in text
