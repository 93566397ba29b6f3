"""End to end: one whole session through the real server at real time, browsers connected.

``e2e_session``: the server `station serve` runs (StationApp + StationController, the loop
in its own process, a fresh SQLite file in WAL mode) with the ``hrc_obstacle`` protocol
(quick: ``demo``) and the simulated participant as input, an operator page logged in
(console + 3D view of the arms) and a participant page (task view), both headless
Chromium. The participant agrees to the consent on their page; between blocks the driver
acts as the operator and the participant's form (NASA-TLX as the form posts it, the fit
accepted, the 5-minute breaks skipped: they add nothing to measure). Every block runs at
real time: a full session is 180 trials, about 12 minutes.

Figures:

* ``e2e_samples_lost``: per trial, expected samples (loop time x recording rate + 1: the
  state at target onset is sample 0) minus the rows stored, summed over the session; any
  trial whose sample times do not step by exactly one recording period also counts (its
  worst gap in periods minus one). Target 0.
* ``e2e_point_update_rate``: websocket frames received by the participant page that move
  the controlled point (decoded: a ``SetPositionMessage`` of its node), per second while the
  point moves (the loop's point faster than 2 cm/s, sampled every 20 ms; the UI sends a
  move only when the point moved), timed by the server's send stamp in each frame, pooled
  over the moving spans of all trials; the median span is in the note. Target >= 60 (the
  UI runs at 64 Hz).
* ``e2e_ui_refresh_rate``: the UI thread's refresh cycles per second over the session.
* ``e2e_missed_deadlines``: missed loop deadlines / deadlines over all stored trials, and
  ``e2e_wall_vs_loop_time``: the trials' wall-clock span (stored ``started_at`` ->
  ``ended_at``) over their loop time (1 = the loop kept real time).
* ``e2e_db_size``: the database file after the session (checkpointed), and
  ``e2e_export_time``: ``station export`` of it to CSV (plus the data dictionary).
"""

from __future__ import annotations

import datetime as dt
import math
import sqlite3
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import (CHROMIUM_ARGS, advance_session, chromium_path, log_in, open_page, row,
                     viser_window, wait_until)

POINT_NODE = "/task/items/point"
MOVING_M_PER_S = 0.02
SAMPLE_MS = 20


def _seconds(iso: str) -> float:
    return dt.datetime.fromisoformat(iso.replace("Z", "+00:00")).timestamp()


def _moving_spans(samples: list[tuple[float, bool]], min_s: float = 0.2):
    """Contiguous stretches of ``(t, moving)`` samples with ``moving`` true, >= ``min_s``."""
    spans, start, last = [], None, None
    for t, moving in samples:
        if moving:
            start = t if start is None else start
            last = t
        elif start is not None:
            if last - start >= min_s:
                spans.append((start, last))
            start = None
    if start is not None and last - start >= min_s:
        spans.append((start, last))
    return spans


def sample_audit(conn: sqlite3.Connection) -> dict:
    """Lost samples per the stored trials (see the module docstring)."""
    import tomllib

    lost = bad_steps = n_trials = n_samples = 0
    rows = conn.execute("SELECT t.id, t.n_samples, t.duration_s, s.protocol_text FROM trials t "
                        "JOIN blocks b ON b.id = t.block_id JOIN sessions s ON "
                        "s.id = b.session_id").fetchall()
    rates: dict[str, float] = {}
    for tid, n, duration_s, protocol_text in rows:
        if protocol_text not in rates:
            loop = tomllib.loads(protocol_text).get("loop", {})
            rates[protocol_text] = float(loop.get("recording_rate_hz", 1000))
        rec_hz = rates[protocol_text]
        ts = np.array([r[0] for r in conn.execute(
            "SELECT t FROM samples WHERE trial_id = ? ORDER BY rowid", (tid,))])
        expected = math.floor(duration_s * rec_hz + 1e-6) + 1
        lost += max(0, expected - len(ts)) + abs(n - len(ts))
        if len(ts) > 1:
            worst = float(np.max(np.diff(ts))) * rec_hz
            bad_steps += max(0, round(worst) - 1)
        n_trials += 1
        n_samples += len(ts)
    return {"lost": lost + bad_steps, "trials": n_trials, "samples": n_samples}


