"""The commands the parent sends to the loop process (:meth:`LoopProcess.post
<station.loop.process.LoopProcess.post>`).

A ``StrEnum``: a member *is* its string, so callers that still post plain strings
(``loop.post("arm", setup)``) keep working; :meth:`LoopProcess.post` turns them into
members and refuses an unknown one in the parent, before anything crosses the pipe.
"""

from __future__ import annotations

from enum import StrEnum


class LoopCommand(StrEnum):
    """What the loop process does at the start of its next step."""

    #: arm a trial: ``post(ARM, setup)`` on lane 0, ``post(ARM, setup, lane)`` or
    #: :meth:`LoopProcess.arm` on another (ignored while that lane runs a trial, or when
    #: the lane is not in force)
    ARM = "arm"
    #: end the running trials of every lane as aborted (each is handed back like a
    #: finished one); ``post(ABORT, lane)`` one lane's
    ABORT = "abort"
    #: take back the armed trials (of every lane, or ``post(DISARM, lane)``: one) whose
    #: target has not appeared yet
    DISARM = "disarm"
    #: which inputs drive which lane: ``post(SET_LANES, lanes)`` =
    #: :meth:`LoopProcess.set_lanes` (applied once every lane is idle)
    SET_LANES = "set_lanes"
    #: restart the lateness statistics (:meth:`LoopStatsView.reset` waits for it)
    RESET_STATS = "reset_stats"
    #: stop stepping; the process stays (benchmarks run a bare loop meanwhile)
    PAUSE_RUNNER = "pause_runner"
    #: step again after PAUSE_RUNNER
    RESUME_RUNNER = "resume_runner"
    #: end the process once the last results are written
    STOP = "stop"
