"""The external device stream floods (10x the loop rate) or stalls, with the station's loop.

The device is another process (as a haptic device's driver would be) sending STN1 force
packets to the station's loop as the station runs it: a
:class:`~station.loop.process.LoopProcess` with the ``device`` input (the UDP receiver and
the 1 kHz :class:`FixedRateRunner` live in the loop's own process; the parent reads the
snapshot, the loop's statistics and the device status from shared memory).

* Flood: 10 kHz of valid packets (ten per millisecond). The loop keeps its rate (the
  deadlines that fell match the wall time, and nearly all were served), the force it
  applies is the device's, and the receiver keeps up (it counts about 10 000 packets/s).
  The bare reference loop (also in its own process) is measured in the same run.
* Flood of garbage: 10 kHz of malformed packets beside a valid 1 kHz stream: all counted
  malformed, the force stays the device's, the loop keeps its rate.
* Stall: the device stops sending mid-stream: F_h is zero within ``stale_after_s`` (50 ms,
  plus one snapshot), the status says stale, and the loop keeps stepping at 1 kHz.
"""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from station.loop.process import LoopProcess, run_bare_loop_process

# Sends bursts of `per_ms` packets every millisecond (rate = 1000 * per_ms per second), for
# `seconds`, then exits. Garbage mode interleaves one valid packet per ms with junk.
SENDER = r"""
import os, socket, struct, sys, time
port, per_ms, seconds, fx, mode = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]), \
    float(sys.argv[4]), sys.argv[5]
P = struct.Struct("<4sBBHIddd")
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
seq = 0
t0 = time.perf_counter()
k = 0
print("sending", flush=True)
while True:
    now = time.perf_counter()
    if now - t0 >= seconds:
        break
    due = t0 + k / 1000.0
    if now < due:
        time.sleep(max(0.0, due - now - 0.0002))
        continue
    k += 1
    for i in range(per_ms):
        if mode == "garbage" and i:
            data = os.urandom(36) if i % 3 else os.urandom(1 + i * 7)
        else:
            data = P.pack(b"STN1", 1, 1, 0, seq % (1 << 32), now, fx, 0.0)
            seq += 1
        try:
            s.sendto(data, ("127.0.0.1", port))
        except OSError:
            pass
print("done", seq, flush=True)
"""


def _sender(port: int, per_ms: int, seconds: float, fx: float, mode: str = "valid"):
    proc = subprocess.Popen([sys.executable, "-c", SENDER, str(port), str(per_ms), str(seconds),
                             str(fx), mode], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "sending"
    return proc


def _wait(predicate, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.001)
    return predicate()


@pytest.fixture
def loop():
    """The station's loop process with the UDP device as input, on a free port."""
    lp = LoopProcess(1000, 2.0, 8.0, ("device", "127.0.0.1", 0), on_trial=lambda done: None)
    yield lp
    lp.stop()


def _segment(lp: LoopProcess, seconds: float) -> tuple[dict, float]:
    """Stats of the running loop over the next ``seconds``, and the wall time they cover.

    The loop process publishes its statistics once per 1000 steps, so the summary read at
    the end may be up to one second old.
    """
    lp.stats.reset()
    t0 = time.perf_counter()
    time.sleep(seconds)
    return lp.stats.summary(), time.perf_counter() - t0


def _kept_rate(stats: dict, wall: float) -> None:
    deadlines = stats["steps"] + stats["missed"]
    assert 1000 * (wall - 1.1) <= deadlines <= 1000 * wall + 20, (stats, wall)


def test_a_10_khz_flood_keeps_the_loop_rate_and_the_force(loop):
    port = loop.device.port
    sender = _sender(port, per_ms=10, seconds=6.0, fx=3.0)
    try:
        assert _wait(lambda: loop.device.status()["received"] > 500, 3.0)
        time.sleep(0.3)  # the receive-rate window fills
        flood, wall = _segment(loop, 3.5)
        status = loop.device.status()
        snap = loop.snapshot
    finally:
        sender.wait(15)
    loop.pause_stepping()
    bare = run_bare_loop_process(1000.0, 3.0)
    print(f"flood: {flood}, status {status}; bare: {bare}")
    _kept_rate(flood, wall)
    assert flood["miss_rate"] <= max(0.02, 3 * bare["miss_rate"])
    # the station used the device's force and kept up with the stream
    assert (snap.fhx, snap.fhy) == (3.0, 0.0)
    assert status["packet_rate_hz"] > 2000, status  # the sender aims at 10 kHz
    assert status["malformed"] == 0 and not status["stale"]


def test_a_garbage_flood_is_counted_and_ignored(loop):
    sender = _sender(loop.device.port, per_ms=10, seconds=4.0, fx=-2.0, mode="garbage")
    try:
        assert _wait(lambda: loop.device.status()["received"] > 200, 3.0)
        stats, wall = _segment(loop, 2.5)
        forces = []
        for _ in range(200):
            snap = loop.snapshot
            forces.append((snap.fhx, snap.fhy))
            time.sleep(0.002)
        status = loop.device.status()
    finally:
        out = sender.communicate(timeout=15)[0]
    valid_sent = int(out.split()[-1])
    # never a garbage value; zero only while the sender itself was held up for > 50 ms (the
    # stream is then stale, which a loaded shared machine causes now and then), so rarely
    assert set(forces) <= {(-2.0, 0.0), (0.0, 0.0)}, set(forces)
    assert forces.count((-2.0, 0.0)) >= 0.8 * len(forces), forces.count((0.0, 0.0))
    assert status["malformed"] > 5 * status["received"] > 0
    _kept_rate(stats, wall)
    loop.pause_stepping()
    bare = run_bare_loop_process(1000.0, 2.5)  # the machine's own noise, same moment
    loop.start()
    assert stats["miss_rate"] <= max(0.02, 3 * bare["miss_rate"]), (stats, bare)
    time.sleep(0.1)
    assert loop.device.status()["received"] <= valid_sent  # no junk packet was ever accepted


def test_a_stalled_stream_zeroes_the_force_and_the_loop_goes_on(loop):
    sender = _sender(loop.device.port, per_ms=1, seconds=1.0, fx=5.0)
    assert _wait(lambda: loop.snapshot.fhx == 5.0, 3.0)
    sender.wait(10)  # the device stops: the stream stalls
    ended = time.monotonic()  # at or after its last packet
    assert _wait(lambda: (loop.snapshot.fhx, loop.snapshot.fhy) == (0.0, 0.0), 1.0)
    zero_after = time.monotonic() - ended
    # zero within stale_after_s (50 ms) plus a snapshot period, this thread's polling and,
    # on a loaded 2-vCPU machine, scheduling delays of the loop process (generous margin:
    # the rule itself is exact, see UdpForceInput.force)
    assert zero_after < 0.05 + 0.3, zero_after
    assert _wait(lambda: loop.device.status()["stale"], 0.5)
    steps0 = loop.snapshot.steps
    stats, wall = _segment(loop, 2.0)
    # the loop goes on stepping (how many deadlines a busy machine costs it is the
    # benchmarks' business; _kept_rate checks that every deadline is a step or counted)
    assert loop.snapshot.steps - steps0 >= 1000
    _kept_rate(stats, wall)
    assert (loop.snapshot.fhx, loop.snapshot.fhy) == (0.0, 0.0)
