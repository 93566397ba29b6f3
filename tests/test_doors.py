"""The station's doors, probed with raw websocket clients speaking viser's protocol
(``RawClient``: no browser, so a client can send what no station page would):

* viser's share tunnel (``ShareUrlRequest``) and every other client-to-server message the
  station does not use are dropped before viser sees them, with one ``security`` event
  per connection (the station runs in a network namespace with only loopback, so nothing
  could leave the machine even if the tunnel were reached);
* a websocket handshake from a foreign ``Origin`` gets HTTP 403;
* the login lockout is per page: a page's wrong tokens never delay another page; a locked
  page counts down;
* a page's wrong tokens add at most one ``operator_login_failed`` row per lock window.
"""

from __future__ import annotations

import json
import shutil
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
import viser
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from conftest import ROOT, wait_until
from station.cli import main
from station.ui.app import StationApp
from station.ui.guard import ALLOWED_MESSAGES, station_origins
from test_security import RawClient, _log_in

PROBE = Path(__file__).with_name("share_probe.py")


def _events(db: Path, kind: str) -> list[dict]:
    conn = sqlite3.connect(db)
    try:
        return [json.loads(d) for (d,) in conn.execute(
            "SELECT detail FROM events WHERE kind = ? ORDER BY id", (kind,))]
    finally:
        conn.close()


def _n_events(db: Path) -> int:
    conn = sqlite3.connect(db)
    try:
        return conn.execute("SELECT COUNT(*) FROM events").fetchone()[0]
    finally:
        conn.close()


@pytest.fixture
def station(live_station):
    st = live_station("demo", port=18_790)
    clients: list[RawClient] = []

    def new_client() -> RawClient:
        client = RawClient(st.app.url)
        clients.append(client)
        return client

    yield st, new_client
    for client in clients:
        client.close()


def _namespace_works() -> bool:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    probe = subprocess.run(["unshare", "-n", "sh", "-c", "ip link set lo up"],
                           capture_output=True, timeout=30)
    return probe.returncode == 0


