"""`station ctl`: a whole device session without a browser, and ctl's bad input.

* `station serve` in its own process, driven only by `station ctl` commands and the
  minimal client printed in docs/udp.md (examples/udp_minimal_client.py, the same code):
  before the session the device gets "no session" replies; the console's refusals come
  back as ctl's (no session, waiting for consent); the consent is a paper form; the
  block runs to the end; `status --json` shows it; every stored force is the force of
  the packet its ``device_seq`` names in the client's own log; `shutdown --yes` stops the
  station and removes the socket.
* Bad input: an unknown command, a socket owned by another user, one open to others, no
  station at all and a socket left by a stopped station: one line each, non-zero.
"""

from __future__ import annotations

import json
import os
import re
import socket
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT, device_protocol, doc_client_code, start_doc_client, wait_until

from station.store.db import Store

PROTOCOL = device_protocol(
    "ctl_device", title="ctl device test",
    description="Four short trials with the obstacle, run from a shell.",
    consent_version="c-1",
    consent_text="Synthetic consent for the ctl test (a signed paper form in the lab).",
    repeats=4, get_ready_s=0.5)

PACKET = struct.Struct("<4sBBHIddd")


def ctl(db: Path, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "station", "ctl", str(db), *args],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def one_line(text: str) -> str:
    assert text.strip() and "\n" not in text.strip(), repr(text)
    return text.strip()


