r"""External device input over UDP: a haptic device (or any program) supplies F_h.

Protocol ``STN1`` (specified in ``docs/udp.md``, the one copy of the wire spec: byte order,
layouts, the task frame, the phases and the validation rules). Every field is
little-endian and packed. The station listens on ``host:port`` (default 127.0.0.1:9870;
0 picks a free one: read :attr:`UdpDeviceLink.port`); ``station serve`` binds it at
start-up and hands the bound socket to each session's loop process (``sock=``).

The wire format (the packet and reply layouts, the field rules) is
:mod:`station.loop.udp_wire`; its names are re-exported here.

Validation (each rejected datagram is counted once; none changes the force):

* *malformed*: not 36 bytes, wrong magic or version, kind not 1/2, slot not 0/1, a
  timestamp, x or y that is not finite or is subnormal (0 < |v| < 2.2e-308), or a
  sequence number more than :data:`SEQ_WINDOW` ahead of the slot's last one while it is
  live. A malformed packet is also counted *byte_swapped* when it is plausible read
  big-endian and implausible as sent (:func:`plausible_fields`).
* *over_limit*: a well-formed packet whose ``|(x, y)|`` is over ``max_force_n`` (kind 1)
  or ``max_position_m`` (kind 2); never obeyed. While only such packets come in a trial's
  reach or dwell for longer than the stale limit, :attr:`UdpForceInput.over_limit_exceeded`
  is set (the loop aborts the trial: ``device_over_limit``).
* *wrong_slot*: a valid packet for a slot the session does not use (slot 1 in a
  one-participant session).
* *foreign*: a valid packet for a slot from another address than the sender that opened
  it: a slot is bound to its sender until that sender has sent nothing for
  :data:`REBIND_AFTER_S` (0.5 s; its stream is stale, F_h = 0, after 50 ms already), so a
  hiccup of the device never hands the slot to a stray sender.
* *out_of_order*: sequence number not newer than the last accepted one of the slot
  (serial arithmetic, RFC 1982). Once the slot is stale its sender may go on with any
  sequence number, and after :data:`REBIND_AFTER_S` any sender may open it (a restarted
  device on a new port).

Receiving, two ways (``receiver=``): ``"thread"`` (a receiver thread per link) or
``"poll"`` (the loop calls :meth:`UdpDeviceLink.poll` once per step; the station's loop
process does this: a second Python thread there would take the GIL from the 1 kHz loop at
moments it cannot choose; measured in CI: a 10 kHz flood through the receiver thread cost
the loop 3.9 % of its deadlines).

:meth:`UdpForceInput.force`, called by the loop every step, never blocks. A slot whose
last valid packet is older than ``stale_after_s`` (default 50 ms) gives F_h = (0, 0) and
reports ``stale``. It also keeps the per-trial device record (time stale and longest gap
in the reach phase, packet counts: :class:`DeviceTrialRecord`), the stale episodes
(:attr:`UdpForceInput.episodes`), and flags a reach-phase gap longer than ``max_gap_s``
(:attr:`UdpForceInput.gap_exceeded`; the loop then aborts the trial). With ``core=`` (the
loop's :class:`~station.loop.core.StationCore`) and ``area_m=`` the point is bounded to the
task area outside trials (no trial armed, or armed and not yet started): a virtual wall,
:func:`wall_force`, pushes it back in, so no device force drives it away in a break.
"""

from __future__ import annotations

import math
import selectors
import socket
import threading
import time
from dataclasses import dataclass
from typing import Callable, NamedTuple, cast