def e2e_session(quick: bool) -> list[dict]:
    from playwright.sync_api import sync_playwright

    from station.protocol.load import load_protocol
    from station.session.commands import Create, StartBlock
    from station.session.controller import StationController
    from station.store.db import Store
    from station.store.export import export_database
    from station.ui.app import StationApp

    chromium = chromium_path()
    name = "demo" if quick else "hrc_obstacle"
    loaded = load_protocol(name)
    tmp = tempfile.TemporaryDirectory()
    db = Path(tmp.name) / "e2e.db"
    store = Store.open(db)
    c = StationController(store, loaded, protocols={name: loaded}, udp_port=0)
    c.start()
    app = StationApp(c, db, port=18_975)
    app.start()
    point_frames: list[float] = []  # server send time of each frame that moves the point
    motion: list[tuple[float, bool]] = []
    undecodable = [0]

    def on_frame(payload):
        # Playwright hands frames over only while the driver waits on it: time them by
        # the server's send stamp inside the frame, not by their arrival here
        try:
            sent, messages = viser_window(payload)
        except Exception:  # noqa: BLE001 - counted, and the run fails below if many
            undecodable[0] += 1
            return
        if any(m.get("type") == "SetPositionMessage" and m.get("name") == POINT_NODE
               for m in messages):
            point_frames.append(sent)

    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, headless=True,
                                         args=CHROMIUM_ARGS)
            operator = open_page(browser, app.url)
            participant = open_page(browser, app.url, on_frame)
            log_in(operator, app.token)
            c.post(Create(code="E2E-1", protocol=name, input_source="simulated", seed=21))
            participant.get_by_role("button", name="I agree").click(timeout=30000)
            wait_until(lambda: c.engine is not None and c.engine.status == "consented", 30,
                       "the participant's consent")
            c.post(StartBlock())
            c.wait_idle(60)
            t0, frames0 = time.monotonic(), app.frames
            while True:
                s = c.view.session
                if s is not None and s.status == "completed":
                    break
                done = advance_session(c, code="E2E-1", protocol=name, seed=21)
                if done == "running":
                    participant.wait_for_timeout(SAMPLE_MS)
                    snap = c.loop.snapshot if c.loop is not None else None
                    if snap is not None:
                        moving = (snap.phase in ("reach", "dwell", "return") and
                                  math.hypot(snap.vx, snap.vy) > MOVING_M_PER_S)
                        motion.append((time.perf_counter(), moving))
                    continue
                if done == "created":
                    raise RuntimeError(f"the session ended early: {c.view.message}")
                c.wait_idle(300)
                participant.wait_for_timeout(200)
            wall_s = time.monotonic() - t0
            ui_rate = (app.frames - frames0) / wall_s
            browser.close()
    finally:
        c.stop()
        app.stop()
        store.close()

    conn = sqlite3.connect(db)
    audit = sample_audit(conn)
    missed, steps, loop_s, span_s = conn.execute(
        "SELECT SUM(missed_deadlines), SUM(n_samples), SUM(duration_s), "
        "SUM((julianday(ended_at) - julianday(started_at)) * 86400.0) FROM trials").fetchone()
    outcomes = dict(conn.execute("SELECT outcome, COUNT(*) FROM trials GROUP BY outcome"))
    conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    conn.close()
    size_mb = db.stat().st_size / 1e6
    t_export = time.perf_counter()
    counts = export_database(db, Path(tmp.name) / "export", "csv")
    export_s = time.perf_counter() - t_export
    tmp.cleanup()

    if undecodable[0] > 10:
        raise RuntimeError(f"{undecodable[0]} websocket frames could not be decoded: viser's "
                           "wire format changed (see bench/_common.py viser_window)")
    spans = _moving_spans(motion)
    frames = np.array(point_frames)
    per_span, n_frames, span_total = [], 0, 0.0
    for a, b in spans:
        k = int(np.count_nonzero((frames > a) & (frames <= b)))
        per_span.append(k / (b - a))
        n_frames += k
        span_total += b - a
    pooled = n_frames / span_total if span_total else float("nan")
    rate_hz = loaded.protocol.loop.rate_hz
    deadlines = (steps or 0) + (missed or 0)
    where = (f"{name}: {audit['trials']} trials ({', '.join(f'{k} {v}' for k, v in sorted(outcomes.items()))}), "
             f"{wall_s / 60:.1f} min at real time, 1 operator + 1 participant page")
    return [
        row("e2e_samples_lost", audit["lost"], "samples", "<= 0",
            f"{audit['samples']} samples stored = loop time x recording rate + 1 per trial; "
            f"{where}"),
        row("e2e_point_update_rate", pooled, "updates/s", ">= 60",
            f"participant page, frames carrying the point while it moves; {len(spans)} spans, "
            f"{span_total:.0f} s; median span {np.median(per_span) if per_span else float('nan'):.1f}/s"),
        row("e2e_ui_refresh_rate", ui_rate, "Hz", ">= 60", "UI thread refresh cycles (designed 64)"),
        row("e2e_missed_deadlines", 100 * (missed or 0) / deadlines if deadlines else 0.0, "%",
            "", f"{missed} of {deadlines} loop deadlines in the stored trials ({rate_hz:.0f} Hz)"),
        row("e2e_wall_vs_loop_time", span_s / loop_s if loop_s else float("nan"), "x", "",
            f"trials' wall span {span_s:.1f} s / loop time {loop_s:.1f} s (1 = real time kept)"),
        row("e2e_db_size", size_mb, "MB", "<= 80", f"one {name} session, checkpointed"),
        row("e2e_export_time", export_s, "s", "<= 60",
            f"CSV export of the session database ({sum(counts.values())} rows) + data dictionary"),
    ]


BENCHMARKS = {"e2e_session": e2e_session}
