"""The device contract on real sockets, through a real station (controller, loop process,
the device port bound first as `station serve` binds it):

* before any session every valid packet is answered "no session" (phase idle, flag bit
  4) in its version, a malformed one is not; a device session's loop answers without
  the flag, version 4 with the point's mass and damping; a later browser session hands
  the port back to the "no session" replies;
* a saturating device (forces over --device-max-force) in the reach: the trial ends
  ``aborted`` with ``abort_reason`` ``device_over_limit`` (not ``device_stale``), its row
  counts the packets, the block pauses and goes on once the forces are usable again;
* a stall that begins in the reach is recorded as such (``device_stale_started.phase``).
"""

from __future__ import annotations

import json
import socket
import struct
import threading
import time

import pytest
from conftest import device_controller, device_protocol, wait_until

from station.loop import udp_input as ui
from station.session.commands import Abort, Consent, Create, StartBlock
from station.store.db import Store

PROTOCOL = device_protocol(
    "contract", title="Device contract test", description="Short trials for the device contract.",
    consent_version="k-1", consent_text="Synthetic consent for the device contract test.",
    repeats=2, reach_timeout_s=3.0, return_timeout_s=2.0)

REPLY_V2 = struct.Struct("<4sBBBxHxxIIxxxx24d")


@pytest.fixture
def station(tmp_path):
    yield from device_controller(tmp_path, PROTOCOL, "contract.toml")


def _ask(port: int, version: int, data: bytes | None = None, timeout: float = 3.0):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.settimeout(timeout)
    try:
        s.sendto(data or ui.pack_packet(1, 0, 3, 42.5, 0.0, 0.0, version=version),
                 ("127.0.0.1", port))
        return s.recv(512)
    finally:
        s.close()


def test_no_session_replies_then_the_sessions_loop_then_no_session_again(station):
    c = station
    sizes = {1: ui.REPLY.size, 2: ui.REPLY_V2.size, 3: ui.REPLY_V3.size, 4: ui.REPLY_V4.size}
    for version, size in sizes.items():
        reply = _ask(c.udp_port, version)
        assert len(reply) == size and reply[:4] == b"STS1" and reply[4] == version
        assert reply[5] == 0 and reply[6] == ui.FLAG_NO_SESSION  # idle, no session
        assert struct.unpack_from("<Id", reply, 12)[0] == 3  # the packet's seq
        assert struct.unpack_from("<d", reply, 32)[0] == 42.5  # its timestamp echoed
    with pytest.raises(socket.timeout):  # malformed: no reply
        _ask(c.udp_port, 2, ui.pack_packet(1, 0, 4, 1.0, float("nan"), 0.0), timeout=0.5)
    c.post(Create(code="P-K1", protocol="contract", input_source="device"))
    c.wait_idle(30)

    def loop_reply():
        r = _ask(c.udp_port, 4, timeout=0.5) if c.loop is not None else None
        return r if r is not None and not r[6] & ui.FLAG_NO_SESSION else None

    reply = wait_until(lambda: _try(loop_reply), 20, "a reply of the session's loop")
    mass, damping = struct.unpack_from("<2d", reply, 232)
    assert (mass, damping) == (2.0, 8.0)  # the protocol's plant (defaults)
    c.post(Abort())
    c.post(Create(code="P-K2", protocol="contract", input_source="browser"))
    c.wait_idle(30)
    reply = wait_until(lambda: _try(lambda: _ask(c.udp_port, 2, timeout=0.5)), 20,
                       "a no-session reply again")
    assert reply[6] == ui.FLAG_NO_SESSION  # a browser session does not read the port


def _try(fn):
    try:
        return fn()
    except socket.timeout:
        return None


