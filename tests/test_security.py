"""Security checks of the station: token, bind address, what each client can see and do.

The client-side checks talk to a real :class:`~station.ui.app.StationApp` (viser server,
controller, store) over its websocket with a minimal Python client (``RawClient``) that
speaks viser's wire format: it receives exactly what a browser on that connection would
receive, and can send what a browser could send, including messages a normal page never
sends (clicks on element ids it was never given). So the checks hold for any client, not
only for the station's own page:

* a client that has not given the token receives no operator element, and its clicks on
  the operator's element ids (learnt from another connection) do nothing;
* wrong tokens are refused and lock the client out; only the right token opens the console;
* a participant client never receives participant codes, other sessions' data or files;
* the HTTP side serves neither the database nor the token file;
* the token file is owner-only (0600), a readable one is refused; the default bind is
  127.0.0.1 (TCP and the UDP device port), with a warning for any other address;
* ``station export --anonymize`` leaves out participant codes and consent/protocol texts.
"""

from __future__ import annotations

import os
import socket
import stat
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import msgspec
import pytest
import viser
import zstandard
from websockets.sync.client import connect
from conftest import wait_until

from station.cli import build_parser, main
from station.loop.udp_input import UdpForceInput
from station.protocol.load import load_protocol
from station.session.commands import Abort, Consent, Create
from station.session.controller import StationController
from station.session.engine import SessionEngine
from station.store.db import Store
from store_fixtures import CONSENT_TEXT, populate
from station.ui import app as app_module
from station.ui.app import StationApp
from station.ui.auth import TokenFileError, load_or_create_token, token_path

CONSOLE_LABELS = ("Create session", "Resume selected session", "Start next block",
                  "Pause (aborts the running trial)", "Continue", "Abort session",
                  "End break now", "Accept fit, allow robot blocks", "Download database",
                  "Download export (CSV, zip)", "Shut down the station")
CAMERA = {"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0],
          "position": [0.0, 0.0, 1.0], "fov": 1.0, "near": 0.01, "far": 100.0,
          "image_height": 800, "image_width": 1280, "look_at": [0.0, 0.0, 0.0],
          "up_direction": [0.0, 1.0, 0.0]}


class RawClient:
    """A viser websocket client without a browser: records every message it receives."""

    def __init__(self, url: str):
        self.ws = connect(url.replace("http://", "ws://"), max_size=None,
                          subprotocols=[f"viser-v{viser.__version__}"])
        self.messages: list[dict] = []
        self._zstd = zstandard.ZstdDecompressor()
        self._thread = threading.Thread(target=self._receive, daemon=True)
        self._thread.start()
        self.send(CAMERA)  # viser counts a client as connected after its first camera

    def _receive(self) -> None:
        try:
            while True:
                raw = self.ws.recv()
                size, packed = (int.from_bytes(raw[i:i + 8], "little") for i in (0, 8))
                inner = self._zstd.decompress(raw[16:16 + packed], max_output_size=size)
                self.messages.extend(msgspec.msgpack.decode(inner)["messages"])
        except Exception:  # noqa: BLE001 - the connection closed
            return

    def send(self, message: dict) -> None:
        self.ws.send(msgspec.msgpack.encode(message))

    def click(self, uuid: str) -> None:
        self.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": True}})

    def type_text(self, uuid: str, text: str) -> None:
        self.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": text}})

    def elements(self, kind: str = "") -> dict[str, str]:
        """label -> uuid of the GUI elements created on this client (latest wins)."""
        removed = {m["uuid"] for m in self.messages if m["type"] == "GuiRemoveMessage"}
        return {m["props"]["label"]: m["uuid"] for m in self.messages
                if m["type"].startswith("Gui" + kind) and m["type"].endswith("Message")
                and isinstance(m.get("props"), dict) and "label" in m["props"]
                and m["uuid"] not in removed}

    def everything(self) -> str:
        """All received content as one string (for searching)."""
        return repr(self.messages)

    def wait_for(self, label: str, timeout_s: float = 10.0) -> str:
        return wait_until(lambda: self.elements().get(label), timeout_s, f"{label!r} to arrive")

    def close(self) -> None:
        self.ws.close()


def _log_in(client: RawClient, token: str) -> None:
    client.type_text(client.wait_for("Token"), token)
    time.sleep(0.2)
    client.click(client.wait_for("Log in as operator"))


def _kinds(db: Path) -> list[str]:
    import sqlite3

    conn = sqlite3.connect(db)
    try:
        return [r[0] for r in conn.execute("SELECT kind FROM events ORDER BY id")]
    finally:
        conn.close()


@pytest.fixture
def station(live_station):
    st = live_station("demo", port=18_720)
    clients: list[RawClient] = []

    def new_client() -> RawClient:
        client = RawClient(st.app.url)
        clients.append(client)
        return client

    yield st.app, st.controller, st.db, new_client
    for client in clients:
        client.close()


