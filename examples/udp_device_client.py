"""Example UDP device client for the station (protocol STN1 version 2, see docs/udp.md).

Sends force packets at a fixed rate and reads the station's state replies, e.g.

    python examples/udp_device_client.py --port 9870 --rate 1000 --duration 5 --fx 2
    python examples/udp_device_client.py --port 9870 --profile sine --amplitude 3 --freq 0.5

Adapt it to a haptic device: replace ``profile(t)`` by the device's measured force (kind 1,
newtons, task-plane x/y) or handle position (kind 2, metres; the station couples it to the
point with a spring-damper), and render the returned point / partner force on the device.
Self-contained on purpose (standard library only), so it can be copied to a device PC;
the packet layouts below must match ``station.loop.udp_input`` (a test checks this).
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import statistics
import struct
import sys
import time

MAGIC, REPLY_MAGIC, VERSION = b"STN1", b"STS1", 2
KIND_FORCE, KIND_POSITION = 1, 2
PACKET = struct.Struct("<4sBBHIddd")  # magic, version, kind, slot, seq, device t, x, y
REPLY = struct.Struct("<4sBBBxHxxIIxxxx17d")  # the reply to a version-1 packet
REPLY_V2 = struct.Struct("<4sBBBxHxxIIxxxx24d")  # version 2: version 1 + the task
PHASES = ("idle", "hold", "reach", "dwell", "return")
REPLY_FIELDS = ("station_time_s", "echo_device_time_s", "x", "y", "vx", "vy", "fhx", "fhy",
                "frx", "fry", "target_x", "target_y", "target_width", "obstacle_ax",
                "obstacle_ay", "obstacle_bx", "obstacle_by")
TASK_FIELDS = ("start_x", "start_y", "start_radius", "point_radius", "hold_s", "dwell_s",
               "time_left_s")


def pack_packet(seq: int, device_time_s: float, x: float, y: float, *, slot: int = 0,
                kind: int = KIND_FORCE, version: int = VERSION) -> bytes:
    """One device -> station packet (36 bytes, little-endian, packed)."""
    return PACKET.pack(MAGIC, version, kind, slot, seq % (1 << 32), device_time_s, x, y)


def parse_state(data: bytes) -> dict | None:
    """A station -> device reply (version 1 or 2) as a dict, or None if it is not one."""
    layout = {REPLY.size: REPLY, REPLY_V2.size: REPLY_V2}.get(len(data))
    if layout is None:
        return None
    magic, version, phase, flags, slot, last_seq, malformed, *values = layout.unpack(data)
    if magic != REPLY_MAGIC or (version, layout) not in ((1, REPLY), (2, REPLY_V2)):
        return None
    out = dict(zip(REPLY_FIELDS + TASK_FIELDS, values))
    out.update(version=version, phase=PHASES[phase] if phase < len(PHASES) else "unknown",
               slot=slot, last_seq=last_seq, malformed=malformed, stale=bool(flags & 1),
               target_shown=bool(flags & 2), obstacle_live=bool(flags & 4),
               bounded=bool(flags & 8), no_session=bool(flags & 16))
    return out


def force_profile(kind: str = "constant", fx: float = 1.0, fy: float = 0.0,
                  amplitude: float = 1.0, freq_hz: float = 0.5):
    """t [s] -> (fx, fy) [N]: the constant (fx, fy), or that plus a sine of ``amplitude``
    [N] and ``freq_hz`` along x."""
    if kind == "constant":
        return lambda t: (fx, fy)
    if kind == "sine":
        w = 2.0 * math.pi * freq_hz
        return lambda t: (fx + amplitude * math.sin(w * t), fy)
    raise ValueError(f"unknown profile {kind!r} (constant or sine)")


NO_REPLY_TIMEOUT_S = 1.0
"""How long the command line waits for the station's first reply before it gives up [s]."""


