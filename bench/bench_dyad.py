"""Benchmark of `station serve` running a two-participant (dyad) session with real browsers
connected (headless Chromium).

``dyad_loop``: the 1 kHz loop's lateness (p50/p99/max) and missed-deadline rate while a
``dyad_obstacle`` session runs with two simulated participants and one operator page plus
two participant pages connected (the pages assigned to participants A and B, so each page
draws its participant's point and the UI thread does the work of both pages), in
interleaved segments with the bare reference loop (same deadline scheme, no work) run in
its own process, while the same pages stay connected and keep showing moving points.
Measured in both parts of the session: the individual set (two lanes, one point per
participant, ``loop.lanes == ((0,), (1,))``) and the coupled set (one point driven by both,
``((0, 1),)``). Also each participant page's point update rate: decoded websocket frames
that move the point while it moves, timed by viser's send stamp.
"""

from __future__ import annotations

import dataclasses
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from _common import (CHROMIUM_ARGS, chromium_path, log_in, miss_rate_ratio, open_page,
                     pooled_lateness_ms, pump, ratio, row, viser_window, wait_until)
from bench_e2e import MOVING_M_PER_S, POINT_NODE, SAMPLE_MS, _moving_spans
PROTOCOL = "dyad_bench"


class AnimatedLanes:
    """Stands in for the resting live loop during bare segments: the snapshot of each lane
    moves its point on a small circle, so both participant pages keep rendering (and the
    UI thread keeps sending) a moving point, as in a running trial."""

    def __init__(self, loop):
        self._loop = loop
        self._t0 = time.monotonic()

    def __getattr__(self, name):
        return getattr(self._loop, name)

    def _moved(self, snap, phase):
        if snap is None:
            return None
        t = time.monotonic() - self._t0
        return dataclasses.replace(snap, x=snap.x + 0.02 * np.cos(3 * t + phase),
                                   y=snap.y + 0.02 * np.sin(3 * t + phase))

    @property
    def snapshot(self):
        return self._moved(self._loop.snapshot, 0.0)

    def snapshot_of(self, lane):
        return self._moved(self._loop.snapshot_of(lane), float(lane))


def protocol_text(individual_repeats: int, dyad_repeats: int, quick: bool = False) -> str:
    """``dyad_obstacle`` renamed, with a 2-s break and the given repeats per set (9
    conditions each; ``quick``: 3, one distance)."""
    from station.protocol.load import resolve_protocol_path

    text = resolve_protocol_path("dyad_obstacle").read_text()
    text = text.replace('name = "dyad_obstacle"', f'name = "{PROTOCOL}"')
    text = text.replace("duration_s = 300.0", "duration_s = 2.0")
    if quick:
        text = text.replace("distances_m = [0.05, 0.15, 0.25]", "distances_m = [0.15]")
    assert text.count("repeats = 10") == 2, "dyad_obstacle.toml changed: two sets of 10"
    text = text.replace("repeats = 10", f"repeats = {individual_repeats}", 1)
    return text.replace("repeats = 10", f"repeats = {dyad_repeats}", 1)


def _moves_point(messages) -> bool:
    return any(isinstance(m, dict) and m.get("type") == "SetPositionMessage" and
               m.get("name") == POINT_NODE for m in messages)


def _in_trial(snap) -> bool:
    return snap is not None and snap.phase in ("hold", "reach", "dwell", "return")


def _moving(snap) -> bool:
    return snap is not None and snap.phase in ("reach", "dwell", "return") and \
        float(np.hypot(snap.vx, snap.vy)) > MOVING_M_PER_S


def _rate_while_moving(sent: list[float], motion: list[tuple[float, bool]]) -> tuple:
    """Frames that move the point per second of the spans in which the point moved
    (pooled), and the seconds of those spans."""
    frames = np.asarray(sent)
    n, total = 0, 0.0
    for a, b in _moving_spans(motion):
        n += int(np.count_nonzero((frames > a) & (frames <= b)))
        total += b - a
    return (n / total if total else float("nan")), total