def test_no_operator_action_is_reachable_without_the_token(station):
    app, controller, db, new_client = station
    operator, participant = new_client(), new_client()
    participant.wait_for("Log in as operator")
    _log_in(operator, app.token)
    ids = {label: operator.wait_for(label) for label in CONSOLE_LABELS}
    time.sleep(0.5)
    # the participant's connection received none of the console
    assert not set(CONSOLE_LABELS) & set(participant.elements())
    assert all(uuid not in participant.everything() for uuid in ids.values())
    # clicks on the operator's element ids from the participant's connection do nothing
    for label in ("Create session", "Shut down the station", "Shut down the station",
                  "Download database"):
        participant.click(ids[label])
    time.sleep(1.0)
    controller.wait_idle()
    assert controller.view.session is None
    assert not app.shutdown_requested.is_set()
    assert not any(m["type"].startswith("FileTransfer") for m in participant.messages)
    assert "session_registered" not in _kinds(db)
    assert sum(st.role == "operator" for st in app.clients.values()) == 1
    # the same click from the operator's connection works (the ids were right)
    operator.click(ids["Create session"])
    wait_until(lambda: controller.view.session is not None, 10, "the operator's session")


@pytest.mark.slow
def test_wrong_tokens_are_refused_and_lock_the_client_out(station):
    app, controller, db, new_client = station
    client = new_client()
    for attempt in range(5):
        _log_in(client, f"wrong-{attempt}")
        time.sleep(0.3)
    assert "Wrong token" in client.everything()
    # the fifth refusal says the page is locked now
    wait_until(lambda: "Too many wrong tokens. Try again in" in client.everything(), 10,
               "the lock-out")
    _log_in(client, app.token)  # the right token, but locked out now
    time.sleep(1.0)
    assert not set(CONSOLE_LABELS) & set(client.elements())
    assert all(st.role == "participant" for st in app.clients.values())
    # a garbled message does not bring the server down for the others; another page from
    # the same address (a reload, or the operator's own page on the lab machine) is not
    # locked: the lockout is per page, and no page can delay another page's login
    client.ws.send(b"\x00not msgpack\xff")
    other = new_client()
    _log_in(other, app.token)
    other.wait_for("Create session")
    # the failures are events, coalesced (one row per lock window, with a count), without
    # the token text; the garbled message closed the locked page's connection, and its
    # refused click is reported as it goes away
    failed = wait_until(lambda: [d for k, d in _events(db) if k == "operator_login_failed"]
                        [1:], 20, "the failed logins")
    assert [(d["count"], d["refused_while_locked"]) for d in
            [d for k, d in _events(db) if k == "operator_login_failed"]] == [(5, 0), (0, 1)]
    assert app.token not in repr(_events(db))


def _events(db: Path) -> list[tuple[str, dict]]:
    import json
    import sqlite3

    conn = sqlite3.connect(db)
    try:
        return [(k, json.loads(d or "{}")) for k, d in
                conn.execute("SELECT kind, detail FROM events ORDER BY id")]
    finally:
        conn.close()


def test_a_participant_client_never_receives_session_data(station):
    app, controller, db, new_client = station
    operator, participant = new_client(), new_client()
    _log_in(operator, app.token)
    operator.wait_for("Create session")
    for code in ("SECRET-AAA1", "SECRET-BBB2"):
        controller.post(Create(code=code, input_source="browser", seed=1))
        controller.post(Consent(agreed=True))
        controller.wait_idle()
        time.sleep(0.7)  # the UI thread refreshes every client
        controller.post(Abort(reason="test"))
        controller.wait_idle()
        time.sleep(0.5)
    late = new_client()  # connects after both sessions
    late.wait_for("Log in as operator")
    time.sleep(0.5)
    assert "SECRET-AAA1" in operator.everything()  # the operator's console shows the code
    for client in (participant, late):
        text = client.everything()
        assert "SECRET-AAA1" not in text and "SECRET-BBB2" not in text
        assert not any(m["type"].startswith("FileTransfer") for m in client.messages)
        assert not set(CONSOLE_LABELS) & set(client.elements())
    assert "Interrupted" not in participant.everything()  # the resume list is operator-only


def test_http_serves_neither_the_database_nor_the_token(station):
    app, controller, db, new_client = station
    secret = token_path(db).read_text().strip()
    for path in ("/station.db", "/station.db.token", "/../station.db", "/%2e%2e/station.db",
                 "/..%2fstation.db", "/" + str(db), "//" + str(db), "/station.db-wal",
                 "/?file=station.db", "/../../../../" + str(db)):
        try:
            with urllib.request.urlopen(app.url + path, timeout=5) as r:
                body = r.read()
        except urllib.error.HTTPError as err:
            body = err.read()
        except (urllib.error.URLError, ValueError):
            continue
        assert not body.startswith(b"SQLite format 3"), path
        assert secret.encode() not in body, path


