"""Console and participant lines that must be true (issue: "every console, participant and
report line true"): a dyad's two running blocks, whose last trial ended how, whose form or
page the session waits for, who paused it, no break after the end, no robot fit before one
exists, the Results folder of this session only (and after a restart the newest one), both
codes of a pair in the Data folder and the restart line.

The status texts are checked on views built by the controller's own pure functions; the
live parts run the real controller (its loop process, a real SQLite file).
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import pytest
from conftest import block_row, wait_until

from station.session.commands import (AssignPage, ClientDisconnected, Consent, Create,
                                      StartBlock, TaskShown)
from station.session.view import (GetReadyView, LastTrialView, SessionFacts, SlotView,
                                  StorageView, build_view, robot_model_view, slot_waiting_text)
from station.ui.console import OperatorPanel
from station.ui.console_status import status_markdown
from station.ui.data_panel import sessions_markdown
from station.vocabulary import SessionStatus

from test_dyad_live import small_dyad_text


def _condition(d, w):
    return SimpleNamespace(tag=SimpleNamespace(ordinal=0, condition=SimpleNamespace(
        distance_m=d, width_m=w, index_of_difficulty=1.58)))


def _slot(slot, **changes):
    base = dict(slot=slot, letter="AB"[slot], code=f"P-{'AB'[slot]}", input_source="browser",
                page=10 + slot, consent=True, lane=None, setup=None, n_done=0, n_total=0,
                screen="task")
    return SlotView(**{**base, **changes})


def _facts(**changes) -> SessionFacts:
    blocks = [block_row(ordinal=0, kind="individual", status="running", n_trials_planned=9),
              block_row(ordinal=1, kind="individual", status="running", n_trials_planned=9),
              block_row(ordinal=2, kind="dyad", status="pending", n_trials_planned=9)]
    facts = SessionFacts(
        session_id=4, code="P-A", protocol_name="dyad_obstacle", status=SessionStatus.RUNNING,
        block_order=["individual", "dyad"], consent_text="", blocks=blocks,
        current_block=block_row(ordinal=0, kind="individual", show_partner_plan=0),
        current_n_total=9, current_outcomes={"success": 3}, setup=_condition(0.15, 0.02),
        plan_path=None, tlx_due=False, pair_order=None, ratings_given=False,
        break_ends_at=None, fit=None, last_trial=None, paused=False, robot_blocks=False,
        slots=(_slot(0, lane=0, block_ordinal=0, n_done=3, n_total=9,
                     outcomes={"success": 3}, setup=_condition(0.15, 0.02),
                     last_trial=LastTrialView(2, "success", 0.812, 0)),
               _slot(1, lane=1, block_ordinal=1, n_done=2, n_total=9,
                     outcomes={"success": 1, "timeout": 1}, setup=_condition(0.05, 0.03),
                     last_trial=LastTrialView(1, "timeout", None, 0))))
    return dataclasses.replace(facts, **changes)


def _status(facts, now=100.0) -> str:
    view = build_view(version=1, message="", now=now, input_source="browser",
                      loop_scheduling=None, storage=StorageView(), storage_message="",
                      device_status=None, interrupted=(), session=facts)
    return status_markdown(view, None)


def test_a_dyads_status_shows_both_blocks_and_whose_last_trial_ended_how():
    text = _status(_facts())
    assert ("**A**: block 1 trial **4 of 9** (outcomes: success 3) | **B**: block 2 trial "
            "**3 of 9** (outcomes: success 1, timeout 1)") in text
    assert ("Condition: A distance 15 cm, width 2 cm, ID 1.58 bit | B distance 5 cm, width "
            "3 cm, ID 1.58 bit") in text
    assert ("Last trial: A trial 3 success, MT 0.812 s, missed deadlines 0 | B trial 2 "
            "timeout, MT –, missed deadlines 0") in text
    assert "Block 1 `individual`: trial" not in text  # not A's block as if it were the set's
    # the coupled block: both on the one point, one line for the pair
    both = _slot(0, lane=0, block_ordinal=2, n_done=1, n_total=9, outcomes={"collision": 1})
    coupled = _status(_facts(slots=(both, dataclasses.replace(both, slot=1, letter="B"))))
    assert "**A and B**: block 3 trial **2 of 9** (outcomes: collision 1)" in coupled
    # in the break each participant's last trial is still named (no lane any more)
    resting = tuple(dataclasses.replace(x, lane=None) for x in _facts().slots)
    text = _status(_facts(status=SessionStatus.BREAK, slots=resting,
                          last_trial=resting[1].last_trial))
    assert ("Last trial: A trial 3 success, MT 0.812 s, missed deadlines 0 | B trial 2 "
            "timeout, MT –, missed deadlines 0") in text
    one = LastTrialView(0, "collision", 1.2, 0)  # a coupled trial is both participants'
    pair = tuple(dataclasses.replace(x, last_trial=one) for x in resting)
    assert "Last trial: A and B trial 1 collision, MT 1.200 s" in _status(_facts(
        status=SessionStatus.BREAK, slots=pair))


def test_the_status_names_whose_form_and_whose_page_the_session_waits_for():
    text = _status(_facts(status=SessionStatus.BREAK, tlx_due=True, break_ends_at=None,
                          slots=(_slot(0), _slot(1, tlx_due=True))))
    assert "NASA-TLX: **waiting for B**" in text and "the participant" not in text
    paused = _status(_facts(status=SessionStatus.PAUSED, paused=True,
                            pause_reason="participant_disconnected", paused_for="B"))
    assert "**paused: participant B's page disconnected**" in paused
    ready = _facts(get_ready_s=3.0, get_ready_pages=(("B",), ()))
    assert "Get ready: **waiting for B's page to draw the task**" in _status(ready)
    counting = _facts(get_ready_s=3.0, get_ready_ends_at=102.0, get_ready_pages=((), ("A",)))
    text = _status(counting)
    assert "Get ready: **2 s** until the first trial" in text
    assert "**A's page did not confirm that it drew the task**" in text


def test_the_waiting_partner_is_told_why():
    kw = dict(consent=True, in_block=False, other_in_block=False)
    assert "participant B is rating their workload" in slot_waiting_text(
        SessionStatus.BREAK, "A", "B", other_tlx_due=True, **kw)
    assert "Participant B's screen has to reconnect" in slot_waiting_text(
        SessionStatus.PAUSED, "A", "B", other_page_lost=True, **kw)
    assert "operator is preparing" in slot_waiting_text(SessionStatus.BREAK, "A", "B", **kw)


def test_no_break_countdown_once_the_session_completed():
    done = _facts(status=SessionStatus.COMPLETED, break_ends_at=102.0, slots=())
    assert "Break:" not in _status(done)
    assert "Break: **0:02** left" in _status(dataclasses.replace(
        done, status=SessionStatus.BREAK))


def test_no_robot_fit_is_named_before_one_exists():
    block = block_row(kind="robot_equal", fit_id=None)
    view = robot_model_view(block, None, "P07")
    assert view.sentence == "The robot will use P07's own fit once one is accepted (none yet)."
    assert robot_model_view(block, None, "P07", 5).sentence == \
        "The robot uses P07's own fit (fit 5)."


def _dyad_db(tmp_path):
    from test_dyad_report_live import simulated_dyad_db

    return simulated_dyad_db(tmp_path)


def test_results_folder_shows_this_session_only_and_the_newest_after_a_restart(tmp_path):
    db = _dyad_db(tmp_path)
    panel = SimpleNamespace(results_md=SimpleNamespace(content=""), _results_for=(),
                            db_path=db)
    OperatorPanel._show_results(panel, None)  # a restart: no session in this run
    assert panel.results_md.content.startswith("**Results of session 1** (completed)")
    running = SimpleNamespace(id=2, status=SessionStatus.RUNNING)
    OperatorPanel._show_results(panel, running)
    assert panel.results_md.content == "Session 2's results appear here when it ends."


def test_data_folder_and_restart_line_name_both_codes_of_a_pair(tmp_path):
    from station.store.db import Store

    db = _dyad_db(tmp_path)
    with Store.open(db) as store:
        rows = store.session_purposes()
        pid = store.create_participant("P-SOLO")
        sid = store.create_session(pid, "demo", "text", ["individual"], 1,
                                   input_source="browser")
        store.set_session_status(sid, SessionStatus.INTERRUPTED)
        a, b = store.create_participant("P-PA"), store.create_participant("P-PB")
        pair = store.create_session(a, "dyad_sim", "text", ["individual"], 1,
                                    input_source="browser", second_participant_id=b)
        store.set_session_status(pair, SessionStatus.INTERRUPTED)
        codes = [r.codes for r in store.sessions_with_status(SessionStatus.INTERRUPTED)]
    assert "| 1 | SIM-3-001 + SIM-3-002 | study | completed |" in sessions_markdown(rows, {})
    assert codes == ["P-SOLO", "P-PA + P-PB"]


def test_the_controllers_interrupted_list_names_both_participants(tmp_path):
    from station.protocol.load import load_protocol
    from station.session.controller import StationController
    from station.store.db import Store

    from conftest import protocol_file

    loaded = load_protocol(protocol_file(tmp_path, small_dyad_text(), "dyad_live.toml"))
    store = Store.open(tmp_path / "s.db")
    c = StationController(store, loaded, protocols={loaded.name: loaded}, udp_port=0)
    c.start()
    try:
        c.post(Create(code="RA", second_code="RB", protocol="dyad_live",
                      input_source="simulated", second_input_source="simulated"))
        wait_until(lambda: c.view.session is not None
                   and c.view.session.status == SessionStatus.CONSENTED, 30, "consent")
    finally:
        c.stop()
    again = StationController(store, loaded, protocols={loaded.name: loaded}, udp_port=0)
    again.start()
    try:
        assert [r.code for r in again.interrupted] == ["RA + RB"]
    finally:
        again.stop()
        store.close()


@pytest.mark.slow
def test_a_dyads_get_ready_pause_and_partner_lines_live(live_station):
    """Two browser participants (pages given by id, no browser): one get_ready_started per
    screen with its page's answer; the operator told whose page it waits for and whose did
    not render; a dropped page named in the status and in session_paused; the partner's
    page told why it waits."""
    st = live_station("dyad_live.toml",
                      protocol_text=small_dyad_text().replace("get_ready_s = 0.5",
                                                              "get_ready_s = 1.0"), port=None)
    c = st.controller
    c.post(Create(code="WA", second_code="WB", protocol="dyad_live", input_source="browser",
                  second_input_source="browser"))
    wait_until(lambda: c.view.session is not None, 30, "the session")
    for slot, page in ((0, 21), (1, 22)):
        c.post(AssignPage(slot=slot, client_id=page))
        c.post(Consent(agreed=True, slot=slot))
    wait_until(lambda: c.view.session.status == SessionStatus.CONSENTED, 30, "consent")
    c.post(StartBlock())
    c.post(TaskShown(client_id=21, rendered=True))
    c.wait_idle()
    assert c.view.session.get_ready == GetReadyView(1.0, None, ("B",), ())
    assert "waiting for B's page to draw the task" in status_markdown(c.view, None)
    c.post(TaskShown(client_id=22, rendered=False))
    c.wait_idle()
    assert c.view.session.get_ready.not_rendered == ("B",)
    events = [e.detail for e in st.store.events_of(c.view.session.id)
              if e.kind == "get_ready_started"]
    assert sorted((e["participant"], e["client_id"], e["page_rendered"]) for e in events) == [
        ("A", 21, True), ("B", 22, False)]
    wait_until(lambda: c.view.session.get_ready is None, 30, "the end of the get-ready")
    c.post(ClientDisconnected(client_id=22, role="participant"))
    wait_until(lambda: c.view.session.status == SessionStatus.PAUSED, 30, "the pause")
    assert "paused: participant B's page disconnected" in status_markdown(c.view, None)
    paused = [e.detail for e in st.store.events_of(c.view.session.id)
              if e.kind == "session_paused"]
    assert paused[-1]["participant"] == "B" and paused[-1]["client_id"] == 22
    assert "Participant B's screen has to reconnect" in c.view.session.slots[0].waiting_text
    c.post(AssignPage(slot=1, client_id=23))
    c.wait_idle()
    assert "reconnect" not in c.view.session.slots[0].waiting_text


def test_start_next_block_names_whose_nasa_tlx_it_waits_for():
    from station.session.actions import actions

    def start_reason(facts) -> str:
        view = build_view(version=1, message="", now=100.0, input_source="browser",
                          loop_scheduling=None, storage=StorageView(), storage_message="",
                          device_status=None, interrupted=(), session=facts)
        state = actions(view)["start_block"]
        assert not state.enabled
        return state.reason

    slots = _facts().slots
    one_due = (dataclasses.replace(slots[0], tlx_due=False),
               dataclasses.replace(slots[1], tlx_due=True))
    facts = _facts(status=SessionStatus.BREAK, tlx_due=True, slots=one_due)
    assert start_reason(facts) == "waiting for B's NASA-TLX"
    both_due = tuple(dataclasses.replace(x, tlx_due=True) for x in slots)
    assert start_reason(_facts(status=SessionStatus.BREAK, tlx_due=True, slots=both_due)) == \
        "waiting for the NASA-TLX of A and B"
    assert start_reason(_facts(status=SessionStatus.BREAK, tlx_due=True, slots=())) == \
        "waiting for the participant's NASA-TLX"
