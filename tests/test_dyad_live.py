"""A two-participant session live (`station serve`'s controller and loop process, no
browser): both participants simulated, the individual set simultaneous (two points in the
one loop, both blocks' trials overlapping in time), then the coupled set on one point
driven by both (fh2x/fh2y stored).

The browser walk with two participant pages is tests/browser/test_dyad_browser.py.
"""

from __future__ import annotations

import pytest
from conftest import ROOT, wait_until

from station.session.commands import AssignPage, Consent, Create, SkipBreak, StartBlock
from station.ui.app import arm_points
from store_fixtures import raw_connection
from station.vocabulary import SessionStatus

WAIT_S = 120.0


def small_dyad_text(individual_mode: str = "simultaneous") -> str:
    """dyad_obstacle with 2 conditions and 1 repeat: 2 + 2 individual trials, 2 coupled."""
    text = (ROOT / "protocols" / "dyad_obstacle.toml").read_text()
    text = text.replace('name = "dyad_obstacle"', 'name = "dyad_live"')
    text = text.replace("distances_m = [0.05, 0.15, 0.25]", "distances_m = [0.1]")
    text = text.replace("widths_m = [0.01, 0.02, 0.03]", "widths_m = [0.02, 0.03]")
    text = text.replace("repeats = 10", "repeats = 1")
    text = text.replace("duration_s = 300.0", "duration_s = 2.0")
    text = text.replace('individual_mode = "simultaneous"', f'individual_mode = "{individual_mode}"')
    text = text.replace("[timing]\n", "[timing]\nget_ready_s = 0.5\n")
    return text


def _consented_browser_a_beside_simulated_b(c, code: str, page: int) -> None:
    """A pair session: A (``code``) drags on browser page ``page`` and agrees there, B
    (``code`` with B for its last letter) is simulated; returns once both consented."""
    c.post(Create(code=code, second_code=code[:-1] + "B", protocol="dyad_live",
                  input_source="browser", second_input_source="simulated"))
    wait_until(lambda: _status(c) == SessionStatus.REGISTERED, 30, "the session")
    c.post(AssignPage(slot=0, client_id=page))
    c.post(Consent(agreed=True, slot=0))
    wait_until(lambda: _status(c) == SessionStatus.CONSENTED, 30, "consent")


def _status(c) -> str | None:
    s = c.view.session
    return None if s is None else s.status


@pytest.mark.slow
def test_simulated_pair_runs_simultaneous_then_coupled(live_station):
    station = live_station("dyad_live.toml", protocol_text=small_dyad_text(), port=None)
    c = station.controller
    c.post(Create(code="PA", second_code="PB", protocol="dyad_live",
                  input_source="simulated", second_input_source="simulated"))
    # simulated participants read no form: their agreement is recorded at once
    wait_until(lambda: _status(c) == SessionStatus.CONSENTED, 30, "both consents")
    view = c.view.session
    assert [(x.letter, x.code, x.consent) for x in view.slots] == [("A", "PA", True),
                                                                   ("B", "PB", True)]
    c.post(StartBlock())
    wait_until(lambda: _status(c) == SessionStatus.RUNNING, 30, "the individual set")
    lanes = wait_until(lambda: [x.lane for x in c.view.session.slots]
                       if all(x.lane is not None for x in c.view.session.slots) else None,
                       30, "both participants on a lane")
    assert lanes == [0, 1]  # simultaneous: two points
    assert c.loop.lanes == ((0,), (1,))
    # the 3D view: A's arm follows A's point, B's arm B's (the two points apart)
    snaps = (c.loop.snapshot_of(0), c.loop.snapshot_of(1))
    arms = arm_points(c.view.session.slots, snaps)
    assert arms[0] is snaps[0] and arms[1] is snaps[1]
    wait_until(lambda: _status(c) == SessionStatus.BREAK, WAIT_S, "the end of the individual set")
    c.post(SkipBreak())
    c.post(StartBlock())
    wait_until(lambda: c.loop is not None and c.loop.lanes == ((0, 1),), 30, "the coupled lane")
    wait_until(lambda: all(x.lane == 0 for x in c.view.session.slots), 30, "both on the lane")
    one = c.loop.snapshot_of(0)
    arms = arm_points(c.view.session.slots, (one, None))
    assert arms[0] is one and arms[1] is one  # both arms: the one point
    wait_until(lambda: _status(c) == SessionStatus.COMPLETED, WAIT_S, "the coupled set")
    sid = c.view.session.id
    conn = raw_connection(station.store)
    blocks = conn.execute("SELECT id, kind, participant_id FROM blocks WHERE session_id = ? "
                          "ORDER BY ordinal", (sid,)).fetchall()
    assert [(k, p is not None) for _, k, p in blocks] == [
        ("individual", True), ("individual", True), ("dyad", False)]
    spans = {}
    for block_id, kind, _ in blocks:
        rows = conn.execute("SELECT started_at, ended_at, outcome FROM trials WHERE "
                            "block_id = ?", (block_id,)).fetchall()
        assert len(rows) >= 2
        spans[block_id] = (min(r[0] for r in rows), max(r[1] for r in rows))
        fh2 = conn.execute("SELECT COUNT(*), COUNT(s.fh2x) FROM samples s JOIN trials t ON "
                           "t.id = s.trial_id WHERE t.block_id = ?", (block_id,)).fetchone()
        if kind == "dyad":
            assert fh2[0] > 0 and fh2[1] == fh2[0]  # both forces of every coupled sample
        else:
            assert fh2[0] > 0 and fh2[1] == 0  # one person alone
    (a0, a1), (b0, b1) = spans[blocks[0][0]], spans[blocks[1][0]]
    assert a0 < b1 and b0 < a1, "the two individual blocks ran at the same time"


