"""Run inside a network namespace with only loopback (``unshare -n``; see
tests/test_doors.py): a station on a new database, a raw websocket client that sends
viser's share-tunnel requests and other messages the station does not use, then logs in
with the right token. Prints one JSON line: which of viser's tunnel functions ran, the
``security`` events and whether the login (sent after the refused messages) went through.
"""

from __future__ import annotations

import json
import sqlite3
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import viser  # noqa: E402
import viser._tunnel  # noqa: E402
from conftest import LiveStation  # noqa: E402
from test_security import RawClient, _log_in  # noqa: E402

CALLS: list[str] = []


def _spy(owner, name: str) -> None:
    inner = getattr(owner, name)

    def spy(*args, **kwargs):
        CALLS.append(f"{owner.__name__}.{name}")
        return inner(*args, **kwargs)

    setattr(owner, name, spy)


for owner, name in ((viser.ViserServer, "request_share_url"),
                    (viser.ViserServer, "disconnect_share_url"),
                    (viser._tunnel.ViserTunnel, "__init__")):
    _spy(owner, name)

REFUSED = [{"type": "ShareUrlRequest"}, {"type": "ShareUrlDisconnect"},
           {"type": "CommandTriggerMessage", "uuid": "x"},
           {"type": "GuiFormSubmitMessage", "uuid": "x"},
           {"type": "FileTransferStartUpload", "source_component_uuid": "x",
            "transfer_uuid": "t", "filename": "a.db", "mime_type": "text/plain",
            "part_count": 1, "size_bytes": 3},
           {"type": "ShareUrlRequest"}]


def main(db: str) -> None:
    station = LiveStation(Path(db), "demo", port=8080)
    try:
        client = RawClient(station.app.url)
        client.wait_for("Log in as operator")
        for message in REFUSED:
            client.send(message)
        _log_in(client, station.app.token)  # allowed messages, sent after the refused ones
        client.wait_for("Create session")
        client.send({"type": "ShareUrlRequest"})  # the operator's connection: refused too
        station.controller.wait_idle()
        time.sleep(1.0)  # viser hands share requests to its thread pool: give it time
        station.controller.wait_idle()
        conn = sqlite3.connect(db)
        try:
            rows = conn.execute("SELECT kind, detail FROM events ORDER BY id").fetchall()
        finally:
            conn.close()
        security = [json.loads(d) for k, d in rows if k == "security"]
        print(json.dumps({"calls": CALLS, "security": security,
                          "logged_in": any(k == "operator_login" for k, _ in rows)}))
        client.close()
    finally:
        station.close()


if __name__ == "__main__":
    main(sys.argv[1])
