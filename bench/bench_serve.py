"""Benchmarks of `station serve` with real browsers connected (headless Chromium).

``serve_loop``: the 1 kHz loop's lateness while a session runs (simulated participant as
input) with one operator and one participant page connected, in interleaved segments with
the bare reference loop (same deadline scheme, no work) run in its own process, like the
live loop, while the same pages stay connected and the UI thread keeps refreshing them. Also the rate at which
the participant page receives updates (websocket frames per second while the point moves)
and the server-side drag-to-force latency (drag event arrival -> first loop step whose
force uses it) while Playwright drags on the participant page in a browser-input session.
"""

from __future__ import annotations

import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from _common import (CHROMIUM_ARGS, Animated, chromium_path, log_in, miss_rate_ratio, open_page,
                     pooled_lateness_ms, pump, ratio, row, viser_window, wait_until)

POINT_NODE = "/task/items/point"


def serve_loop(quick: bool) -> list[dict]:
    from playwright.sync_api import sync_playwright

    from station.loop.reference import run_bare_loop_process
    from station.protocol.load import load_protocol
    from station.session.commands import Abort, Consent, Create, StartBlock
    from station.session.controller import StationController
    from station.store.db import Store
    from station.ui.app import StationApp

    chromium = chromium_path()
    segment_s, n_pairs = (3.0, 2) if quick else (10.0, 3)
    tmp = tempfile.TemporaryDirectory()
    db = Path(tmp.name) / "bench.db"
    store = Store.open(db)
    hrc = load_protocol("hrc_obstacle")
    c = StationController(store, hrc, protocols={"hrc_obstacle": hrc})
    c.start()
    app = StationApp(c, db, port=18_900)
    app.start()
    rows = []
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, headless=True,
                                         args=CHROMIUM_ARGS)
            sent: list[float] = []  # server send stamps of the participant page's frames

            def on_frame(payload):
                try:
                    sent.append(viser_window(payload)[0])
                except ValueError:
                    pass

            operator = open_page(browser, app.url)
            participant = open_page(browser, app.url, on_frame)
            log_in(operator, app.token)
            c.post(Create(code="BENCH-1", protocol="hrc_obstacle", input_source="simulated",
                   seed=5))
            c.post(Consent(agreed=True))
            c.post(StartBlock())
            wait_until(lambda: c.engine is not None and c.engine.status == "running", 20, "block")
            time.sleep(1.0)
            loaded, bare, rates, robot_rates, ui_rates = [], [], [], [], []
            robot = next(st.robot for st in app.clients.values() if st.robot is not None)

            def segment_loaded():
                loop = c.loop
                loop.stats.reset()
                r0, u0, t0 = robot.robot_updates, app.frames, time.monotonic()
                p0 = time.perf_counter()
                pump(participant, segment_s)
                el = time.monotonic() - t0
                p1 = time.perf_counter()
                pump(participant, 0.3)  # frames sent in the segment are handed over by now
                rates.append(sum(p0 <= t < p1 for t in sent) / (p1 - p0))
                robot_rates.append((robot.robot_updates - r0) / el)
                ui_rates.append((app.frames - u0) / el)
                time.sleep(0.1)  # the loop process publishes its counters every 50 steps
                loaded.append({**loop.stats.summary(),
                               "lateness_s": loop.stats.window_values_s()})

            def segment_bare():
                loop = c.loop
                loop.pause_stepping()  # the station's loop rests; pages and UI thread stay live
                # the pages keep showing a moving point (as in the loaded segments), so the
                # browsers' rendering load on this machine is the same for both loops
                c.loop = Animated(loop)
                result = {}
                t = threading.Thread(target=lambda: result.update(
                    run_bare_loop_process(1000.0, segment_s, values=True)))
                t.start()
                while t.is_alive():
                    pump(participant, 0.2)
                bare.append(result)
                c.loop = loop
                loop.start()

            for _ in range(n_pairs):
                segment_loaded()
                segment_bare()
            rows += _lateness_rows(loaded, bare, segment_s)
            rows.append(row("serve_update_rate", float(np.median(rates)), "frames/s", ">= 60",
                            "websocket frames received by the participant page while a "
                            "block runs, timed by the server's send stamp in each frame "
                            f"(median of {len(rates)} segments of {segment_s:.0f} s)"))
            rows.append(row("serve_ui_frame_rate", float(np.median(ui_rates)), "Hz", ">= 60",
                            "server-side UI refreshes per second (all clients)"))
            rows.append(row("serve_robot_view_rate", float(np.median(robot_rates)), "Hz", ">= 30",
                            "3D view: IK of both arms + URDF pose updates sent to the operator "
                            "page while the point moves (designed rate 30 Hz)"))
            # drag-to-force latency in a browser-input session
            c.post(Abort(reason="benchmark"))
            c.post(Create(code="BENCH-2", protocol="hrc_obstacle", input_source="browser",
                   seed=6))
            c.post(Consent(agreed=True))
            c.post(StartBlock())
            wait_until(lambda: c.engine.status == "running" and c.drag is not None, 20, "block 2")
            participant.get_by_text("Reach the red target").wait_for(timeout=20000)
            drag = c.drag
            drag.clear_latencies()
            box = participant.viewport_size
            cx, cy = box["width"] * 0.33, box["height"] * 0.8
            participant.mouse.move(cx, cy)
            participant.mouse.down()
            end = time.monotonic() + (3.0 if quick else 8.0)
            k = 0
            while time.monotonic() < end:
                k += 1
                participant.mouse.move(cx + 40 * np.sin(k / 10), cy - 3 * (k % 60), steps=1)
                time.sleep(0.01)
            participant.mouse.up()
            lat = np.array(drag.latencies_s) * 1000
            if len(lat):
                rows.append(row("drag_to_force_latency_p50", float(np.median(lat)), "ms", "",
                                f"server side: drag event arrival -> loop force; n={len(lat)}, "
                                f"p99 {np.percentile(lat, 99):.1f} ms (UI thread polls at 64 Hz)"))
            else:
                rows.append(row("drag_to_force_latency_p50", "n/a", "ms", "",
                                "no drag events reached the server"))
            browser.close()
    finally:
        c.stop()
        app.stop()
        store.close()
        tmp.cleanup()
    return rows




