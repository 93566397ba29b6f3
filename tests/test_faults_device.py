"""The external device stream floods (10x the loop rate) or stalls, with the station's loop.

The device is another process (as a haptic device's driver would be) sending STN1 force
packets to the station's loop as the station runs it: a
:class:`~station.loop.process.LoopProcess` with the ``device`` input (the 1 kHz
:class:`FixedRateRunner` lives in the loop's own process and drains the UDP socket at the
start of each step; the parent reads the snapshot, the loop's statistics and the device
status from shared memory).

* Flood: 10 kHz of valid packets (ten per millisecond). The loop keeps its rate (the
  deadlines that fell match the wall time, and its miss rate stays near that of quiet
  segments of the same loop measured in between), the force it applies is the device's,
  and the receiver keeps up (it counts thousands of packets per second).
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
from conftest import wait_until

from station.loop.process import LoopProcess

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


@pytest.fixture
def loop():
    """The station's loop process with the UDP device as input, on a free port."""
    lp = LoopProcess(1000, 2.0, 8.0, ("device", "127.0.0.1", 0), on_trial=lambda done: None)
    assert lp.python_threads == 1  # the loop reads the socket itself: no receiver thread
    yield lp
    lp.stop()


def _segment(lp: LoopProcess, seconds: float) -> tuple[dict, float]:
    """Stats of the running loop over the next ``seconds``, and the wall time they cover
    (the loop process publishes its counters every 50 steps)."""
    lp.stats.reset()
    t0 = time.perf_counter()
    time.sleep(seconds)
    return lp.stats.summary(), time.perf_counter() - t0


def _kept_rate(stats: dict, wall: float) -> None:
    deadlines = stats["steps"] + stats["missed"]
    assert 1000 * (wall - 1.1) <= deadlines <= 1000 * wall + 20, (stats, wall)


def _flood_and_quiet(loop, mode: str, fx: float, pairs: int = 3, seconds: float = 1.5):
    """Alternate flood segments and quiet segments (no sender) on the same loop.

    Returns the pooled miss rates of both, the F_h seen by the loop during the floods, the
    device status at the end of each flood and the valid packets the senders sent. The
    quiet segments are the reference measured at the same moments, so the outside load of
    this shared machine falls on both.
    """
    flood, quiet, forces, statuses, valid_sent = [], [], [], [], 0
    for _ in range(pairs):
        sender = _sender(loop.device.port, per_ms=10, seconds=seconds + 0.8, fx=fx, mode=mode)
        try:
            wait_until(lambda: loop.device.status()["received"] > 100, 10.0,
                       "the flood reaching the loop")
            # the receive-rate window (0.25 s) fills and the status is published
            wait_until(lambda: loop.device.status()["packet_rate_hz"] > 0, 10.0,
                       "a receive rate")
            stats, wall = _segment(loop, seconds)
            _kept_rate(stats, wall)
            flood.append(stats)
            for _ in range(50):
                snap = loop.snapshot
                forces.append((snap.fhx, snap.fhy))
                time.sleep(0.002)
            statuses.append(loop.device.status())
        finally:
            out = sender.communicate(timeout=15)[0]
        valid_sent += int(out.split()[-1])
        stats, wall = _segment(loop, seconds)
        _kept_rate(stats, wall)
        quiet.append(stats)

    def pooled(segments):
        missed = sum(x["missed"] for x in segments)
        return missed / (missed + sum(x["steps"] for x in segments))

    return pooled(flood), pooled(quiet), forces, statuses, valid_sent


@pytest.mark.slow
def test_a_10_khz_flood_keeps_the_loop_rate_and_the_force(loop):
    flood, quiet, forces, statuses, _ = _flood_and_quiet(loop, "valid", 3.0)
    print(f"miss rate: flood {flood:.4f}, quiet {quiet:.4f}; status {statuses[-1]}")
    # the loop keeps its rate: every deadline is a step or counted (_kept_rate), and the
    # flood costs it at most a little more than the machine's own noise at the same time
    assert flood <= 0.03 + 3 * quiet, (flood, quiet)
    # the station used the device's force and kept up with the stream
    assert forces.count((3.0, 0.0)) >= 0.8 * len(forces) and set(forces) <= {(3.0, 0.0),
                                                                             (0.0, 0.0)}
    assert max(st["packet_rate_hz"] for st in statuses) > 2000  # the sender aims at 10 kHz
    assert all(st["malformed"] == 0 for st in statuses)


@pytest.mark.slow
def test_a_garbage_flood_is_counted_and_ignored(loop):
    flood, quiet, forces, statuses, valid_sent = _flood_and_quiet(loop, "garbage", -2.0)
    # never a garbage value; zero only while the sender itself was held up for > 50 ms (the
    # stream is then stale, which a loaded shared machine causes now and then), so rarely
    assert set(forces) <= {(-2.0, 0.0), (0.0, 0.0)}, set(forces)
    assert forces.count((-2.0, 0.0)) >= 0.8 * len(forces), forces.count((0.0, 0.0))
    status = statuses[-1]
    assert status["malformed"] > 5 * status["received"] > 0
    assert flood <= 0.03 + 3 * quiet, (flood, quiet)
    time.sleep(0.1)
    assert loop.device.status()["received"] <= valid_sent  # no junk packet was ever accepted


def test_a_stalled_stream_zeroes_the_force_and_the_loop_goes_on(loop):
    sender = _sender(loop.device.port, per_ms=1, seconds=1.0, fx=5.0)
    wait_until(lambda: loop.snapshot.fhx == 5.0, 10.0, "the device's force in the loop")
    sender.wait(10)  # the device stops: the stream stalls
    ended = time.monotonic()  # at or after its last packet
    wait_until(lambda: (loop.snapshot.fhx, loop.snapshot.fhy) == (0.0, 0.0), 2.0,
               "F_h = 0 after the stall", poll_s=0.001)
    zero_after = time.monotonic() - ended
    # zero within stale_after_s (50 ms) plus a snapshot period, this thread's polling and,
    # on a loaded 2-vCPU machine, scheduling delays of the loop process (generous margin:
    # the rule itself is exact, see UdpForceInput.force)
    assert zero_after < 0.05 + 0.5, zero_after
    wait_until(lambda: loop.device.status()["stale"], 2.0, "the device reported stale")
    steps0 = loop.snapshot.steps
    stats, wall = _segment(loop, 2.0)
    # the loop goes on stepping (how many deadlines a busy machine costs it is the
    # benchmarks' business; _kept_rate checks that every deadline is a step or counted)
    assert loop.snapshot.steps - steps0 >= 1000
    _kept_rate(stats, wall)
    assert (loop.snapshot.fhx, loop.snapshot.fhy) == (0.0, 0.0)