class DeviceClient:
    """A UDP socket that sends packets to the station and collects its replies."""

    def __init__(self, host: str = "127.0.0.1", port: int = 9870, *, slot: int = 0,
                 kind: int = KIND_FORCE, clock=time.monotonic):
        self.addr = (host, port)
        self.slot, self.kind, self.clock = slot, kind, clock
        self.seq = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind(("127.0.0.1" if host in ("127.0.0.1", "localhost") else "", 0))
        self.sock.setblocking(False)

    def send(self, x: float, y: float, device_time_s: float | None = None) -> int:
        """Send one packet; returns its sequence number."""
        t = self.clock() if device_time_s is None else device_time_s
        seq = self.seq
        self.sock.sendto(pack_packet(seq, t, x, y, slot=self.slot, kind=self.kind), self.addr)
        self.seq = (seq + 1) % (1 << 32)
        return seq

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def poll(self) -> list[dict]:
        """All replies that have arrived (non-blocking), each with ``received_at``."""
        out = []
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionRefusedError:  # the station is not (yet) listening
                continue
            state = parse_state(data)
            if state is not None:
                state["received_at"] = self.clock()
                out.append(state)

    def wait_reply(self, timeout_s: float = 1.0) -> dict | None:
        """The next reply, or None after ``timeout_s``."""
        end = self.clock() + timeout_s
        while self.clock() < end:
            got = self.poll()
            if got:
                return got[-1]
            time.sleep(0.0002)
        return None

    def close(self) -> None:
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def run(host: str, port: int, rate_hz: float, duration_s: float, profile, *, slot: int = 0,
        kind: int = KIND_FORCE, on_reply=None, client: DeviceClient | None = None) -> dict:
    """Send ``profile(t)`` at ``rate_hz`` for ``duration_s`` (sleep, then spin to each
    deadline) and collect replies (read after each send, so the round trip includes up to
    one send period of polling). Returns a summary: packets sent, replies, round trip
    (now - echoed device time) and, meaningful only on the station's host where both use
    the same monotonic clock, the one-way time from sending to the station's reply.
    ``client``: send from this open client (its socket and sequence numbers) instead of a
    new one: the station binds a slot to the sender that opened it while it is live."""
    if not (rate_hz > 0 and duration_s > 0):
        raise ValueError("rate and duration must be > 0")
    period = 1.0 / rate_hz
    n = int(round(rate_hz * duration_s))
    rtt, one_way, replies = [], [], 0
    last = None
    dev = client if client is not None else DeviceClient(host, port, slot=slot, kind=kind)
    try:
        t0 = dev.clock()
        for k in range(n):
            deadline = t0 + k * period
            while True:
                now = dev.clock()
                if now >= deadline:
                    break
                # sleep while far, then spin, yielding (sleep(0) releases the GIL)
                time.sleep(deadline - now - 0.001 if deadline - now > 0.0015 else 0)
            fx, fy = profile(now - t0)
            dev.send(fx, fy, now)
            for r in dev.poll():
                replies += 1
                rtt.append(r["received_at"] - r["echo_device_time_s"])
                one_way.append(r["station_time_s"] - r["echo_device_time_s"])
                last = r
                if on_reply is not None:
                    on_reply(r)
        send_elapsed = dev.clock() - t0
        end = dev.clock() + 0.05
        while dev.clock() < end:  # the replies to the last packets
            for r in dev.poll():
                replies += 1
                rtt.append(r["received_at"] - r["echo_device_time_s"])
                one_way.append(r["station_time_s"] - r["echo_device_time_s"])
                last = r
            time.sleep(0.001)
        elapsed = dev.clock() - t0
    finally:
        if client is None:
            dev.close()

    def ms(values, q):
        if not values:
            return None
        values = sorted(values)
        return 1000.0 * values[min(len(values) - 1, int(q * len(values)))]

    return {"sent": n, "replies": replies, "elapsed_s": elapsed,
            "rtt_ms_median": ms(rtt, 0.5), "rtt_ms_p99": ms(rtt, 0.99),
            "one_way_ms_median": ms(one_way, 0.5) if one_way else None,
            "last_state": last,
            "send_rate_hz": (n - 1) / send_elapsed if n > 1 and send_elapsed > 0 else None,
            "rtt_ms_mean": 1000.0 * statistics.fmean(rtt) if rtt else None}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Send force packets to the station over UDP.")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=9870)
    ap.add_argument("--slot", type=int, default=0, choices=(0, 1))
    ap.add_argument("--rate", type=float, default=1000.0, help="packets per second")
    ap.add_argument("--duration", type=float, default=5.0, help="seconds")
    ap.add_argument("--profile", choices=("constant", "sine"), default="constant")
    ap.add_argument("--fx", type=float, default=1.0, help="constant force x [N] (sine: its offset)")
    ap.add_argument("--fy", type=float, default=0.0, help="constant force y [N]")
    ap.add_argument("--amplitude", type=float, default=1.0, help="sine amplitude [N]")
    ap.add_argument("--freq", type=float, default=0.5, help="sine frequency [Hz]")
    ap.add_argument("--json", action="store_true", help="print the summary as JSON")
    args = ap.parse_args(argv)
    try:
        profile = force_profile(args.profile, args.fx, args.fy, args.amplitude, args.freq)
        if not (args.rate > 0 and args.duration > 0):
            raise ValueError("rate and duration must be > 0")
        with DeviceClient(args.host, args.port, slot=args.slot) as dev:
            dev.send(*profile(0.0))  # is a station there? (it replies to every packet)
            first = dev.wait_reply(NO_REPLY_TIMEOUT_S)
            if first is None:
                print(f"udp_device_client: error: no reply from {args.host}:{args.port} "
                      f"within {NO_REPLY_TIMEOUT_S:g} s (is `station serve` running, on "
                      "this --port and slot?)", file=sys.stderr)
                return 1
            if first["no_session"]:  # the station answers; no session reads the port yet
                print("udp_device_client: the station answers: no session yet (the wire "
                      "format and the port are right)", file=sys.stderr)
            summary = run(args.host, args.port, args.rate, args.duration, profile,
                          slot=args.slot, client=dev)
            summary["probe_packets"] = 1  # the first packet, sent before the run
    except (ValueError, OSError) as e:
        print(f"udp_device_client: error: {e}", file=sys.stderr)
        return 2
    if summary["replies"] == 0:
        print(f"udp_device_client: error: {summary['sent']} packets sent, no reply",
              file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(summary))
    else:
        last = summary["last_state"]
        rtt = summary["rtt_ms_median"]
        print(f"sent {summary['sent']} packets in {summary['elapsed_s']:.2f} s, "
              f"{summary['replies']} replies, median round trip "
              + ("-" if rtt is None else f"{rtt:.3f} ms"))
        if last:
            print(f"last state: phase {last['phase']}, point ({last['x']:.4f}, {last['y']:.4f}) m, "
                  f"F_h ({last['fhx']:.2f}, {last['fhy']:.2f}) N, stale {last['stale']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