# the wire format, re-exported: the device's users import it from here
from station.loop.udp_wire import (DEFAULT_PORT, FLAG_BOUNDED, FLAG_NO_SESSION,  # noqa: F401
                                   FLAG_OBSTACLE, FLAG_STALE, FLAG_TARGET, KIND_FORCE,
                                   KIND_POSITION, MAGIC, PACKET, PACKET_BE, PHASE_CODES,
                                   PLAUSIBLE_MAX, PLAUSIBLE_MIN, REBIND_AFTER_S, REPLY,
                                   REPLY_MAGIC, REPLY_V2, REPLY_V3, REPLY_V4, SEQ_MOD,
                                   SEQ_WINDOW, SLOTS, VERSION, VERSIONS, StationState,
                                   fields_valid, pack_idle_reply, pack_packet, plain_number,
                                   plausible_fields, seq_newer)
from station.vocabulary import Phase

#: The virtual wall around the task area outside trials: stiffness [N/m] and damping
#: [N s/m] (0.7 of critical damping for the default 2 kg point). A device force F pushes
#: the point at most F / WALL_K_N_PER_M past the wall (2 N: 0.4 mm; 200 N: 4 cm).
WALL_K_N_PER_M = 5000.0
WALL_B_N_S_PER_M = 140.0
_TARGET_PHASES = (Phase.REACH.value, Phase.DWELL.value)  # the target is shown
_REACH, _DWELL, _HOLD = Phase.REACH.value, Phase.DWELL.value, Phase.HOLD.value
_INF = float("inf")
_NAN = float("nan")
_RATE_WINDOW_S = 0.25


def wall_force(area_m, x: float, y: float, vx: float, vy: float) -> tuple[float, float]:
    """The virtual wall's force [N] on the point at (x, y) moving at (vx, vy): per axis, a
    spring-damper ``k d - b v`` where the point is a distance d outside the area
    ``(x_min, y_min, x_max, y_max)`` [m], zero inside."""
    x0, y0, x1, y1 = area_m
    fx = fy = 0.0
    if x < x0:
        fx = WALL_K_N_PER_M * (x0 - x) - WALL_B_N_S_PER_M * vx
    elif x > x1:
        fx = WALL_K_N_PER_M * (x1 - x) - WALL_B_N_S_PER_M * vx
    if y < y0:
        fy = WALL_K_N_PER_M * (y0 - y) - WALL_B_N_S_PER_M * vy
    elif y > y1:
        fy = WALL_K_N_PER_M * (y1 - y) - WALL_B_N_S_PER_M * vy
    return fx, fy


def state_from_core(core) -> StationState:
    """Snapshot of a :class:`~station.loop.core.StationCore` (call between steps)."""
    p = core.plant
    phase = core.phase
    target = obstacle = task = None
    setup = core.setup
    if setup is not None:
        g, rules, logic = setup.geom, setup.rules, core.logic
        if phase in _TARGET_PHASES:
            target = (g.target_x, g.target_y, g.target_width_m)
            if logic is not None and logic.obstacle_live:
                obstacle = (g.obstacle_ax, g.obstacle_ay, g.obstacle_bx, g.obstacle_by)
        if phase == _HOLD:
            left = max(0.0, setup.hold_at_start_s - core.hold_s)
        elif phase == _DWELL and logic.dwell_start_s is not None:
            left = max(0.0, rules.dwell_s - (logic.t - logic.dwell_start_s))
        else:
            left = _NAN
        task = (g.start_x, g.start_y, rules.start_radius_m, rules.point_radius_m,
                setup.hold_at_start_s, rules.dwell_s, left)
    frx, fry = core.last_fr
    return StationState(0.0, phase, p.x, p.y, p.vx, p.vy, frx, fry, target, obstacle, task,
                        core.mode != "trial", p.mass_kg, p.damping_n_s_per_m)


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
    version: int = 1  # the packet's protocol version (the reply is of the same version)


class _Slot:
    """Per-slot receive state; written by the receiver (thread or poll) only."""

    def __init__(self, in_use: bool = True) -> None:
        self.in_use = in_use  # False: its packets are counted wrong_slot
        self.latest: LatestPacket | None = None
        self.addr = None  # the sender the slot is bound to (while it is live)
        self.received = 0
        self.out_of_order = 0
        self.foreign = 0
        self.rate_hz = 0.0
        self._win_t0: float | None = None
        self._win_n = 0
        self.replied_seq: int | None = None
        self.sock: socket.socket | None = None  # the socket its sender's packets came in on
        self.over_limit = 0  # well-formed packets of this slot over the limit
        #: station clock of the first and the newest over-limit packet since the last valid
        #: one (None: none since)
        self.over_limit_since: float | None = None
        self.over_limit_at: float | None = None