@pytest.mark.slow
def test_the_share_request_never_reaches_viser_s_tunnel_code(tmp_path):
    if not _namespace_works():
        pytest.skip("needs `unshare -n` (a network namespace with only loopback)")
    db = tmp_path / "probe.db"
    run = subprocess.run(
        ["unshare", "-n", "sh", "-c", f'ip link set lo up && exec "{sys.executable}" '
                                      f'"{PROBE}" "{db}"'],
        capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert run.returncode == 0, run.stderr[-3000:]
    result = json.loads(next(line for line in run.stdout.splitlines()
                             if line.startswith('{"calls"')))
    assert "Share URL requested" not in run.stdout + run.stderr
    assert result["calls"] == []  # neither request_share_url nor ViserTunnel ran
    # the login sent after the refused messages went through: they were read, and dropped
    assert result["logged_in"]
    # one security event for the connection, naming the first refused message
    assert [(e["client_id"], e["refused"]) for e in result["security"]] == \
        [(0, "ShareUrlRequest")]


def test_unused_messages_are_dropped_with_one_security_event_per_connection(station):
    st, new_client = station
    a, b = new_client(), new_client()
    a.wait_for("Log in as operator")
    b.wait_for("Log in as operator")
    token_uuid = a.wait_for("Token")
    # a form submit and a button hold on the login's own elements, a command, an upload:
    # none of them is obeyed; then the same text update viser does obey
    for message in ({"type": "GuiFormSubmitMessage", "uuid": token_uuid},
                    {"type": "GuiButtonHoldMessage", "uuid": a.wait_for("Log in as operator"),
                     "frequency": 10.0},
                    {"type": "CommandTriggerMessage", "uuid": "nothing"},
                    {"type": "ShareUrlDisconnect"}):
        a.send(message)
    b.send({"type": "ShareUrlRequest"})
    _log_in(a, st.app.token)
    a.wait_for("Create session")
    st.controller.wait_idle()
    security = wait_until(lambda: len(_events(st.db, "security")) >= 2 and
                          _events(st.db, "security"), 10, "the security events")
    time.sleep(0.3)
    st.controller.wait_idle()
    security = _events(st.db, "security")
    by_client = {e["client_id"]: e["refused"] for e in security}
    assert len(security) == 2 and set(by_client.values()) == {"GuiFormSubmitMessage",
                                                               "ShareUrlRequest"}
    assert all(e["address"] == "127.0.0.1" for e in security)
    assert st.app.guard.refused_messages[min(by_client)] == 4
    assert {m.__name__ for m in ALLOWED_MESSAGES} == {
        "ViewerCameraMessage", "GuiUpdateMessage", "SceneNodeDragMessage",
        "GetRenderResponseMessage"}


def _handshake(url: str, origin: str | None):
    kwargs = {} if origin is None else {"origin": origin}
    return connect(url.replace("http://", "ws://"), subprotocols=[f"viser-v{viser.__version__}"],
                   open_timeout=10, **kwargs)


def test_a_foreign_origin_gets_403_before_anything_is_sent(station):
    st, _new_client = station
    port = st.app.port
    for origin in ("http://evil.example.com", f"http://evil.example.com:{port}",
                   "null", f"http://127.0.0.1:{port + 1}", f"https://127.0.0.1:{port}"):
        with pytest.raises(InvalidStatus) as refused:
            _handshake(st.app.url, origin)
        assert refused.value.response.status_code == 403, origin
    for origin in (f"http://127.0.0.1:{port}", f"http://localhost:{port}",
                   f"http://[::1]:{port}", f"HTTP://LOCALHOST:{port}", None):
        _handshake(st.app.url, origin).close()
    refusals = wait_until(lambda: len(_events(st.db, "security")) >= 5 and
                          _events(st.db, "security"), 10, "the refusals")
    assert {e["origin"] for e in refusals} == {
        "http://evil.example.com", f"http://evil.example.com:{port}", "null",
        f"http://127.0.0.1:{port + 1}", f"https://127.0.0.1:{port}"}
    # a second refusal of the same origin adds no row
    with pytest.raises(InvalidStatus):
        _handshake(st.app.url, "http://evil.example.com")
    time.sleep(0.3)
    st.controller.wait_idle()
    assert len(_events(st.db, "security")) == 5
    # the page itself (plain HTTP) is still served to anyone who asks
    import urllib.request

    with urllib.request.urlopen(st.app.url + "/", timeout=10) as r:
        assert r.status == 200


def test_allow_origin_admits_a_named_origin(live_station):
    st = live_station("demo", port=None)
    app = StationApp(st.controller, st.db, host="127.0.0.1", port=18_795,
                     allow_origins=("https://lab.example.org",))
    app.start()
    try:
        _handshake(app.url, "https://lab.example.org").close()
        _handshake(app.url, "https://lab.example.org:443").close()
        with pytest.raises(InvalidStatus):
            _handshake(app.url, "https://lab.example.org:8443")
    finally:
        app.stop()


def test_station_origins_follow_the_bound_address():
    loop = station_origins("127.0.0.1", 8081)
    assert loop == {"http://127.0.0.1:8081", "http://localhost:8081", "http://[::1]:8081"}
    assert station_origins("192.0.2.7", 80) == {"http://192.0.2.7:80"}
    wild = station_origins("0.0.0.0", 8080)
    assert "http://localhost:8080" in wild and "http://0.0.0.0:8080" in wild
    import socket

    assert f"http://{socket.gethostname().lower()}:8080" in wild
    with pytest.raises(ValueError, match="--allow-origin 'lab.example.org'"):
        station_origins("127.0.0.1", 8080, ["lab.example.org"])


def test_a_bad_allow_origin_is_one_line(tmp_path, capsys):
    code = main(["serve", "--db", str(tmp_path / "a.db"), "--protocol", "demo",
                 "--udp-port", "0", "--allow-origin", "not an origin"])
    err = capsys.readouterr().err
    assert code != 0 and err.count("\n") == 1 and "--allow-origin" in err
    assert not (tmp_path / "a.db").exists()


def test_a_page_s_wrong_tokens_never_delay_another_page(station):
    st, new_client = station
    st.app.throttle.lockout_s = 3.0  # the countdown below takes seconds, not a minute
    a, b = new_client(), new_client()
    for attempt in range(6):
        _log_in(a, f"wrong-{attempt}")
        time.sleep(0.25)
    wait_until(lambda: "Too many wrong tokens. Try again in" in a.everything(), 10,
               "page A's lockout")
    started = time.monotonic()
    _log_in(b, st.app.token)
    b.wait_for("Create session")
    assert time.monotonic() - started < 5.0  # at once (the sends take ~0.3 s)
    assert [x.role for x in st.app.clients.values()].count("operator") == 1
    # page A counts down while it waits (it used to freeze at its first number), then
    # says it may try again
    for text in ("Try again in 2 s", "Try again in 1 s", "You may try again now."):
        wait_until(lambda: text in a.everything(), 10, repr(text))
    assert not {"Create session"} & set(a.elements())


def test_36_wrong_tries_add_at_most_a_handful_of_rows(station):
    st, new_client = station
    page = new_client()
    page.wait_for("Token")
    st.controller.wait_idle()
    before = _n_events(st.db)
    for attempt in range(36):
        _log_in(page, f"wrong-{attempt}")
    wait_until(lambda: _events(st.db, "operator_login_failed"), 20, "the lockout's row")
    page.close()
    wait_until(lambda: len(_events(st.db, "operator_login_failed")) >= 2, 20,
               "the last report")
    wait_until(lambda: _events(st.db, "client_disconnected"), 20, "the disconnect")
    st.controller.wait_idle()
    added = _n_events(st.db) - before
    failed = _events(st.db, "operator_login_failed")
    assert added <= 4, added  # the lockout's row, the last report, the disconnect
    # nothing is lost from the count: 5 wrong tokens locked the page, 31 clicks were refused
    assert sum(f["count"] + f["refused_while_locked"] for f in failed) == 36
    assert failed[0]["count"] == 5 and failed[0]["locked_s"] > 0


def _consents(db: Path) -> list[tuple]:
    conn = sqlite3.connect(db)
    try:
        return conn.execute("SELECT participant_id, agreed FROM consents").fetchall()
    finally:
        conn.close()


def test_a_second_page_cannot_answer_consent(station):
    from station.session.commands import Consent, Create

    st, new_client = station
    first, second = new_client(), new_client()
    first.wait_for("Log in as operator")
    second.wait_for("Log in as operator")
    first_id, second_id = sorted(st.app.clients)  # the first page connected first
    st.controller.post(Create(code="ONE-PAGE-1", input_source="browser", seed=3))
    agree = first.wait_for("I agree")
    wait_until(lambda: f"Screen {second_id}, not assigned" in second.everything(), 10,
               "the second page's 'not assigned'")
    assert st.controller.view.session.page == first_id
    assert "I agree" not in second.elements() and "I do not agree" not in second.elements()
    # the second page clicks the first page's button (its id learnt elsewhere): nothing
    second.click(agree)
    time.sleep(0.5)
    st.controller.wait_idle()
    assert _consents(st.db) == []
    # an answer that names the second page is refused and logged, nothing recorded
    st.controller.post(Consent(agreed=False, client_id=second_id))
    st.controller.wait_idle()
    assert _consents(st.db) == []
    refused = _events(st.db, "answer_refused")
    assert refused == [{"answer": "consent", "client_id": second_id, "screen": first_id}]
    assert "not the participant's screen" in st.controller.view.message
    # the participant's own page answers
    first.click(agree)
    wait_until(lambda: _consents(st.db), 10, "the participant's consent")
    assert [agreed for _, agreed in _consents(st.db)] == [1]
    assigned = _events(st.db, "page_assigned")
    assert assigned == [{"slot": 0, "letter": "A", "client_id": first_id, "auto": True}]


def test_the_operator_picks_another_screen_and_a_vanished_screen_is_replaced(station):
    from station.session.commands import AssignPage, Create

    st, new_client = station
    first, second = new_client(), new_client()
    first.wait_for("Log in as operator")
    second.wait_for("Log in as operator")
    first_id, second_id = sorted(st.app.clients)
    st.controller.post(Create(code="ONE-PAGE-2", input_source="browser", seed=4))
    first.wait_for("I agree")
    st.controller.post(AssignPage(slot=0, client_id=second_id))  # the operator's choice
    second.wait_for("I agree")
    wait_until(lambda: f"Screen {first_id}, not assigned" in first.everything(), 10,
               "the first page's 'not assigned'")
    st.controller.wait_idle()
    assert st.controller.view.session.page == second_id
    # the participant's screen goes away: the remaining page becomes the screen
    second.close()
    wait_until(lambda: st.controller.view.session.page == first_id, 15, "the first page again")
    first.wait_for("I agree")
