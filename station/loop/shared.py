"""What the parent and the loop process share without a lock: one named index map per
shared-memory array, the parent's :class:`Snapshot` of a point, and the encoding of the
lanes in force (:class:`LanesField`).

Each array is a ``multiprocessing.RawArray`` of doubles. The child writes it, the parent
reads it (the browser handle the other way round), and both index it through the
``IntEnum`` below, so a field has one position for the writer and the reader.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Any


class SnapshotField(IntEnum):
    """The point's snapshot (child -> parent, every ``snapshot_every`` steps).

    ``SEQ`` is negative while the child writes and is written last: a reader that sees the
    same positive value before and after copying the array has a consistent snapshot."""

    SEQ = 0
    WALL_S = 1
    X = 2
    Y = 3
    VX = 4
    VY = 5
    PHASE = 6  # the phase's code, station.vocabulary.PHASE_CODES
    TRIAL_T = 7
    REF_X = 8  # NaN when no partner plan is live
    REF_Y = 9
    FHX = 10
    FHY = 11
    FRX = 12
    FRY = 13
    TAG = 14  # the parent's id of the armed trial's tag; 0 when idle
    STEPS = 15


#: The fields the child writes between the two writes of ``SEQ``, in index order (it
#: writes them as one slice: one ctypes call instead of fifteen).
SNAPSHOT_BODY = slice(SnapshotField.WALL_S, len(SnapshotField))


#: At most this many lanes (points, each a StationCore) run in one loop process, and at
#: most this many inputs (participant slots) feed them.
MAX_LANES = 2
MAX_INPUTS = 2


class LanesField(IntEnum):
    """The lanes in force (child -> parent, written when they change): which inputs drive
    each lane's point. ``LANE_0``/``LANE_1`` hold a bit mask of input indices (bit i:
    input i; 0: no such lane). ``SEQ`` as in :class:`SnapshotField`."""

    SEQ = 0
    APPLIED = 1  # the id of the last set_lanes request in force (0: the lanes at start)
    PENDING = 2  # the id of a request deferred until every lane is idle (0: none)
    COUNT = 3  # lanes in force (1 or 2)
    LANE_0 = 4
    LANE_1 = 5


def lane_mask(inputs) -> float:
    """The ``LanesField.LANE_k`` value of a lane driven by ``inputs`` (input indices)."""
    return float(sum(1 << i for i in inputs))


def lane_inputs(mask: float) -> tuple[int, ...]:
    """The input indices of a ``LanesField.LANE_k`` value, ascending."""
    m = int(mask)
    return tuple(i for i in range(MAX_INPUTS) if m >> i & 1)


def read_lanes(arr: Any) -> tuple[tuple[tuple[int, ...], ...], int, int] | None:
    """The lanes in the shared array ``arr`` (LanesField layout) with the ids of the
    request in force and of a deferred one, if consistent and ever written, else None."""
    seq = arr[LanesField.SEQ]
    vals = arr[:]
    if vals[LanesField.SEQ] != seq or seq <= 0:
        return None
    count = int(vals[LanesField.COUNT])
    lanes = tuple(lane_inputs(vals[LanesField.LANE_0 + k]) for k in range(count))
    return lanes, int(vals[LanesField.APPLIED]), int(vals[LanesField.PENDING])


def publish_lanes(arr: Any, lanes: tuple[tuple[int, ...], ...], applied: int,
                  pending: int) -> None:
    """The lanes in force into shared memory (LanesField layout, SEQ last)."""
    seq = arr[LanesField.SEQ] + 1.0
    arr[LanesField.SEQ] = -seq  # writing
    masks = [lane_mask(inputs) for inputs in lanes] + [0.0] * (MAX_LANES - len(lanes))
    arr[LanesField.APPLIED:] = (float(applied), float(pending), float(len(lanes)), *masks)
    arr[LanesField.SEQ] = seq


class StatsField(IntEnum):
    """The loop's lateness counters (child -> parent, every ``STATS_EVERY`` steps); the
    lateness values themselves are in a separate shared window."""

    STEPS = 0
    MISSED = 1
    MISSED_EVENTS = 2
    MAX_S = 3
    LATE_OVER_HALF_MS = 4
    WINDOW_FILLED = 5
    RESET_SEQ = 6  # the last reset request served (the parent waits for it)


class HandleField(IntEnum):
    """The browser handle (parent -> child). ``ARRIVED_S`` is written last and is < 0
    until the first drag."""

    X = 0
    Y = 1
    ARRIVED_S = 2


class LatencyField(IntEnum):
    """The drag-to-force latency ring (child -> parent): a count, then the ring."""

    COUNT = 0
    RING = 1  # first slot of the ring


class DeviceField(IntEnum):
    """The external device link's status (child -> parent, every
    :data:`~station.loop.child.DEVICE_EVERY` steps): the link-wide fields, then one
    :class:`DeviceSlotField` block per slot from ``SLOT_BASE`` (:func:`device_slot_index`).
    The parent computes each slot's packet age and staleness itself from
    ``DeviceSlotField.LAST_PACKET_CLOCK_S`` and the shared monotonic clock, so staleness
    shows without waiting for the next publication."""

    PORT = 0
    MALFORMED = 1  # all slots
    BYTE_SWAPPED = 2  # of the malformed: valid when read big-endian
    WRONG_SLOT = 3  # valid packets for a slot the session does not use
    STALE_AFTER_S = 4
    PORT_B = 5  # participant B's own port (slot 1's packets); < 0: none
    OVER_LIMIT = 6  # well-formed packets over the force or position limit (all slots)
    SLOT_BASE = 7  # first field of slot 0's block


class DeviceSlotField(IntEnum):
    """One slot's block of the device status (see :class:`DeviceField`)."""

    IN_USE = 0  # 1.0: the session has an input on this slot
    PACKET_RATE_HZ = 1
    LAST_PACKET_CLOCK_S = 2  # station clock (time.monotonic) of the last valid packet; < 0: none
    RECEIVED = 3
    OUT_OF_ORDER = 4
    FOREIGN = 5  # valid packets from another sender while the slot was bound
    KIND = 6  # DEVICE_KIND_CODES; 0 before the first packet
    LAST_SEQ = 7  # < 0: no packet yet
    VERSION = 8  # protocol version of the last packet; 0: none
    EPISODES = 9  # stale episodes begun (after a first packet)
    EPISODES_ENDED = 10
    EPISODE_START_S = 11  # station clock: the last packet before the newest episode; < 0: none
    EPISODE_END_S = 12  # station clock: the first packet after the newest ended one; < 0: none
    EPISODE_PHASE = 13  # PHASE_CODES of the phase the newest episode began in; < 0: none


