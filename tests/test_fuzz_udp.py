"""Fuzzing the UDP device input: random, truncated, huge and near-valid packets.

Every datagram is checked against an independent reading of the STN1 rules
(``_oracle``): a malformed one is counted once in ``malformed`` and changes neither the
force nor the sequence state; a valid one is accepted, or counted ``out_of_order`` when
its sequence number is not newer. The force the loop reads is always the one of the last
accepted packet (or zero when stale). Thousands of cases go through the receiver's
packet handler directly (``UdpDeviceLink._handle``, what the receiver thread calls per
datagram); a seeded stream of junk also goes through a real socket to the receiver thread.
"""

from __future__ import annotations

import math
import os
import random
import socket
import struct
import sys
import time

import pytest
from conftest import wait_until
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from station.loop import udp_input as ui

ADDR = ("127.0.0.1", 40000)
SETTINGS = dict(deadline=None, database=None, suppress_health_check=list(HealthCheck))
FLOATS = (st.floats(allow_nan=True, allow_infinity=True)
          | st.sampled_from([0.0, -0.0, 1.0, 199.9, 200.0, 200.1, 1.99, 2.0, 2.01, 1e308,
                             5e-324, 2.2250738585072014e-308, 2.2e-308, math.nan, math.inf,
                             -math.inf]))


@st.composite
def packets(draw):
    """Random bytes, or STN1 packets with fields drawn near and far from the rules."""
    kind = draw(st.integers(0, 5))
    if kind == 0:
        return draw(st.binary(max_size=80))
    if kind == 1:
        return os.urandom(draw(st.sampled_from([0, 1, 35, 36, 37, 1000, 65507])))
    magic = draw(st.sampled_from([ui.MAGIC, ui.MAGIC, ui.MAGIC, b"STN0", b"STS1", b"\0\0\0\0"]))
    version = draw(st.sampled_from([1, 1, 1, 0, 2, 3, 4, 5, 255]))
    pkind = draw(st.sampled_from([1, 2, 1, 2, 0, 3, 255]))
    slot = draw(st.sampled_from([0, 1, 0, 1, 2, 65535]))
    seq = draw(st.integers(0, 2**32 - 1) | st.integers(0, 3 * ui.SEQ_WINDOW))
    values = [draw(FLOATS) for _ in range(3)]
    data = ui.PACKET.pack(magic, version, pkind, slot, seq, *values)
    if kind == 3:  # truncated or extended
        cut = draw(st.integers(0, 72))
        data = data[:cut] if cut < 36 else data + bytes(cut - 36)
    return data


def _oracle(data: bytes, max_force: float = 200.0, max_pos: float = 2.0):
    """(slot, seq, kind, x, y) of a valid packet per the protocol document, "over" for a
    well-formed one over the limit, else None (malformed)."""
    if len(data) != 36:
        return None
    magic, version, kind, slot, seq, t, x, y = struct.unpack("<4sBBHIddd", data)
    if magic != b"STN1" or version not in (1, 2, 3, 4) or kind not in (1, 2) or slot not in (0, 1):
        return None
    if not all(math.isfinite(v) and (v == 0 or abs(v) >= sys.float_info.min)
               for v in (t, x, y)):  # finite and not subnormal
        return None
    if math.hypot(x, y) > (max_force if kind == 1 else max_pos):
        return "over"
    return slot, seq, kind, x, y


class _Clock:
    """A clock the test moves: packets arrive 1 ms apart, never stale unless moved."""

    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


@pytest.fixture(scope="module")
def link():
    """One link (socket + receiver thread) for all examples; nothing is sent to its port."""
    with ui.UdpDeviceLink(port=0, clock=_Clock(), stale_after_s=10.0) as shared:
        yield shared


