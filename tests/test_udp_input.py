"""UDP device input on real sockets (127.0.0.1, ephemeral ports)."""

import importlib.util
import math
import os
import struct
import threading
import time
from pathlib import Path

import pytest
from conftest import wait_until

from station.loop import udp_input as ui
from station.loop.core import StationCore, TrialSetup
from station.model.geometry import make_geometry
from station.model.plant import PointMass
from station.model.trial import TrialRules

ROOT = Path(__file__).resolve().parents[1]


def _client_module():
    spec = importlib.util.spec_from_file_location(
        "udp_device_client", ROOT / "examples" / "udp_device_client.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


client = _client_module()


def sleep_until(deadline):
    while True:
        now = time.perf_counter()
        if now >= deadline:
            return
        time.sleep(deadline - now - 0.0015 if deadline - now > 0.002 else 0)


class FakeClock:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


def sender(port, seconds, fx, fy, rate_hz=1000.0, stop=None):
    """Send a constant force at rate_hz for `seconds` (thread target)."""
    with client.DeviceClient(port=port) as dev:
        t0 = time.perf_counter()
        for k in range(int(seconds * rate_hz)):
            if stop is not None and stop.is_set():
                return
            sleep_until(t0 + k / rate_hz)
            dev.send(fx, fy)


def test_formats_of_the_example_client_match_the_station():
    assert client.PACKET.format == ui.PACKET.format and client.PACKET.size == 36
    assert client.REPLY.format == ui.REPLY.format and client.REPLY.size == 160
    assert (client.MAGIC, client.REPLY_MAGIC, client.VERSION) == (ui.MAGIC, ui.REPLY_MAGIC,
                                                                  ui.VERSION)
    assert client.pack_packet(7, 1.5, 2.0, -3.0) == ui.pack_packet(1, 0, 7, 1.5, 2.0, -3.0)
    assert list(ui.PHASE_CODES) == list(client.PHASES)
    doc = (ROOT / "docs" / "udp.md").read_text()
    assert ui.PACKET.format in doc and ui.REPLY.format in doc


def test_constant_force_at_1_khz_drives_the_core_in_real_time():
    F, B = 4.0, 8.0
    inp = ui.UdpForceInput(port=0, stale_after_s=0.2)  # tolerant of a stalled test thread
    try:
        plant = PointMass(2.0, B)
        core = StationCore(plant, 1e-3, [inp])
        th = threading.Thread(target=sender, args=(inp.port, 1.4, F, 0.0))
        th.start()
        wait_until(lambda: inp.status()["received"] > 0, 10.0, "inp received > 0")
        replies = 0
        t0 = time.perf_counter()
        for k in range(1200):  # 1.2 s of 1 kHz steps in real time
            sleep_until(t0 + k * 1e-3)
            core.step()
            replies += inp.publish_core(core)
        vx = plant.vx
        status = inp.status()
        th.join()
    finally:
        inp.close()
    # M dv/dt = F - B v: v -> F/B with time constant M/B = 0.25 s (1 - e^-4.8 = 99 %)
    assert 0.93 * F / B < vx < 1.01 * F / B
    assert abs(plant.vy) < 1e-12 and plant.x > 0.3
    assert status["received"] > 1000 and status["malformed"] == 0
    assert 500 < status["packet_rate_hz"] < 1500
    assert 0 < replies <= status["received"]


def garbage_packets():
    good = ui.pack_packet(ui.KIND_FORCE, 0, 50, 1.0, 1.0, 1.0)
    return [
        os.urandom(36),  # random bytes of the right size
        os.urandom(7),
        b"",
        good[:20],  # truncated
        good + b"\x00",  # one byte too long
        b"\xff" * 60_000,  # huge
        b"XXXX" + good[4:],  # wrong magic
        good[:4] + bytes([5]) + good[5:],  # unknown version (the newest is 4)
        good[:4] + bytes([0]) + good[5:],  # version 0
        ui.PACKET.pack(ui.MAGIC, 1, 3, 0, 51, 1.0, 1.0, 1.0),  # unknown kind
        ui.PACKET.pack(ui.MAGIC, 1, 1, 2, 52, 1.0, 1.0, 1.0),  # slot 2
        ui.pack_packet(1, 0, 53, 1.0, math.nan, 0.0),  # NaN force
        ui.pack_packet(1, 0, 54, 1.0, 0.0, math.inf),  # inf force
        ui.pack_packet(1, 0, 55, math.nan, 0.0, 0.0),  # NaN timestamp
        ui.pack_packet(1, 0, 56, 1.0, 150.0, 150.0),  # |F| = 212 N > 200 N
        ui.pack_packet(2, 0, 57, 1.0, 3.0, 0.0),  # handle 3 m away
    ]


def test_garbage_is_counted_as_malformed_and_does_not_change_the_force():
    inp = ui.UdpForceInput(port=0, stale_after_s=10.0)
    try:
        with client.DeviceClient(port=inp.port) as dev:
            dev.send(2.0, -1.0)
            wait_until(lambda: inp.status()["received"] == 1, 10.0, "inp received == 1")
            bad = garbage_packets()
            for data in bad:
                dev.send_raw(data)
            # the last two are well-formed, over the force and the position limit
            wait_until(lambda: inp.status()["malformed"] == len(bad) - 2 and
                       inp.status()["over_limit"] == 2, 10.0, "every bad packet counted")
            time.sleep(0.05)
            st = inp.status()
            assert st["malformed"] == len(bad) - 2 and st["over_limit"] == 2
            assert st["received"] == 1 and st["last_seq"] == 0
            assert inp.force(0.0, 1e-3, "idle", 0.0, 0.0, 0.0, 0.0) == (2.0, -1.0)
            assert inp.link.alive
            dev.send(0.5, 0.25)  # still listening
            wait_until(lambda: inp.status()["received"] == 2, 10.0, "inp received == 2")
            assert inp.force(0.0, 1e-3, "idle", 0.0, 0.0, 0.0, 0.0) == (0.5, 0.25)
    finally:
        inp.close()
    assert not inp.link.alive


def test_stale_stream_sets_the_force_to_zero_within_the_timeout():
    stale_after = 0.05
    inp = ui.UdpForceInput(port=0, stale_after_s=stale_after)
    try:
        with client.DeviceClient(port=inp.port) as dev:
            for _ in range(20):
                dev.send(5.0, 0.0)
                time.sleep(0.001)
            wait_until(lambda: inp.status()["received"] == 20, 10.0, "inp received == 20")
            arrived = inp._s.latest.received_s  # the station's receive time of the last packet
            calls = []  # (clock before, clock after, force) relative to the arrival
            while not calls or calls[-1][2] != (0.0, 0.0):
                before = time.monotonic() - arrived
                f = inp.force(0, 1e-3, "idle", 0, 0, 0, 0)
                calls.append((before, time.monotonic() - arrived, f))
                assert before < 2.0
                time.sleep(0.0005)
            assert inp.stale and inp.status()["stale"]
            assert inp.status()["last_packet_age_s"] >= stale_after
    finally:
        inp.close()
    # the stream held its force until stale_after and was zero from then on: each call
    # saw the clock somewhere in [before, after]
    for before, after, f in calls:
        if f == (5.0, 0.0):
            assert before <= stale_after
        else:
            assert f == (0.0, 0.0) and after >= stale_after
    if len(calls) > 1:  # the observer was on time: the switch falls inside a short bracket
        last_live, first_zero = calls[-2], calls[-1]
        assert last_live[0] <= stale_after <= first_zero[1]


def test_stale_threshold_with_a_fake_clock_and_resync_after_a_device_restart():
    clock = FakeClock()
    inp = ui.UdpForceInput(port=0, stale_after_s=0.05, clock=clock)
    try:
        with client.DeviceClient(port=inp.port) as dev:
            dev.seq = 1000
            dev.send(1.0, 2.0)
            wait_until(lambda: inp.status()["received"] == 1, 10.0, "inp received == 1")
            clock.t += 0.05
            assert inp.force(0, 1e-3, "idle", 0, 0, 0, 0) == (1.0, 2.0)
            clock.t += 0.0011
            assert inp.force(0, 1e-3, "idle", 0, 0, 0, 0) == (0.0, 0.0) and inp.stale
            dev.seq = 0  # the device restarted: after a stale period any sequence counts
            dev.send(3.0, 0.0)
            wait_until(lambda: inp.status()["received"] == 2, 10.0, "inp received == 2")
            assert inp.force(0, 1e-3, "idle", 0, 0, 0, 0) == (3.0, 0.0) and not inp.stale
    finally:
        inp.close()


def test_sequence_wrap_and_out_of_order_packets():
    inp = ui.UdpForceInput(port=0, stale_after_s=10.0)
    try:
        with client.DeviceClient(port=inp.port) as dev:
            dev.seq = 2**32 - 2
            for f in (1.0, 2.0, 3.0, 4.0):  # seq 2^32-2, 2^32-1, 0, 1
                dev.send(f, 0.0)
            wait_until(lambda: inp.status()["received"] == 4, 10.0, "inp received == 4")
            assert inp.status()["last_seq"] == 1
            dev.send_raw(client.pack_packet(2**32 - 1, 0.0, 9.0, 0.0))  # late duplicate
            dev.send_raw(client.pack_packet(1, 0.0, 9.0, 0.0))  # duplicate
            wait_until(lambda: inp.status()["out_of_order"] == 2, 10.0,
                       "inp out_of_order == 2")
            assert inp.force(0, 1e-3, "idle", 0, 0, 0, 0) == (4.0, 0.0)
            assert inp.status()["malformed"] == 0
    finally:
        inp.close()
    assert ui.seq_newer(0, 2**32 - 1) and not ui.seq_newer(2**32 - 1, 0)
    assert not ui.seq_newer(5, 5) and ui.seq_newer(2**31 - 1, 0) and not ui.seq_newer(2**31, 0)


def test_position_device_couples_through_a_spring_damper():
    clock = FakeClock()
    k, b = 300.0, 10.0
    inp = ui.UdpForceInput(port=0, stale_after_s=1.0, k_n_per_m=k, b_n_s_per_m=b, clock=clock)
    try:
        with client.DeviceClient(port=inp.port, kind=client.KIND_POSITION) as dev:
            dev.send(0.10, 0.00, device_time_s=1.000)
            dev.send(0.11, 0.02, device_time_s=1.010)  # handle velocity (1, 2) m/s
            wait_until(lambda: inp.status()["received"] == 2, 10.0, "inp received == 2")
            fx, fy = inp.force(0, 1e-3, "idle", 0.01, 0.0, 0.5, 0.0)
            assert fx == pytest.approx(k * (0.11 - 0.01) + b * (1.0 - 0.5))
            assert fy == pytest.approx(k * 0.02 + b * 2.0)
            assert inp.status()["kind"] == "position"
            dev.send(1.9, 0.0, device_time_s=1.020)  # far away: the force is clipped
            wait_until(lambda: inp.status()["received"] == 3, 10.0, "inp received == 3")
            f = inp.force(0, 1e-3, "idle", 0.0, 0.0, 0.0, 0.0)
            assert math.hypot(*f) == pytest.approx(200.0)
    finally:
        inp.close()


def test_two_slots_share_one_port():
    link = ui.UdpDeviceLink(port=0, stale_after_s=10.0)
    a = ui.UdpForceInput(slot=0, link=link, stale_after_s=10.0)
    b = ui.UdpForceInput(slot=1, link=link, stale_after_s=10.0)
    try:
        with client.DeviceClient(port=link.port, slot=0) as d0, \
                client.DeviceClient(port=link.port, slot=1) as d1:
            d0.send(1.0, 0.0)
            d1.send(0.0, -2.0)
            wait_until(lambda: a.status()["received"] == 1 and b.status()["received"] == 1,
                       10.0, "one packet in each slot")
            assert a.force(0, 1e-3, "idle", 0, 0, 0, 0) == (1.0, 0.0)
            assert b.force(0, 1e-3, "idle", 0, 0, 0, 0) == (0.0, -2.0)
            plant = PointMass(2.0, 8.0)
            core = StationCore(plant, 1e-3, [a, b])
            core.step()
            assert core.last_fh == (1.0, -2.0)
            assert a.publish_core(core) and b.publish_core(core)
            r0, r1 = d0.wait_reply(), d1.wait_reply()
            assert r0["slot"] == 0 and r0["fhx"] == 1.0 and r1["slot"] == 1 and r1["fhy"] == -2.0
            a.close()  # does not own the link
            assert link.alive
    finally:
        link.close()


@pytest.mark.parametrize("receiver", ui.RECEIVERS)
def test_participant_b_may_send_to_a_port_of_its_own(receiver):
    """B's own port: every valid packet there is slot 1's, whatever slot it names (a device
    built for one participant sends 0); B's replies come from B's port (a connected device
    socket takes only those); slot 1 is bound to B's sender on B's port, so a slot-1 packet
    to the station's port meanwhile is foreign."""
    import socket

    link = ui.UdpDeviceLink(port=0, port_b=0, stale_after_s=10.0, receiver=receiver)
    a = ui.UdpForceInput(slot=0, link=link, stale_after_s=10.0)
    b = ui.UdpForceInput(slot=1, link=link, stale_after_s=10.0)
    dev_b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert link.port_b not in (None, link.port)
        dev_b.connect(("127.0.0.1", link.port_b))  # takes datagrams from B's port only
        dev_b.settimeout(5.0)
        with client.DeviceClient(port=link.port, slot=0) as dev_a, \
                client.DeviceClient(port=link.port, slot=1) as stray:
            dev_a.send(1.0, 0.0)
            # slot 0 in the packet, sent to B's port: B's
            dev_b.send(ui.pack_packet(ui.KIND_FORCE, 0, 0, 1.0, 0.0, -2.0))
            read = (lambda: receiver == "thread" or link.poll() >= 0)
            wait_until(lambda: read() and a.status()["received"] == 1
                       and b.status()["received"] == 1, 10.0, "one packet for each")
            assert a.force(0, 1e-3, "idle", 0, 0, 0, 0) == (1.0, 0.0)
            assert b.force(0, 1e-3, "idle", 0, 0, 0, 0) == (0.0, -2.0)
            core = StationCore(PointMass(2.0, 8.0), 1e-3, [a, b])
            core.step()
            assert a.publish_core(core) and b.publish_core(core)
            r_a, r_b = dev_a.wait_reply(), client.parse_state(dev_b.recv(512))
            assert (r_a["slot"], r_a["fhx"]) == (0, 1.0)
            assert (r_b["slot"], r_b["fhy"]) == (1, -2.0)  # the reply names the slot it is
            stray.send(9.0, 9.0)
            wait_until(lambda: read() and b.status()["foreign"] == 1, 10.0, "the stray counted")
            assert b.force(0, 1e-3, "idle", 0, 0, 0, 0) == (0.0, -2.0)
    finally:
        dev_b.close()
        link.close()
    assert not link.alive


def test_without_a_port_of_its_own_b_has_none():
    link = ui.UdpDeviceLink(port=0, stale_after_s=10.0)
    try:
        assert link.port_b is None
    finally:
        link.close()


def test_b_s_port_in_a_one_participant_session_counts_wrong_slot():
    link = ui.UdpDeviceLink(port=0, port_b=0, stale_after_s=10.0, receiver="poll",
                            slots=(0,))
    a = ui.UdpForceInput(slot=0, link=link, stale_after_s=10.0)
    try:
        with client.DeviceClient(port=link.port_b, slot=0) as dev:
            dev.send(3.0, 0.0)
            wait_until(lambda: link.poll() >= 0 and link.wrong_slot == 1, 10.0,
                       "the packet counted")
        assert a.status()["received"] == 0
        assert a.force(0, 1e-3, "idle", 0, 0, 0, 0) == (0.0, 0.0)
    finally:
        link.close()


def test_a_version_3_reply_carries_the_partners_force_and_older_versions_are_unchanged():
    """Version 3 = the version-2 reply + the partner's F_h (``partner.last_force``; 0 with
    no partner); a slot's reply follows the version of its last packet."""
    import socket

    link = ui.UdpDeviceLink(port=0, stale_after_s=10.0, receiver="poll")
    a = ui.UdpForceInput(slot=0, link=link, stale_after_s=10.0)
    b = ui.UdpForceInput(slot=1, link=link, stale_after_s=10.0)
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    try:
        for sock in socks:
            sock.settimeout(5.0)

        def send(k, seq, fx, fy, version):
            socks[k].sendto(ui.pack_packet(ui.KIND_FORCE, k, seq, 1.0, fx, fy, version),
                            ("127.0.0.1", link.port))
            wait_until(lambda: link.poll() or ((a, b)[k].status()["last_seq"] == seq), 10.0,
                       "the packet read")

        send(0, 0, 1.0, 0.5, 3)
        send(1, 0, -2.0, 0.25, 3)
        core = StationCore(PointMass(2.0, 8.0), 1e-3, [a, b])
        core.step()
        a.partner, b.partner = b, a
        assert a.publish_core(core) and b.publish_core(core)
        r0, r1 = (ui.REPLY_V3.unpack(s.recv(512)) for s in socks)
        v2_fields = ui.REPLY_V2.size // 8 - 3  # the doubles of the version-2 layout
        assert r0[1] == 3 and r0[-2:] == (-2.0, 0.25) and r0[13:15] == (1.0, 0.5)
        assert r1[-2:] == (1.0, 0.5) and len(r0) == 7 + v2_fields + 2
        a.partner = None  # no partner: zeros
        send(0, 1, 1.0, 0.5, 3)
        core.step()
        assert a.publish_core(core)
        assert ui.REPLY_V3.unpack(socks[0].recv(512))[-2:] == (0.0, 0.0)
        # the same slot in version 2, then 1: the old layouts, byte for byte the same size
        a.partner = b
        for seq, version, layout in ((2, 2, ui.REPLY_V2), (3, 1, ui.REPLY)):
            send(0, seq, 1.0, 0.5, version)
            core.step()
            assert a.publish_core(core)
            reply = socks[0].recv(512)
            assert len(reply) == layout.size and reply[4] == version
        assert ui.REPLY_V3.size == ui.REPLY_V2.size + 16 == 232
    finally:
        for sock in socks:
            sock.close()
        link.close()


def test_a_polled_link_has_no_thread_and_reads_only_when_polled():
    before = threading.active_count()
    inp = ui.UdpForceInput(port=0, stale_after_s=10.0, receiver="poll")
    try:
        assert threading.active_count() == before and inp.link.alive
        with client.DeviceClient(port=inp.port) as dev:
            for k in range(100):
                dev.send(float(k), 0.0)
            time.sleep(0.05)  # all queued in the kernel, none read yet
            assert inp.status()["received"] == 0
            assert inp.force(0, 1e-3, "idle", 0, 0, 0, 0) == (0.0, 0.0)  # nothing yet
            # one poll reads at most max_packets; the rest waits for the next poll
            assert inp.link.poll(max_packets=64) == 64
            assert inp.status()["received"] == 64
            assert inp.force(0, 1e-3, "idle", 0, 0, 0, 0) == (63.0, 0.0)
            assert inp.link.poll() == 36 and inp.link.poll() == 0
            assert inp.force(0, 1e-3, "idle", 0, 0, 0, 0) == (99.0, 0.0)
            dev.send_raw(b"junk")
            time.sleep(0.02)
            assert inp.link.poll() == 1 and inp.status()["malformed"] == 1
    finally:
        inp.close()
    assert not inp.link.alive and inp.link.poll() == 0  # closed: reads nothing, no error
    with pytest.raises(ValueError, match="receiver"):
        ui.UdpDeviceLink(port=0, receiver="select")


def test_state_reply_fields_and_at_most_one_reply_per_packet():
    inp = ui.UdpForceInput(port=0, stale_after_s=10.0)
    try:
        g = make_geometry(0.15, 0.02, start_xy=(0.0, -0.12))
        plant = PointMass(2.0, 8.0)
        plant.place(0.0, -0.12)
        core = StationCore(plant, 1e-3, [inp])
        core.arm(TrialSetup(g, TrialRules(), hold_at_start_s=0.001))
        with client.DeviceClient(port=inp.port) as dev:
            assert not inp.publish_core(core)  # nothing received yet: no reply
            dev.send(0.0, 0.0, device_time_s=12.5)
            wait_until(lambda: inp.reply_due, 10.0, "inp.reply_due")
            for _ in range(3):
                core.step()
            assert core.phase == "reach"
            assert inp.publish_core(core)
            assert not inp.publish_core(core)  # one reply per packet
            r = dev.wait_reply()
            assert r["phase"] == "reach" and r["last_seq"] == 0 and r["slot"] == 0
            assert r["echo_device_time_s"] == 12.5
            assert (r["target_x"], r["target_y"], r["target_width"]) == (g.target_x, g.target_y,
                                                                         0.02)
            assert r["target_shown"] and r["obstacle_live"] and not r["stale"]
            assert (r["obstacle_ax"], r["obstacle_by"]) == (g.obstacle_ax, g.obstacle_by)
            assert r["x"] == plant.x and r["vy"] == plant.vy and r["malformed"] == 0
            assert abs(r["station_time_s"] - time.monotonic()) < 1.0
            assert dev.poll() == []
            # idle: no target, NaN fields
            inp.publish_state(ui.StationState(phase="idle"))  # not due: nothing sent
            dev.send(0.0, 0.0)
            wait_until(lambda: inp.reply_due, 10.0, "inp.reply_due")
            assert inp.publish_state(ui.StationState(phase="idle", x=0.5))
            r = dev.wait_reply()
            assert r["phase"] == "idle" and math.isnan(r["target_x"]) and r["x"] == 0.5
    finally:
        inp.close()


def test_example_client_run_against_a_consuming_loop():
    inp = ui.UdpForceInput(port=0)
    stop = threading.Event()
    plant = PointMass(2.0, 8.0)
    core = StationCore(plant, 1e-3, [inp])

    def loop():
        t0 = time.perf_counter()
        k = 0
        while not stop.is_set():
            sleep_until(t0 + k * 1e-3)
            core.step()
            inp.publish_core(core)
            k += 1

    th = threading.Thread(target=loop)
    th.start()
    try:
        summary = client.run("127.0.0.1", inp.port, 500.0, 0.4, client.force_profile("sine",
                             0.0, 0.0, 2.0, 2.0))
    finally:
        stop.set()
        th.join()
        inp.close()
    assert summary["sent"] == 200
    assert 100 < summary["replies"] <= 200  # at most one per packet
    assert summary["rtt_ms_median"] is not None and summary["rtt_ms_median"] < 50
    assert summary["last_state"]["phase"] == "idle"


class _ReplyingLoop:
    """A 1 kHz loop thread: core.step() then the reply, as the station's loop does."""

    def __init__(self, inp):
        self.inp, self.stop = inp, threading.Event()
        self.core = StationCore(PointMass(2.0, 8.0), 1e-3, [inp])
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        t0, k = time.perf_counter(), 0
        while not self.stop.is_set():
            sleep_until(t0 + k * 1e-3)
            self.core.step()
            self.inp.publish_core(self.core)
            k += 1

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join()


def test_example_client_cli_json(capsys):
    inp = ui.UdpForceInput(port=0)
    try:
        with _ReplyingLoop(inp):
            assert client.main(["--port", str(inp.port), "--rate", "200", "--duration", "0.1",
                                "--fx", "1.5", "--json"]) == 0
        # the probe packet, then the run's 20
        wait_until(lambda: inp.status()["received"] == 21, 10.0, "inp received == 21")
    finally:
        inp.close()
    assert '"sent": 20' in capsys.readouterr().out
    assert client.main(["--port", "1", "--rate", "0"]) == 2
    assert "error" in capsys.readouterr().err


def test_example_client_exits_non_zero_when_nothing_replies(capsys):
    silent = ui.UdpDeviceLink(port=0, receiver="poll")  # bound, but nobody answers
    try:
        t0 = time.monotonic()
        assert client.main(["--port", str(silent.port), "--duration", "0.1"]) == 1
        assert time.monotonic() - t0 >= client.NO_REPLY_TIMEOUT_S
    finally:
        silent.close()
    err = capsys.readouterr().err
    assert f"no reply from 127.0.0.1:{silent.port} within 1 s" in err and err.count("\n") == 1


def test_bad_configuration():
    with pytest.raises(ValueError):
        ui.UdpForceInput(port=0, slot=2)
    with pytest.raises(ValueError):
        ui.UdpDeviceLink(port=0, stale_after_s=0.0)
    with pytest.raises(ValueError):
        ui.UdpForceInput(port=0, k_n_per_m=-1.0)
    taken = ui.UdpDeviceLink(port=0)
    try:
        with pytest.raises(OSError):
            ui.UdpDeviceLink(port=taken.port)
    finally:
        taken.close()
    with pytest.raises(struct.error):
        ui.pack_packet(1, 70000, 0, 0.0, 0.0, 0.0)  # slot does not fit uint16