#: Number of slots in the device status (the UDP protocol's slots 0 and 1).
DEVICE_SLOTS = 2


def device_slot_index(slot: int, field: DeviceSlotField) -> int:
    """Index of ``field`` of ``slot`` in the device status array."""
    return DeviceField.SLOT_BASE + slot * len(DeviceSlotField) + field


#: Length of the device status array.
N_DEVICE = DeviceField.SLOT_BASE + DEVICE_SLOTS * len(DeviceSlotField)

#: ``DeviceSlotField.KIND`` codes (the packet kinds of the UDP protocol).
DEVICE_KIND_CODES: dict[str, float] = {"force": 1.0, "position": 2.0}


@dataclass(frozen=True)
class Snapshot:
    """What the UI needs about the point and the trial at one instant."""

    wall_s: float
    x: float
    y: float
    vx: float
    vy: float
    phase: str  # a station.vocabulary.Phase value: idle, hold, reach, dwell, return
    trial_t: float
    ref_x: float | None
    ref_y: float | None
    fhx: float
    fhy: float
    frx: float
    fry: float
    tag: object
    steps: int


# -- the arrays of one loop process ------------------------------------------------------
N_SNAP = len(SnapshotField)
N_STATS = len(StatsField)
N_HANDLE = len(HandleField)
N_LANES = len(LanesField)
N_DEV = N_DEVICE
N_LAT = 1024  # drag-to-force latency ring
STATS_WINDOW_S = 10.0  # the lateness window the percentiles are taken over


@dataclass(frozen=True)
class SharedArrays:
    """The shared memory of one loop process (the layouts above); the per-lane and
    per-input arrays are allocated for :data:`MAX_LANES` lanes and :data:`MAX_INPUTS`
    inputs (a few kB). Each array is a ``RawArray("d")`` (typed Any: ctypes arrays)."""

    snapshots: tuple[Any, ...]  # per lane: N_SNAP doubles, SnapshotField
    stats: Any  # N_STATS doubles, StatsField
    window: Any  # the lateness window [s], STATS_WINDOW_S * rate_hz doubles
    handles: tuple[Any, ...]  # per input: N_HANDLE doubles, HandleField (a browser input's)
    latency_rings: tuple[Any, ...]  # per input: 1 + N_LAT doubles, LatencyField
    device: Any  # N_DEV doubles, DeviceField
    lanes: Any  # N_LANES doubles, LanesField

    @property
    def snapshot(self) -> Any:
        """Lane 0's snapshot array."""
        return self.snapshots[0]

    @property
    def handle(self) -> Any:
        """Input 0's handle array."""
        return self.handles[0]

    @property
    def latencies(self) -> Any:
        """Input 0's latency ring."""
        return self.latency_rings[0]

    @classmethod
    def allocate(cls, ctx: Any, rate_hz: int, start_xy: tuple[float, float]) -> SharedArrays:
        """The arrays, from the multiprocessing context ``ctx``, at their start values."""
        arrays = cls(tuple(ctx.RawArray("d", N_SNAP) for _ in range(MAX_LANES)),
                     ctx.RawArray("d", N_STATS),
                     ctx.RawArray("d", max(1, int(round(STATS_WINDOW_S * rate_hz)))),
                     tuple(ctx.RawArray("d", N_HANDLE) for _ in range(MAX_INPUTS)),
                     tuple(ctx.RawArray("d", 1 + N_LAT) for _ in range(MAX_INPUTS)),
                     ctx.RawArray("d", N_DEV), ctx.RawArray("d", N_LANES))
        for h in arrays.handles:
            h[HandleField.X], h[HandleField.Y] = start_xy[0], start_xy[1]
            h[HandleField.ARRIVED_S] = -1.0  # no drag yet
        d = arrays.device
        d[DeviceField.STALE_AFTER_S] = 0.05
        for slot in range(DEVICE_SLOTS):  # no packet yet: stale
            for field in (DeviceSlotField.LAST_PACKET_CLOCK_S, DeviceSlotField.LAST_SEQ,
                          DeviceSlotField.EPISODE_START_S, DeviceSlotField.EPISODE_END_S,
                          DeviceSlotField.EPISODE_PHASE):
                d[device_slot_index(slot, field)] = -1.0
        return arrays
