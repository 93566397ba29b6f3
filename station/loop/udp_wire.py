r"""The wire format of the UDP device protocol ``STN1`` (specified in ``docs/udp.md``, the
one copy of the spec): the packet and reply layouts, their constants, the field rules a
packet must pass, and :class:`StationState`, what a reply carries. No sockets here: the
link, the input and the idle responder are :mod:`station.loop.udp_input`, which re-exports
these names (its users import the device's wire format from there).

Device -> station, 36 bytes (``<4sBBHIddd``): magic ``STN1``, version (1, 2 or 3), kind
(1 force [N], 2 handle position [m]), slot, sequence number, device timestamp, x, y.
Station -> device: the reply of the version of the slot's last packet; version 1 is 160
bytes (``<4sBBBxHxxIIxxxx17d``), version 2 the same followed by the task (start, radii,
hold and dwell times, time left in the phase): 216 bytes (``<4sBBBxHxxIIxxxx24d``),
version 3 version 2 followed by the partner's force (``UdpForceInput.partner``: the
other participant's F_h on the same point, 0 without one): 232 bytes
(``<4sBBBxHxxIIxxxx26d``); version 4 version 3 followed by the point's mass and damping:
248 bytes (``<4sBBBxHxxIIxxxx28d``). While no session's loop reads the ports,
``udp_input.IdleResponder`` (in ``station serve``'s own process) answers every valid packet
with flag bit 4 (no session) and phase idle.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from station.vocabulary import PHASE_CODES as _PHASE_CODES
from station.vocabulary import Phase

DEFAULT_PORT = 9870
MAGIC = b"STN1"
REPLY_MAGIC = b"STS1"
#: the version :func:`pack_packet` sends by default; a device may send 1, 2 or 3 and gets
#: replies of its version (3: version 2 plus the partner's force, for coupled dyads)
VERSION = 2
VERSIONS = (1, 2, 3, 4)
KIND_FORCE = 1
KIND_POSITION = 2
SLOTS = (0, 1)
PACKET = struct.Struct("<4sBBHIddd")
PACKET_BE = struct.Struct(">4sBBHIddd")  # the same fields read big-endian (byte-swap check)
REPLY = struct.Struct("<4sBBBxHxxIIxxxx17d")  # version 1
REPLY_V2 = struct.Struct("<4sBBBxHxxIIxxxx24d")  # version 2: version 1 + the task (7 doubles)
REPLY_V3 = struct.Struct("<4sBBBxHxxIIxxxx26d")  # version 3: version 2 + the partner's force
REPLY_V4 = struct.Struct("<4sBBBxHxxIIxxxx28d")  # version 4: version 3 + mass, damping
#: The reply's phase codes (idle 0 .. return 4: the vocabulary's codes without ``done``,
#: which a device never sees; an unknown phase is sent as 0).
PHASE_CODES: dict[str, int] = {p: c for p, c in _PHASE_CODES.items() if p != Phase.DONE}
#: Reply flags: bit 0 stale (F_h = 0), 1 target shown, 2 obstacle live, 3 (version 2 on) no
#: trial is running: the virtual wall bounds the point to the task area; 4 no session reads
#: the port (``udp_input.IdleResponder``: the point's fields are 0, the task's NaN).
FLAG_STALE, FLAG_TARGET, FLAG_OBSTACLE, FLAG_BOUNDED, FLAG_NO_SESSION = 1, 2, 4, 8, 16
SEQ_MOD = 1 << 32  # the sequence numbers' modulus (32 bit)
#: The largest sequence step accepted while a slot is live: a jump further ahead is
#: malformed (4096 packets: 82 times the 50 ms stale limit at 1 kHz, so lost packets never
#: trip it, while a byte-swapped or random number nearly always does).
SEQ_WINDOW = 4096
#: How long the sender a slot is bound to must have been silent before another sender may
#: open the slot [s] (a device restarting on a new port takes longer than this).
REBIND_AFTER_S = 0.5
_MIN_NORMAL = 2.2250738585072014e-308  # sys.float_info.min
#: The magnitudes a device can mean (besides 0): a timestamp, force or position between
#: 1e-6 and 1e12 (seconds of any clock, Unix time included; micronewtons to the limit).
#: Bytes of such a double read in the other order land in this range ~3 % of the time.
PLAUSIBLE_MIN, PLAUSIBLE_MAX = 1e-6, 1e12
_INF = float("inf")
_NAN = float("nan")


def pack_packet(kind: int, slot: int, seq: int, device_time_s: float, x: float,
                y: float, version: int = VERSION) -> bytes:
    """One device -> station packet (36 bytes)."""
    return PACKET.pack(MAGIC, version, kind, slot, seq % SEQ_MOD, device_time_s, x, y)


def seq_newer(seq: int, last: int) -> bool:
    """Serial-number comparison with wrap: seq comes after last (RFC 1982, 32 bit)."""
    d = (seq - last) % SEQ_MOD
    return 0 < d < (1 << 31)


def plain_number(v: float) -> bool:
    """Finite and not subnormal (0 is fine): what a device can mean as a number."""
    a = abs(v)
    return a == 0.0 or _MIN_NORMAL <= a < _INF


def fields_valid(version, kind, slot, dev_t, x, y, max_force_n: float,
                 max_position_m: float) -> bool:
    """The field rules of a packet (docs/udp.md, validation), the magic aside: the
    version, kind and slot, plain numbers, and ``|(x, y)|`` within the kind's limit."""
    if version not in VERSIONS or kind not in (KIND_FORCE, KIND_POSITION) or slot not in SLOTS:
        return False
    if not (plain_number(dev_t) and plain_number(x) and plain_number(y)):
        return False
    return math.hypot(x, y) <= (max_force_n if kind == KIND_FORCE else max_position_m)


