"""The external device as a lab connects one: the minimal client printed in docs/udp.md,
run as printed, plays sessions through a real station (store, controller, loop process,
the device port bound at start-up as ``station serve`` binds it).

* A short protocol played to the end, with a stray sender beside the device (byte-swapped,
  subnormal and foreign packets): every trial ends by the task's rules, every stored F_h
  is, bit for bit, a force the client sent, and the stray's packets are counted in the
  trial rows, never obeyed.
* The client goes silent mid-reach: the trial ends ``aborted`` with ``abort_reason``
  ``device_stale`` and its device record, it is repeated at the end of the block, the
  block paused for ``device_stale`` and went on by itself once the stream was back, and
  the stale episode is in the audit trail.
* The layout tables match the station's struct formats: the packet and the replies of
  versions 1, 2 and 3 (the partner's force), each where the previous one ended.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import (ROOT, device_controller, device_protocol, doc_client_code,
                      start_doc_client, wait_until)

from station.session.commands import Consent, Create, StartBlock
from station.store.db import Store
from station.vocabulary import SampleColumn

PROTOCOL = device_protocol(
    "device_doc", title="Device client test",
    description="Three short trials with the obstacle, for the documented device client.",
    consent_version="d-1", consent_text="Synthetic consent for the device client test.",
    repeats=3)


@pytest.fixture
def station(tmp_path):
    yield from device_controller(tmp_path, PROTOCOL, "device_doc.toml")


def _start(c) -> int:
    c.post(Create(code="P-DEV", protocol="device_doc", input_source="device"))
    c.post(Consent(agreed=True))
    c.post(StartBlock())
    c.wait_idle()
    assert c.engine is not None and c.device is not None and c.device.port == c.udp_port
    return c.engine.session_id


#: A stray sender beside the device (argv: port, stop file): at about 1 kHz in turn a
#: big-endian STN1 packet (7 N), one with a subnormal force (3.04e-319 N, the issue's
#: byte-reversed 2 N) and a valid packet from its own address (9 N): malformed,
#: byte-swapped, foreign; none may ever act on the point.
STRAY = r"""
import os, socket, struct, sys, time
port, stop = int(sys.argv[1]), sys.argv[2]
LE, BE = struct.Struct("<4sBBHIddd"), struct.Struct(">4sBBHIddd")
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
k = 0
while not os.path.exists(stop):
    t = time.monotonic()
    data = (BE.pack(b"STN1", 2, 1, 0, k, t, 7.0, 0.0), LE.pack(b"STN1", 2, 1, 0, k, t,
            3.04e-319, 3.04e-319), LE.pack(b"STN1", 2, 1, 0, k, t, 9.0, -9.0))[k % 3]
    s.sendto(data, ("127.0.0.1", port))
    k += 1
    time.sleep(0.001)
