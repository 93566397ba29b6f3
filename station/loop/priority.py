"""Real-time scheduling for the loop's process, where the operating system allows it.

On a 2-vCPU machine with two software-rendered WebGL pages, the loop process competes for
the CPUs with the browsers and the server: with normal scheduling it missed ~7 % of its
1 kHz deadlines in a full session (``station bench e2e_session``). Under ``SCHED_FIFO`` the
kernel runs the loop as soon as its sleep ends, ahead of every normal process; the kernel's
real-time throttling (``/proc/sys/kernel/sched_rt_runtime_us``, 95 % by default) keeps a
runaway loop from locking a CPU.

Linux grants ``SCHED_FIFO`` to root, to processes with ``CAP_SYS_NICE``, or up to the
``rtprio`` limit of ``/etc/security/limits.conf`` (e.g. ``@realtime - rtprio 60``). Without
it the loop asks for a lower nice value, then runs at normal priority; the result is
reported (console status line, ``loop_scheduling`` event) so the operator knows which.
"""

from __future__ import annotations

import os

DEFAULT_RT_PRIORITY = 50
"""SCHED_FIFO priority of the loop (1..99): above the kernel's default threaded IRQs (50)
would risk starving them, so it sits at their level."""


def request_realtime(priority: int = DEFAULT_RT_PRIORITY) -> str:
    """Ask for ``SCHED_FIFO`` at ``priority`` for the calling process; say what was granted.

    Falls back to ``nice -10``, then to normal scheduling. Never raises for a refusal.
    """
    if not 1 <= priority <= 99:
        raise ValueError(f"real-time priority must be 1..99 (got {priority})")
    if not hasattr(os, "sched_setscheduler"):
        return "normal scheduling (this system has no SCHED_FIFO)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"real-time (SCHED_FIFO, priority {priority})"
    except OSError as err:
        refused = err.strerror or str(err)
    try:
        os.nice(-10 - os.nice(0))
        return f"nice -10 (real-time refused: {refused})"
    except OSError:
        return (f"normal scheduling (real-time refused: {refused}; grant CAP_SYS_NICE or an "
                "rtprio limit to the station's user)")


def current_scheduling() -> str:
    """The calling process's policy, for reports (``SCHED_FIFO 50``, ``SCHED_OTHER nice 0``)."""
    if not hasattr(os, "sched_getscheduler"):
        return "unknown"
    policy = os.sched_getscheduler(0)
    if policy == os.SCHED_FIFO:
        return f"SCHED_FIFO {os.sched_getparam(0).sched_priority}"
    return f"SCHED_OTHER nice {os.nice(0)}"
