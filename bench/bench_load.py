"""Load benchmark of `station serve`: the 1 kHz loop with 1 operator + 3 participant browsers.

``load_loop``: a `station serve` app (StationApp + StationController, the hrc_obstacle
protocol, the simulated participant as input so trials run without a human) with four
headless Chromium pages connected: the operator (logged in: console, status panel, 3D view
of the arms) and three participant screens (the task view, software WebGL). The loop runs
in its own process (:mod:`station.loop.process`); its lateness is measured in loaded
segments while a block runs, interleaved with segments of the bare reference loop (the same
runner with no work, also in its own process) while the same pages stay connected, the UI
thread keeps refreshing them and the point keeps moving on their screens (the station's
loop rests meanwhile, as in ``bench_serve.py``), so the browsers' load is the same for both.

Full run: 10 minutes of loaded loop (60 segments of 10 s; the loop process keeps a 10 s
lateness window) interleaved with 60 bare segments of 10 s, so that both loops are watched
for the same time (a maximum grows with the time observed): about 24 minutes in all.
Quick: 3 x 5 s of each. Between segments (outside the measurements) the
driver moves the session on like an operator: NASA-TLX, fit acceptance (the fit runs
there), end of break, next block, and a new session when one completes.

Figures: p50 and p99 lateness over all steps of all segments pooled (the note also gives
the median over segments of each segment's p99, the statistic of earlier runs, and the
worst segment's), the maximum lateness, and the missed-deadline rate pooled over all
segments, for the loaded and the bare loop; the ratios loaded / bare (target <= 1.5).
"""

from __future__ import annotations

import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from _common import (CHROMIUM_ARGS, Animated, advance_session, chromium_path, log_in,
                     miss_rate_ratio, open_page, pooled_lateness_ms, pump, ratio, row)


def _advance(c, sessions: list[int]) -> None:
    """Move the session on like an operator until a block runs (outside measurements)."""
    for _ in range(50):
        s = c.view.session
        status = None if s is None else s.status
        if status in (None, "completed", "aborted", "declined"):
            sessions.append(len(sessions) + 1)
        if advance_session(c, code=f"LOAD-{len(sessions)}", protocol="hrc_obstacle",
                           seed=100 + len(sessions)) == "running":
            return
        c.wait_idle(180)
    raise RuntimeError(f"the session did not get to a running block: {c.view.message}")


def _aggregate(segments: list[dict]) -> dict:
    steps = sum(s["steps"] for s in segments)
    missed = sum(s["missed"] for s in segments)
    pooled = pooled_lateness_ms([s["lateness_s"] for s in segments])
    return {"p50_ms": pooled["p50_ms"], "p99_ms": pooled["p99_ms"],
            "p99_segment_median_ms": float(np.median([s["p99_ms"] for s in segments])),
            "p99_worst_ms": float(max(s["p99_ms"] for s in segments)),
            "max_ms": float(max(s["max_ms"] for s in segments)),
            "miss_rate": missed / (steps + missed) if steps + missed else 0.0,
            "steps": steps, "missed": missed}


