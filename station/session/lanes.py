"""The points of a running block: which loop lane runs which block, driven by whom.

The loop process runs one or two lanes (a lane is one point with its trial rules,
:mod:`station.loop.process`), each driven by one or both of the session's inputs (input
``k`` is participant slot ``k``: 0 = A, 1 = B). The controller keeps one :class:`Lane` per
lane of the running block:

* one participant: lane 0 runs the block, driven by input 0;
* two participants, the individual block ``simultaneous`` (the engine's block group holds
  both participants' blocks): lane 0 runs A's block driven by input 0, lane 1 B's block
  driven by input 1 (two points, two screens, two trial orders);
* two participants, a block done alone ``in_turn``: lane 0 runs it, driven by that
  participant's input only;
* two participants, the coupled ``dyad`` block: lane 0 runs it, driven by both inputs
  (F = F_h1 + F_h2).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from station.store.rows import Block
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from station.session.engine import SessionEngine


@dataclass
class Lane:
    """One lane of the running block (the controller's worker thread owns it)."""

    index: int
    block_id: int
    drivers: tuple[int, ...]
    """The inputs (participant slots) whose forces move this lane's point."""
    pending: list[Any] = field(default_factory=list)
    """The block's planned trials without a stored row, in order (engine.pending_trials)."""
    setup: object = None
    """The trial armed last on this lane (what its participants' pages draw)."""
    armed: bool = False
    """A trial is armed or running on this lane (its TrialDone has not arrived)."""


def plan_lanes(engine: SessionEngine, group: list[Block]) -> list[Lane]:
    """The lanes that run ``group`` (``engine.block_group()``: the blocks run together)."""
    if engine.second_participant_id is None:
        return [Lane(0, group[0].id, (0,), engine.pending_trials(group[0]))]
    lanes: list[Lane] = []
    for block in group:
        slot = engine.slot_of(block)
        drivers = (0, 1) if slot is None else (int(slot),)
        lanes.append(Lane(len(lanes), block.id, drivers, engine.pending_trials(block)))
    return lanes


def loop_lanes(lanes: list[Lane]) -> tuple[tuple[int, ...], ...]:
    """The lanes as ``LoopProcess.set_lanes`` takes them (the inputs of each lane)."""
    return tuple(lane.drivers for lane in lanes)


def lane_of_slot(lanes: list[Lane], slot: int) -> Lane | None:
    """The lane participant ``slot`` drives in the running block, or None."""
    return next((lane for lane in lanes if slot in lane.drivers), None)