RECEIVERS = ("thread", "poll")


def open_socket(host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                recv_buffer_bytes: int = 1 << 20) -> socket.socket:
    """A bound, non-blocking UDP socket for a :class:`UdpDeviceLink` (``sock=``): raises
    OSError when the port is taken."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, recv_buffer_bytes)
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    sock.setblocking(False)
    return sock


def discard_queued(sock: socket.socket, limit: int = 1 << 20) -> int:
    """Read and drop every datagram queued on ``sock`` (e.g. sent while no session ran, so
    none of them is taken as fresh); returns how many."""
    n = 0
    while n < limit:
        try:
            sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            break
        except OSError:  # ICMP errors of earlier replies; closed
            break
        n += 1
    return n


class UdpDeviceLink:
    """The station's UDP port, shared by the inputs of slots 0 and 1 (the packet's slot
    field says whose it is), and optionally participant B's own port (every valid packet
    there is slot 1's, whatever slot it names: a device built for one participant sends
    slot 0). Read by its own receiver thread (``receiver="thread"``) or by the loop
    calling :meth:`poll` (``"poll"``); a slot's replies go out on the socket its sender
    uses.

    ``sock`` / ``sock_b``: already bound sockets (:func:`open_socket`; the link then does
    not bind, and closing the link closes them); ``port_b``: B's port to bind when
    ``sock_b`` is not given (None: no port of B's own). ``slots``: the slots the session
    uses; valid packets for another slot are counted ``wrong_slot``."""

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, *,
                 max_force_n: float = 200.0, max_position_m: float = 2.0,
                 stale_after_s: float = 0.05, clock: Callable[[], float] = time.monotonic,
                 recv_buffer_bytes: int = 1 << 20, receiver: str = "thread",
                 sock: socket.socket | None = None, slots: tuple[int, ...] = SLOTS,
                 sock_b: socket.socket | None = None, port_b: int | None = None):
        if not stale_after_s > 0:
            raise ValueError("stale_after_s must be > 0")
        if receiver not in RECEIVERS:
            raise ValueError(f"receiver must be one of {RECEIVERS} (got {receiver!r})")
        if not (max_force_n > 0 and max_position_m > 0):
            raise ValueError("max_force_n and max_position_m must be > 0")
        if not set(slots) <= set(SLOTS) or not slots:
            raise ValueError(f"slots must be a non-empty subset of {SLOTS} (got {slots!r})")
        self.receiver = receiver
        self.max_force_n = float(max_force_n)
        self.max_position_m = float(max_position_m)
        self.stale_after_s = float(stale_after_s)
        self.clock = clock
        self.malformed = 0
        self.byte_swapped = 0  # of the malformed: plausible big-endian, implausible as sent
        self.wrong_slot = 0
        self.over_limit = 0  # well-formed packets over the force or position limit
        self.slots = {s: _Slot(s in slots) for s in SLOTS}
        if sock is None:
            sock = open_socket(host, port, recv_buffer_bytes)
        else:
            sock.setblocking(False)
        self._sock = sock
        self.host, self.port = self._sock.getsockname()[:2]
        if sock_b is None and port_b is not None:
            try:
                sock_b = open_socket(host, port_b, recv_buffer_bytes)
            except OSError:
                sock.close()
                raise
        elif sock_b is not None:
            sock_b.setblocking(False)
        #: participant B's own port (None: B sends slot 1 to :attr:`port`)
        self.port_b: int | None = None if sock_b is None else sock_b.getsockname()[1]
        # (socket, slot every valid packet on it counts for or None: the packet's field)
        self._socks = ((sock, None),) + (() if sock_b is None else ((sock_b, 1),))
        self._stop = threading.Event()
        self._thread = None
        if receiver == "thread":
            self._thread = threading.Thread(target=self._run, name=f"udp-input-{self.port}",
                                            daemon=True)
            self._thread.start()

    # -- receiving (the loop, receiver="poll") ------------------------------------------
    def poll(self, max_packets: int = 64) -> int:
        """Drain up to ``max_packets`` queued datagrams per port without blocking; returns
        how many were read. Call once per loop step (``receiver="poll"``). The bound keeps a step
        short under any flood (a datagram costs ~2 us here, so 64 cost ~0.15 ms): 64 per
        millisecond is 6x the 10 kHz a device could sensibly send, and what is left waits
        in the kernel for the next step."""
        handle = self._handle
        now = self.clock()
        total = 0
        for sock, owner in self._socks:  # each port its own budget: a flood on one
            recv = sock.recvfrom           # never starves the other
            n = 0
            while n < max_packets:
                try:
                    data, addr = recv(65536)
                except OSError:  # nothing queued (EAGAIN), ICMP port unreachable, or closed
                    break
                handle(data, addr, now, sock, owner)
                n += 1
            total += n
        return total

    # -- receiving (receiver thread) ----------------------------------------------------
    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        for sock, owner in self._socks:
            sel.register(sock, selectors.EVENT_READ, owner)
        try:
            while not self._stop.is_set():
                try:
                    ready = sel.select(timeout=0.05)
                except (OSError, ValueError):  # the socket was closed under us
                    return
                for key, _events in ready:
                    sock, owner = cast(socket.socket, key.fileobj), key.data
                    recv = sock.recvfrom
                    while True:
                        try:
                            data, addr = recv(65536)
                        except (BlockingIOError, InterruptedError):
                            break
                        except OSError:  # e.g. ICMP port unreachable from a reply; or closed
                            if self._stop.is_set():
                                return
                            break
                        self._handle(data, addr, None, sock, owner)
        finally:
            sel.close()

    def _well_formed(self, version, kind, slot, dev_t, x, y) -> bool:
        """The field rules of a packet but the limit (docs/udp.md, validation)."""
        if version not in VERSIONS or kind not in (KIND_FORCE, KIND_POSITION) \
                or slot not in self.slots:
            return False
        return plain_number(dev_t) and plain_number(x) and plain_number(y)

    def _reject(self, data: bytes) -> None:
        """Count a malformed packet; also byte_swapped when it is plausible read
        big-endian and implausible as sent (:func:`plausible_fields`)."""
        self.malformed += 1
        lim = self.max_force_n, self.max_position_m
        magic, version, kind, slot, _seq, dev_t, x, y = PACKET_BE.unpack(data)
        if magic in (MAGIC, MAGIC[::-1]) and plausible_fields(version, kind, slot, dev_t, x,
                                                              y, *lim):
            _m, version, kind, slot, _seq, dev_t, x, y = PACKET.unpack(data)
            if not plausible_fields(version, kind, slot, dev_t, x, y, *lim):
                self.byte_swapped += 1

    def _handle(self, data: bytes, addr, now: float | None = None,
                sock: socket.socket | None = None, owner: int | None = None) -> None:
        """One datagram from ``addr`` on ``sock`` (None: the station's port), read at ``now``
        (None: the clock now); ``owner``: the slot every valid packet on that socket is
        (None: the packet's slot field)."""
        if now is None:
            now = self.clock()
        if sock is None:
            sock = self._sock
        if len(data) != PACKET.size:
            self.malformed += 1
            return
        magic, version, kind, slot, seq, dev_t, x, y = PACKET.unpack(data)
        if magic != MAGIC or not self._well_formed(version, kind, slot, dev_t, x, y):
            self._reject(data)
            return
        if owner is not None:
            slot = owner
        s = self.slots[slot]
        if not s.in_use:
            self.wrong_slot += 1
            return
        prev = s.latest
        hdx = hdy = 0.0
        if prev is not None and (addr != s.addr or sock is not s.sock) \
                and now - prev.received_s <= REBIND_AFTER_S:
            s.foreign += 1  # the slot is bound to its sender (on its port)
            return
        if math.hypot(x, y) > (self.max_force_n if kind == KIND_FORCE else self.max_position_m):
            self.over_limit += 1  # well-formed but over the limit: counted, never obeyed
            s.over_limit += 1
            if s.over_limit_since is None:
                s.over_limit_since = now
            s.over_limit_at = now
            return
        if prev is not None and now - prev.received_s <= self.stale_after_s:
            d = (seq - prev.seq) % SEQ_MOD
            if d == 0 or d >= (1 << 31):
                s.out_of_order += 1
                return
            if d > SEQ_WINDOW:
                self._reject(data)
                return
            if (kind == KIND_POSITION and prev.kind == KIND_POSITION
                    and dev_t > prev.device_time_s):
                dt = dev_t - prev.device_time_s
                hdx, hdy = (x - prev.x) / dt, (y - prev.y) / dt
        s.latest = LatestPacket(kind, x, y, hdx, hdy, now, seq, dev_t, version)
        s.over_limit_since = None
        s.addr, s.sock = addr, sock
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
            s.sock.sendto(payload, s.addr)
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
        for sock, _owner in self._socks:
            sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(frozen=True)
class DeviceTrialRecord:
    """The device's part of one trial's record (the ``trials.device_*`` columns)."""

    stale_s: float  # time the stream was stale during the reach phase [s]
    longest_gap_s: float  # longest time without a valid packet during the reach phase [s]
    received: int  # valid packets accepted during the trial
    malformed: int  # malformed packets (all slots) during the trial
    out_of_order: int  # packets of this slot dropped as out of order during the trial
    foreign: int  # packets for this slot from another sender during the trial
    over_limit: int = 0  # packets of this slot over the force/position limit in the trial


class StaleEpisode(NamedTuple):
    """A time the stream of a slot was stale: from its last packet before to its first
    packet after (station clock [s]); ``end_s`` None while it lasts; ``phase``: the phase
    of the last step in which the stream was live (where the stall began)."""

    start_s: float
    end_s: float | None
    phase: str = Phase.IDLE.value


class UdpForceInput:
    """Loop-core input source fed by a UDP device (one participant slot).

    ``UdpForceInput(port=9870)`` (the default port) opens its own :class:`UdpDeviceLink`;
    for two devices on one port pass a shared link: ``UdpForceInput(slot=1, link=link)``.
    ``receiver="poll"`` (own link only) leaves the reading to the loop, which then calls
    ``input.link.poll()`` every step (see the module doc).
    ``k_n_per_m`` and ``b_n_s_per_m`` are the virtual coupling of kind-2 (position)
    devices. ``slots`` (own link only): the slots the session uses (others are counted
    ``wrong_slot``). ``max_gap_s``: a reach-phase gap longer than this sets :attr:`gap_exceeded`.
    ``core`` (the loop's StationCore) and ``area_m`` (x_min, y_min, x_max, y_max) [m]: while
    the core runs no trial, :func:`wall_force` is added to the device's force.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, *, slot: int = 0,
                 link: UdpDeviceLink | None = None, stale_after_s: float = 0.05,
                 k_n_per_m: float = 300.0, b_n_s_per_m: float = 10.0,
                 max_force_n: float = 200.0, max_position_m: float = 2.0,
                 clock: Callable[[], float] = time.monotonic, receiver: str = "thread",
                 sock: socket.socket | None = None, slots: tuple[int, ...] = SLOTS,
                 max_gap_s: float = _INF, core=None,
                 area_m: tuple[float, float, float, float] | None = None):
        if slot not in SLOTS:
            raise ValueError(f"slot must be 0 or 1 (got {slot})")
        if k_n_per_m < 0 or b_n_s_per_m < 0:
            raise ValueError("k_n_per_m and b_n_s_per_m must be >= 0")
        if not max_gap_s > 0:
            raise ValueError("max_gap_s must be > 0")
        self._own_link = link is None
        self.link = link if link is not None else UdpDeviceLink(
            host, port, max_force_n=max_force_n, max_position_m=max_position_m,
            stale_after_s=stale_after_s, clock=clock, receiver=receiver, sock=sock,
            slots=slots)
        self.slot = slot
        self._s = self.link.slots[slot]
        self.stale_after_s = float(stale_after_s)
        self.k = float(k_n_per_m)
        self.b = float(b_n_s_per_m)
        self.max_force_n = float(max_force_n)
        self.max_gap_s = float(max_gap_s)
        self.clock = self.link.clock
        self.core = core
        #: the core whose phase a stall is recorded in (the loop sets it per lane)
        self.phase_core = core
        self.area_m = None if area_m is None else tuple(float(v) for v in area_m)
        self.stale = True
        self.last_force = (0.0, 0.0)
        self.geom = None
        self.obstacle = False
        #: stale episodes so far (the current one last while it lasts)
        self.episodes: list[StaleEpisode] = []
        self.episodes_ended = 0
        self.gap_exceeded = False  # a reach-phase gap > max_gap_s in the running trial
        #: only over-limit packets for longer than the stale limit in the reach or dwell
        self.over_limit_exceeded = False
        #: the sequence number of the packet whose force the last force() call gave (None:
        #: stale, no packet; the samples' device_seq)
        self.used_seq: int | None = None
        self._live_phase = Phase.IDLE.value  # the phase of the last step with a live stream
        self.trial_record: DeviceTrialRecord | None = None  # of the last trial that ended
        #: the other input driving the same point (anything with ``last_force``, the F_h it
        #: gave in the last step), whose force version-3 replies carry; None: no partner
        self.partner = None
        self._reach_t0 = 0.0
        self._stale_s = 0.0
        self._gap_s = 0.0
        self._counts0 = (0, 0, 0, 0, 0)

    @property
    def port(self) -> int:
        return self.link.port

    def _counts(self) -> tuple[int, int, int, int, int]:
        s = self._s
        return s.received, self.link.malformed, s.out_of_order, s.foreign, s.over_limit

    # -- the loop-core interface --------------------------------------------------------
    def begin_trial(self, geom, obstacle: bool, point_radius_m: float) -> None:
        """Target onset: the trial's device record starts."""
        self.geom, self.obstacle = geom, obstacle
        self._reach_t0 = self.clock()
        self._stale_s = self._gap_s = 0.0
        self._counts0 = self._counts()
        self.gap_exceeded = self.over_limit_exceeded = False

    def end_trial(self) -> None:
        self.geom = None
        r, m, o, f, ol = self._counts()
        r0, m0, o0, f0, ol0 = self._counts0
        self.trial_record = DeviceTrialRecord(self._stale_s, self._gap_s, r - r0, m - m0,
                                              o - o0, f - f0, ol - ol0)
        self.gap_exceeded = self.over_limit_exceeded = False

    def force(self, t: float, dt: float, phase: str, x: float, y: float, vx: float,
              vy: float) -> tuple[float, float]:
        """F_h [N] from the latest valid packet, (0, 0) when the stream is stale, plus the
        virtual wall outside trials (``core`` and ``area_m`` given). In the reach phase it
        also keeps the trial's gap and stale time (counted from target onset at the
        earliest)."""
        latest = self._s.latest  # one atomic read of the receiver's tuple
        now = self.clock()
        last_s = -_INF if latest is None else latest.received_s
        stale = now - last_s > self.stale_after_s
        if stale is not self.stale:
            if latest is not None:  # a stream that never began has no episode
                eps = self.episodes
                if stale:
                    eps.append(StaleEpisode(last_s, None, self._live_phase))
                elif eps and eps[-1].end_s is None:
                    eps[-1] = StaleEpisode(eps[-1].start_s, last_s, eps[-1].phase)
                    self.episodes_ended += 1
            self.stale = stale
        if phase == _REACH:
            gap = now - (last_s if last_s > self._reach_t0 else self._reach_t0)
            if gap > self._gap_s:
                self._gap_s = gap
                if gap > self.max_gap_s:
                    self.gap_exceeded = True
            if stale:
                self._stale_s += dt
        if stale:
            fx = fy = 0.0
            self.used_seq = None
            if phase == _REACH or phase == _DWELL:
                s = self._s  # only over-limit packets (the newest one fresh) for too long
                since, at = s.over_limit_since, s.over_limit_at  # set together
                if since is not None and at is not None and now - since > self.stale_after_s \
                        and now - at <= self.stale_after_s:
                    self.over_limit_exceeded = True
        else:
            assert latest is not None  # not stale: a packet came
            core = self.phase_core  # "hold" is passed as idle; the core knows it
            self._live_phase = core.phase if core is not None else phase
            self.used_seq = latest.seq
            kind, hx, hy, hdx, hdy = latest[:5]  # LatestPacket's first five fields
            if kind == KIND_FORCE:
                fx, fy = hx, hy
            else:
                fx = self.k * (hx - x) + self.b * (hdx - vx)
                fy = self.k * (hy - y) + self.b * (hdy - vy)
                n = math.hypot(fx, fy)
                if n > self.max_force_n:
                    fx, fy = fx * self.max_force_n / n, fy * self.max_force_n / n
        self.last_force = (fx, fy)  # the device's part (the reply's F_h)
        area, core = self.area_m, self.core
        if area is not None and core is not None and core.mode != "trial":
            wx, wy = wall_force(area, x, y, vx, vy)
            return fx + wx, fy + wy
        return fx, fy

    # -- replies and status -------------------------------------------------------------
    @property
    def reply_due(self) -> bool:
        """A valid packet arrived since the last reply (publish_state would send)."""
        latest = self._s.latest
        return latest is not None and latest.seq != self._s.replied_seq

    def publish_state(self, snapshot: StationState) -> bool:
        """Send the state reply (of the version of the slot's last packet) if a new valid
        packet came in since the last reply: at most one reply per loop step and never
        more replies than packets. Returns True when one was sent."""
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
        head = (REPLY_MAGIC, latest.version, PHASE_CODES.get(snapshot.phase, 0))
        values = (self.slot, latest.seq, self.link.malformed % SEQ_MOD, snapshot.t or now,
                  latest.device_time_s, snapshot.x, snapshot.y, snapshot.vx, snapshot.vy,
                  fx, fy, snapshot.frx, snapshot.fry, *tgt, *obs)
        if latest.version == 1:
            payload = REPLY.pack(*head, flags, *values)
        else:
            task = snapshot.task or (_NAN,) * 7
            flags |= FLAG_BOUNDED if snapshot.bounded else 0
            if latest.version == 2:
                payload = REPLY_V2.pack(*head, flags, *values, *task)
            else:
                partner = self.partner
                pfx, pfy = (0.0, 0.0) if partner is None else partner.last_force
                if latest.version == 3:
                    payload = REPLY_V3.pack(*head, flags, *values, *task, pfx, pfy)
                else:
                    payload = REPLY_V4.pack(*head, flags, *values, *task, pfx, pfy,
                                            snapshot.mass_kg, snapshot.damping_n_s_per_m)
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
        link = self.link
        return {
            "packet_rate_hz": rate,
            "last_packet_age_s": age,
            "malformed": link.malformed,
            "byte_swapped": link.byte_swapped,
            "wrong_slot": link.wrong_slot,
            "over_limit": link.over_limit,
            "received": s.received,
            "out_of_order": s.out_of_order,
            "foreign": s.foreign,
            "stale": stale,
            "last_seq": None if latest is None else latest.seq,
            "kind": None if latest is None else ("force", "position")[latest.kind - 1],
            "version": None if latest is None else latest.version,
            "port": link.port,
            "slot": self.slot,
            "stale_episodes": len(self.episodes),
            "episode_phase": self.episodes[-1].phase if self.episodes else None,
        }

    def close(self) -> None:
        """Close the link if this input opened it."""
        if self._own_link:
            self.link.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


#: The most replies per second :class:`IdleResponder` sends (a flood beyond it is read and
#: dropped, so it never takes ``station serve``'s process from the operator's pages).
IDLE_MAX_REPLIES_PER_S = 5000


class IdleResponder:
    """Answers the device ports while no session's loop process reads them (``station
    serve`` binds them at start-up, before any session): every valid packet gets a reply
    of its version with phase idle and flag bit 4, *no session* (F_h, the point's state and
    the robot's force 0; target, obstacle, task and, in version 4, mass and damping NaN),
    so a device can check its wire format and port alone. A thread in the serve process;
    :meth:`pause` before a device session's loop process starts reading the sockets (it
    returns once the thread reads no more), :meth:`resume` after it stopped.

    ``socks``: the bound sockets (not closed here); packets that are not valid (the same
    field rules and limits as a session's) are counted in :attr:`malformed` (which the
    replies carry) and get no reply."""

    def __init__(self, socks, *, max_force_n: float = 200.0, max_position_m: float = 2.0,
                 clock: Callable[[], float] = time.monotonic):
        self.socks = list(socks)
        self.max_force_n, self.max_position_m = float(max_force_n), float(max_position_m)
        self.clock = clock
        self.malformed = 0
        self.replied = 0
        self.dropped = 0  # valid packets left unanswered over IDLE_MAX_REPLIES_PER_S
        self._lock = threading.Lock()  # held while the thread reads the sockets
        self._paused = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="udp-idle-replies", daemon=True)
        self._window = (0.0, 0)  # (start of the current second, replies in it)

    def start(self) -> None:
        self._thread.start()

    def pause(self) -> None:
        """Stop reading the sockets (returns once the thread is out of its read loop)."""
        with self._lock:
            self._paused = True

    def resume(self) -> None:
        with self._lock:
            self._paused = False

    @property
    def paused(self) -> bool:
        return self._paused

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)

    def reply_to(self, data: bytes, addr, sock) -> bool:
        """Answer one datagram (True: a reply went out)."""
        if len(data) != PACKET.size:
            self.malformed += 1
            return False
        magic, version, kind, slot, seq, dev_t, x, y = PACKET.unpack(data)
        if magic != MAGIC or not fields_valid(version, kind, slot, dev_t, x, y,
                                              self.max_force_n, self.max_position_m):
            self.malformed += 1
            return False
        now = self.clock()
        start, n = self._window
        if now - start >= 1.0:
            start, n = now, 0
        if n >= IDLE_MAX_REPLIES_PER_S:
            self.dropped += 1
            return False
        self._window = (start, n + 1)
        payload = pack_idle_reply(version, slot, seq, self.malformed, now, dev_t)
        try:
            sock.sendto(payload, addr)
        except OSError:
            return False
        self.replied += 1
        return True

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        try:
            for sock in self.socks:
                sel.register(sock, selectors.EVENT_READ)
            while not self._stop.is_set():
                if self._paused:  # a loop process reads the sockets: no select (it spins)
                    self._stop.wait(0.05)
                    continue
                try:
                    ready = sel.select(timeout=0.05)
                except (OSError, ValueError):  # a socket was closed under us
                    return
                with self._lock:
                    if self._paused:
                        continue
                    for key, _events in ready:
                        sock = cast(socket.socket, key.fileobj)
                        for _ in range(256):  # a bounded batch per wake-up
                            try:
                                data, addr = sock.recvfrom(65536)
                            except (BlockingIOError, InterruptedError):
                                break
                            except OSError:  # ICMP errors of earlier replies; closed
                                break
                            self.reply_to(data, addr, sock)
        finally:
            sel.close()
