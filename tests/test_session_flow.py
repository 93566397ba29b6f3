"""No dead ends: every state of a session has a console action that leads on.

The engine and the controller's handlers run for real on a real database (the trials come
from the simulated participant through the loop core, as in ``station simulate``); the
controller's worker is not started (the test runs each command's handler itself), and its
loop process (browser input, no drag) never gets a finished trial read back. :func:`station.ui.console.console_actions` is the console's
rule for which buttons are enabled.
"""

from __future__ import annotations

import pytest

from station.errors import SessionError, StationError
from station.loop.core import StationCore
from station.model.participant import SimulatedParticipant, draw_population
from station.model.plant import PointMass
from station.protocol.load import load_protocol
from station.session.commands import (
    Abort, AcceptFit, Pause, RepeatIndividualBlock, SkipBreak, StartBlock, TlxPairs,
    TlxRatings, Unpause)
from station.session.controller import StationController
from station.session.engine import SessionEngine
from station.session.view import Screen
from station.store.db import Store
from station.tlx import SCALES
from station.ui.console import console_actions, hint_markdown
from station.ui.console_status import status_words
from station.vocabulary import InputSource, SessionStatus, TrialOutcome


@pytest.fixture
def store(tmp_path):
    s = Store.open(tmp_path / "flow.db")
    yield s
    s.close()


def _run(c: StationController, command) -> None:
    """Run ``command`` as the worker does."""
    c._handlers[type(command)](command)
    c._publish()


def _refused(c: StationController, command) -> str:
    """Run ``command``, which the station must refuse; return the refusal."""
    with pytest.raises(StationError) as err:
        c._handlers[type(command)](command)
    c._publish()
    return str(err.value)


def _enabled(c: StationController) -> set[str]:
    return {name for name, state in console_actions(c.view).items() if state.enabled}