@pytest.mark.slow
def test_in_turn_runs_one_point_at_a_time(live_station):
    station = live_station("dyad_live.toml", protocol_text=small_dyad_text("in_turn"),
                           port=None)
    c = station.controller
    c.post(Create(code="QA", second_code="QB", protocol="dyad_live",
                  input_source="simulated", second_input_source="simulated"))
    wait_until(lambda: _status(c) == SessionStatus.CONSENTED, 30, "both consents")
    c.post(StartBlock())
    wait_until(lambda: _status(c) == SessionStatus.RUNNING, 30, "A's block")
    slots = wait_until(lambda: c.view.session.slots if c.view.session.slots[0].lane == 0
                       else None, 30, "A on the lane")
    assert slots[1].lane is None and "turn" in slots[1].waiting_text
    assert c.loop.lanes == ((0,),)
    snap = c.loop.snapshot_of(0)
    arms = arm_points(slots, (snap, None))
    assert arms[0] is snap and arms[1] is None  # B's arm rests over the start
    wait_until(lambda: _status(c) == SessionStatus.BREAK, WAIT_S, "the end of A's block")
    c.post(SkipBreak())
    c.post(StartBlock())
    wait_until(lambda: c.loop.lanes == ((1,),), 30, "B alone on the lane")


def test_browser_participants_need_their_screens(live_station):
    """A browser participant reads the consent on a screen of their own: the session does
    not start while one has none, and one page cannot be both."""
    station = live_station("dyad_live.toml", protocol_text=small_dyad_text(), port=None)
    c = station.controller
    c.post(Create(code="RA", second_code="RB", protocol="dyad_live",
                  input_source="browser", second_input_source="simulated"))
    wait_until(lambda: _status(c) == SessionStatus.REGISTERED, 30, "the session")
    c.wait_idle()
    slots = c.view.session.slots
    assert slots[0].consent is None and slots[1].consent is True  # B is simulated
    c.post(AssignPage(slot=0, client_id=7))
    c.post(AssignPage(slot=1, client_id=7))
    c.wait_idle()
    assert "each participant needs a screen of their own" in c.view.message
    assert c.view.session.slots[0].page == 7
    c.post(Consent(agreed=True, slot=0))
    wait_until(lambda: _status(c) == SessionStatus.CONSENTED, 30, "A's consent")
    c.post(AssignPage(slot=0, client_id=None))
    c.post(StartBlock())
    c.wait_idle()
    assert "assign a screen to participant A first" in c.view.message
    assert _status(c) == SessionStatus.CONSENTED  # nothing started


def test_simulated_partners_share_the_effort_of_one_point():
    """Two simulated partners on one point split the commanded force by strength (as in
    `station simulate`); with a person, the simulated one takes half; alone, all."""
    from station.loop.lane import share_effort
    from station.model.participant import SimulatedParticipant, draw_population

    a, b = (SimulatedParticipant(t, seed=1) for t in draw_population(2, 5))
    share_effort([a, b])
    total = a.traits.strength + b.traits.strength
    assert a.effort_share == pytest.approx(a.traits.strength / total)
    assert a.effort_share + b.effort_share == pytest.approx(1.0)
    share_effort([a, object()])  # a browser or device partner
    assert a.effort_share == 0.5
    share_effort([a])
    assert a.effort_share == 1.0


