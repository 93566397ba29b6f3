"""The console and `station ctl` share one copy of the rules, and the console shows what a
ctl command did as if it had been clicked (a real viser server, a websocket client that
logs in as the operator, the control socket of the same station)."""

from __future__ import annotations

import time

from conftest import LiveStation, wait_until
from test_security import RawClient, _log_in

from station.session.actions import actions
from station.session.commands import Create
from station.session.view import InterruptedSessionView, StationView
from station.ui import ctl_client
from station.ui.console import console_actions
from station.ui.ctl import CtlServer


def _disabled(client: RawClient, uuid: str) -> bool:
    """The element's disabled state as the page has it (its creation, then updates)."""
    state = False
    for m in list(client.messages):
        if m.get("uuid") != uuid:
            continue
        if isinstance(m.get("props"), dict) and "disabled" in m["props"]:
            state = bool(m["props"]["disabled"])
        if m["type"] == "GuiUpdateMessage" and "disabled" in m.get("updates", {}):
            state = bool(m["updates"]["disabled"])
    return state


def test_resume_needs_a_selected_session_in_the_rules():
    view = StationView(interrupted=(InterruptedSessionView(3, "P-X", "demo", None, (2,)),))
    assert actions(view, resume_selected=False)["resume"].enabled is False
    assert actions(view, resume_selected=False)["resume"].reason == \
        "choose a session under Interrupted first"
    assert actions(view)["resume"].enabled and actions(view)["create"].enabled
    assert console_actions(view, False) == actions(view, resume_selected=False)
    assert not actions(StationView(), resume_selected=True)["resume"].enabled  # none at all


def test_the_console_resume_button_and_a_ctl_command_as_if_clicked(tmp_path):
    first = LiveStation(tmp_path / "st.db", "demo", port=None)
    first.controller.post(Create(code="P-OLD", protocol="demo", input_source="simulated"))
    first.controller.wait_idle(30)
    first.close()  # the open session is marked interrupted
    st = LiveStation(tmp_path / "st.db", "demo", port=18_833)
    ctl = CtlServer(st.controller, st.db, st.app.request_shutdown)
    ctl.start()
    operator = RawClient(st.app.url)
    try:
        _log_in(operator, st.app.token)
        resume = operator.wait_for("Resume selected session")
        # the console's first refresh (after the 3D view is built: seconds under load)
        wait_until(lambda: "interrupted: session 1" in operator.everything() or
                   "session 1: finished trials per block" in operator.everything(), 60,
                   "the console's first refresh")
        time.sleep(0.5)  # a few refreshes more
        assert _disabled(operator, resume)  # "(none)" is selected
        choice = operator.wait_for("Interrupted")
        operator.send({"type": "GuiUpdateMessage", "uuid": choice,
                       "updates": {"value": "session 1 (P-OLD, demo)"}})
        wait_until(lambda: not _disabled(operator, resume), 10, "Resume enabled")
        operator.send({"type": "GuiUpdateMessage", "uuid": choice,
                       "updates": {"value": "(none)"}})
        wait_until(lambda: _disabled(operator, resume), 10, "Resume disabled again")
        # a ctl command: the console shows it as if its button had been clicked
        reply = ctl_client.send(st.db, {"command": "create", "args": {
            "code": "P-NEW", "input": "simulated", "purpose": "test"}})
        assert reply["ok"], reply
        wait_until(lambda: "participant **P-NEW**" in operator.everything(), 10,
                   "the new session in the console's status")
        create = operator.elements()["Create session"]
        wait_until(lambda: _disabled(operator, create), 10, "Create disabled")
        reply = ctl_client.send(st.db, {"command": "create", "args": {"input": "browser"}})
        assert not reply["ok"] and reply["line"] == \
            "session 2 is open; finish or abort it first"  # the console's reason beside it
        assert "session 2 is open; finish or abort it first" in operator.everything()
    finally:
        operator.close()
        ctl.close()
        st.close()


def test_ctl_in_a_two_participant_session(tmp_path):
    """assign and consent --on-paper per participant, through the control socket's handler
    (the same code the socket runs), with the controller's state checked after each."""
    st = LiveStation(tmp_path / "d.db", "dyad_obstacle", port=None)
    ctl = CtlServer(st.controller, st.db, lambda: None)
    try:
        def run(command, **args):
            return ctl.handle({"command": command, "args": args}, uid=0)

        r = run("create", code="P-A", input="browser", code_b="P-B", input_b="simulated")
        assert r["ok"], r
        assert run("assign", screen="7", slot="A")["ok"]
        assert st.controller.pages == {0: 7}
        r = run("assign", screen="seven", slot="B")
        assert not r["ok"] and r["line"] == ("SCREEN is the number a participant page shows "
                                             "(or none), not 'seven'")
        r = run("consent", on_paper=True, participant="B")  # simulated: agreed already
        assert not r["ok"] and r["line"] == "participant B has answered the consent form already"
        r = run("consent", on_paper=True, participant="A")
        assert r["ok"] and "participant A's signed paper consent form is recorded" in r["line"]
        data = run("status")["data"]
        assert data["session"]["status"] == "consented"
        assert [(p["letter"], p["screen"], p["consent"]) for p in
                data["session"]["participants"]] == [("A", 7, True), ("B", None, True)]
        methods = {c.participant_id: c.method for c in st.store.consents_of(1)}
        assert sorted(methods.values()) == ["paper", "screen"]
    finally:
        st.close()