def dyad_loop(quick: bool) -> list[dict]:
    from playwright.sync_api import sync_playwright

    from station.loop.reference import run_bare_loop_process
    from station.protocol.load import load_protocol
    from station.session.commands import AssignPage, Create, SkipBreak, StartBlock
    from station.session.controller import StationController
    from station.store.db import Store
    from station.ui.app import StationApp

    chromium = chromium_path()
    segment_s, n_pairs = (3.0, 1) if quick else (10.0, 3)
    tmp = tempfile.TemporaryDirectory()
    folder = Path(tmp.name)
    # the individual set must outlast its loaded segments (the loop rests in bare ones):
    # a simulated trial takes about 3 s: 2 x 9 trials (quick: 1 x 3) per participant
    (folder / f"{PROTOCOL}.toml").write_text(protocol_text(1 if quick else 2, 10, quick))
    proto = load_protocol(folder / f"{PROTOCOL}.toml")
    db = folder / "bench.db"
    store = Store.open(db)
    c = StationController(store, proto, protocols={PROTOCOL: proto})
    c.start()
    app = StationApp(c, db, port=18_910)
    app.start()
    rows = []
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, headless=True,
                                         args=CHROMIUM_ARGS)
            # per participant page: server send stamps of the frames that move its point
            moved: list[list[float]] = [[], []]

            def on_frame_of(k):
                def on_frame(payload):
                    try:
                        sent, messages = viser_window(payload)
                    except ValueError:
                        return
                    if _moves_point(messages):
                        moved[k].append(sent)
                return on_frame

            operator = open_page(browser, app.url)
            log_in(operator, app.token)
            pages, client_ids = [], []
            for k in range(2):
                before = set(app.clients)
                pages.append(open_page(browser, app.url, on_frame_of(k)))
                new = set()
                wait_until(lambda: new.update(set(app.clients) - before) or new, 20,
                           "the page's client")
                client_ids.append(max(new))
            c.post(Create(code="BENCH-A", second_code="BENCH-B", protocol=PROTOCOL,
                          input_source="simulated", second_input_source="simulated", seed=5))
            wait_until(lambda: c.view.session is not None and c.view.session.slots, 20,
                       "the dyad session")
            for slot, cid in enumerate(client_ids):
                c.post(AssignPage(slot=slot, client_id=cid))
            wait_until(lambda: [x.page for x in c.view.session.slots] == client_ids, 20,
                       "both pages assigned")
            wait_until(lambda: c.view.session.status == "consented", 20,
                       "the simulated participants' consent")
            c.post(StartBlock())
            wait_until(lambda: c.loop is not None and c.loop.lanes == ((0,), (1,)) and
                       c.view.session.status == "running", 30, "the individual set")
            for p in pages:
                p.get_by_text("Participant", exact=False).first.wait_for(timeout=20000)
            # past the "get ready": the first trials run
            wait_until(lambda: _in_trial(c.loop.snapshot_of(0)), 60, "the individual set's trials")

            def measure(lanes, label):
                loaded, bare, ui_rates = [], [], []
                motion: list[list] = [[], []]  # per page: (perf_counter, its point moves)
                # which lane's point each page shows: its own (two lanes) or the one
                shown = [0, 1] if len(lanes) == 2 else [0, 0]

                def segment_loaded():
                    loop = c.loop
                    loop.stats.reset()
                    u0, t0 = app.frames, time.monotonic()
                    end = t0 + segment_s
                    while time.monotonic() < end:
                        pages[0].wait_for_timeout(SAMPLE_MS)  # frames are handed over
                        now = time.perf_counter()
                        for k in range(2):
                            motion[k].append((now, _moving(loop.snapshot_of(shown[k]))))
                    ui_rates.append((app.frames - u0) / (time.monotonic() - t0))
                    for k in range(2):  # the bare segment between does not count as moving
                        motion[k].append((time.perf_counter(), False))
                    time.sleep(0.1)  # the loop process publishes its counters every 50 steps
                    if loop.lanes != lanes or c.view.session.status != "running":
                        raise RuntimeError(f"the {label} set ended during a measurement "
                                           f"(lanes {loop.lanes}, {c.view.session.status})")
                    loaded.append({**loop.stats.summary(),
                                   "lateness_s": loop.stats.window_values_s()})

                def segment_bare():
                    loop = c.loop
                    loop.pause_stepping()  # the loop rests; pages and UI thread stay live
                    c.loop = AnimatedLanes(loop)
                    result = {}
                    t = threading.Thread(target=lambda: result.update(
                        run_bare_loop_process(1000.0, segment_s, values=True)))
                    t.start()
                    while t.is_alive():
                        pump(pages[0], 0.2)
                    bare.append(result)
                    c.loop = loop
                    loop.start()

                for _ in range(n_pairs):
                    segment_loaded()
                    segment_bare()
                pump(pages[0], 0.3)  # frames sent in the last segment are handed over
                rates = [_rate_while_moving(moved[k], motion[k]) for k in range(2)]
                return loaded, bare, rates, ui_rates

            two = measure(((0,), (1,)), "individual")
            # on to the coupled set: the individual set runs to its end, the break is skipped
            wait_until(lambda: c.view.session.status == "break", 240,
                       "the end of the individual set")
            c.post(SkipBreak())
            c.post(StartBlock())
            wait_until(lambda: c.loop is not None and c.loop.lanes == ((0, 1),) and
                       c.view.session.status == "running", 30, "the coupled set")
            wait_until(lambda: _in_trial(c.loop.snapshot_of(0)), 60, "the coupled set's trials")
            coupled = measure(((0, 1),), "coupled")
            rows += _rows("two_lanes", *two, segment_s,
                          "individual set: two points, one per simulated participant")
            rows += _rows("coupled", *coupled, segment_s,
                          "coupled set: one point driven by both simulated participants")
            browser.close()
    finally:
        c.stop()
        app.stop()
        store.close()
        tmp.cleanup()
    return rows