def _play_block(c: StationController, *, fail_first: bool) -> None:
    """The current block's pending trials by a simulated participant, stored; with
    ``fail_first`` the first one is stored as a timeout (what a slow participant gives)."""
    e = c.engine
    p = e.protocol
    traits = draw_population(1, 3)[0]
    block = e.current_block()
    for k, planned in enumerate(e.pending_trials(block)):
        setup = e.trial_setup(planned)
        plant = PointMass(p.plant.mass_kg, p.plant.damping_n_s_per_m)
        plant.place(setup.geom.start_x, setup.geom.start_y)
        person = SimulatedParticipant(traits, seed=1000 * block.ordinal + planned.ordinal,
                                      mass_kg=p.plant.mass_kg,
                                      damping_n_s_per_m=p.plant.damping_n_s_per_m)
        core = StationCore(plant, 1.0 / p.loop.rate_hz, [person],
                           record_every=p.loop.rate_hz // p.loop.recording_rate_hz)
        core.arm(setup)
        while (done := core.step()) is None:
            pass
        if fail_first and k == 0:
            done.outcome = TrialOutcome.TIMEOUT
        e.record_trial(planned, done, e.store.now())
    c.paused = False
    # the trial the loop had armed is not the one stored here (this test has no worker to
    # take its result): no lane waits for it
    c.live.unarm_lanes()
    c.live.continue_block()  # no trial left: the block ends, the break starts
    c._publish()


def _rate(c: StationController) -> None:
    """The participant's NASA-TLX (and, once, the 15 pairs), as the browser posts them."""
    assert c.view.screen is Screen.TLX
    _run(c, TlxRatings(ratings={s: 50 for s in SCALES}))
    if c.view.screen is Screen.PAIRS:
        _run(c, TlxPairs(choices=[(a, b, a) for a, b in c.view.session.pairs]))


@pytest.mark.slow
def test_every_state_has_a_way_on_and_a_short_individual_block_is_repeated(store, request):
    demo = load_protocol("demo")
    c = StationController(store, demo, protocols={"demo": demo})
    c._publish()
    assert _enabled(c) == {"create"}  # no session: create one (resume: none interrupted)

    c.engine = SessionEngine.create(store, demo, "P-FLOW", 11)
    c._adopt((InputSource.BROWSER,))  # the loop process, as Create starts it
    request.addfinalizer(c.loop.stop)
    c._publish()
    assert c.view.session.status == SessionStatus.REGISTERED
    assert c.view.screen is Screen.CONSENT and "abort" in _enabled(c)  # the participant answers
    c.engine.consent(True)
    c._publish()

    assert "start_block" in _enabled(c)  # consented
    _run(c, StartBlock())
    assert c.engine.status == SessionStatus.RUNNING
    assert _enabled(c) == {"pause", "abort"}

    _run(c, Pause())
    assert c.engine.status == SessionStatus.PAUSED
    assert status_words(c.view.session) == "paused: the operator paused the block"
    actions = console_actions(c.view)
    assert actions["unpause"].enabled and not actions["start_block"].enabled
    assert "Continue" in hint_markdown(actions, "block")  # why Start is off, beside it
    assert "Continue" in _refused(c, StartBlock())  # Start is no hidden Continue
    assert c.engine.status == SessionStatus.PAUSED
    _run(c, Unpause())
    assert c.engine.status == SessionStatus.RUNNING

    _play_block(c, fail_first=True)  # 8 of the 9 successes the fit needs
    assert c.engine.status == SessionStatus.BREAK
    assert {"extend_break", "skip_break"} <= _enabled(c)
    assert not console_actions(c.view)["start_block"].enabled  # the TLX comes first
    _run(c, SkipBreak())
    _rate(c)

    # the old dead end: no fit possible; the way on is to repeat the individual block
    s = c.view.session
    assert s.status == SessionStatus.BREAK and s.fit is None
    assert (s.fit_progress.have, s.fit_progress.need, s.fit_progress.short) == (8, 9, True)
    actions = console_actions(c.view)
    assert actions["repeat_block"].enabled and not actions["accept_fit"].enabled
    assert "needs 9" in actions["start_block"].reason and "has 8" in actions["start_block"].reason
    with pytest.raises(SessionError, match="needs 9 .* has 8"):
        c.engine.fit()
    assert c.engine.status == SessionStatus.BREAK  # a refused fit changes nothing
    assert "accepted fit" in _refused(c, StartBlock())
    assert c.engine.status == SessionStatus.BREAK

    _run(c, RepeatIndividualBlock())
    blocks = c.engine.blocks()
    assert [b.kind for b in blocks[:2]] == ["individual", "individual"]
    assert [b.ordinal for b in blocks] == list(range(len(demo.protocol.blocks) + 1))
    assert blocks[0].status == "completed" and blocks[1].status == "pending"
    assert "start_block" in _enabled(c)
    # resume-safe: a rebuilt engine plans the same new trials and maps every row
    again = SessionEngine.load(store, c.engine.session_id)
    assert again.trial_queue(blocks[1]) == c.engine.trial_queue(blocks[1])
    first = [p.condition.index for p in c.engine.trial_queue(blocks[0])]
    assert [p.condition.index for p in c.engine.trial_queue(blocks[1])] != first  # new shuffle
    assert [again.scheduled(b).block.kind for b in blocks] == [b.kind for b in blocks]

    _run(c, StartBlock())
    _play_block(c, fail_first=False)
    _rate(c)  # the fit follows the TLX: over both individual blocks
    s = c.view.session
    assert s.status == SessionStatus.FITTING and s.fit is not None and s.fit.accepted is None
    assert s.fit.n_trials >= 9
    assert {"accept_fit", "reject_fit", "repeat_block", "abort"} <= _enabled(c)
    _run(c, AcceptFit(accepted=True))
    assert c.view.session.fit.accepted and "accepted" in c.message
    assert "start_block" in _enabled(c) and not console_actions(c.view)["accept_fit"].enabled
    # after a resume (a new station on the same database) the Fit folder shows the fit
    resumed = StationController(store, demo, protocols={"demo": demo})
    resumed.engine = SessionEngine.load(store, c.engine.session_id)
    shown = resumed._stored_fit_view()
    assert shown is not None and shown.accepted and shown.fit_id == c.view.session.fit.fit_id

    _run(c, StartBlock())
    assert c.engine.current_block().kind in ("robot_follower", "robot_equal", "robot_leader")
    assert c.engine.status == SessionStatus.RUNNING
    _run(c, Abort())
    assert c.engine.status == SessionStatus.ABORTED and _enabled(c) == {"create"}
    from station.analysis import session_summary  # the results view takes both blocks

    summary = session_summary(store.path, c.engine.session_id)
    assert [b["kind"] for b in summary["blocks"]][:2] == ["individual", "individual"]
    from station.analysis.report import build_report  # and so does the report

    build_report([store.path], store.path.parent / "report", progress=lambda _m: None)
    assert (store.path.parent / "report" / "report.html").exists()

    # interrupted (and any ended session): resume or create
    other = SessionEngine.create(store, demo, "P-INT", 12)
    other.consent(True)
    other.mark_interrupted("test")
    c._refresh_interrupted()
    c._publish()
    assert _enabled(c) == {"create", "resume"}
    pauses = [e.detail["reason"] for e in store.events_of(c.engine.session_id)
              if e.kind == "session_paused"]
    assert pauses == ["operator"]


def test_a_declined_session_leaves_create(store):
    demo = load_protocol("demo")
    c = StationController(store, demo, protocols={"demo": demo})
    c.engine = SessionEngine.create(store, demo, "P-NO", 3)
    c.engine.consent(False)
    c._publish()
    assert c.view.session.status == SessionStatus.DECLINED and _enabled(c) == {"create"}


def test_the_fit_needs_three_trials_named_by_key(tmp_path):
    from conftest import protocol_file

    from station.cli import main

    text = (load_protocol("demo").text
            + "\n[fit]\nmin_successful_trials = 2\n")
    path = protocol_file(tmp_path, text, "few.toml")
    assert main(["protocol", "check", str(path)]) != 0


SHORT = """
name = "short"
title = "Short trials"
description = "Without a drag every trial times out fast."
participants_per_session = 1

[consent]
version = "s-1"
text = "Synthetic consent."

[task]
distances_m = [0.1]
widths_m = [0.02, 0.03]

[timing]
hold_at_start_s = 0.1
dwell_s = 0.05
reach_timeout_s = 0.3
return_timeout_s = 0.1
get_ready_s = 1.5

[break]
duration_s = 3.0
tlx = false

[tlx]
enabled = false

[[blocks]]
kind = "individual"
repeats = 1

[[blocks]]
kind = "individual"
repeats = 1
"""


@pytest.mark.slow
def test_get_ready_waits_for_the_page_and_the_break_counts_down_on_its_own(live_station):
    from conftest import wait_until

    from station.session.commands import Consent, Create, TaskShown

    st = live_station("short.toml", protocol_text=SHORT, port=None)
    c = st.controller
    c.post(Create(code="P-READY"))
    c.post(Consent(agreed=True))
    c.post(StartBlock())
    c.wait_idle()
    gr = c.view.session.get_ready
    assert gr is not None and gr.seconds == 1.5 and gr.left_s is None  # no page drew it yet
    assert c.view.screen is Screen.TASK and c.view.session.setup is not None
    assert st.store.count("trials") == 0
    c.post(TaskShown(client_id=7, rendered=True))
    c.wait_idle()
    assert 0 < c.view.session.get_ready.left_s <= 1.5
    started = [e for e in st.store.events_of(c.engine.session_id)
               if e.kind == "get_ready_started"]
    assert started[0].detail == {"seconds": 1.5, "client_id": 7, "page_rendered": True}
    # the first trial arms only when the get-ready is over
    wait_until(lambda: c.view.session.get_ready is None, 10, "the end of the get-ready")
    wait_until(lambda: c.view.session.status == SessionStatus.BREAK, 30, "the break")
    # nothing is posted now: the view still counts the break down, once a second or more
    seen = set()
    wait_until(lambda: seen.add(round(c.view.session.break_left_s or 0)) or len(seen) >= 3,
               6, "three different seconds of the break on the view")


@pytest.mark.slow
def test_serve_prints_the_interrupted_sessions_it_found(tmp_path):
    """`station serve` says at start-up which sessions it found unfinished (and marked
    interrupted), with their finished trials per block."""
    import os
    import signal
    import subprocess
    import sys

    from conftest import ROOT, wait_until

    db = tmp_path / "found.db"
    s = Store.open(db)
    engine = SessionEngine.create(s, load_protocol("demo"), "P-LEFT", 4)
    engine.consent(True)  # open: a station that stopped now leaves it unfinished
    s.close()
    proc = subprocess.Popen([sys.executable, "-m", "station", "serve", "--db", str(db),
                             "--port", "18770", "--udp-port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                            # Ctrl-C reaches it even when this test runs in a background job
                            # (which starts with SIGINT ignored, and Python keeps that)
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    lines: list[str] = []
    try:
        wait_until(lambda: lines.append(proc.stdout.readline()) or "URL:" in lines[-1], 60,
                   "the serve banner")
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(30)
    found = [line for line in lines if line.startswith("interrupted session 1 ")]
    assert found and "P-LEFT" in found[0] and "[0, 0, 0, 0]" in found[0], lines