def plausible_fields(version, kind, slot, dev_t, x, y, max_force_n: float,
                     max_position_m: float) -> bool:
    """Valid (:func:`fields_valid`) and every number one a device can mean: 0 or a
    magnitude in [PLAUSIBLE_MIN, PLAUSIBLE_MAX]. The byte-swap heuristic: a packet sent
    big-endian reads plausible when swapped and not as sent (its timestamp's bytes
    reversed are rarely a plausible number), while a little-endian packet with a bad
    value (1e300, a subnormal) keeps a plausible timestamp as sent, whose reversal is not."""
    if not fields_valid(version, kind, slot, dev_t, x, y, max_force_n, max_position_m):
        return False
    for v in (dev_t, x, y):
        a = abs(v)
        if a != 0.0 and not PLAUSIBLE_MIN <= a <= PLAUSIBLE_MAX:
            return False
    return True


def pack_idle_reply(version: int, slot: int, seq: int, malformed: int, now_s: float,
                    device_time_s: float) -> bytes:
    """The reply of ``version`` while no session reads the port: phase idle, flag bit 4 (no
    session), F_h, the point's state and the robot's force 0; target, obstacle, task and
    (version 4) mass and damping NaN; ``malformed``: the responder's count."""
    values = (slot, seq, malformed % SEQ_MOD, now_s, device_time_s, 0.0, 0.0, 0.0, 0.0,
              0.0, 0.0, 0.0, 0.0, *(_NAN,) * 7)
    head = (REPLY_MAGIC, version, PHASE_CODES[Phase.IDLE.value], FLAG_NO_SESSION)
    task = (_NAN,) * 7
    if version == 1:
        return REPLY.pack(*head, *values)
    if version == 2:
        return REPLY_V2.pack(*head, *values, *task)
    if version == 3:
        return REPLY_V3.pack(*head, *values, *task, 0.0, 0.0)
    return REPLY_V4.pack(*head, *values, *task, 0.0, 0.0, _NAN, _NAN)


@dataclass(frozen=True)
class StationState:
    """What the station sends back to a device (see the reply layouts in docs/udp.md)."""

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
    #: version 2: start x, y, start radius, point radius [m], hold, dwell [s] and the time
    #: left in the hold or dwell [s]; None (sent as NaN) with no trial armed
    task: tuple[float, float, float, float, float, float, float] | None = None
    bounded: bool = False  # no trial running: the virtual wall bounds the point
    mass_kg: float = _NAN  # the point's mass and damping (version 4)
    damping_n_s_per_m: float = _NAN
