"""Planning a session from a protocol: conditions, shuffled trials, block order (pure, no I/O).

Conditions
    :func:`conditions` turns ``[task]`` into the target conditions (distance-major product of
    distances and widths), each with its Shannon index of difficulty
    ``ID = log2(D / W + 1)`` [bit] and the geometry of target and obstacle in the task plane.

Trials
    :func:`plan_block_trials` lists one block's trials, every condition exactly ``repeats``
    times, in an order shuffled by ``numpy.random.default_rng(SeedSequence([seed mod 2**64,
    block_index]))``: the same session seed and protocol block index always give the same
    order, and blocks of one session are shuffled independently.

Block order (counterbalancing)
    Blocks with ``counterbalance = true`` form the group; the other blocks keep their
    protocol position. Under ``balanced_complete`` a new session gets the group permutation
    used least often among the completed sessions' orders; ties go to the first in the
    canonical order (``itertools.permutations`` of the group in protocol order, so the first
    session runs the protocol order). With 3 robot blocks, sessions 1-6 get the 6 orders
    once each, sessions 7-12 each order again, and so on. Under ``fixed`` every session runs
    the protocol order.
"""

from __future__ import annotations

import itertools
import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from station.errors import ProtocolError
from station.protocol.models import Block, Protocol, Task
from station.vocabulary import BlockKind

Point = tuple[float, float]


@dataclass(frozen=True)
class Condition:
    """One target condition and its geometry in the task plane (SI units).

    ``obstacle_a_m``/``obstacle_b_m`` are the ends of the obstacle segment, perpendicular to
    the start-target line at its midpoint; ``obstacle_distance_m`` is o = D / 2, the distance
    from the start to the obstacle's midpoint. The target is a disc of diameter ``width_m``.
    """

    index: int
    distance_m: float
    width_m: float
    index_of_difficulty: float
    start_m: Point
    target_m: Point
    obstacle_a_m: Point
    obstacle_b_m: Point
    obstacle_distance_m: float

    @property
    def target_radius_m(self) -> float:
        """Radius of the target disc, ``width_m / 2`` [m]."""
        return self.width_m / 2


@dataclass(frozen=True)
class TrialSpec:
    """One planned trial: 0-based ``ordinal`` within its block, the condition, obstacle shown."""

    ordinal: int
    condition: Condition
    obstacles: bool


@dataclass(frozen=True)
class ScheduledBlock:
    """A block at its place in one session: ``ordinal`` in the session, index in the protocol.

    ``slot`` is set for the individual blocks of a two-participant session: the
    participant (0: first, 1: second) who does this block alone (:func:`session_blocks`).
    """

    ordinal: int
    protocol_index: int
    block: Block
    slot: int | None = None

    @property
    def kind(self) -> str:
        return self.block.kind


def index_of_difficulty(distance_m: float, width_m: float) -> float:
    """Shannon formulation of Fitts' index of difficulty, ``log2(D / W + 1)`` [bit]."""
    return math.log2(distance_m / width_m + 1.0)


def _unit(direction_deg: float) -> Point:
    """(cos, sin) of the direction, exact for multiples of 90 degrees."""
    quarter, rest = divmod(direction_deg, 90.0)
    if rest == 0.0:
        return ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[int(quarter) % 4]
    rad = math.radians(direction_deg)
    return (math.cos(rad), math.sin(rad))


def conditions(task: Task) -> list[Condition]:
    """The ``len(distances_m) * len(widths_m)`` conditions, distance-major (see :class:`Task`)."""
    ux, uy = _unit(task.direction_deg)
    nx, ny = -uy, ux  # left-hand normal of the start-target direction
    sx, sy = task.start_m
    half = task.obstacle_length_m / 2
    out: list[Condition] = []
    for d in task.distances_m:
        for w in task.widths_m:
            mx, my = sx + ux * d / 2, sy + uy * d / 2
            out.append(Condition(
                index=len(out),
                distance_m=d,
                width_m=w,
                index_of_difficulty=index_of_difficulty(d, w),
                start_m=(sx, sy),
                target_m=(sx + ux * d, sy + uy * d),
                obstacle_a_m=(mx - nx * half, my - ny * half),
                obstacle_b_m=(mx + nx * half, my + ny * half),
                obstacle_distance_m=d / 2,
            ))
    return out


def block_rng(session_seed: int, block_index: int, slot: int | None = None) -> np.random.Generator:
    """The generator that shuffles ``blocks[block_index]`` of a session with ``session_seed``.

    Any Python int is a valid seed (it is taken modulo 2**64). ``slot`` 1, the second
    participant's own copy of a block in a dyad session, gets a stream of its own; ``None``
    and 0 give the session's.
    """
    if isinstance(session_seed, bool) or not isinstance(session_seed, (int, np.integer)):
        raise TypeError(f"session_seed must be an integer (got {session_seed!r})")
    key = [int(session_seed) % 2**64, int(block_index)] + ([int(slot)] if slot else [])
    return np.random.default_rng(np.random.SeedSequence(key))


