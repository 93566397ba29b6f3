"""The operator console's text views, from a real controller and database (no browser)."""

import dataclasses
import importlib.util
import socket
import sqlite3
import time

import pytest
from conftest import ROOT, wait_until

from station.analysis import session_summary
from station.cli import main
from station.protocol.load import load_protocol
from station.session.commands import Create, Log
from station.session.controller import StationController
from station.session.view import StationView, StorageView
from station.store.db import Store
from station.ui.console import results_markdown
from station.ui.console_status import device_markdown, status_markdown


def _client_module():
    spec = importlib.util.spec_from_file_location("udp_device_client",
                                                  ROOT / "examples" / "udp_device_client.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_results_view_matches_the_stored_trials(tmp_path):
    db = tmp_path / "r.db"
    assert main(["simulate", "--protocol", "demo", "--participants", "1", "--seed", "4",
                 "--db", str(db), "--quiet"]) == 0
    text = results_markdown(session_summary(db, 1))
    conn = sqlite3.connect(db)
    for ordinal, kind, k, n in conn.execute(
            "SELECT b.ordinal, b.kind, SUM(t.outcome = 'collision'), COUNT(*) FROM trials t "
            "JOIN blocks b ON b.id = t.block_id GROUP BY b.id ORDER BY b.ordinal"):
        assert f"| {ordinal + 1} {kind} |" in text and f"| {k}/{n} |" in text
    assert "synthetic data" in text
    # both movement-time definitions, as the report computes them from the stored trials
    for ordinal, ip in session_summary(db, 1)["ip_by_block"].items():
        mo = ip.get("ip_movement_onset_bit_per_s")
        if mo is not None:
            assert f"| {mo:.2f} ± " in text
    assert "IP from movement onset" in text


@pytest.mark.slow
def test_the_fit_folder_shows_each_quantity_with_its_uncertainty(tmp_path):
    from station.session.view import FitView
    from station.store.db import Store as _Store
    from station.ui.console import estimates_markdown

    db = tmp_path / "f.db"
    assert main(["simulate", "--protocol", "demo", "--participants", "1", "--seed", "4",
                 "--db", str(db), "--quiet"]) == 0
    fit = _Store.open(db, readonly=True).latest_fit(1)
    est = fit.detail["estimates"]
    view = FitView(fit_id=fit.id, rmse_m=fit.rmse_m, n_trials=fit.n_trials,
                   params=fit.params, fit_seconds=0.0, image=None,
                   estimates=tuple((n, e["value"], e["se"], e["pinned_down"])
                                   for n, e in est.items()))
    text = estimates_markdown(view)
    shown = [n for n in est if n.startswith(("K@", "D@", "lambda@", "beta@"))]
    assert shown
    for name in shown:
        line = next(l for l in text.splitlines() if l.startswith(f"| {name} |"))
        assert ("not pinned down" in line) == (not est[name]["pinned_down"])


def test_operator_status_shows_a_stale_device_stream(tmp_path):
    store = Store.open(tmp_path / "d.db")
    demo = load_protocol("demo")
    port = _free_udp_port()
    c = StationController(store, demo, protocols={"demo": demo}, udp_port=port)
    c.start()
    try:
        c.post(Create(code="P-DEV", protocol="demo", input_source="device"))
        c.wait_idle()
        # the line is computed from the loop's shared memory at each call, not from the view
        assert "not connected" in device_markdown(c.device.statuses())
        client_mod = _client_module()
        with client_mod.DeviceClient("127.0.0.1", port) as dev:
            def live():
                dev.send(1.0, 0.0)
                return not c.device.statuses()[0]["stale"]
            wait_until(live, 5.0, "a live device stream", poll_s=0.005)
            text = device_markdown(c.device.statuses())
            assert "live" in text and "STALE" not in text and "slot 0" in text
            wait_until(lambda: c.loop.snapshot.fhx == pytest.approx(1.0), 1.0, "F_h = 1 N")
            dev.send_raw(b"garbage")
            wait_until(lambda: "STALE" in device_markdown(c.device.statuses()), 1.0,
                       "STALE in the device line (> stale_after_s, 50 ms, without packets)")
            wait_until(lambda: c.device.statuses()[0]["malformed"] >= 1, 1.0, "malformed 1")
            wait_until(lambda: (c.loop.snapshot.fhx, c.loop.snapshot.fhy) == (0.0, 0.0), 1.0,
                       "F_h = 0 on a stale stream")
    finally:
        c.stop()
        store.close()


def test_status_shows_a_storage_failure_and_what_to_do(monkeypatch):
    from station.session import recovery
    from station.ui.console_status import storage_failing

    ok = StationView(storage=StorageView(ok=True, unsaved_trials=0, error=None))
    assert not storage_failing(ok) and not storage_failing(StationView())
    assert "RECORDING STOPPED" not in status_markdown(ok, None)
    assert "Retry storage" not in status_markdown(ok, None)

    monkeypatch.setattr(recovery, "STORAGE_RETRY_S", 7.5)
    failing = StationView(storage=StorageView(ok=False, unsaved_trials=2,
                                              error="database or disk is full (`station.db`)"))
    assert storage_failing(failing)
    text = status_markdown(failing, None)
    head = text.split("\n\n")[1]  # right under the title, before everything else
    assert head.startswith("**RECORDING STOPPED")
    assert "2 finished trials are kept in memory only" in text
    assert "database or disk is full ('station.db')" in text  # no stray backtick
    assert "block is paused" in text and "every 7.5 s" in text
    assert "free disk space" in text and "permissions" in text
    assert text.index("**Retry storage**") < text.index("**Continue**")
    one = StationView(storage=StorageView(ok=False, unsaved_trials=1, error="x"))
    assert "1 finished trial is kept" in status_markdown(one, None)


@pytest.mark.slow
def test_the_console_shows_the_fit_figure_once_as_sent(live_station):
    """The fit's figure comes to the console as RGB pixels (station.analysis.fit_figure) and
    goes to the operator's browser as one PNG of exactly those pixels, with the fit's line;
    a participant's connection gets neither. The view is the controller's dataclass, set
    here directly (the controller replaces it only after a command)."""
    import dataclasses
    import io

    import matplotlib.image as mpimg
    import numpy as np
    from test_security import RawClient, _log_in

    from station.session.view import FitView, SessionView

    st = live_station("demo", port=18_790)
    c, store, app = st.controller, st.store, st.app
    operator, participant = RawClient(app.url), RawClient(app.url)
    try:
        _log_in(operator, app.token)
        operator.wait_for("Accept fit, allow robot blocks")
        pixels = np.random.default_rng(1).integers(0, 256, (30, 40, 3), dtype=np.uint8)
        params = {"a_k": 30.0, "b_k": 5.0, "a_d": 8.0, "l1": 1e-4, "l2": 0.018, "c0": 4.0,
                  "c1": 0.0, "c2": 0.0, "side": 1, "side_bias_m": 0.003}
        fit = FitView(fit_id=5, rmse_m=0.0042, n_trials=8, params=params, fit_seconds=1.5,
                      image=pixels)
        session = SessionView(
            id=1, code="P-FIT", protocol="demo", status="fitting", block_order=("individual",),
            consent_text="", blocks=(), current_block=None, trial=None, setup=None,
            plan_path=None, tlx_due=False, pairs=None, ratings_given=False, break_left_s=None,
            fit=fit, last_trial=None, paused=False)
        wait_until(lambda: "operator_login" in [e.kind for e in store.events_of(None)], 10,
                   "the login's event")  # the last command the app posts on its own
        c.wait_idle()
        c.view = dataclasses.replace(c.view, session=session, version=c.view.version + 1)

        def images(client):
            return [m for m in list(client.messages) if m["type"] == "GuiImageMessage"]
        def image_data(uuid):  # viser sends the encoded image in an update after the element
            return next((m["updates"]["_data"] for m in list(operator.messages)
                         if m["type"] == "GuiUpdateMessage" and m.get("uuid") == uuid
                         and m["updates"].get("_data")), None)
        (sent,) = wait_until(lambda: images(operator), 10, "the fit figure")
        assert sent["props"]["label"] is None and sent["props"]["_format"] == "png"
        data = wait_until(lambda: image_data(sent["uuid"]), 10, "the figure's pixels")
        shown = mpimg.imread(io.BytesIO(data), format="png")
        assert np.array_equal((np.asarray(shown)[..., :3] * 255).round().astype(np.uint8),
                              pixels)
        wait_until(lambda: "RMSE **4.2 mm** over 8 successful trials" in operator.everything(),
                   10, "the fit's line")
        time.sleep(0.5)  # a few refreshes later the figure is still the one sent once
        assert len(images(operator)) == 1 and images(participant) == []
    finally:
        operator.close()
        participant.close()


def _session_view(**changes):
    """A session's view as the console gets it (the fields that matter here in ``changes``)."""
    from station.session.view import SessionView

    base = dict(id=2, code="P-VIEW", protocol="demo", status="running",
                block_order=("individual", "robot_follower"), consent_text="", blocks=(),
                current_block=None, trial=None, setup=None, plan_path=None, tlx_due=False,
                pairs=None, ratings_given=False, break_left_s=None, fit=None, last_trial=None,
                paused=False)
    return StationView(session=SessionView(**{**base, **changes}))


def test_status_during_the_get_ready_names_no_condition_yet():
    from station.session.view import BlockView, CurrentBlockView, GetReadyView, TrialView

    view = _session_view(
        blocks=(BlockView(0, "individual", "running", 9),),
        current_block=CurrentBlockView(0, "individual", 9, 0, {}, False),
        trial=TrialView(0, 0.15, 0.02, 3.09), get_ready=GetReadyView(3.0, 2.2))
    text = status_markdown(view, None)
    assert "Get ready: **3 s** until the first trial" in text
    assert "Condition:" not in text  # no target is shown yet
    after = dataclasses.replace(view.session, get_ready=None)
    assert "Condition: distance 15 cm, width 2 cm" in status_markdown(
        dataclasses.replace(view, session=after), None)


def test_status_in_a_break_with_a_short_fit_promises_no_robot_block():
    from station.session.view import BlockView, CurrentBlockView, FitProgress

    view = _session_view(
        status="break", break_left_s=12.0, fit_progress=FitProgress(have=8, need=9, short=True),
        blocks=(BlockView(0, "individual", "completed", 9),
                BlockView(1, "robot_follower", "pending", 9)),
        current_block=CurrentBlockView(1, "robot_follower", 9, 0, {}, False))
    text = status_markdown(view, None)
    assert "trial **1 of 9**" not in text and "next: block 2" not in text
    assert ("**break; the fit has too few successful trials: repeat the individual block or "
            "abort**") in text
    assert "Next block: none until the individual block is repeated (or abort)" in text
    # the repeat is made: it is the next block, not started
    repeated = dataclasses.replace(
        view.session, fit_progress=FitProgress(have=8, need=9, short=False),
        blocks=(BlockView(0, "individual", "completed", 9), BlockView(1, "individual", "pending", 9),
                BlockView(2, "robot_follower", "pending", 9)),
        current_block=CurrentBlockView(1, "individual", 9, 0, {}, False))
    text = status_markdown(dataclasses.replace(view, session=repeated), None)
    assert "break; next: block 2 (individual)" in text
    assert "Next block 2 `individual`: 9 trials" in text and "trial **1 of 9**" not in text


def test_status_names_a_purpose_the_results_leave_out():
    view = _session_view(purpose="test")
    assert "Purpose **test**: the study's results leave this session out" in status_markdown(
        view, None)
    assert "Purpose" not in status_markdown(_session_view(), None)


def test_the_live_view_carries_the_session_purpose(live_station):
    st = live_station("demo", port=None)
    st.controller.post(Create(code="P-PURPOSE", protocol="demo", purpose="pilot",
                              input_source="simulated"))
    st.controller.wait_idle(30)
    assert st.controller.view.session.purpose == "pilot"