def load_loop(quick: bool) -> list[dict]:
    from playwright.sync_api import sync_playwright

    from station.loop.reference import run_bare_loop_process
    from station.protocol.load import load_protocol
    from station.session.controller import StationController
    from station.store.db import Store
    from station.ui.app import StationApp

    chromium = chromium_path()
    # equal lengths: a maximum (and a burst's weight) grows with the time observed
    loaded_s, bare_s, n_pairs = (5.0, 5.0, 3) if quick else (10.0, 10.0, 60)
    tmp = tempfile.TemporaryDirectory()
    db = Path(tmp.name) / "load.db"
    store = Store.open(db)
    hrc = load_protocol("hrc_obstacle")
    c = StationController(store, hrc, protocols={"hrc_obstacle": hrc}, udp_port=0)
    c.start()
    app = StationApp(c, db, port=18_950)
    app.start()
    loaded, bare, ui_rates, sessions = [], [], [], []
    t_start = time.monotonic()
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, headless=True,
                                         args=CHROMIUM_ARGS)
            pages = [open_page(browser, app.url) for _ in range(4)]
            log_in(pages[0], app.token)
            _advance(c, sessions)
            for page in pages[1:]:
                page.get_by_text("Reach the red target").wait_for(timeout=30000)
            time.sleep(1.0)
            n_trials0 = store.count("trials")
            for _ in range(n_pairs):
                _advance(c, sessions)
                loop = c.loop
                loop.stats.reset()
                f0, t0 = app.frames, time.monotonic()
                pump(pages[0], loaded_s)
                ui_rates.append((app.frames - f0) / (time.monotonic() - t0))
                pump(pages[0], 0.1)  # the loop process publishes its counters every 50 steps
                loaded.append({**loop.stats.summary(),
                               "lateness_s": loop.stats.window_values_s()})
                loop.pause_stepping()  # the station's loop rests; pages and UI stay live
                c.loop = Animated(loop)
                result: dict = {}
                worker = threading.Thread(target=lambda: result.update(
                    run_bare_loop_process(1000.0, bare_s, values=True)))
                worker.start()
                while worker.is_alive():
                    pump(pages[0], 0.2)
                bare.append(result)
                c.loop = loop
                loop.start()
            n_trials = store.count("trials") - n_trials0
            browser.close()
    finally:
        c.stop()
        app.stop()
        store.close()
        tmp.cleanup()
    lo, ba = _aggregate(loaded), _aggregate(bare)
    where = (f"1 operator + 3 participant pages; {len(loaded)} x {loaded_s:.0f} s loaded "
             f"interleaved with {len(bare)} x {bare_s:.0f} s bare")
    rows = [row("load_loop_p50", lo["p50_ms"], "ms", "",
                f"bare loop: {ba['p50_ms']:.2e} ms; over all steps pooled; {where}"),
            row("load_loop_p99", lo["p99_ms"], "ms", "",
                f"bare loop: {ba['p99_ms']:.4f} ms; over all steps pooled ({lo['steps']} and "
                f"{ba['steps']}); median of the segments' p99: {lo['p99_segment_median_ms']:.4f} "
                f"ms, bare {ba['p99_segment_median_ms']:.4f} ms; worst segment "
                f"{lo['p99_worst_ms']:.3f} ms, bare {ba['p99_worst_ms']:.3f} ms"),
            row("load_loop_max", lo["max_ms"], "ms", "", f"bare loop: {ba['max_ms']:.2f} ms"),
            row("load_loop_miss_rate", 100 * lo["miss_rate"], "%", "",
                f"bare loop: {100 * ba['miss_rate']:.3f} %; {lo['missed']} of "
                f"{lo['steps'] + lo['missed']} deadlines missed (bare {ba['missed']} of "
                f"{ba['steps'] + ba['missed']})"),
            row("load_loop_p50_ratio", ratio(lo["p50_ms"], ba["p50_ms"]), "x bare", "<= 1.5",
                "p50 lateness, loaded / bare"),
            row("load_loop_p99_ratio", ratio(lo["p99_ms"], ba["p99_ms"]), "x bare", "<= 1.5",
                "p99 lateness, loaded / bare (median of the segments' p99, loaded / bare: "
                f"{ratio(lo['p99_segment_median_ms'], ba['p99_segment_median_ms']):.2f})"),
            row("load_loop_max_ratio", ratio(lo["max_ms"], ba["max_ms"]), "x bare", "<= 1.5",
                "maximum lateness, loaded / bare")]
    miss_ratio = miss_rate_ratio(lo["missed"], lo["steps"] + lo["missed"], ba["missed"],
                                 ba["steps"] + ba["missed"])
    rows.append(row("load_loop_miss_ratio", miss_ratio, "x bare", "<= 1.5",
                    "missed-deadline rate, loaded / bare (pooled counts, +0.5 each)"))
    rows.append(row("load_ui_refresh_rate", float(np.median(ui_rates)), "frames/s", ">= 50",
                    f"UI thread refreshes of all 4 clients (designed 64); {n_trials} trials "
                    f"recorded in {len(sessions)} session(s); wall {time.monotonic() - t_start:.0f} s"))
    return rows


BENCHMARKS = {"load_loop": load_loop}