def plan_block_trials(protocol: Protocol, block_index: int, session_seed: int,
                      slot: int | None = None) -> list[TrialSpec]:
    """The shuffled trials of ``protocol.blocks[block_index]``: each condition ``repeats`` times.

    ``slot`` 1 (the second participant's own block in a dyad session) gets a shuffle of its
    own; ``None`` and 0 give the session's shuffle.
    """
    if not 0 <= block_index < len(protocol.blocks):
        raise IndexError(f"protocol {protocol.name!r} has {len(protocol.blocks)} blocks; "
                         f"block_index {block_index} is out of range")
    block = protocol.blocks[block_index]
    conds = conditions(protocol.task)
    pool = [c for _ in range(block.repeats) for c in conds]
    order = block_rng(session_seed, block_index, slot).permutation(len(pool))
    return [TrialSpec(ordinal=k, condition=pool[int(i)], obstacles=block.obstacles)
            for k, i in enumerate(order)]


def protocol_order(protocol: Protocol) -> tuple[str, ...]:
    """The block kinds in protocol order."""
    return tuple(b.kind for b in protocol.blocks)


def _compose(protocol: Protocol, group_kinds: Sequence[str]) -> tuple[str, ...]:
    order = list(protocol_order(protocol))
    for slot, kind in zip(protocol.counterbalanced_indices, group_kinds):
        order[slot] = kind
    return tuple(order)


def canonical_orders(protocol: Protocol) -> list[tuple[str, ...]]:
    """Every full block order the protocol allows, in the canonical (tie-break) order.

    One order (the protocol order) under ``fixed`` or without counterbalanced blocks.
    """
    group = protocol.counterbalanced_indices
    if protocol.counterbalancing.scheme == "fixed" or not group:
        return [protocol_order(protocol)]
    kinds = [protocol.blocks[i].kind for i in group]
    return [_compose(protocol, perm) for perm in itertools.permutations(kinds)]


def next_block_order(protocol: Protocol, completed_orders: Iterable[Sequence[str]]) -> tuple[str, ...]:
    """The block order (kinds) for a new session, balanced over ``completed_orders``.

    ``completed_orders`` are the block orders of the completed sessions of this protocol.
    Orders that this protocol cannot produce (e.g. from an earlier version with other
    blocks) are not counted.
    """
    candidates = canonical_orders(protocol)
    if len(candidates) == 1:
        return candidates[0]
    allowed = set(candidates)
    counts = Counter(order for order in map(tuple, completed_orders) if order in allowed)
    return min(candidates, key=lambda order: counts[order])  # min keeps the first of equals


def block_specs_in_order(protocol: Protocol, order: Sequence[str]) -> list[ScheduledBlock]:
    """The protocol's blocks arranged in a session's ``order`` of kinds.

    ``order`` must keep every non-counterbalanced block's kind at its protocol position and
    permute the counterbalanced group (as :func:`next_block_order` returns it, or as stored
    with a session); anything else is a :class:`ProtocolError`.
    """
    order = tuple(order)
    expected = protocol_order(protocol)
    if len(order) != len(expected):
        raise ProtocolError(f"block order {list(order)} has {len(order)} blocks; protocol "
                            f"{protocol.name!r} has {len(expected)}")
    group = protocol.counterbalanced_indices
    group_set = set(group) if protocol.counterbalancing.scheme == "balanced_complete" else set()
    by_kind = {protocol.blocks[i].kind: i for i in group_set}
    used: set[int] = set()
    out: list[ScheduledBlock] = []
    for slot, kind in enumerate(order):
        if slot in group_set:
            index = by_kind.get(kind)
            if index is None or index in used:
                raise ProtocolError(f"block order {list(order)}: position {slot} must hold one of the "
                                    f"counterbalanced kinds {sorted(by_kind)} once (got {kind!r})")
            used.add(index)
        else:
            index = slot
            if kind != expected[slot]:
                raise ProtocolError(f"block order {list(order)}: position {slot} must be "
                                    f"{expected[slot]!r} in protocol {protocol.name!r} (got {kind!r})")
        out.append(ScheduledBlock(ordinal=slot, protocol_index=index, block=protocol.blocks[index]))
    return out


def session_blocks(protocol: Protocol, order: Sequence[str]) -> list[ScheduledBlock]:
    """The blocks of one session, as stored in its ``blocks`` rows (``ordinal`` = row order).

    :func:`block_specs_in_order`, except that in a two-participant protocol every
    ``individual`` block is done by each participant alone: it becomes two blocks, ``slot``
    0 (the first participant) then ``slot`` 1 (the second), each with all of the block's
    trials in a shuffle of its own. The rows are the same whether the two run at the same
    time or in turn (``individual_mode``; the session engine groups them). The blocks where both act on one
    point (``dyad``) stay one block.
    """
    specs = block_specs_in_order(protocol, order)
    if protocol.participants_per_session == 1:
        return specs
    out: list[ScheduledBlock] = []
    for sb in specs:
        for slot in ((0, 1) if sb.kind == BlockKind.INDIVIDUAL else (None,)):
            out.append(ScheduledBlock(ordinal=len(out), protocol_index=sb.protocol_index,
                                      block=sb.block, slot=slot))
    return out


def session_trial_count(protocol: Protocol) -> int:
    """Trials in one whole session, over :func:`session_blocks` (without repeats of aborted
    trials): ``protocol.total_trials`` plus, with two participants, the second participant's
    individual blocks."""
    return sum(protocol.block_trial_count(sb.protocol_index)
               for sb in session_blocks(protocol, protocol_order(protocol)))
