r"""External device input over UDP: a haptic device (or any program) supplies F_h.

Protocol ``STN1`` version 1 (specified in ``docs/udp.md``). All fields are
little-endian and packed (no padding). The station listens on ``host:port`` (default
127.0.0.1:9870; the port is configurable, 0 picks a free one: read
:attr:`UdpDeviceLink.port`).

Device -> station, 36 bytes (``struct`` format ``<4sBBHIddd``)::

    offset size type     field
     0      4   char[4]  magic b"STN1"
     4      1   uint8    version = 1
     5      1   uint8    kind: 1 = force [N], 2 = handle position [m]
     6      2   uint16   participant slot (0 or 1)
     8      4   uint32   sequence number (+1 per packet, wraps at 2^32)
    12      8   float64  device timestamp [s] (device clock, echoed back)
    20      8   float64  x (force x [N] or handle x [m], task plane)
    28      8   float64  y (force y [N] or handle y [m], task plane)

A packet is *malformed* (counted, ignored, never changes the force) unless it is exactly
36 bytes, has the magic and version 1, kind 1 or 2, slot 0 or 1, finite timestamp, x and
y, and ``|(x, y)| <= max_force_n`` (kind 1, default 200 N) or ``<= max_position_m`` (kind
2, default 2 m). A valid packet whose sequence number is not newer than the last one
accepted for its slot (serial arithmetic: newer when ``0 < (seq - last) mod 2^32 < 2^31``)
is dropped as *out of order*. After the stream has been stale any sequence is accepted
(a restarted device may start again at 0).

Kind 2 (a position device): the force on the point is a virtual spring-damper between the
handle h and the point p, :math:`F_h = k (h - p) + b (\dot h - \dot p)`, with
:math:`\dot h` from the last two packets (device timestamps), clipped to max_force_n.

Station -> device, 160 bytes (``<4sBBBxHxxIIxxxx17d``), sent to the address of the last
valid packet of the slot, at most once per valid packet received (so never faster than
the device sends), when the loop calls :meth:`UdpForceInput.publish_state`::

    offset size type     field
     0      4   char[4]  magic b"STS1"
     4      1   uint8    version = 1
     5      1   uint8    phase code: 0 idle, 1 hold, 2 reach, 3 dwell, 4 return
     6      1   uint8    flags: bit 0 stream stale (F_h = 0), bit 1 target shown,
                         bit 2 obstacle live
     7      1   -        padding
     8      2   uint16   slot
    10      2   -        padding
    12      4   uint32   last sequence number accepted from this slot
    16      4   uint32   malformed packets so far (mod 2^32)
    20      4   -        padding
    24      8   float64  station time [s] (the station's monotonic clock)
    32      8   float64  device timestamp of the last accepted packet (echo: RTT on the
                         device clock = now - echo)
    40     32   float64  point x, y [m], vx, vy [m/s]
    72     16   float64  F_h of this slot x, y [N] (what the station applied)
    88     16   float64  robot partner force x, y [N] (0 without a partner)
   104     24   float64  target x, y, width [m] (NaN when no target is shown)
   128     32   float64  obstacle ax, ay, bx, by [m] (NaN when the obstacle is not live)

Receiving, two ways (``receiver=`` of :class:`UdpDeviceLink` and :class:`UdpForceInput`):

* ``"thread"`` (default): one receiver thread per link waits on the socket with a
  selector (timeout 50 ms, so :meth:`~UdpDeviceLink.close` returns quickly), drains every
  queued datagram, validates it and stores the latest value per slot as one
  :class:`LatestPacket` (a single attribute assignment, atomic under the GIL). For a
  loop that shares its process with other Python threads anyway.
* ``"poll"``: no thread; the loop calls :meth:`UdpDeviceLink.poll` once per step, which
  drains the queued datagrams without blocking (at most ``max_packets``; the kernel queues
  the rest for the next step). The station's loop process uses this: a second Python
  thread there would take the GIL from the 1 kHz loop at moments it cannot choose
  (measured in CI: a 10 kHz flood through the receiver thread cost the loop 3.9 % of its
  deadlines). A packet then waits in the kernel until the next step (at most one
  period, unless more than ``max_packets`` arrived within one).

Either way :meth:`UdpForceInput.force`, called by the 1 kHz loop, reads the latest
:class:`LatestPacket` and the clock and never blocks. A slot whose last valid packet is
older than ``stale_after_s`` (default 50 ms) gives F_h = (0, 0) and reports ``stale``.
"""