def test_token_file_is_owner_only_and_a_readable_one_is_refused(tmp_path, monkeypatch, capsys):
    db = tmp_path / "t.db"
    token = load_or_create_token(db)
    mode = stat.S_IMODE(token_path(db).stat().st_mode)
    assert mode == 0o600 and len(token) >= 20
    assert load_or_create_token(db) == token  # reused, not replaced
    os.chmod(token_path(db), 0o644)
    with pytest.raises(TokenFileError):
        load_or_create_token(db)
    # `station serve` refuses it with one line, before anything starts
    started = []
    monkeypatch.setattr("station.session.controller.StationController",
                        lambda *a, **k: started.append(1))
    assert main(["serve", "--db", str(db), "--protocol", "demo", "--udp-port", "0"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "accessible by other users" in err
    assert started == []


class _FakeApp:
    """StationApp stand-in for serve_command: records the bind address, stops at once."""

    made: list = []

    def __init__(self, controller, db_path, host, port, allow_origins=()):
        self.host, self.port, self.token = host, port, "t"
        self.url = f"http://{host}:{port}"
        self.shutdown_requested = threading.Event()
        self.shutdown_requested.set()
        _FakeApp.made.append(self)

    def start(self):
        pass

    def show_stopped(self):
        pass

    def stop(self):
        pass


def test_the_default_bind_is_loopback_and_other_addresses_warn(tmp_path, monkeypatch, capsys):
    args = build_parser().parse_args(["serve"])
    assert args.host == "127.0.0.1"
    assert StationApp.__init__.__defaults__[0] == "127.0.0.1"
    assert StationController.__init__.__kwdefaults__["udp_host"] == "127.0.0.1"
    assert UdpForceInput.__init__.__defaults__[0] == "127.0.0.1"
    monkeypatch.setattr(app_module, "StationApp", _FakeApp)
    monkeypatch.chdir(tmp_path)
    assert main(["serve", "--db", "a.db", "--protocol", "demo", "--udp-port", "0"]) == 0
    out = capsys.readouterr()
    assert _FakeApp.made[-1].host == "127.0.0.1" and "WARNING" not in out.err
    assert main(["serve", "--db", "a.db", "--protocol", "demo", "--host", "0.0.0.0",
                 "--udp-port", "0"]) == 0
    out = capsys.readouterr()
    assert _FakeApp.made[-1].host == "0.0.0.0"
    assert "WARNING: bound to 0.0.0.0" in out.err


def _non_loopback_ipv4() -> str | None:
    """An IPv4 address of this machine that is not loopback (None if there is none)."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect(("192.0.2.1", 9))  # no packet is sent for a UDP connect
        address = probe.getsockname()[0]
    except OSError:
        return None
    finally:
        probe.close()
    return None if address.startswith("127.") else address


def test_the_default_app_listens_on_loopback_only(station):
    app, controller, db, new_client = station
    with socket.create_connection(("127.0.0.1", app.port), timeout=2):
        pass
    address = _non_loopback_ipv4()
    if address is not None:  # the container has another interface: nothing listens there
        with pytest.raises(OSError):
            socket.create_connection((address, app.port), timeout=2).close()
    device = UdpForceInput(port=0)
    try:
        assert device.link.host == "127.0.0.1"
    finally:
        device.close()


def test_anonymized_export_has_no_participant_codes_or_consent_text(tmp_path, capsys):
    db = tmp_path / "share.db"
    demo = load_protocol("demo")
    with Store.open(db) as store:
        populate(store, n_sessions=2, code_prefix="CODE-SECRET")
        engine = SessionEngine.create(store, demo, "CODE-SECRET-LIVE", 4)
        engine.consent(True)  # the consent text of the demo protocol is stored
    codes = ["CODE-SECRET-0-000", "CODE-SECRET-0-001", "CODE-SECRET-LIVE"]
    consent_line = "This is a short demonstration of the experiment station"
    secrets_ = codes + [CONSENT_TEXT, consent_line, "Demo: HRC obstacle avoidance, 9 trials"]

    def exported(anonymize: bool) -> str:
        out = tmp_path / ("anon" if anonymize else "plain")
        argv = ["export", str(db), "--out", str(out), "--format", "jsonl"]
        assert main(argv + (["--anonymize"] if anonymize else [])) == 0
        capsys.readouterr()
        return "\n".join(f.read_text(encoding="utf-8") for f in sorted(out.iterdir()))

    plain = exported(False)
    assert all(s in plain for s in secrets_)  # the check below can fail
    anon = exported(True)
    leaked = [s for s in secrets_ if s in anon]
    assert leaked == [], leaked
    assert "P001" in anon and "P003" in anon
