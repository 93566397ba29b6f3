"""The example of docs/lsl.md "Aligning the database with an XDF file", run on a real recording.

A real EMG outlet in this process (one channel, a sine of its own LSL timestamps on a
1 kHz grid), ``station simulate --lsl`` in a subprocess on a database that already holds
another (unrecorded) session, and a tiny LabRecorder (tests/xdf_writer.py) recording the
station's two streams and the EMG into ``session.xdf`` until the station exits. Then
``station export`` and the documented code itself, executed in that folder; its variables
must hold:

* ``samples`` are the recorded session's stored samples, and each one's LSL time
  (``lsl_s``) is a timestamp of the state stream in the file, to 1 µs;
* ``emg0`` is the EMG signal at each stored sample's moment, within linear interpolation's
  error;
* the ``target_onset`` markers in the file sit at the trials' ``onset_clock_s`` mapped
  through the stored clock readings (1 µs in LSL time, 1 ms on the file's axis).

And the XDF writer alone: what it writes, pyxdf reads back.
"""

from __future__ import annotations

import math
import os
import re
import sqlite3
import subprocess
import sys
import threading
import uuid

import numpy as np
import pytest
from lsl_setup import TINY, stream_name

import pylsl  # noqa: E402 - after lsl_setup (LSLAPICFG, or the skip)
from conftest import ROOT, protocol_file, wait_until  # noqa: E402

from station.loop.lsl import source_id  # noqa: E402
from station.store.db import Store  # noqa: E402

from xdf_writer import XdfRecorder  # noqa: E402

try:
    import pyxdf
except ImportError:
    if os.environ.get("CI") == "true":
        raise
    pytest.skip("pyxdf is not installed (pip install pyxdf)", allow_module_level=True)

EMG_HZ = 1000.0
SINE_HZ = 7.0  # 1 ms of misalignment changes the sine by up to 0.044, its interpolation 2.4e-4


def emg_signal(t_s):
    return np.sin(2 * math.pi * SINE_HZ * np.asarray(t_s))


class EmgOutlet:
    """An "EMG" stream: ``emg_signal`` of each sample's timestamp, the timestamps a 1 kHz
    grid on the LSL clock from when it starts, each pushed once its moment has passed."""

    def __init__(self):
        self.source_id = f"test-emg-{uuid.uuid4().hex[:8]}"
        info = pylsl.StreamInfo(stream_name() + "_emg", "EMG", 1, EMG_HZ, pylsl.cf_double64,
                                self.source_id)
        self.outlet = pylsl.StreamOutlet(info, chunk_size=0, max_buffered=360)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="emg", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        t0, k = pylsl.local_clock(), 0
        while not self._stop.wait(0.005):
            due = int((pylsl.local_clock() - t0) * EMG_HZ) + 1
            if due > k:
                stamps = t0 + np.arange(k, due) / EMG_HZ
                self.outlet.push_chunk(emg_signal(stamps)[:, None], stamps.tolist())
                k = due

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(10.0)