def _rows(part, loaded, bare, rates, ui_rates, segment_s, what):
    name = f"dyad_loop_{part}"

    def agg(stats, key):
        return float(np.median([s[key] for s in stats]))

    lo = pooled_lateness_ms([s["lateness_s"] for s in loaded])
    ba = pooled_lateness_ms([s["lateness_s"] for s in bare])
    out = [row(f"{name}_p50", lo["p50_ms"], "ms", "",
               f"{what}; bare loop: {ba['p50_ms']:.4f} ms; over all steps pooled"),
           row(f"{name}_p99", lo["p99_ms"], "ms", "",
               f"bare loop: {ba['p99_ms']:.4f} ms; over all steps pooled ({lo['steps']} and "
               f"{ba['steps']}); median of the segments' p99 {agg(loaded, 'p99_ms'):.4f} ms, "
               f"bare {agg(bare, 'p99_ms'):.4f} ms"),
           row(f"{name}_max", max(s["max_ms"] for s in loaded), "ms", "",
               f"bare loop: {max(s['max_ms'] for s in bare):.3f} ms")]
    ml, nl = sum(s["missed"] for s in loaded), sum(s["steps"] + s["missed"] for s in loaded)
    mb, nb = sum(s["missed"] for s in bare), sum(s["steps"] + s["missed"] for s in bare)
    out.append(row(f"{name}_miss_rate", 100 * ml / nl if nl else float("nan"), "%", "",
                   f"pooled; bare loop: {100 * mb / nb if nb else float('nan'):.3f} %"))
    out.append(row(f"{name}_p99_ratio", ratio(lo["p99_ms"], ba["p99_ms"]), "x bare", "<= 1.5",
                   f"{len(loaded)} + {len(bare)} interleaved segments of {segment_s:.0f} s, "
                   "1 operator + 2 participant pages"))
    out.append(row(f"{name}_miss_ratio", miss_rate_ratio(ml, nl, mb, nb), "x bare", "<= 1.5",
                   f"missed-deadline rate, loaded / bare, pooled counts +0.5 each: {ml} of "
                   f"{nl} vs {mb} of {nb}"))
    for k, letter in enumerate("AB"):
        rate, moving_s = rates[k]
        out.append(row(f"{name}_update_rate_{letter}", rate, "frames/s", ">= 60",
                       f"participant {letter}'s page: decoded frames that move its point, "
                       f"timed by viser's send stamp, over the {moving_s:.1f} s in which the "
                       f"point moved during the loaded segments"))
    out.append(row(f"{name}_ui_frame_rate", float(np.median(ui_rates)), "Hz", ">= 60",
                   f"server-side UI refreshes per second (all 3 clients), median of "
                   f"{len(ui_rates)} loaded segments"))
    return out


BENCHMARKS = {"dyad_loop": dyad_loop}