def test_a_disconnected_page_pauses_the_block_and_names_its_participant(live_station):
    """A browser participant's page goes away mid-block: the block pauses (the running
    trial is repeated), the console names the participant, and Continue waits for a new
    screen; a page that was nobody's screen changes nothing."""
    from station.session.commands import ClientDisconnected, TaskShown, Unpause

    station = live_station("dyad_live.toml", protocol_text=small_dyad_text(), port=None)
    c = station.controller
    _consented_browser_a_beside_simulated_b(c, "DA", page=11)
    c.post(StartBlock())
    c.wait_idle()
    assert c.view.session.get_ready is not None and c.view.session.get_ready.left_s is None
    c.post(TaskShown(client_id=11))  # A's page drew the task: the count starts
    wait_until(lambda: c.view.session.get_ready is None and _status(c) == SessionStatus.RUNNING,
               30, "the get-ready's end")
    c.post(ClientDisconnected(client_id=99, role="participant"))  # nobody's screen
    c.wait_idle()
    assert _status(c) == SessionStatus.RUNNING
    c.post(ClientDisconnected(client_id=11, role="participant"))
    wait_until(lambda: _status(c) == SessionStatus.PAUSED, 30, "the pause")
    assert "participant A's page disconnected" in c.view.message
    assert c.view.session.slots[0].page is None
    c.post(Unpause())
    c.wait_idle()
    assert "assign a screen to participant A first" in c.view.message
    assert _status(c) == SessionStatus.PAUSED
    c.post(AssignPage(slot=0, client_id=12))
    c.post(Unpause())
    wait_until(lambda: _status(c) == SessionStatus.RUNNING, 30, "the block going on")


@pytest.mark.slow
def test_an_interrupted_live_pair_resumes_with_its_inputs_and_both_blocks(tmp_path):
    """The station stops in the middle of the simultaneous set: resumed on a new station,
    the session gets each participant's input back and both blocks go on where they
    stopped (no trial lost or twice)."""
    from conftest import LiveStation, assert_block_trials_intact

    from station.session.commands import Resume

    db = tmp_path / "pair.db"
    first = LiveStation(db, "dyad_live.toml", protocol_text=small_dyad_text(), port=None)
    c = first.controller
    c.post(Create(code="EA", second_code="EB", protocol="dyad_live",
                  input_source="simulated", second_input_source="simulated"))
    wait_until(lambda: _status(c) == SessionStatus.CONSENTED, 30, "both consents")
    sid = c.view.session.id
    c.post(StartBlock())
    conn = raw_connection(first.store)
    wait_until(lambda: conn.execute("SELECT COUNT(*) FROM trials t JOIN blocks b ON "
                                    "b.id = t.block_id WHERE b.session_id = ?",
                                    (sid,)).fetchone()[0] >= 1, WAIT_S, "a stored trial")
    first.close()
    second = LiveStation(db, "dyad_live.toml", protocol_text=small_dyad_text(), port=None)
    try:
        c = second.controller
        c.post(Resume(session_id=sid))
        # no block finished yet: the resumed session is ready for its first group again
        wait_until(lambda: _status(c) == SessionStatus.CONSENTED, 30, "the resumed session")
        assert c.slot_inputs == ("simulated", "simulated")
        c.post(StartBlock())
        wait_until(lambda: c.loop is not None and c.loop.lanes == ((0,), (1,)), 30, "two lanes")
        wait_until(lambda: _status(c) == SessionStatus.BREAK and not c.lanes, WAIT_S,
                   "the individual set's end")
        conn = raw_connection(second.store)
        for (block_id,) in conn.execute("SELECT id FROM blocks WHERE session_id = ? AND kind "
                                        "= 'individual'", (sid,)).fetchall():
            assert_block_trials_intact(conn, block_id, 2, samples_required=True)
    finally:
        second.close()