def _lateness_rows(loaded, bare, segment_s):
    def agg(stats, key):
        return float(np.median([s[key] for s in stats]))

    lo = pooled_lateness_ms([s["lateness_s"] for s in loaded])
    ba = pooled_lateness_ms([s["lateness_s"] for s in bare])
    out = [row("serve_loop_p50", lo["p50_ms"], "ms", "",
               f"bare loop: {ba['p50_ms']:.4f} ms; over all steps pooled"),
           row("serve_loop_p99", lo["p99_ms"], "ms", "",
               f"bare loop: {ba['p99_ms']:.4f} ms; over all steps pooled ({lo['steps']} and "
               f"{ba['steps']}); median of the segments' p99 {agg(loaded, 'p99_ms'):.4f} ms, "
               f"bare {agg(bare, 'p99_ms'):.4f} ms"),
           row("serve_loop_max", max(s["max_ms"] for s in loaded), "ms", "",
               f"bare loop: {max(s['max_ms'] for s in bare):.3f} ms")]
    lp99, bp99 = lo["p99_ms"], ba["p99_ms"]
    lmiss, bmiss = agg(loaded, "miss_rate"), agg(bare, "miss_rate")
    out.append(row("serve_loop_miss_rate", 100 * lmiss, "%", "",
                   f"bare loop: {100 * bmiss:.3f} %"))
    out.append(row("serve_loop_p99_ratio", ratio(lp99, bp99), "x bare",
                   "<= 1.5", f"{len(loaded)} + {len(bare)} interleaved segments of {segment_s:.0f} s, "
                   "1 operator + 1 participant page"))
    ml, nl = sum(s["missed"] for s in loaded), sum(s["steps"] + s["missed"] for s in loaded)
    mb, nb = sum(s["missed"] for s in bare), sum(s["steps"] + s["missed"] for s in bare)
    out.append(row("serve_loop_miss_ratio", miss_rate_ratio(ml, nl, mb, nb), "x bare", "<= 1.5",
                   f"missed-deadline rate, loaded / bare, pooled counts +0.5 each: {ml} of "
                   f"{nl} vs {mb} of {nb}"))
    return out


BENCHMARKS = {"serve_loop": serve_loop}
