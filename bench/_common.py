"""Helpers shared by the browser benchmarks (``bench_serve``, ``bench_load``, ``bench_e2e``).

Not a benchmark itself (the registry loads only ``bench_*.py``); the runner
(``bench/run.py``) puts this directory on ``sys.path`` while it loads them.
"""

from __future__ import annotations

import dataclasses
import shutil
import time

import numpy as np

from station.session.commands import (AcceptFit, Consent, Create, SkipBreak, StartBlock,
                                      TlxPairs, TlxRatings, Unpause)

#: Debian's Chromium in a container: no sandbox (root), software WebGL, nothing that
#: would talk to another host.
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--enable-unsafe-swiftshader"]
VIEWPORT = {"width": 1280, "height": 800}
RATINGS = {"mental": 40, "physical": 30, "temporal": 35, "performance": 25, "effort": 45,
           "frustration": 15}


def row(benchmark, value, unit, target="", note=""):
    """One result row of the table (see ``bench/run.py``)."""
    return {"benchmark": benchmark, "value": value, "unit": unit, "target": target, "note": note}


def chromium_path() -> str:
    path = shutil.which("chromium")
    if path is None:
        raise RuntimeError("chromium is not installed (bash .ci/install_browser.sh)")
    return path


def wait_until(pred, timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.05)
    raise RuntimeError(f"timed out waiting for {what}")


def open_page(browser, url: str, on_frame=None):
    """A new context + page at ``url``, connected; ``on_frame(payload)`` per websocket frame."""
    ctx = browser.new_context(viewport=VIEWPORT)
    page = ctx.new_page()
    if on_frame is not None:
        page.on("websocket", lambda ws: ws.on("framereceived", on_frame))
    page.goto(url)
    page.get_by_text("Connected", exact=True).first.wait_for(timeout=30000)
    return page


def log_in(page, token: str) -> None:
    """Log in as the operator on ``page`` (the console appears)."""
    button = page.get_by_role("button", name="Log in as operator")
    if not button.is_visible():
        page.get_by_text("Operator", exact=True).click()
    field = page.get_by_role("textbox").last
    field.fill(token)
    field.press("Tab")
    button.click()
    page.get_by_role("button", name="Create session").wait_for(state="visible", timeout=30000)


def pump(page, seconds: float, slice_ms: int = 100) -> None:
    """Keep Playwright's event loop turning (frame callbacks, rendering) for ``seconds``."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        page.wait_for_timeout(slice_ms)


class Animated:
    """Stands in for the resting live loop during bare segments: its snapshot moves the
    point on a small circle, so the pages' rendering load stays that of a running trial."""

    def __init__(self, loop):
        self._loop = loop
        self._t0 = time.monotonic()

    def __getattr__(self, name):
        return getattr(self._loop, name)

    @property
    def snapshot(self):
        snap = self._loop.snapshot
        t = time.monotonic() - self._t0
        return dataclasses.replace(snap, x=snap.x + 0.02 * np.cos(3 * t),
                                   y=snap.y + 0.02 * np.sin(3 * t))


def advance_session(c, *, code: str, protocol: str, seed: int, skip_breaks: bool = True) -> str:
    """One operator/participant action that moves a live session on (outside measurements).

    Returns what was done (``"running"`` when a block runs and nothing was needed). The
    NASA-TLX is posted as the participant's form posts it; breaks are skipped.
    """
    s = c.view.session
    status = None if s is None else s.status
    if status == "running" and not s.paused:
        return "running"
    if status in (None, "completed", "aborted", "declined"):
        c.post(Create(code=code, protocol=protocol, input_source="simulated", seed=seed))
        c.post(Consent(agreed=True))
        c.post(StartBlock())
        return "created"
    if status in ("break", "fitting"):
        if s.tlx_due:
            if s.ratings_given:
                c.post(TlxPairs(choices=[(a, b, a) for a, b in s.pairs]))
                return "tlx_pairs"
            c.post(TlxRatings(ratings=dict(RATINGS)))
            return "tlx_ratings"
        if s.fit is not None and status == "fitting":
            c.post(AcceptFit(accepted=True))
            return "accept_fit"
        if s.break_left_s is not None and skip_breaks:
            c.post(SkipBreak())
            return "skip_break"
        c.post(StartBlock())
        return "start_block"
    if status == "consented":
        c.post(StartBlock())
        return "start_block"
    if s.paused:
        c.post(Unpause())
        return "unpause"
    return "waiting"


def viser_window(payload) -> tuple[float, list[dict]]:
    """Decode one websocket frame viser sent: (server ``perf_counter`` at sending, messages).

    viser's wire format (``viser/infra/_infra.py``): 8 bytes msgpack length, 8 bytes
    compressed length, zstd-compressed msgpack ``{"messages", "timestampSec", ...}``, then
    raw binary buffers. ``timestampSec`` is ``time.perf_counter()`` of the server process:
    on Linux the system-wide monotonic clock, so comparable with this process's.
    """
    import msgspec
    import zstandard

    if not isinstance(payload, (bytes, bytearray)) or len(payload) < 16:
        raise ValueError(f"not a viser frame ({type(payload).__name__}, {len(payload)} bytes)")
    n_inner = int.from_bytes(payload[0:8], "little")
    n_comp = int.from_bytes(payload[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(payload[16:16 + n_comp],
                                                    max_output_size=n_inner)
    window = msgspec.msgpack.decode(inner)
    return float(window["timestampSec"]), list(window["messages"])


def miss_rate_ratio(missed_loaded: int, deadlines_loaded: int, missed_bare: int,
                    deadlines_bare: int) -> float:
    """Missed-deadline rate of the loaded loop over the bare loop's, from the counts.

    With a real-time loop both counts are often 0 or a handful, where the plain ratio is
    0/0 or infinite; so each count gets the usual +0.5 continuity correction (the ratio
    of two Poisson rates, Haldane): ``((m_l + 0.5) / n_l) / ((m_b + 0.5) / n_b)``.
    """
    if deadlines_loaded <= 0 or deadlines_bare <= 0:
        return float("nan")
    return ((missed_loaded + 0.5) / deadlines_loaded) / ((missed_bare + 0.5) / deadlines_bare)


def ratio(loaded: float, bare: float) -> float:
    """loaded / bare, infinite when the bare figure is 0."""
    return loaded / bare if bare else float("inf")


def pooled_lateness_ms(segments: list) -> dict:
    """p50/p99 lateness [ms] over the steps of all segments together (arrays of lateness
    in s): the statistic of the whole run, unlike a median of per-segment percentiles."""
    values = np.concatenate([np.asarray(v, dtype=float) for v in segments]) if segments else []
    if len(values) == 0:
        return {"p50_ms": float("nan"), "p99_ms": float("nan"), "steps": 0}
    p50, p99 = np.percentile(values, [50, 99]) * 1e3
    return {"p50_ms": float(p50), "p99_ms": float(p99), "steps": int(len(values))}