"""


def _play(c, session_id: int, tmp_path, mode: str = "steady",
          timeout_s: float = 90.0, stray: bool = False) -> set:
    """Play the session with the doc's client (another process) until it completes;
    returns the set of forces the client sent."""
    code = tmp_path / "doc_client.py"
    code.write_text(doc_client_code(), encoding="utf-8")
    out = tmp_path / "sent.txt"
    proc = start_doc_client(code, c.udp_port, out, mode)
    strays = None
    if stray:  # once the device holds the slot (else the stray's valid packets open it)
        wait_until(lambda: c.device.status()["received"] > 0, 30, "the device's first packet")
        strays = subprocess.Popen([sys.executable, "-c", STRAY, str(c.udp_port),
                                   str(out) + ".stop"])
    try:
        wait_until(lambda: c.store.get_session(session_id).status == "completed",
                   timeout_s, "the session completed")
    finally:
        Path(str(out) + ".stop").touch()
        proc.wait(20)
        if strays is not None:
            strays.wait(20)
    sent = set()
    for line in out.read_text().splitlines():
        fx, fy = line.split()
        sent.add((float(fx), float(fy)))
    return sent


def _trials(store, session_id: int) -> list[dict]:
    return [t for b in store.blocks_of(session_id) for t in store.trials_of(b.id)]


def _stored_forces(store, trial_id: int) -> list[tuple[float, float]]:
    return [(r[SampleColumn.FHX], r[SampleColumn.FHY]) for r in store.samples_of(trial_id)]


@pytest.mark.slow
def test_the_documented_client_plays_a_protocol_and_the_stored_forces_are_the_sent_ones(
        station, tmp_path):
    c = station
    sid = _start(c)
    sent = _play(c, sid, tmp_path, stray=True)
    trials = _trials(c.store, sid)
    assert [t.ordinal for t in trials] == [0, 1, 2]
    assert all(t.outcome in ("success", "collision", "timeout") for t in trials), trials
    assert sum(t.outcome == "success" for t in trials) >= 2  # the client does the task
    for t in trials:
        forces = _stored_forces(c.store, t.id)
        assert forces[0] == (0.0, 0.0)  # target onset: no force acted yet
        assert set(forces[1:]) <= sent  # every later one is a force the device sent
        assert not {(7.0, 0.0), (9.0, -9.0), (3.04e-319, 3.04e-319)} & set(forces)
        # the stray's packets were counted in every trial, and obeyed in none
        assert (t.device_received or 0) > 500 and t.device_malformed > 0
        assert t.device_foreign > 0 and t.abort_reason is None
        assert 0 <= t.device_longest_gap_s < 0.3


@pytest.mark.slow
def test_a_stall_mid_reach_aborts_the_trial_which_is_repeated_and_recorded(station, tmp_path):
    c = station
    sid = _start(c)
    sent = _play(c, sid, tmp_path, "stall")
    trials = _trials(c.store, sid)
    # trial 1 aborted, then repeated at the end of the block as ordinal 3
    assert [t.ordinal for t in trials] == [0, 1, 2, 3], [
        (t.ordinal, t.outcome, t.abort_reason, t.missed_deadlines,
         t.device_longest_gap_s) for t in trials]
    bad = trials[1]
    assert (bad.outcome, bad.abort_reason) == ("aborted", "device_stale")
    assert trials[3].repeat_of_ordinal == 1 and trials[3].outcome != "aborted"
    assert bad.device_longest_gap_s > 0.3  # the gap that ended it (device.max_gap_s)
    assert bad.device_longest_gap_s < 0.3 + 0.2  # ended soon after max_gap_s
    assert bad.device_stale_s > 0.03
    # a stall is not a force: the silent stretch is stored as zero force, never as sent
    # values, and the trial says why it has zeros
    assert set(_stored_forces(c.store, bad.id)[1:]) <= sent | {(0.0, 0.0)}
    events = [(e.kind, json.loads(e.detail) if isinstance(e.detail, str)
               else e.detail) for e in c.store.events_of(sid)]
    kinds = [k for k, _ in events]
    assert "device_stale_started" in kinds and "device_stale_ended" in kinds
    # the stall began in the reach, and is recorded there (not as the idle after the abort)
    assert [d["phase"] for k, d in events if k == "device_stale_started"][0] == "reach"
    assert any(d["duration_s"] is not None and 0.7 <= d["duration_s"] < 2.0 and d["slot"] == 0
               for k, d in events if k == "device_stale_ended"), events
    paused = [d for k, d in events if k == "session_paused"]
    assert paused and all(d.get("reason") == "device_stale" for d in paused), events
    assert "device_stream_back" in kinds
    # the block went on by itself after the stall (also once at the start: the block was
    # started before the client's first packet)
    assert "device_stream_back" in kinds[kinds.index("device_stale_started"):]
    # the report counts it under data quality
    from station.analysis.load import load_session
    from station.analysis.quality import session_quality

    (row,) = session_quality(load_session(c.store.path, sid))
    assert (row["aborted"], row["aborted_device_stale"]) == (1, 1)


def test_the_device_record_migration_spells_out_every_abort_reason_and_refuses_others(
        tmp_path):
    from station.store.schema import MIGRATIONS
    from station.vocabulary import TRIAL_ABORT_REASONS

    # the newest migration that (re)defines the column's CHECK spells out every reason
    sql = [m.sql for m in MIGRATIONS if "ADD COLUMN abort_reason TEXT CHECK" in m.sql][-1]
    assert sql.count("abort_reason = '") == len(TRIAL_ABORT_REASONS)
    assert all(f"abort_reason = '{r}'" in sql for r in TRIAL_ABORT_REASONS)
    import sqlite3

    from store_fixtures import raw_connection

    with Store.open(tmp_path / "m.db") as store:
        conn = raw_connection(store)
        cols = {r[1] for r in conn.execute("PRAGMA table_info(trials)")}
        assert {"abort_reason", "device_stale_s", "device_longest_gap_s", "device_received",
                "device_malformed", "device_out_of_order", "device_foreign"} <= cols
        with pytest.raises(sqlite3.IntegrityError, match="CHECK constraint"):
            conn.execute("INSERT INTO trials (block_id, ordinal, target_distance_m, "
                         "target_width_m, target_x, target_y, start_x, start_y, "
                         "index_of_difficulty, outcome, n_samples, started_at, ended_at, "
                         "abort_reason) VALUES (1, 0, 0.1, 0.01, 0, 0, 0, 0, 1, 'aborted', 0, "
                         "'t', 't', 'cosmic_ray')")


def test_the_documented_layouts_are_the_stations():
    """Each layout table in docs/udp.md names the station's struct format and its size, and
    its rows run without a gap from where the previous version's reply ended to the size:
    the packet (36 bytes) and the replies of versions 1 (160), 2 (216), 3 (232, the
    partner's force) and 4 (248, the point's mass and damping last)."""
    import struct

    from station.loop import udp_input as ui

    text = (ROOT / "docs" / "udp.md").read_text(encoding="utf-8")
    sections = re.split(r"\n(?=##+ )", text)

    def table(heading: str) -> tuple[str, list[tuple[int, int]]]:
        (section,) = [s for s in sections if s.startswith(heading)]
        fmt = re.search(r"`(<[^`]+)`", section.splitlines()[0]).group(1)
        rows = [(int(m.group(1)), int(m.group(2)))
                for m in re.finditer(r"^\| (\d+) \| (\d+) \|", section, re.M)]
        return fmt, rows

    layouts = [("## Device -> station: 36 bytes", ui.PACKET, 0),
               ("### Version 1: 160 bytes", ui.REPLY, 0),
               ("### Version 2: 216 bytes", ui.REPLY_V2, ui.REPLY.size),
               ("### Version 3: 232 bytes", ui.REPLY_V3, ui.REPLY_V2.size),
               ("### Version 4: 248 bytes", ui.REPLY_V4, ui.REPLY_V3.size)]
    for heading, layout, first in layouts:
        fmt, rows = table(heading)
        assert fmt == layout.format and struct.calcsize(fmt) == layout.size, heading
        assert rows[0][0] == first, heading
        for (offset, size), (next_offset, _) in zip(rows, rows[1:]):
            assert offset + size == next_offset, (heading, offset)
        assert rows[-1][0] + rows[-1][1] == layout.size, heading
    assert ui.VERSIONS == (1, 2, 3, 4)
    assert "version not 1, 2, 3 or 4" in text