def _serve(tmp_path: Path):
    (tmp_path / "ctl_device.toml").write_text(PROTOCOL, encoding="utf-8")
    db = tmp_path / "st.db"
    proc = subprocess.Popen(
        [sys.executable, "-m", "station", "serve", "--db", str(db), "--protocol",
         str(tmp_path / "ctl_device.toml"), "--port", "18931", "--udp-port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    lines = []
    while True:
        line = proc.stdout.readline()
        assert line, f"serve ended: {proc.stderr.read()}"
        lines.append(line)
        if line.strip().startswith("control:"):
            break
    udp = int(re.search(r"device UDP:\s+127\.0\.0\.1:(\d+)", "".join(lines)).group(1))
    return proc, db, udp


def _no_session_reply(port: int) -> tuple:
    """A valid packet and a malformed one to a station with no session: the valid one is
    answered (phase idle, flag bit 4), the malformed one is not."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.settimeout(5.0)
    try:
        s.sendto(PACKET.pack(b"STN1", 1, 1, 0, 9, 1.0, float("nan"), 0.0), ("127.0.0.1", port))
        s.sendto(PACKET.pack(b"STN1", 2, 1, 0, 7, 12.5, 1.0, 0.0), ("127.0.0.1", port))
        reply = s.recv(512)
        s.settimeout(0.3)
        with pytest.raises(socket.timeout):
            s.recv(512)  # nothing for the NaN packet
    finally:
        s.close()
    return len(reply), struct.unpack("<4sBBBxHxxIIxxxx24d", reply)


@pytest.mark.slow
def test_a_whole_device_session_from_a_shell(tmp_path):
    proc, db, udp = _serve(tmp_path)
    try:
        st = json.loads(one_line(ctl(db, "status", "--json").stdout))
        assert st["session"] is None and not st["actions"]["start_block"]["enabled"]
        # no session yet: the device checks its wire format and port alone
        size, r = _no_session_reply(udp)
        assert size == 216 and r[0] == b"STS1" and r[1] == 2 and r[2] == 0  # v2, idle
        assert r[3] & 16 and r[5] == 7 and r[8] == 12.5  # no session; its seq, its echo
        # the console's own reasons
        r = ctl(db, "start-block")
        assert r.returncode == 1 and one_line(r.stderr) == \
            "station: refused: no session: create or resume one"
        r = ctl(db, "create", "--code", "P-CTL", "--input", "device", "--purpose", "test")
        assert r.returncode == 0, r.stderr
        assert one_line(r.stdout).startswith("create: ")
        r = ctl(db, "start-block")
        assert r.returncode == 1 and one_line(r.stderr) == \
            "station: refused: waiting for the participant's consent"
        r = ctl(db, "consent", "--on-paper")
        assert r.returncode == 0 and "paper consent form is recorded" in one_line(r.stdout)
        r = ctl(db, "consent", "--on-paper")  # once only
        assert r.returncode == 1 and "consent is recorded before the first block" in r.stderr
        r = ctl(db, "start-block")
        assert r.returncode == 0, r.stderr
        code = ROOT / "examples" / "udp_minimal_client.py"
        out = tmp_path / "sent.txt"
        client = start_doc_client(code, udp, out, seconds=180.0, cwd=ROOT)
        try:
            shown = wait_until(lambda: (lambda d: d["session"]["block"] if d["session"] and
                                        d["session"]["status"] == "running" and
                                        d["session"]["block"]["n_done"] >= 1 else None)(
                json.loads(ctl(db, "status", "--json").stdout)), 90, "a trial done")
            assert shown["kind"] == "individual" and shown["n_total"] == 4
            r = ctl(db, "create", "--input", "device")  # a session is open
            assert r.returncode == 1 and one_line(r.stderr).startswith(
                "station: refused: session 1 is open; finish or abort it first")
            wait_until(lambda: "completed" in ctl(db, "status").stdout, 120,
                       "the session completed")
        finally:
            Path(str(out) + ".stop").touch()
            client.wait(30)
        line = one_line(ctl(db, "status").stdout)
        assert line.startswith("session 1 (P-CTL, protocol ctl_device): completed"), line
        r = ctl(db, "shutdown")
        assert r.returncode == 1 and "add --yes" in one_line(r.stderr)
        r = ctl(db, "shutdown", "--yes")
        assert r.returncode == 0 and "shutting down" in r.stdout
        assert proc.wait(60) == 0
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(30)
    assert not Path(str(db) + ".ctl").exists()
    r = ctl(db, "status")
    assert r.returncode == 1 and "no station is serving" in one_line(r.stderr)
    log = [tuple(float(v) for v in line.split()) for line in out.read_text().splitlines()]
    with Store.open(db, readonly=True) as store:
        (consent,) = store.consents_of(1)
        assert consent.method == "paper" and consent.agreed == 1
        assert consent.confirmed_by.endswith("(station ctl)")
        trials = [t for b in store.blocks_of(1) for t in store.trials_of(b.id)]
        assert sum(t.outcome == "success" for t in trials) >= 3, trials
        matched = 0
        for t in trials:
            rows = _rows(db, t.id)
            assert rows[0][2] is None and rows[0][:2] == (0.0, 0.0)  # target onset
            for fhx, fhy, seq, seq2, _phase in rows:
                assert seq2 is None
                if seq is None:  # stale: no packet's force acted
                    assert (fhx, fhy) == (0.0, 0.0)
                    continue
                assert log[seq] == (fhx, fhy), (seq, fhx, fhy)  # bit for bit
                matched += 1
            assert {r[4] for r in rows} >= {"reach", "dwell", "return"} or \
                t.outcome != "success"
        assert matched > 1000
        events = store.events_of(1)
        assert "consent_on_paper" in [e.kind for e in events]
        done = [(e.detail if isinstance(e.detail, dict) else json.loads(e.detail))
                for e in events if e.kind == "ctl_command"]
        assert {d["command"] for d in done} == {"consent", "start-block", "shutdown"}
        assert {d["uid"] for d in done} == {os.getuid()}


def _rows(db: Path, trial_id: int) -> list[tuple]:
    import sqlite3

    conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return conn.execute("SELECT fhx, fhy, device_seq, device2_seq, phase FROM samples "
                            "WHERE trial_id = ? ORDER BY rowid", (trial_id,)).fetchall()
    finally:
        conn.close()


def test_an_unknown_command_is_one_line():
    r = ctl(Path("/nonexistent/st.db"), "frobnicate")
    assert r.returncode == 2 and "invalid choice: 'frobnicate'" in one_line(r.stderr)


def test_no_station_serving_the_database_is_one_line(tmp_path):
    r = ctl(tmp_path / "st.db", "status")
    assert r.returncode == 1
    assert one_line(r.stderr) == (f"station: error: no station is serving {tmp_path}/st.db: "
                                  f"there is no {tmp_path}/st.db.ctl (start one with "
                                  f"`station serve --db {tmp_path}/st.db`)")


def _socket_file(path: Path) -> None:
    """A Unix socket at ``path`` that nobody listens on any more."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(str(path))
    s.close()


def test_a_socket_left_by_a_stopped_station_is_one_line(tmp_path):
    _socket_file(tmp_path / "st.db.ctl")
    os.chmod(tmp_path / "st.db.ctl", 0o600)
    r = ctl(tmp_path / "st.db", "pause")
    assert r.returncode == 1 and "no station is running for" in one_line(r.stderr)


def test_a_socket_open_to_others_is_refused_in_one_line(tmp_path):
    _socket_file(tmp_path / "st.db.ctl")
    os.chmod(tmp_path / "st.db.ctl", 0o666)
    r = ctl(tmp_path / "st.db", "status")
    assert r.returncode == 1 and "is open to other users (mode 0666)" in one_line(r.stderr)


@pytest.mark.skipif(os.getuid() != 0, reason="giving a file to another user needs root")
def test_a_socket_owned_by_another_user_is_refused_in_one_line(tmp_path):
    path = tmp_path / "st.db.ctl"
    _socket_file(path)
    os.chmod(path, 0o600)
    os.chown(path, 65534, 65534)
    r = ctl(tmp_path / "st.db", "status")
    assert r.returncode == 1
    assert one_line(r.stderr) == (f"station: error: {path} belongs to another user (uid "
                                  "65534), not to you (uid 0): station ctl talks only to your "
                                  "own station")


def test_the_example_file_is_the_documented_client():
    block = doc_client_code()
    assert (ROOT / "examples" / "udp_minimal_client.py").read_text(encoding="utf-8") == block


@pytest.mark.slow
def test_serve_refuses_a_database_another_station_answers_for(tmp_path):
    """A second `station serve` of a database whose DB.ctl answers stops with one line
    before it marks anything interrupted; its first station's socket stays."""
    listening = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listening.bind(str(tmp_path / "st.db.ctl"))
    listening.listen(1)
    try:
        r = subprocess.run([sys.executable, "-m", "station", "serve", "--db",
                            str(tmp_path / "st.db"), "--udp-port", "0", "--port", "18937"],
                           capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert r.returncode == 1
        assert one_line(r.stderr) == (f"station: error: another station serves {tmp_path}/st.db "
                                      f"({tmp_path}/st.db.ctl answers): stop it first")
        assert (tmp_path / "st.db.ctl").exists()
    finally:
        listening.close()