def _station(*args: str, cwd, **kw):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}  # LSLAPICFG too (set by lsl_setup)
    return subprocess.Popen([sys.executable, "-m", "station", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _run(*args: str, cwd) -> str:
    p = _station(*args, cwd=cwd)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    return out


def _inlet(source: str, proc=None):
    def found():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"station exited early: {proc.communicate()[1]}")
        return pylsl.resolve_byprop("source_id", source, timeout=1.0)

    info = wait_until(found, 120, f"the stream {source}")
    assert len(info) == 1, info
    inlet = pylsl.StreamInlet(info[0], max_buflen=360, recover=False)
    inlet.open_stream(timeout=10.0)
    return inlet


def example_code() -> str:
    text = (ROOT / "docs" / "lsl.md").read_text(encoding="utf-8")
    m = re.search(r"<!-- example:xdf-align -->\n```python\n(.*?)```\n<!-- /example -->",
                  text, re.S)
    assert m, "docs/lsl.md: no python block between <!-- example:xdf-align --> and " \
              "<!-- /example -->"
    return m.group(1)


def _rows(db, sql: str, *args):
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as conn:
        conn.row_factory = sqlite3.Row
        return [dict(r) for r in conn.execute(sql, args)]


@pytest.mark.slow
def test_the_documented_example_aligns_a_recorded_session_with_its_xdf_file(tmp_path,
                                                                            monkeypatch):
    protocol = str(protocol_file(tmp_path, TINY))
    db = tmp_path / "station.db"
    # an earlier session at real time (stamped samples) in the same database, not recorded
    _run("simulate", "--protocol", protocol, "--participants", "1", "--seed", "1",
         "--db", str(db), "--realtime", "--quiet", cwd=tmp_path)
    with Store.open(db) as store:
        station_id = store.station_id

    emg = EmgOutlet()
    station = recorder = None
    try:
        emg_in = _inlet(emg.source_id)
        station = _station("simulate", "--protocol", protocol, "--participants", "1",
                           "--seed", "2", "--db", str(db), "--lsl", "--quiet", cwd=tmp_path)
        # the session starts once both station streams have a consumer: the recorder's
        state_in = _inlet(source_id(station_id, "state"), station)
        markers_in = _inlet(source_id(station_id, "markers"), station)
        recorder = XdfRecorder(tmp_path / "session.xdf", [state_in, markers_in, emg_in])
        _, err = station.communicate(timeout=300)
        assert station.returncode == 0, err
        sid = _rows(db, "SELECT max(id) AS id FROM sessions")[0]["id"]
        n_stored = _rows(db, "SELECT count(*) AS n FROM samples JOIN trials ON trials.id = "
                         "samples.trial_id JOIN blocks ON blocks.id = trials.block_id "
                         "WHERE blocks.session_id = ?", sid)[0]["n"]
        # what the station sent before it exited reaches the recorder
        wait_until(lambda: recorder.check() or recorder.counts[0] >= n_stored
                   and "session_end completed" in recorder.strings[1], 60,
                   f"{n_stored} state samples and session_end in the recording")
    finally:
        if station is not None and station.poll() is None:
            station.kill()
            station.communicate()
        if recorder is not None:
            recorder.stop()
        emg.stop()

    _run("export", str(db), "--out", "export", cwd=tmp_path)
    monkeypatch.chdir(tmp_path)
    ns: dict = {"__name__": "docs_lsl_example"}
    exec(compile(example_code(), str(ROOT / "docs" / "lsl.md"), "exec"), ns)  # noqa: S102

    raw = {s["info"]["name"][0]: s for s in pyxdf.load_xdf(
        "session.xdf", synchronize_clocks=False, dejitter_timestamps=False)[0]}
    raw_state = raw["station_state"]
    raw_emg = next(s for s in raw.values() if s["info"]["type"][0] == "EMG")
    synced_emg = ns["emg"]

    # the recorded session only (the database holds two, the file one), every sample once
    assert len(_rows(db, "SELECT id FROM sessions")) == 2
    assert ns["recorded"] == {str(sid)}
    earlier = _rows(db, "SELECT count(clock_s) AS n FROM samples JOIN trials ON trials.id = "
                    "samples.trial_id JOIN blocks ON blocks.id = trials.block_id "
                    "WHERE blocks.session_id <> ?", sid)[0]["n"]
    assert earlier > 1000  # stamped samples the example must leave out
    lsl_s = ns["lsl_s"]
    assert len(ns["samples"]) == len(lsl_s) == n_stored == len(raw_state["time_stamps"]) > 1000

    # each stored sample's LSL time is the timestamp the state stream carried into the file
    order = np.argsort(lsl_s)
    np.testing.assert_allclose(lsl_s[order], np.sort(raw_state["time_stamps"]), rtol=0,
                               atol=1e-6)
    by_stamp = raw_state["time_series"][np.argsort(raw_state["time_stamps"])]
    np.testing.assert_allclose(by_stamp[:, 1], [float(ns["samples"][i]["x"]) for i in order],
                               rtol=0, atol=1e-12)  # the same samples: x in channel 1

    # on the file's axis: the markers' shift is the measuring error of one machine
    xdf_s, shift = ns["xdf_s"], ns["shift"]
    assert sorted(shift) == sorted(str(t) for t in {s["trial_id"] for s in ns["samples"]})
    assert max(abs(v) for v in shift.values()) < 1e-3, shift
    # the EMG stream's own LSL time at xdf_s (pyxdf added its clock offset to its stamps)
    emg_offset = np.interp(xdf_s, synced_emg["time_stamps"],
                           synced_emg["time_stamps"] - raw_emg["time_stamps"])
    emg_time = xdf_s - emg_offset
    # the station and the EMG share this machine's LSL clock: that is the sample's moment,
    # up to the markers' and the EMG's offset measurements (tens of µs on one machine)
    assert np.max(np.abs(emg_time - lsl_s)) < 1e-3
    h = np.max(np.diff(raw_emg["time_stamps"]))
    assert h < 1.5 / EMG_HZ
    bound = (2 * math.pi * SINE_HZ) ** 2 * h ** 2 / 8  # |f''| h^2 / 8, linear interpolation
    assert np.max(np.abs(ns["emg0"] - emg_signal(emg_time))) <= bound + 1e-12
    assert np.max(np.abs(ns["emg0"] - emg_signal(lsl_s))) < \
        bound + 2 * math.pi * SINE_HZ * np.max(np.abs(emg_time - lsl_s)) + 1e-12

    # the markers match the trials table through the stored clock readings
    trials = _rows(db, "SELECT trials.* FROM trials JOIN blocks ON blocks.id = trials.block_id "
                   "WHERE blocks.session_id = ? ORDER BY trials.id", sid)
    reading = _rows(db, "SELECT * FROM clock_readings WHERE session_id = ? ORDER BY id",
                    sid)[-1]
    lsl_minus_station = reading["lsl_clock_s"] - reading["station_clock_s"]
    raw_markers = raw["station_markers"]
    raw_onset = {m[0].split()[1]: x for m, x in zip(raw_markers["time_series"],
                                                   raw_markers["time_stamps"])
                 if m[0].startswith("target_onset")}
    assert sorted(ns["onset_xdf"]) == sorted(raw_onset) == sorted(str(t["id"]) for t in trials)
    texts = ns["texts"]
    for t in trials:
        want = t["onset_clock_s"] + lsl_minus_station
        assert abs(raw_onset[str(t["id"])] - want) < 1e-6
        assert abs(ns["onset_xdf"][str(t["id"])] - want) < 1e-3
        assert f"trial_end {t['outcome']} {t['id']}" in texts
    assert texts[0] == f"session_start session={sid}" and texts[-1] == "session_end completed"


def test_the_xdf_writer_writes_what_pyxdf_reads(tmp_path):
    """The writer alone: numbers and strings (one longer than 255 bytes: a 4-byte length),
    more than 255 samples in a chunk, every stamp as written, and the clock offsets applied
    by pyxdf's synchronization."""
    from xdf_writer import XdfWriter

    def info(name, fmt, channels, rate):
        return (f"<?xml version=\"1.0\"?><info><name>{name}</name><type>T</type>"
                f"<channel_count>{channels}</channel_count><nominal_srate>{rate}"
                f"</nominal_srate><channel_format>{fmt}</channel_format>"
                f"<source_id>{name}-src</source_id><created_at>1.0</created_at></info>")

    stamps = 100.0 + np.arange(300) / 1000.0
    values = np.column_stack([np.sin(stamps), np.cos(stamps)])
    texts = [["a"], ["b c=1"], ["x" * 300]]
    w = XdfWriter(tmp_path / "t.xdf")
    w.stream_header(1, info("num", "double64", 2, 1000), "double64")
    w.stream_header(7, info("txt", "string", 1, 0), "string")
    w.samples(1, stamps[:200].tolist(), values[:200].tolist())
    w.samples(7, [100.05, 100.1, 100.2], texts)
    w.boundary()
    w.samples(1, stamps[200:].tolist(), values[200:].tolist())
    for t in (100.0, 100.3):
        w.clock_offset(1, t, 0.25)
        w.clock_offset(7, t, -0.5)
    w.stream_footer(1, stamps[0], stamps[-1], len(stamps), [(100.0, 0.25), (100.3, 0.25)])
    w.stream_footer(7, 100.05, 100.2, 3, [(100.0, -0.5), (100.3, -0.5)])
    w.close()

    raw = {s["info"]["name"][0]: s for s in pyxdf.load_xdf(
        tmp_path / "t.xdf", synchronize_clocks=False, dejitter_timestamps=False)[0]}
    assert raw["num"]["time_stamps"].tolist() == stamps.tolist()
    assert raw["num"]["time_series"].tolist() == values.tolist()
    assert raw["txt"]["time_series"] == texts
    assert raw["txt"]["time_stamps"].tolist() == [100.05, 100.1, 100.2]
    assert raw["num"]["footer"]["info"]["sample_count"] == ["300"]
    synced = {s["info"]["name"][0]: s for s in pyxdf.load_xdf(
        tmp_path / "t.xdf", dejitter_timestamps=False)[0]}
    np.testing.assert_allclose(synced["num"]["time_stamps"], stamps + 0.25, rtol=0, atol=1e-9)
    np.testing.assert_allclose(synced["txt"]["time_stamps"], [99.55, 99.6, 99.7], rtol=0,
                               atol=1e-9)