@pytest.mark.slow
def test_each_participant_gives_their_own_nasa_tlx(live_station):
    """A two-participant protocol with the NASA-TLX: after each block every participant
    who took part rates it on their own page (a simulated partner rates by themselves);
    the pairwise comparisons once per participant; the session goes on only when all are
    in."""
    from station.session.commands import TaskShown, TlxPairs, TlxRatings
    from station.tlx import SCALES

    text = small_dyad_text().replace("duration_s = 2.0\ntlx = false", "duration_s = 2.0\ntlx = true")
    text = text.replace('[tlx]\nenabled = false\npairwise = "never"',
                        '[tlx]\nenabled = true\npairwise = "once_per_session"')
    text = text.replace("reach_timeout_s = 6.0", "reach_timeout_s = 0.8")
    text = text.replace("return_timeout_s = 10.0", "return_timeout_s = 0.5")
    station = live_station("dyad_live.toml", protocol_text=text, port=None)
    c = station.controller
    _consented_browser_a_beside_simulated_b(c, "XA", page=3)
    ratings = dict(zip(SCALES, (50, 20, 30, 40, 60, 70)))
    for block in ("the individual set", "the coupled set"):
        c.post(StartBlock())
        c.wait_idle()
        c.post(TaskShown(client_id=3))
        slots = wait_until(lambda: c.view.session.slots if _status(c) in (
            SessionStatus.BREAK, SessionStatus.COMPLETED) and c.view.session.slots[0].tlx_due
            else None, WAIT_S, f"A's NASA-TLX after {block}")
        assert not slots[1].tlx_due  # the simulated partner rated it already
        assert _status(c) == SessionStatus.BREAK  # A's form is still due
        assert slots[0].screen == "tlx" and slots[1].screen in ("break", "waiting")
        c.post(TlxRatings(ratings=ratings, slot=1))  # B's form is in: refused
        c.wait_idle()
        assert "no NASA-TLX is due from participant B" in c.view.message
        c.post(TlxRatings(ratings=ratings, slot=0))
        c.wait_idle()
        a = c.view.session.slots[0]
        if a.pairs is not None:  # the first time: A's 15 pairwise comparisons
            assert a.screen == "pairs" and len(a.pairs) == 15
            c.post(TlxPairs(choices=[(x, y, x) for x, y in a.pairs], slot=0))
            c.wait_idle()
        assert not c.view.session.slots[0].tlx_due
        if block == "the individual set":
            from station.session.commands import SkipBreak as Skip

            c.post(Skip())
    wait_until(lambda: _status(c) == SessionStatus.COMPLETED, 30, "the completed session")
    conn = raw_connection(station.store)
    sid = c.view.session.id
    rows = conn.execute("SELECT b.kind, t.participant_id FROM tlx t JOIN blocks b ON "
                        "b.id = t.block_id WHERE b.session_id = ? ORDER BY b.ordinal, "
                        "t.participant_id", (sid,)).fetchall()
    pa, pb = c.engine.participant_ids
    assert rows == [("individual", pa), ("individual", pb), ("dyad", pa), ("dyad", pb)]
    pairs = conn.execute("SELECT participant_id, COUNT(*) FROM tlx_pairs WHERE session_id = ? "
                         "GROUP BY participant_id", (sid,)).fetchall()
    assert sorted(pairs) == sorted([(pa, 15), (pb, 15)])


def test_a_pair_of_devices_shares_the_one_port_by_slot(live_station):
    """Both participants on external devices: one port, slot 0 for A and slot 1 for B; the
    console's device lines show both slots, and a packet for each makes each live."""
    import socket

    from station.loop.udp_input import pack_packet

    station = live_station("dyad_live.toml", protocol_text=small_dyad_text(), port=None)
    c = station.controller
    c.post(Create(code="UA", second_code="UB", protocol="dyad_live",
                  input_source="device", second_input_source="device"))
    wait_until(lambda: c.device is not None, 30, "the device link")
    assert [st["slot"] for st in c.device.statuses()] == [0, 1]
    port = c.device.port
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        seq = 0

        def both_live():
            nonlocal seq
            seq += 1
            for slot in (0, 1):
                sender.sendto(pack_packet(1, slot, seq, seq * 1e-3, 0.5 * (slot + 1), 0.0),
                              ("127.0.0.1", port))
            return not any(st["stale"] for st in c.device.statuses())

        wait_until(both_live, 30, "both slots live", poll_s=0.005)
        assert all(st["received"] > 0 for st in c.device.statuses())
    finally:
        sender.close()


