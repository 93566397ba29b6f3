"""One open session is one :class:`~station.session.live.LiveSession`, made by Create or
Resume: nothing of the last session (its loop, its pages, its last trial) reaches the
next one; and the console's storage button follows the actions, not a rule of its own."""

from __future__ import annotations

from conftest import wait_until

from station.session.actions import actions
from station.session.commands import Abort, AssignPage, Create
from station.session.view import SessionView, StationView, StorageView
from station.vocabulary import SessionStatus


def _session(status: str) -> SessionView:
    return SessionView(id=1, code="P-LIVE", protocol="demo", status=status,
                       block_order=("individual",), consent_text="", blocks=(),
                       current_block=None, trial=None, setup=None, plan_path=None,
                       tlx_due=False, pairs=None, ratings_given=False, break_left_s=None,
                       fit=None, last_trial=None, paused=False)


def test_retry_storage_is_offered_exactly_while_trials_are_kept():
    ok = StationView(storage=StorageView(ok=True, unsaved_trials=0, error=None))
    failing = StationView(storage=StorageView(ok=False, unsaved_trials=2, error="disk full"),
                          session=_session(SessionStatus.PAUSED))
    assert not actions(ok)["retry_storage"].enabled
    assert actions(ok)["retry_storage"].reason == "no unsaved trials: recording works"
    assert actions(failing)["retry_storage"].enabled
    assert not actions(failing)["create"].enabled  # and nothing new starts meanwhile


def test_a_session_is_open_until_it_ends():
    assert _session(SessionStatus.RUNNING).is_open and _session(SessionStatus.INTERRUPTED).is_open
    assert not any(_session(s).is_open for s in (SessionStatus.COMPLETED,
                                                 SessionStatus.ABORTED,
                                                 SessionStatus.DECLINED))


def test_each_session_is_a_new_live_session(live_station):
    st = live_station(port=None)
    c = st.controller
    c.post(Create(code="P-ONE", input_source="browser"))
    c.wait_idle(60)
    first = c.live
    assert first is not None and first.loop is not None and c.view.session.code == "P-ONE"
    c.post(AssignPage(slot=0, client_id=7))
    c.wait_idle(30)
    assert c.pages == {0: 7} and c.view.session.page == 7
    c.post(Abort(reason="operator"))
    c.wait_idle(30)
    assert c.view.session.status == SessionStatus.ABORTED and c.live is first
    c.post(Create(code="P-TWO", input_source="browser"))
    c.wait_idle(60)
    second = c.live
    assert second is not first and first.loop is None  # the old loop process is stopped
    assert second.loop is not None and c.loop is second.loop
    wait_until(lambda: c.view.session is not None and c.view.session.code == "P-TWO", 10,
               "the new session's view")
    s = c.view.session
    # the screen, the lanes, the last trial and the fit are the new session's (none yet)
    assert c.pages == {} and s.page is None and s.last_trial is None and s.fit is None
    assert c.lanes == [] and s.status == SessionStatus.REGISTERED