@pytest.mark.slow
@settings(max_examples=5000, **SETTINGS)
@given(stream=st.lists(packets(), min_size=1, max_size=12))
def test_random_packets_are_counted_and_never_change_the_force_wrongly(link, stream):
    clock = link.clock
    link.malformed = link.over_limit = 0  # a fresh receive state for this example
    link.slots = {s: ui._Slot() for s in ui.SLOTS}
    inputs = {s: ui.UdpForceInput(slot=s, link=link, stale_after_s=10.0) for s in (0, 1)}
    expect = {0: None, 1: None}  # last accepted (seq, kind, x, y) per slot
    malformed = over_limit = 0
    out_of_order = {0: 0, 1: 0}
    for data in stream:
        clock.t += 0.001
        link._handle(data, ADDR)
        v = _oracle(data)
        if v is None:
            malformed += 1
        elif v == "over":
            over_limit += 1
        else:
            slot, seq, kind, x, y = v
            last = expect[slot]
            if last is not None and not ui.seq_newer(seq, last[0]):
                out_of_order[slot] += 1
            elif last is not None and (seq - last[0]) % 2**32 > ui.SEQ_WINDOW:
                malformed += 1  # a jump beyond the window while the slot is live
            else:
                expect[slot] = (seq, kind, x, y)
        assert link.malformed == malformed and link.over_limit == over_limit
        for s in (0, 1):
            assert link.slots[s].out_of_order == out_of_order[s]
            latest = link.slots[s].latest
            if expect[s] is None:
                assert latest is None
                assert inputs[s].force(0.0, 1e-3, "idle", 0.0, 0.0, 0.0, 0.0) == (0.0, 0.0)
                continue
            seq, kind, x, y = expect[s]
            assert latest.seq == seq and latest.kind == kind
            fx, fy = inputs[s].force(0.0, 1e-3, "idle", 0.0, 0.0, 0.0, 0.0)
            assert math.isfinite(fx) and math.isfinite(fy)
            if kind == ui.KIND_FORCE:
                assert (fx, fy) == (x, y)
            else:  # a position device: spring-damper force, clipped to 200 N
                assert math.hypot(fx, fy) <= 200.0 + 1e-9
    assert inputs[0].status()["malformed"] == malformed


def test_a_junk_stream_through_a_real_socket_is_counted_and_ignored():
    rng = random.Random(77)
    inp = ui.UdpForceInput(port=0, stale_after_s=5.0)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        good = ui.pack_packet(ui.KIND_FORCE, 0, 1, 0.0, 1.5, -0.5)
        sock.sendto(good, ("127.0.0.1", inp.port))
        wait_until(lambda: inp.status()["received"] >= 1, 10.0, "the good packet")
        junk = []
        for k in range(3000):
            choice = k % 6
            if choice == 0:
                data = os.urandom(rng.randint(0, 200))
            elif choice == 1:
                data = good[: rng.randint(0, 35)]
            elif choice == 2:
                data = good + os.urandom(rng.randint(1, 50))
            elif choice == 3:
                data = os.urandom(rng.choice([9000, 30000, 65507]))
            elif choice == 4:
                data = ui.PACKET.pack(ui.MAGIC, 1, 1, 0, 2 + k, 0.0, math.nan, 0.0)
            else:
                data = ui.PACKET.pack(ui.MAGIC, 1, 1, 0, 2 + k, 0.0, 150.0, 150.0)
            assert _oracle(data) in (None, "over")  # malformed, or over the force limit
            junk.append(data)
        for i, data in enumerate(junk):
            sock.sendto(data, ("127.0.0.1", inp.port))
            if i % 50 == 0:
                time.sleep(0.005)  # let the receiver drain (the socket buffer is finite)
        end = time.monotonic() + 5
        over = sum(_oracle(d) == "over" for d in junk)
        while inp.status()["malformed"] + inp.status()["over_limit"] < len(junk) and \
                time.monotonic() < end:
            time.sleep(0.005)
        status = inp.status()
        # loopback UDP may still drop a few datagrams when the receiver thread is starved of
        # CPU (a busy machine): what matters is that none was accepted
        assert 0.9 * len(junk) <= status["malformed"] + status["over_limit"] <= len(junk), \
            status
        assert 0.9 * over <= status["over_limit"] <= over, status
        assert status["received"] == 1 and status["last_seq"] == 1
        assert inp.force(0.0, 1e-3, "idle", 0.0, 0.0, 0.0, 0.0) == (1.5, -0.5)
        assert inp.link.alive
    finally:
        sock.close()
        inp.close()