@pytest.mark.slow
def test_participant_b_s_device_on_its_own_port_drives_b_s_block(tmp_path):
    """`station serve` binds the station's port and the next one, B's own: a device built
    for one participant (slot 0) sends to B's port and is participant B. Both devices run
    the minimal client of docs/udp.md; set 1 runs both blocks at once, and every force
    stored in each block is one its own device sent. B's replies come from B's port."""
    import socket
    import threading

    from conftest import protocol_file
    from test_device_doc import doc_client_code

    from station.loop.udp_input import REPLY_V2, open_socket, pack_packet
    from station.protocol.load import load_protocol
    from station.session.controller import StationController
    from station.store.db import Store
    from station.ui.console_status import device_markdown
    from station.vocabulary import SampleColumn

    ns: dict = {}
    exec(compile(doc_client_code(), "docs/udp.md", "exec"), ns)
    sock, sock_b = open_socket("127.0.0.1", 0), open_socket("127.0.0.1", 0)
    store = Store.open(tmp_path / "ports.db")
    loaded = load_protocol(protocol_file(tmp_path, small_dyad_text(), "dyad_live.toml"))
    c = StationController(store, loaded, protocols={loaded.name: loaded}, udp_socket=sock,
                          udp_socket_b=sock_b)
    c.start()
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.connect(("127.0.0.1", c.udp_port_b))  # takes replies from B's port only
    probe.settimeout(5.0)
    done = threading.Event()
    sent: dict[str, set] = {"a": set(), "b": set()}
    devices = [threading.Thread(target=ns["play"], daemon=True, kwargs=dict(
        port=port, slot=0, seconds=WAIT_S, until=done.is_set,
        on_send=lambda fx, fy, who=who: sent[who].add((fx, fy))))
        for who, port in (("a", c.udp_port), ("b", c.udp_port_b))]
    try:
        assert c.udp_port_b not in (None, c.udp_port)
        c.post(Create(code="PA", second_code="PB", protocol="dyad_live",
                      input_source="device", second_input_source="device"))
        wait_until(lambda: c.device is not None, 30, "the device link")
        probe.send(pack_packet(1, 0, 0, 0.0, 0.0, 0.0))  # slot 0, to B's port: B's
        reply = probe.recv(512)
        assert len(reply) == REPLY_V2.size and REPLY_V2.unpack(reply)[4] == 1  # slot 1's
        wait_until(lambda: c.device.statuses()[1]["stale"], 30, "the probe gone stale")
        for device in devices:
            device.start()
        wait_until(lambda: not any(st["stale"] for st in c.device.statuses()), 30,
                   "both devices live")
        statuses = c.device.statuses()
        assert statuses[1]["port_b"] == c.udp_port_b and statuses[0]["foreign"] == 0
        assert f"B's port {c.udp_port_b}" in device_markdown(statuses)
        for slot, page in ((0, 21), (1, 22)):
            c.post(AssignPage(slot=slot, client_id=page))
            c.post(Consent(agreed=True, slot=slot))
        wait_until(lambda: _status(c) == SessionStatus.CONSENTED, 30, "both consents")
        c.post(StartBlock())
        wait_until(lambda: _status(c) in (SessionStatus.BREAK, SessionStatus.COMPLETED), WAIT_S,
                   "the individual set's end")
    finally:
        done.set()
        for device in devices:
            if device.is_alive():
                device.join(5)
        c.stop()
        if c.loop is not None:
            c.loop.stop()
        probe.close()
        sock.close()
        sock_b.close()
    conn = raw_connection(store)
    try:
        blocks = conn.execute("SELECT b.id, p.code FROM blocks b JOIN participants p ON "
                              "p.id = b.participant_id WHERE b.status = 'completed'").fetchall()
        assert sorted(code for _, code in blocks) == ["PA", "PB"]
        for block_id, code in blocks:
            own, other = (sent["a"], sent["b"]) if code == "PA" else (sent["b"], sent["a"])
            stored = [(s[SampleColumn.FHX], s[SampleColumn.FHY])
                      for (trial_id,) in conn.execute("SELECT id FROM trials WHERE block_id = ?",
                                                      (block_id,))
                      for s in store.samples_of(trial_id)]
            moving = [f for f in stored if f != (0.0, 0.0)]
            assert len(moving) > 0.5 * len(stored), code
            assert all(f in own for f in moving), code
            # the two devices play alike from alike states (a few forces are equal to the
            # bit), but nearly every one stored is its own device's alone
            assert sum(f not in other for f in moving) > 0.95 * len(moving), code
            # each block's samples name the packets of its own device (its lane's first
            # input): every force a packet's, the stale steps' zeros none's
            rows = conn.execute("SELECT s.fhx, s.fhy, s.device_seq, s.device2_seq FROM samples s "
                                "JOIN trials t ON t.id = s.trial_id WHERE t.block_id = ?",
                                (block_id,)).fetchall()
            assert all(q2 is None for *_, q2 in rows), code
            assert all(q is not None for fx, fy, q, _ in rows if (fx, fy) != (0.0, 0.0)), code
    finally:
        store.close()  # conn is the store's own connection: the store closes it
