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

    #: arm a trial: ``post(ARM, setup)`` (ignored while a trial runs)
    ARM = "arm"
    #: end the running trial as aborted (it is handed back like a finished one)
    ABORT = "abort"
    #: take back an armed trial whose target has not appeared yet
    DISARM = "disarm"
    #: restart the lateness statistics (:meth:`LoopStatsView.reset` waits for it)
    RESET_STATS = "reset_stats"
    #: stop stepping; the process stays (benchmarks run a bare loop meanwhile)
    PAUSE_RUNNER = "pause_runner"
    #: step again after PAUSE_RUNNER
    RESUME_RUNNER = "resume_runner"
    #: end the process once the last results are written
    STOP = "stop"