from __future__ import annotations

import math
import selectors
import socket
import struct
import threading
import time
from dataclasses import dataclass
from typing import Callable, NamedTuple

from station.vocabulary import PHASE_CODES as _PHASE_CODES
from station.vocabulary import Phase

DEFAULT_PORT = 9870
MAGIC = b"STN1"
REPLY_MAGIC = b"STS1"
VERSION = 1
KIND_FORCE = 1
KIND_POSITION = 2
SLOTS = (0, 1)
PACKET = struct.Struct("<4sBBHIddd")
REPLY = struct.Struct("<4sBBBxHxxIIxxxx17d")
#: The reply's phase codes (idle 0 .. return 4: the vocabulary's codes without ``done``,
#: which a device never sees; an unknown phase is sent as 0).
PHASE_CODES: dict[str, int] = {p: c for p, c in _PHASE_CODES.items() if p != Phase.DONE}
FLAG_STALE, FLAG_TARGET, FLAG_OBSTACLE = 1, 2, 4
_TARGET_PHASES = (Phase.REACH.value, Phase.DWELL.value)  # the target is shown
_SEQ_MOD = 1 << 32
_NAN = float("nan")
_RATE_WINDOW_S = 0.25


def pack_packet(kind: int, slot: int, seq: int, device_time_s: float, x: float,
                y: float) -> bytes:
    """One device -> station packet (36 bytes)."""
    return PACKET.pack(MAGIC, VERSION, kind, slot, seq % _SEQ_MOD, device_time_s, x, y)


def seq_newer(seq: int, last: int) -> bool:
    """Serial-number comparison with wrap: seq comes after last (RFC 1982, 32 bit)."""
    d = (seq - last) % _SEQ_MOD
    return 0 < d < (1 << 31)


@dataclass(frozen=True)
class StationState:
    """What the station sends back to a device (see the reply layout in the module doc)."""

    t: float = 0.0  # station clock [s]; filled in by publish_state when left at 0
    phase: str = Phase.IDLE.value
    x: float = 0.0
    y: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    frx: float = 0.0
    fry: float = 0.0
    target: tuple[float, float, float] | None = None  # x, y, width [m]
    obstacle: tuple[float, float, float, float] | None = None  # ax, ay, bx, by [m]


def state_from_core(core) -> StationState:
    """Snapshot of a :class:`~station.loop.core.StationCore` (call between steps)."""
    p = core.plant
    phase = core.phase
    target = obstacle = None
    setup = core.setup
    if setup is not None and phase in _TARGET_PHASES:
        g = setup.geom
        target = (g.target_x, g.target_y, g.target_width_m)
        if core.logic is not None and core.logic.obstacle_live:
            obstacle = (g.obstacle_ax, g.obstacle_ay, g.obstacle_bx, g.obstacle_by)
    frx, fry = core.last_fr
    return StationState(0.0, phase, p.x, p.y, p.vx, p.vy, frx, fry, target, obstacle)


class LatestPacket(NamedTuple):
    """The latest valid packet of a slot, as the loop reads it. The receiver replaces it
    whole (one attribute assignment, atomic under the GIL), so the loop never sees the
    fields of two different packets."""

    kind: int  # KIND_FORCE or KIND_POSITION
    x: float  # force x [N] or handle x [m]
    y: float
    hdx: float  # handle velocity from the last two packets [m/s] (kind 2; else 0)
    hdy: float
    received_s: float  # the station's clock when it was read
    seq: int
    device_time_s: float  # the device's timestamp (echoed in the reply)


