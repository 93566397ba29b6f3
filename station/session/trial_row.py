"""The ``trials`` row of a finished trial: what the engine stores for one trial.

One pure function from the planned trial and the loop's result (:class:`FinishedTrial`) to
the columns :meth:`station.store.db.Store.write_trial` takes (the samples go beside it).
"""

from __future__ import annotations

import datetime as _dt
from typing import TYPE_CHECKING, Any

from station.loop.core import FinishedTrial
from station.store.clock import iso_utc
from station.vocabulary import TrialOutcome

if TYPE_CHECKING:  # (the engine imports this module)
    from station.session.engine import PlannedTrial


def trial_row(planned: PlannedTrial, done: FinishedTrial, started_at: str) -> dict[str, Any]:
    """The trial's row. ``started_at``/``ended_at`` come from the trial's wall-clock stamps
    (``done.wall_start_s``/``wall_end_s``, set where the loop runs); ``started_at`` is the
    fallback for a trial without them, ``ended_at`` then the time of storing (the store's)."""
    c, g = planned.condition, done.setup.geom
    if done.wall_start_s is not None:
        started_at = _iso_from_unix(done.wall_start_s)
    row: dict[str, Any] = {
        "block_id": planned.block_id, "ordinal": planned.ordinal,
        "condition_index": c.index, "repeat_of_ordinal": planned.repeat_of_ordinal,
        "target_distance_m": c.distance_m, "target_width_m": c.width_m,
        "target_x": g.target_x, "target_y": g.target_y,
        "start_x": g.start_x, "start_y": g.start_y,
        "obstacle_ax": g.obstacle_ax if planned.obstacles else None,
        "obstacle_ay": g.obstacle_ay if planned.obstacles else None,
        "obstacle_bx": g.obstacle_bx if planned.obstacles else None,
        "obstacle_by": g.obstacle_by if planned.obstacles else None,
        "index_of_difficulty": c.index_of_difficulty, "outcome": done.outcome,
        "onset_s": done.onset_s, "target_entry_s": done.target_entry_s,
        "movement_time_s": done.movement_time_s, "side_passed": done.side_passed,
        "min_clearance_m": done.min_clearance_m, "missed_deadlines": done.missed_deadlines,
        "duration_s": done.duration_s, "started_at": started_at,
        "onset_clock_s": done.clock_s[0] if done.clock_s else None,
    }
    if done.wall_end_s is not None:
        row["ended_at"] = _iso_from_unix(done.wall_end_s)
    if done.outcome == TrialOutcome.ABORTED and done.abort_reason is not None:
        row["abort_reason"] = done.abort_reason
    dev: Any = done.device  # station.loop.udp_input.DeviceTrialRecord (typed object there)
    if dev is not None:
        row.update(device_stale_s=dev.stale_s, device_longest_gap_s=dev.longest_gap_s,
                   device_received=dev.received, device_malformed=dev.malformed,
                   device_out_of_order=dev.out_of_order, device_foreign=dev.foreign,
                   device_over_limit=getattr(dev, "over_limit", 0))
    return row


def _iso_from_unix(seconds: float) -> str:
    """Unix seconds as stored (ISO-8601 UTC, ms)."""
    return iso_utc(_dt.datetime.fromtimestamp(seconds, _dt.timezone.utc))