class Device(threading.Thread):
    """A force device at ~1 kHz: zero force (the point rests at the start, so trials
    start), and ``mode(phase, t_in_reach)`` -> a force, or None for silence."""

    def __init__(self, port: int, mode):
        super().__init__(daemon=True)
        self.port, self.mode = port, mode
        self.stop = threading.Event()
        self.reaches = 0

    def run(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setblocking(False)
        seq, phase, reach_t0 = 0, 0, None
        while not self.stop.is_set():
            t = time.monotonic()
            if phase == 2 and reach_t0 is None:
                reach_t0, self.reaches = t, self.reaches + 1
            elif phase != 2:
                reach_t0 = None
            f = self.mode(phase, None if reach_t0 is None else t - reach_t0, self.reaches)
            if f is not None:
                s.sendto(ui.pack_packet(1, 0, seq, t, *f), ("127.0.0.1", self.port))
                seq += 1
            time.sleep(0.001)
            try:
                while True:
                    phase = REPLY_V2.unpack(s.recv(512))[2]
            except BlockingIOError:
                pass
        s.close()


def _events(c, sid: int) -> list[tuple[str, dict]]:
    return [(e.kind, e.detail if isinstance(e.detail, dict) else json.loads(e.detail))
            for e in c.store.events_of(sid)]


def _run(c, mode, until, what: str):
    c.post(Create(code="P-K3", protocol="contract", input_source="device"))
    c.post(Consent(agreed=True))
    c.post(StartBlock())
    c.wait_idle(30)
    dev = Device(c.udp_port, mode)
    dev.start()
    try:
        return wait_until(until, 60, what)
    finally:
        dev.stop.set()
        dev.join(5)


def _trials(c):
    sid = c.engine.session_id
    return [t for b in c.store.blocks_of(sid) for t in c.store.trials_of(b.id)]


@pytest.mark.slow
def test_a_saturating_device_aborts_the_trial_as_device_over_limit(station):
    c = station

    def mode(phase, in_reach, reaches):  # 300 N for 0.4 s into the first reach
        if reaches == 1 and in_reach is not None and in_reach < 0.4:
            return (300.0, 0.0)
        return (0.0, 0.0)

    _run(c, mode, lambda: len(_trials(c)) >= 2 and c.engine.status == "running", "2 trials")
    first = _trials(c)[0]
    assert (first.outcome, first.abort_reason) == ("aborted", "device_over_limit")
    assert first.device_over_limit > 5 and first.device_malformed == 0
    assert first.device_longest_gap_s < 0.3  # before the gap rule would have fired
    events = _events(c, c.engine.session_id)
    paused = [d for k, d in events if k == "session_paused"]
    assert paused and paused[0]["reason"] == "device_stale"
    assert "device_stream_back" in [k for k, _ in events]
    # the trial counted those until its abort; the device went on a while (no reply
    # told it the phase changed): the station counted every one
    assert c.device.status()["over_limit"] > first.device_over_limit


@pytest.mark.slow
def test_a_stall_that_begins_in_the_reach_is_recorded_in_the_reach(station):
    c = station

    def mode(phase, in_reach, reaches):  # silent from 0.1 s into the first reach, 0.5 s
        if reaches == 1 and in_reach is not None and 0.1 <= in_reach < 0.6:
            return None
        return (0.0, 0.0)

    sid_events = lambda: [d for k, d in _events(c, c.engine.session_id)  # noqa: E731
                          if k == "device_stale_started"]
    started = _run(c, mode, sid_events, "a device_stale_started event")
    assert started[0]["phase"] == "reach", started
    wait_until(lambda: _trials(c), 30, "the first trial stored")
    assert _trials(c)[0].abort_reason == "device_stale"


def test_migration_8_keeps_the_abort_reasons_and_adds_the_new_columns(tmp_path, monkeypatch):
    """A file of schema 7 with a device_stale trial: after the migration the reason is
    kept, device_over_limit is accepted and anything else refused; its consents are
    ``screen`` answers and its samples have no device_seq."""
    import sqlite3

    from station.store import opening, schema
    from store_fixtures import populate, raw_connection

    path = tmp_path / "v7.db"
    before = schema.MIGRATIONS[:7]
    with monkeypatch.context() as m:
        m.setattr(opening, "MIGRATIONS", before)
        m.setattr(opening, "SCHEMA_VERSION", 7)
        with Store.open(path) as store:
            populate(store)
            conn = raw_connection(store)
            conn.execute("UPDATE trials SET outcome = 'aborted', abort_reason = 'device_stale' "
                         "WHERE id = (SELECT min(id) FROM trials)")
            n_samples = conn.execute("SELECT count(*) FROM samples").fetchone()[0]
    with Store.open(path) as store:
        conn = raw_connection(store)
        assert conn.execute("PRAGMA user_version").fetchone()[0] == 8
        assert conn.execute("SELECT abort_reason FROM trials ORDER BY id").fetchone()[0] == \
            "device_stale"
        assert conn.execute("SELECT count(*), count(device_seq) FROM samples").fetchone() == \
            (n_samples, 0)
        assert {r[0] for r in conn.execute("SELECT method FROM consents")} == {"screen"}
        conn.execute("UPDATE trials SET abort_reason = 'device_over_limit' "
                     "WHERE id = (SELECT min(id) FROM trials)")
        with pytest.raises(sqlite3.IntegrityError, match="CHECK constraint"):
            conn.execute("UPDATE trials SET abort_reason = 'cosmic_ray'")
        with pytest.raises(sqlite3.IntegrityError, match="CHECK constraint"):
            conn.execute("UPDATE consents SET method = 'telepathy'")
