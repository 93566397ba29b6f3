"""A session's timeline for the outside world: the clock readings it stores and the markers
it sends on the Lab Streaming Layer.

:class:`SessionTimeline` is called by whoever drives a session (the live controller,
``station simulate``) at the session's moments. It

* stores a reading of the station, LSL and Unix clocks side by side
  (``clock_readings``) at session start and at every block start, with or without LSL,
  so that stored samples can be aligned with an XDF recording afterwards;
* pushes one marker string per moment when it has LSL outlets (grammar below, and in
  docs/lsl.md), stamped at the moment itself: a trial's markers are sent once the trial
  is stored (its id is known then), stamped with the station clock of the samples at
  which target onset, movement onset, target entry and the end happened.

Marker grammar: ``<name>[ <value>...][ <key>=<value>...]``, ASCII, one space between
fields, numbers in SI units with a dot::

    session_start session=<id>
    block_start <kind> block=<ordinal>
    trial_armed block=<ordinal> trial=<ordinal>
    target_onset <trial id> D=<m> W=<m> ID=<bits>
    movement_onset <trial id>
    target_entered <trial id>
    trial_end <outcome> <trial id>
    break_start block=<ordinal>
    tlx_submitted block=<ordinal>
    session_end <status>
"""

from __future__ import annotations

import bisect
import sys
from typing import TYPE_CHECKING

from station.errors import StationError
from station.store.rows import Block
from station.loop.lsl import measure_clocks
from station.vocabulary import ENDED_SESSION_STATUSES, ClockReadingReason, SessionStatus

if TYPE_CHECKING:
    from station.loop.core import FinishedTrial
    from station.loop.lsl import LslOutlets
    from station.session.engine import PlannedTrial, SessionEngine
    from station.store.db import Store


def trial_markers(trial_id: int, done: FinishedTrial, distance_m: float, width_m: float,
                  index_of_difficulty_bits: float) -> list[tuple[str, float | None]]:
    """The markers of one stored trial with their station-clock stamps (None: no stamps,
    the trial was run without them)."""
    stamps, samples = done.clock_s, done.samples

    def at(t_s: float | None) -> float | None:
        if not stamps:
            return None
        if t_s is None:
            return float(stamps[-1])
        times = [s[0] for s in samples]
        i = min(bisect.bisect_left(times, t_s - 1e-9), len(stamps) - 1)
        return float(stamps[i])

    onset = stamps[0] if stamps else None
    out = [(f"target_onset {trial_id} D={distance_m:.4f} W={width_m:.4f} "
            f"ID={index_of_difficulty_bits:.3f}", onset)]
    if done.onset_s is not None:
        out.append((f"movement_onset {trial_id}", at(done.onset_s)))
    if done.target_entry_s is not None:
        out.append((f"target_entered {trial_id}", at(done.target_entry_s)))
    out.append((f"trial_end {done.outcome} {trial_id}", at(None)))
    return out


class SessionTimeline:
    """Clock readings into the store, markers onto ``outlets`` (None: no LSL).

    Never raises: a failing store (the session's own storage-failure handling reports
    it) or a failing outlet must not stop a session; what was lost goes to stderr.
    """

    def __init__(self, store: Store, outlets: LslOutlets | None = None):
        self.store = store
        self.outlets = outlets
        self._seen: tuple[int, str] | None = None  # (session id, status) after a command

    # -- helpers --------------------------------------------------------------------------
    def _marker(self, text: str, stamp_s: float | None = None) -> None:
        if self.outlets is None:
            return
        try:
            self.outlets.push_marker(text, stamp_s)
        except Exception as err:  # noqa: BLE001 - LSL must not stop the session
            print(f"station: LSL marker {text!r} not sent: {err}", file=sys.stderr)

    def _read_clocks(self, session_id: int, reason: ClockReadingReason,
                     block_id: int | None = None) -> None:
        r = measure_clocks()
        try:
            self.store.record_clock_reading(session_id, reason, station_clock_s=r.station_s,
                                            lsl_clock_s=r.lsl_s, unix_s=r.unix_s,
                                            uncertainty_s=r.uncertainty_s, block_id=block_id)
        except StationError as err:
            print(f"station: clock reading ({reason}) not stored: {err}", file=sys.stderr)

    # -- the session's moments ------------------------------------------------------------
    def session_start(self, session_id: int) -> None:
        """A session begins (or resumes) on this station."""
        self._read_clocks(session_id, ClockReadingReason.SESSION_START)
        self._marker(f"session_start session={session_id}")

    def block_start(self, session_id: int, block: Block) -> None:
        """``block`` (a ``blocks`` row) starts."""
        self._read_clocks(session_id, ClockReadingReason.BLOCK_START, block.id)
        self._marker(f"block_start {block.kind} block={block.ordinal}")

    def trial_armed(self, planned: PlannedTrial) -> None:
        """The loop was given the next trial (its target appears after the hold)."""
        self._marker(f"trial_armed block={planned.block_ordinal} trial={planned.ordinal}")

    def trial_stored(self, trial_id: int, planned: PlannedTrial, done: FinishedTrial) -> None:
        """A trial was stored as ``trial_id``: its markers, at the moments they happened."""
        if self.outlets is None:
            return
        c = planned.condition
        for text, stamp in trial_markers(trial_id, done, c.distance_m, c.width_m,
                                         c.index_of_difficulty):
            self._marker(text, stamp)

    def break_start(self, block_ordinal: int) -> None:
        self._marker(f"break_start block={block_ordinal}")

    def tlx_submitted(self, block_ordinal: int) -> None:
        self._marker(f"tlx_submitted block={block_ordinal}")

    def session_end(self, status: str) -> None:
        self._marker(f"session_end {status}")

    def after_command(self, engine: SessionEngine | None) -> None:
        """Markers of the status changes a command made (the break starting, the session
        ending), for a driver that does not call :meth:`break_start`/:meth:`session_end`
        itself (the live controller calls this after every command)."""
        if engine is None:
            return
        try:
            status = engine.status
            seen = self._seen
            self._seen = (engine.session_id, status)
            if seen == self._seen or (seen is None and status in ENDED_SESSION_STATUSES):
                return
            if status == SessionStatus.BREAK and (seen is None or seen[1] != status):
                block = engine.last_completed_block()
                self.break_start(block.ordinal if block is not None else -1)
            elif status in ENDED_SESSION_STATUSES:
                self.session_end(status)
        except StationError as err:
            print(f"station: session status not read for LSL: {err}", file=sys.stderr)
