"""The bare reference loop: the live loop's runner with no work, in its own process with the
live loop's scheduling request. Benchmarks compare the live loop's lateness against it,
measured in the same run (bench/README.md)."""

from __future__ import annotations

import multiprocessing as mp
from typing import Any


def _bare_main(rate_hz: float, seconds: float, out: Any, realtime: bool,
               values: bool) -> None:
    from station.loop.priority import request_realtime
    from station.loop.runner import bare_runner

    scheduling = request_realtime() if realtime else "normal scheduling (not requested)"
    stats = bare_runner(rate_hz, stats_window_s=max(seconds, 1.0)).run_for(seconds)
    extra = {"lateness_s": stats.lateness_s()} if values else {}
    out.send({**stats.summary(), "scheduling": scheduling, **extra})


def run_bare_loop_process(rate_hz: float, seconds: float, realtime: bool = True,
                          values: bool = False) -> dict[str, Any]:
    """The bare reference loop (same runner, no work) in its own process, like the live
    loop and with the same scheduling request: returns its lateness summary (and
    ``scheduling``; with ``values``, every step's lateness as ``lateness_s``). Benchmarks
    compare the live loop against it."""
    ctx = mp.get_context("spawn")
    r, w = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_bare_main, args=(rate_hz, seconds, w, realtime, values),
                       daemon=True)
    proc.start()
    w.close()
    if not r.poll(seconds + 30):
        proc.kill()
        raise RuntimeError("the bare loop process did not report")
    summary: dict[str, Any] = r.recv()
    proc.join(5)
    return summary