class _Slot:
    """Per-slot receive state; written by the receiver thread only."""

    def __init__(self) -> None:
        self.latest: LatestPacket | None = None
        self.addr = None
        self.received = 0
        self.out_of_order = 0
        self.rate_hz = 0.0
        self._win_t0: float | None = None
        self._win_n = 0
        self.replied_seq: int | None = None


RECEIVERS = ("thread", "poll")


class UdpDeviceLink:
    """One UDP socket, shared by the inputs of slots 0 and 1, read by its own receiver
    thread (``receiver="thread"``) or by the loop calling :meth:`poll` (``"poll"``)."""

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, *,
                 max_force_n: float = 200.0, max_position_m: float = 2.0,
                 stale_after_s: float = 0.05, clock: Callable[[], float] = time.monotonic,
                 recv_buffer_bytes: int = 1 << 20, receiver: str = "thread"):
        if not stale_after_s > 0:
            raise ValueError("stale_after_s must be > 0")
        if receiver not in RECEIVERS:
            raise ValueError(f"receiver must be one of {RECEIVERS} (got {receiver!r})")
        self.receiver = receiver
        self.max_force_n = float(max_force_n)
        self.max_position_m = float(max_position_m)
        self.stale_after_s = float(stale_after_s)
        self.clock = clock
        self.malformed = 0
        self.slots = {s: _Slot() for s in SLOTS}
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, recv_buffer_bytes)
            self._sock.bind((host, port))
        except OSError:
            self._sock.close()
            raise
        self._sock.setblocking(False)
        self.host, self.port = self._sock.getsockname()[:2]
        self._recv = self._sock.recvfrom
        self._stop = threading.Event()
        self._thread = None
        if receiver == "thread":
            self._thread = threading.Thread(target=self._run, name=f"udp-input-{self.port}",
                                            daemon=True)
            self._thread.start()

    # -- receiving (the loop, receiver="poll") ------------------------------------------
    def poll(self, max_packets: int = 64) -> int:
        """Drain up to ``max_packets`` queued datagrams without blocking; returns how many
        were read. Call once per loop step (``receiver="poll"``). The bound keeps a step
        short under any flood (a datagram costs ~2 us here, so 64 cost ~0.15 ms): 64 per
        millisecond is 6x the 10 kHz a device could sensibly send, and what is left waits
        in the kernel for the next step."""
        recv, handle = self._recv, self._handle
        now = self.clock()
        n = 0
        while n < max_packets:
            try:
                data, addr = recv(65536)
            except OSError:  # nothing queued (EAGAIN), ICMP port unreachable, or closed
                break
            handle(data, addr, now)
            n += 1
        return n

    # -- receiving (receiver thread) ----------------------------------------------------
    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._sock, selectors.EVENT_READ)
        recv = self._sock.recvfrom
        try:
            while not self._stop.is_set():
                try:
                    if not sel.select(timeout=0.05):
                        continue
                except (OSError, ValueError):  # the socket was closed under us
                    return
                while True:
                    try:
                        data, addr = recv(65536)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:  # e.g. ICMP port unreachable from a reply; or closed
                        if self._stop.is_set():
                            return
                        break
                    self._handle(data, addr)
        finally:
            sel.close()

    def _handle(self, data: bytes, addr, now: float | None = None) -> None:
        if now is None:
            now = self.clock()
        if len(data) != PACKET.size:
            self.malformed += 1
            return
        magic, version, kind, slot, seq, dev_t, x, y = PACKET.unpack(data)
        if (magic != MAGIC or version != VERSION or slot not in self.slots
                or kind not in (KIND_FORCE, KIND_POSITION)
                or not (math.isfinite(dev_t) and math.isfinite(x) and math.isfinite(y))):
            self.malformed += 1
            return
        limit = self.max_force_n if kind == KIND_FORCE else self.max_position_m
        if math.hypot(x, y) > limit:
            self.malformed += 1
            return
        s = self.slots[slot]
        prev = s.latest
        hdx = hdy = 0.0
        if prev is not None and now - prev.received_s <= self.stale_after_s:
            if not seq_newer(seq, prev.seq):
                s.out_of_order += 1
                return
            if (kind == KIND_POSITION and prev.kind == KIND_POSITION
                    and dev_t > prev.device_time_s):
                dt = dev_t - prev.device_time_s
                hdx, hdy = (x - prev.x) / dt, (y - prev.y) / dt
        s.latest = LatestPacket(kind, x, y, hdx, hdy, now, seq, dev_t)
        s.addr = addr
        s.received += 1
        s._win_n += 1
        if s._win_t0 is None:
            s._win_t0, s._win_n = now, 0
        elif now - s._win_t0 >= _RATE_WINDOW_S:
            s.rate_hz = s._win_n / (now - s._win_t0)
            s._win_t0, s._win_n = now, 0

    # -- replies (loop thread) ----------------------------------------------------------
    def send_reply(self, slot: int, payload: bytes) -> bool:
        s = self.slots[slot]
        if s.addr is None:
            return False
        try:
            self._sock.sendto(payload, s.addr)
        except OSError:
            return False
        return True

    @property
    def alive(self) -> bool:
        """Receiving: the thread runs (``"thread"``), or the link is open (``"poll"``)."""
        if self._thread is None:
            return self._sock.fileno() != -1
        return self._thread.is_alive()

    def close(self) -> None:
        """Stop the receiver thread (if any) and close the socket (idempotent)."""
        self._stop.set()
        t = self._thread
        if t is not None and t.is_alive() and threading.current_thread() is not t:
            t.join(timeout=2.0)
        self._sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class UdpForceInput:
    """Loop-core input source fed by a UDP device (one participant slot).

    ``UdpForceInput(port=9870)`` (the default port) opens its own :class:`UdpDeviceLink`;
    for two devices on one port pass a shared link: ``UdpForceInput(slot=1, link=link)``.
    ``receiver="poll"`` (own link only) leaves the reading to the loop, which then calls
    ``input.link.poll()`` every step (see the module doc).
    ``k_n_per_m`` and ``b_n_s_per_m`` are the virtual coupling of kind-2 (position)
    devices.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, *, slot: int = 0,
                 link: UdpDeviceLink | None = None, stale_after_s: float = 0.05,
                 k_n_per_m: float = 300.0, b_n_s_per_m: float = 10.0,
                 max_force_n: float = 200.0, clock: Callable[[], float] = time.monotonic,
                 receiver: str = "thread"):
        if slot not in SLOTS:
            raise ValueError(f"slot must be 0 or 1 (got {slot})")
        if k_n_per_m < 0 or b_n_s_per_m < 0:
            raise ValueError("k_n_per_m and b_n_s_per_m must be >= 0")
        self._own_link = link is None
        self.link = link if link is not None else UdpDeviceLink(
            host, port, max_force_n=max_force_n, stale_after_s=stale_after_s, clock=clock,
            receiver=receiver)
        self.slot = slot
        self._s = self.link.slots[slot]
        self.stale_after_s = float(stale_after_s)
        self.k = float(k_n_per_m)
        self.b = float(b_n_s_per_m)
        self.max_force_n = float(max_force_n)
        self.clock = self.link.clock
        self.stale = True
        self.last_force = (0.0, 0.0)
        self.geom = None
        self.obstacle = False

    @property
    def port(self) -> int:
        return self.link.port

    # -- the loop-core interface --------------------------------------------------------
    def begin_trial(self, geom, obstacle: bool, point_radius_m: float) -> None:
        self.geom, self.obstacle = geom, obstacle

    def end_trial(self) -> None:
        self.geom = None

    def force(self, t: float, dt: float, phase: str, x: float, y: float, vx: float,
              vy: float) -> tuple[float, float]:
        """F_h [N] from the latest valid packet; (0, 0) when the stream is stale."""
        latest = self._s.latest  # one atomic read of the receiver's tuple
        if latest is None or self.clock() - latest.received_s > self.stale_after_s:
            self.stale = True
            self.last_force = (0.0, 0.0)
            return 0.0, 0.0
        self.stale = False
        kind, hx, hy, hdx, hdy = latest[:5]  # LatestPacket's first five fields
        if kind == KIND_FORCE:
            f = (hx, hy)
        else:
            fx = self.k * (hx - x) + self.b * (hdx - vx)
            fy = self.k * (hy - y) + self.b * (hdy - vy)
            n = math.hypot(fx, fy)
            if n > self.max_force_n:
                fx, fy = fx * self.max_force_n / n, fy * self.max_force_n / n
            f = (fx, fy)
        self.last_force = f
        return f

    # -- replies and status -------------------------------------------------------------
    @property
    def reply_due(self) -> bool:
        """A valid packet arrived since the last reply (publish_state would send)."""
        latest = self._s.latest
        return latest is not None and latest.seq != self._s.replied_seq

    def publish_state(self, snapshot: StationState) -> bool:
        """Send the state reply to the device if a new valid packet came in since the last
        reply (so replies never outpace the device). Returns True when one was sent."""
        latest = self._s.latest
        if latest is None or latest.seq == self._s.replied_seq:
            return False
        self._s.replied_seq = latest.seq
        now = self.clock()
        stale = now - latest.received_s > self.stale_after_s
        fx, fy = (0.0, 0.0) if stale else self.last_force
        tgt = snapshot.target or (_NAN, _NAN, _NAN)
        obs = snapshot.obstacle or (_NAN, _NAN, _NAN, _NAN)
        flags = ((FLAG_STALE if stale else 0) | (FLAG_TARGET if snapshot.target else 0)
                 | (FLAG_OBSTACLE if snapshot.obstacle else 0))
        payload = REPLY.pack(
            REPLY_MAGIC, VERSION, PHASE_CODES.get(snapshot.phase, 0), flags, self.slot,
            latest.seq, self.link.malformed % _SEQ_MOD, snapshot.t or now, latest.device_time_s,
            snapshot.x, snapshot.y, snapshot.vx, snapshot.vy, fx, fy,
            snapshot.frx, snapshot.fry, *tgt, *obs)
        return self.link.send_reply(self.slot, payload)

    def publish_core(self, core) -> bool:
        """:meth:`publish_state` of :func:`state_from_core`, built only when a reply is due;
        call it right after ``core.step()`` in the loop."""
        if not self.reply_due:
            return False
        return self.publish_state(state_from_core(core))

    def status(self) -> dict:
        """For the operator console: rate, age, counters, staleness of this slot."""
        s = self._s
        latest = s.latest
        now = self.clock()
        age = None if latest is None else now - latest.received_s
        stale = age is None or age > self.stale_after_s
        rate = 0.0 if age is None or age > 2 * _RATE_WINDOW_S else s.rate_hz
        return {
            "packet_rate_hz": rate,
            "last_packet_age_s": age,
            "malformed": self.link.malformed,
            "received": s.received,
            "out_of_order": s.out_of_order,
            "stale": stale,
            "last_seq": None if latest is None else latest.seq,
            "kind": None if latest is None else ("force", "position")[latest.kind - 1],
            "port": self.link.port,
            "slot": self.slot,
        }

    def close(self) -> None:
        """Close the link if this input opened it."""
        if self._own_link:
            self.link.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
