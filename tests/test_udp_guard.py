"""Packets that cannot take over a slot, and what the device input records per trial.

Real UDP sockets to a polled :class:`~station.loop.udp_input.UdpDeviceLink`; the loop's
clock is a test clock where the staleness rules need exact times. Byte-swapped, subnormal,
foreign-sender, sequence-jump and wrong-slot packets are counted and never obeyed; the
trial record has the reach-phase gap and stale time; a version-1 device still gets
version-1 replies, a version-2 device gets the task.
"""

from __future__ import annotations

import math
import socket
import struct
import time

import pytest
from conftest import wait_until

from station.loop import udp_input as ui
from station.loop.core import StationCore, TrialSetup
from station.model.geometry import make_geometry
from station.model.plant import PointMass
from station.model.trial import TrialRules

BE = struct.Struct(">4sBBHIddd")  # a sender that forgot the byte order


class Clock:
    def __init__(self, t: float = 100.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


class Sender:
    """A device socket of its own (its own address)."""

    def __init__(self, port: int):
        self.addr = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def force(self, seq: int, fx: float, fy: float = 0.0, *, slot: int = 0, version: int = 2,
              t: float = 1.0) -> None:
        self.send(ui.pack_packet(ui.KIND_FORCE, slot, seq, t, fx, fy, version=version))

    def reply(self) -> bytes:
        return self.sock.recv(65536)

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def polled():
    clock = Clock()
    inp = ui.UdpForceInput(port=0, stale_after_s=0.05, clock=clock, receiver="poll",
                           slots=(0,), max_gap_s=0.1)
    a, b = Sender(inp.port), Sender(inp.port)
    yield inp, clock, a, b
    a.close()
    b.close()
    inp.close()


def _drain(inp, expected: int) -> None:
    """Poll until ``expected`` datagrams were read (they are in flight on loopback)."""
    got = [0]

    def read():
        got[0] += inp.link.poll()
        return got[0] >= expected

    wait_until(read, 10.0, f"{expected} datagrams read", poll_s=0.002)


def _force(inp):
    return inp.force(0.0, 1e-3, "idle", 0.0, 0.0, 0.0, 0.0)


def test_a_byte_swapped_packet_is_detected_counted_and_not_obeyed(polled):
    inp, clock, a, _ = polled
    a.force(0, 1.5)
    _drain(inp, 1)
    # the stray: a big-endian STN1 packet (seq 5 reads as 83,886,080, 2 N as 3e-319)
    a.send(BE.pack(b"STN1", 2, 1, 0, 5, 1.0, 2.0, 0.0))
    a.send(BE.pack(b"STN1", 1, 1, 1, 6, 1.0, 0.5, 0.25))  # slot 1 reads as 256
    _drain(inp, 2)
    st = inp.status()
    assert (st["malformed"], st["byte_swapped"], st["received"]) == (2, 2, 1)
    assert _force(inp) == (1.5, 0.0) and st["last_seq"] == 0


def test_byte_swapped_counts_only_packets_plausible_swapped_and_implausible_as_sent(polled):
    """Little-endian packets with a denormal or a 1e300 force are malformed, not
    byte-swapped (their timestamp is plausible as sent, and implausible reversed); a
    big-endian sender's packets are both (plausible swapped, implausible as sent)."""
    inp, clock, a, _ = polled
    a.force(0, 1.5, t=12345.678)
    _drain(inp, 1)
    t = 12345.679  # a device's clock, as the device sends it (little-endian)
    little = [ui.pack_packet(1, 0, 1, t, 3.04e-319, 3.04e-319),  # the denormal
              ui.pack_packet(1, 0, 2, t, 1e300, 0.0),  # garbage far over any limit
              ui.pack_packet(1, 0, 3, t, 5e-324, 0.0)]
    for data in little:
        a.send(data)
    _drain(inp, len(little))
    st = inp.status()
    assert (st["malformed"], st["byte_swapped"], st["over_limit"]) == (2, 0, 1)
    big = [BE.pack(b"STN1", 2, 1, 0, 4, t, 2.0, 0.0),
           BE.pack(b"STN1", 2, 1, 0, 5, t + 0.001, -3.5, 1.25),
           BE.pack(b"STN1", 2, 2, 0, 6, 0.5, 0.01, -0.02)]  # a position device
    for data in big:
        a.send(data)
    _drain(inp, len(big))
    st = inp.status()
    assert (st["malformed"], st["byte_swapped"]) == (2 + len(big), len(big))
    assert _force(inp) == (1.5, 0.0) and st["received"] == 1


def test_forces_over_the_limit_for_longer_than_the_stale_limit_in_a_trial_are_flagged(
        polled):
    """A saturating device: its over-limit packets are counted (not malformed), never
    obeyed; in the reach, once only such packets came for longer than the stale limit
    (50 ms), over_limit_exceeded is set (the loop aborts: device_over_limit), before the
    gap rule (max_gap_s 0.1 s) would; the trial record counts them. Outside trials the
    same stream only goes stale."""
    inp, clock, a, _ = polled
    a.force(0, 1.0)
    _drain(inp, 1)
    inp.force(0.0, 1e-3, "idle", 0.0, 0.0, 0.0, 0.0)
    for seq in range(1, 4):  # idle: counted, stale, no flag
        clock.t += 0.03
        a.force(seq, 250.0)
        _drain(inp, 1)
        assert _force(inp) == (0.0, 0.0) or clock.t - 100.0 < 0.05
    assert not inp.over_limit_exceeded and inp.status()["over_limit"] == 3
    a.force(10, 1.0)
    _drain(inp, 1)
    inp.begin_trial(None, False, 0.01)
    assert inp.force(0.0, 1e-3, "reach", 0.0, 0.0, 0.0, 0.0) == (1.0, 0.0)
    assert inp.used_seq == 10
    for k, seq in enumerate(range(11, 20)):
        clock.t += 0.01
        a.force(seq, 0.0, 300.0)
        _drain(inp, 1)
        f = inp.force(0.0, 1e-3, "reach", 0.0, 0.0, 0.0, 0.0)
        assert f in ((1.0, 0.0), (0.0, 0.0))  # never the 300 N
        if inp.over_limit_exceeded:
            break
    assert inp.over_limit_exceeded and inp.used_seq is None
    assert 0.05 < clock.t - 100.0 - 0.09 <= 0.07  # 50-70 ms after the last valid packet
    assert not inp.gap_exceeded
    inp.end_trial()
    assert inp.trial_record.over_limit == k + 1 and inp.trial_record.malformed == 0


def test_a_stall_records_the_phase_it_began_in(polled):
    inp, clock, a, _ = polled
    a.force(0, 1.0)
    _drain(inp, 1)
    inp.force(0.0, 1e-3, "reach", 0.0, 0.0, 0.0, 0.0)
    clock.t += 0.01
    inp.force(0.0, 1e-3, "dwell", 0.0, 0.0, 0.0, 0.0)  # live in the dwell, then silent
    clock.t += 0.06
    inp.force(0.0, 1e-3, "return", 0.0, 0.0, 0.0, 0.0)  # stale by now, in the return
    assert inp.episodes[-1].phase == "dwell" and inp.status()["episode_phase"] == "dwell"


def test_subnormal_and_non_finite_values_are_malformed_and_out_of_limit_ones_over_limit(
        polled):
    inp, clock, a, _ = polled
    a.force(0, 1.0)
    _drain(inp, 1)
    bad = [ui.pack_packet(1, 0, 1, 1.0, 3.04e-319, 3.04e-319),
           ui.pack_packet(1, 0, 2, 5e-324, 1.0, 0.0),  # subnormal timestamp
           ui.pack_packet(1, 0, 3, 1.0, math.inf, 0.0),
           ui.pack_packet(1, 0, 4, 1.0, 0.0, 250.0)]  # over the 200 N limit
    for data in bad:
        a.send(data)
    _drain(inp, len(bad))
    st = inp.status()
    assert st["malformed"] == 3 and st["over_limit"] == 1 and st["byte_swapped"] == 0
    assert st["received"] == 1
    assert _force(inp) == (1.0, 0.0)
    a.force(5, 0.0, 1e-300)  # a tiny but normal value is a value
    _drain(inp, 1)
    assert _force(inp) == (0.0, 1e-300)


def test_a_slot_is_bound_to_its_sender_until_that_sender_is_silent_for_half_a_second(polled):
    inp, clock, a, b = polled
    a.force(0, 1.0)
    _drain(inp, 1)
    for k in range(3):  # a second sender, with newer sequence numbers: not obeyed
        b.force(10 + k, -9.0)
    _drain(inp, 3)
    st = inp.status()
    assert st["foreign"] == 3 and st["received"] == 1 and _force(inp) == (1.0, 0.0)
    assert inp.publish_state(ui.StationState())
    assert len(a.reply()) == ui.REPLY_V2.size  # the reply goes to the bound sender only
    b.sock.settimeout(0.05)
    with pytest.raises(TimeoutError):
        b.reply()
    clock.t += 0.051  # the bound sender is stale (F_h = 0) but still holds the slot
    assert _force(inp) == (0.0, 0.0) and inp.stale
    b.force(20, -9.0)
    _drain(inp, 1)
    assert inp.status()["foreign"] == 4 and _force(inp) == (0.0, 0.0)
    a.force(0, 1.5)  # the bound sender itself resumes with any sequence number
    _drain(inp, 1)
    assert _force(inp) == (1.5, 0.0) and inp.status()["received"] == 2
    clock.t += ui.REBIND_AFTER_S + 0.001  # silent for 0.5 s: another sender may open it
    b.force(0, -2.0)  # a restarted device: new address, sequence from 0
    _drain(inp, 1)
    assert _force(inp) == (-2.0, 0.0) and inp.status()["received"] == 3
    a.force(1, 1.0)  # now the old sender is the foreign one
    _drain(inp, 1)
    assert inp.status()["foreign"] == 5 and _force(inp) == (-2.0, 0.0)


def test_sequence_jumps_beyond_the_window_are_malformed(polled):
    inp, clock, a, _ = polled
    a.force(100, 1.0)
    _drain(inp, 1)
    a.force(100 + ui.SEQ_WINDOW + 1, 7.0)  # too far ahead while live
    a.force(100 + ui.SEQ_WINDOW, 2.0)  # the edge of the window: fine
    _drain(inp, 2)
    st = inp.status()
    assert st["malformed"] == 1 and st["received"] == 2 and _force(inp) == (2.0, 0.0)
    clock.t += 0.06  # stale: a restarted device may jump anywhere
    a.force(3_000_000_000, 4.0)
    _drain(inp, 1)
    assert _force(inp) == (4.0, 0.0) and inp.status()["malformed"] == 1


def test_packets_for_a_slot_the_session_does_not_use_are_wrong_slot(polled):
    inp, clock, a, _ = polled
    a.force(0, 1.0, slot=1)
    a.force(0, 1.0, slot=2)  # no such slot at all: malformed
    _drain(inp, 2)
    st = inp.status()
    assert (st["wrong_slot"], st["malformed"], st["received"]) == (1, 1, 0)
    assert inp.link.slots[1].latest is None and _force(inp) == (0.0, 0.0)


def _core_with_trial(inp, hold_s: float = 0.001):
    g = make_geometry(0.15, 0.02, start_xy=(0.0, -0.12))
    plant = PointMass(2.0, 8.0)
    plant.place(0.0, -0.12)
    core = StationCore(plant, 1e-3, [inp])
    inp.core = core
    return core, g, TrialSetup(g, TrialRules(), hold_at_start_s=hold_s)


def test_version_1_devices_get_version_1_replies_and_version_2_the_task(polled):
    inp, clock, a, _ = polled
    core, g, setup = _core_with_trial(inp, hold_s=0.5)
    a.force(0, 0.0, version=1)
    _drain(inp, 1)
    core.step()
    assert inp.publish_core(core)
    r1 = a.reply()
    assert len(r1) == ui.REPLY.size and r1[4] == 1 and r1[6] & ui.FLAG_BOUNDED == 0
    a.force(1, 0.0, version=2)
    _drain(inp, 1)
    core.step()
    assert inp.publish_core(core)
    r2 = ui.REPLY_V2.unpack(a.reply())
    assert r2[1] == 2 and r2[2] == 0 and r2[3] & ui.FLAG_BOUNDED  # idle: the wall
    assert all(math.isnan(v) for v in r2[-7:])  # no trial armed: no task
    core.arm(setup)
    for _ in range(100):
        core.step()
    a.force(2, 0.0)
    _drain(inp, 1)
    core.step()
    assert inp.publish_core(core)
    r = ui.REPLY_V2.unpack(a.reply())
    start_x, start_y, start_r, point_r, hold, dwell, left = r[-7:]
    assert r[2] == ui.PHASE_CODES["hold"] and r[3] & ui.FLAG_BOUNDED  # not started yet
    assert (start_x, start_y) == (g.start_x, g.start_y)
    assert (start_r, point_r, hold, dwell) == (TrialRules().start_radius_m,
                                               TrialRules().point_radius_m, 0.5, 0.5)
    assert left == pytest.approx(0.5 - core.hold_s) and 0.35 < left < 0.45
    assert math.isnan(r[-14])  # the target is not shown before target onset


def test_outside_trials_a_virtual_wall_bounds_the_point_to_the_task_area():
    area = (-0.1, -0.15, 0.1, 0.2)
    inp = ui.UdpForceInput(port=0, stale_after_s=10.0, receiver="poll", area_m=area)
    try:
        core, g, setup = _core_with_trial(inp)
        s = Sender(inp.port)
        s.force(0, 2.0)  # the 2 N that took the point to x = 2.5 m in a break
        _drain(inp, 1)
        for _ in range(5000):  # 5 s of a break
            core.step()
        # at rest against the wall at x = 0.1 m: 2 N / 5000 N/m = 0.4 mm past it
        assert core.plant.x == pytest.approx(0.1 + 2.0 / ui.WALL_K_N_PER_M, abs=1e-5)
        assert abs(core.plant.vx) < 1e-4 and core.last_fh[0] == pytest.approx(0.0, abs=0.01)
        assert inp.last_force == (2.0, 0.0)  # what the device pushed (the reply's F_h)
        s.force(1, -200.0)  # the largest valid force, the other way
        _drain(inp, 1)
        for _ in range(5000):
            core.step()
        assert core.plant.x == pytest.approx(-0.1 - 200.0 / ui.WALL_K_N_PER_M, abs=1e-4)
        s.force(2, 0.0)
        _drain(inp, 1)
        core.plant.place(g.start_x, g.start_y)
        core.arm(setup)
        for _ in range(3):
            core.step()
        assert core.mode == "trial"
        s.force(3, 2.0)
        _drain(inp, 1)
        for _ in range(300):  # in a trial there is no wall: only the task's rules
            core.step()
        assert core.last_fh == (2.0, 0.0)
        s.close()
    finally:
        inp.close()


def test_the_trial_record_has_the_reach_phase_gap_stale_time_and_counts():
    clock = Clock()
    inp = ui.UdpForceInput(port=0, stale_after_s=0.05, clock=clock, receiver="poll",
                           max_gap_s=0.1)
    try:
        core, g, setup = _core_with_trial(inp)
        s = Sender(inp.port)
        seq = 0

        def step(send: bool, fx: float = 0.0):
            nonlocal seq
            if send:
                s.force(seq, fx, t=clock.t)
                seq += 1
                _drain(inp, 1)
            clock.t += 1e-3
            return core.step()

        step(True)
        core.arm(setup)
        for _ in range(3):  # the hold (1 ms), then target onset
            step(True)
        assert core.phase == "reach"
        for _ in range(20):
            assert step(True, 1.0) is None
        s.send(b"junk")
        _drain(inp, 1)
        for _ in range(80):  # the device stalls for 80 ms: stale after 50
            assert step(False) is None
        assert inp.stale and not inp.gap_exceeded
        assert inp.episodes[-1].end_s is None
        for _ in range(10):
            step(True, 1.0)
        assert not inp.stale and inp.episodes[-1].end_s is not None
        assert inp.episodes_ended == 1
        episode = inp.episodes[-1]
        assert episode.end_s - episode.start_s == pytest.approx(0.081, abs=1e-9)
        done = core.abort()
        rec = inp.trial_record
        assert done.outcome == "aborted"
        assert rec.longest_gap_s == pytest.approx(0.081, abs=1e-9)
        assert rec.stale_s == pytest.approx(0.031, abs=1.5e-3)  # ages 51..81 ms
        assert (rec.received, rec.malformed, rec.out_of_order, rec.foreign) == (32, 1, 0, 0)
        # a gap over max_gap_s (0.1 s) in the reach phase is flagged for the loop
        core.plant.place(g.start_x, g.start_y)  # back at the start, at rest
        step(True)
        core.arm(setup)
        for _ in range(3):
            step(True)
        assert core.phase == "reach"
        for _ in range(95):
            step(False)
        assert not inp.gap_exceeded
        for _ in range(10):
            step(False)
        assert inp.gap_exceeded and inp.trial_record is not None
        s.close()
    finally:
        inp.close()


def test_a_bound_socket_from_open_socket_and_the_backlog_discarded():
    sock = ui.open_socket("127.0.0.1", 0)
    port = sock.getsockname()[1]
    with pytest.raises(OSError):
        ui.open_socket("127.0.0.1", port)  # taken
    s = Sender(port)
    for k in range(5):  # sent while no session ran
        s.force(k, 9.0)
    time.sleep(0.05)
    assert ui.discard_queued(sock) == 5
    inp = ui.UdpForceInput(sock=sock, receiver="poll")
    try:
        assert inp.port == port and inp.link.poll() == 0
        s.force(0, 1.0)
        _drain(inp, 1)
        assert _force(inp) == (1.0, 0.0)
    finally:
        s.close()
        inp.close()
