"""The benchmark harness and the measuring code of the benchmarks (not their figures).

The runner is ``bench/run.py`` in the checkout (``python -m bench``); ``station bench``
runs it when it finds a checkout and says so in one line when it does not.
"""

from __future__ import annotations

import sqlite3
import subprocess
import sys

import pytest
from conftest import ROOT

if str(ROOT) not in sys.path:  # the checkout's bench/ is imported as the package ``bench``
    sys.path.insert(0, str(ROOT))

from bench.run import BENCH_DIR, load_registry, markdown_table, target_met  # noqa: E402

from station import bench as station_bench  # noqa: E402
from station.cli import main  # noqa: E402

EXPECTED = {"sim_speed", "runner_lateness", "fit_time", "simulate_session", "store", "robot",
            "report", "serve_loop", "load_loop", "e2e_session", "lsl", "dyad_loop"}


@pytest.fixture(scope="module")
def registry():
    return load_registry(BENCH_DIR)


def test_every_benchmark_file_loads(registry):
    assert EXPECTED <= set(registry)
    import _common  # put on sys.path by load_registry
    assert str(BENCH_DIR) in sys.path and _common.row("x", 1, "s")["benchmark"] == "x"


def test_targets_are_checked():
    assert target_met(61.0, ">= 60") == "yes" and target_met(59.9, ">= 60") == "no"
    assert target_met(0, "<= 0") == "yes" and target_met(1, "<= 0") == "no"
    assert target_met("n/a", ">= 1") == "" and target_met(1.0, "") == ""
    table = markdown_table([{"benchmark": "a|b", "value": 2.0, "unit": "x", "target": "<= 1"}])
    assert "a\\|b" in table and "| no |" in table


def test_miss_rate_ratio_handles_zero_counts():
    import _common

    assert _common.miss_rate_ratio(0, 1000, 0, 1000) == pytest.approx(1.0)
    assert _common.miss_rate_ratio(10, 1000, 4, 1000) == pytest.approx(10.5 / 4.5)
    assert _common.miss_rate_ratio(3, 2000, 0, 500) == pytest.approx((3.5 / 2000) / (0.5 / 500))


def test_pooled_lateness_is_taken_over_all_steps(registry):
    import _common
    import numpy as np

    quiet = [np.zeros(990)] * 10  # ten quiet segments
    bursty = [np.concatenate([np.zeros(900), np.full(100, 0.002)])]  # one with a burst
    pooled = _common.pooled_lateness_ms(quiet + bursty)
    assert pooled["steps"] == 10_900
    # 100 late steps of 10 900 (0.9 %): the pooled p99 stays quiet, though the bursty
    # segment's own p99 is 2 ms
    assert pooled["p99_ms"] == pytest.approx(0.0)
    pooled = _common.pooled_lateness_ms(quiet[:2] + bursty)
    assert pooled["p99_ms"] == pytest.approx(2.0)  # 100 of 2 980: over 1 %
    assert np.isnan(_common.pooled_lateness_ms([])["p99_ms"])


def test_moving_spans():
    import bench_e2e  # noqa: F401 - loaded by path as a benchmark; importable by name too

    samples = [(0.00, False), (0.02, True), (0.04, True), (0.30, True), (0.32, False),
               (0.40, True), (0.45, True), (0.50, False)]
    assert bench_e2e._moving_spans(samples, min_s=0.2) == [(0.02, 0.30)]
    assert bench_e2e._moving_spans([(0.0, True), (0.5, True)], min_s=0.2) == [(0.0, 0.5)]


@pytest.mark.slow
def test_sample_audit_counts_a_missing_or_skipped_sample(tmp_path):
    import bench_e2e

    db = tmp_path / "s.db"
    assert main(["simulate", "--protocol", "demo", "--participants", "1", "--seed", "2",
                 "--db", str(db), "--quiet"]) == 0
    conn = sqlite3.connect(db)
    assert bench_e2e.sample_audit(conn)["lost"] == 0
    tid, n = conn.execute("SELECT id, n_samples FROM trials ORDER BY id LIMIT 1").fetchone()
    # a sample in the middle of a trial goes missing: counted once as missing, once as a gap
    conn.execute("DELETE FROM samples WHERE rowid = (SELECT rowid FROM samples WHERE "
                 "trial_id = ? ORDER BY rowid LIMIT 1 OFFSET ?)", (tid, n // 2))
    assert bench_e2e.sample_audit(conn)["lost"] >= 2
    conn.close()


def test_viser_frames_decode():
    import msgspec
    import zstandard
    import _common

    inner = msgspec.msgpack.encode({"messages": [{"type": "SetPositionMessage",
                                                  "name": "/task/items/point"}],
                                    "timestampSec": 12.5, "binaryBufferLengths": []})
    comp = zstandard.ZstdCompressor(level=1).compress(inner)
    frame = len(inner).to_bytes(8, "little") + len(comp).to_bytes(8, "little") + comp
    sent, messages = _common.viser_window(frame)
    assert sent == 12.5 and messages[0]["name"] == "/task/items/point"
    with pytest.raises(ValueError):
        _common.viser_window("text frame")


@pytest.mark.slow
def test_station_bench_finds_the_checkout_and_runs_its_runner(tmp_path):
    assert station_bench.find_bench_dir() == BENCH_DIR
    assert station_bench.find_bench_dir(cwd=tmp_path) == BENCH_DIR  # next to the package
    # the runner's own refusal of an unknown name comes back through the command
    done = subprocess.run([sys.executable, "-m", "station", "bench", "no_such_benchmark"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines()[-1].startswith(
        "bench: error: unknown benchmark(s): no_such_benchmark; valid: ")
    assert "serve_loop" in done.stderr


def test_station_bench_without_a_checkout_says_so_in_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(station_bench, "BENCH_DIR", tmp_path / "bench")
    assert main(["bench", "store"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("station: error: no benchmarks at ")


def test_the_lsl_miss_ratio_interval_resamples_whole_rounds(registry):
    import bench_lsl

    def rnd(on, off):  # one round: missed deadlines of each mode over 10 000 deadlines
        return {m: {"missed": k, "steps": 10_000 - k, "missed_events": k}
                for m, k in (("on", on), ("off", off), ("unstamped", off))}

    # twice the misses in every round: the interval lies around 2 and excludes 1
    lo, hi = bench_lsl.miss_ratio_interval([rnd(20, 10)] * 12, "on", "off", seed=1)
    assert 1.0 < lo <= hi < 2.2
    # one round with a burst on either side: the interval is wide and includes 1
    rounds = [rnd(10, 10)] * 10 + [rnd(300, 10), rnd(10, 300)]
    lo, hi = bench_lsl.miss_ratio_interval(rounds, "on", "off", seed=1)
    assert lo < 1.0 < hi and hi / lo > 2


def test_every_benchmark_has_a_readme_entry(registry):
    readme = (BENCH_DIR / "README.md").read_text()
    assert [name for name in registry if f"`{name}`" not in readme] == []


def test_the_dyad_benchmark_protocol_and_its_moving_stand_in(registry):
    import dataclasses
    import tomllib
    import types

    import bench_dyad
    from station.protocol import load

    text = bench_dyad.protocol_text(2, 3, quick=True)
    assert f'name = "{bench_dyad.PROTOCOL}"' in text and "duration_s = 2.0" in text
    assert text.index("repeats = 2") < text.index("repeats = 3")  # individual, then coupled
    assert "distances_m = [0.15]" in text
    proto = load.parse_protocol(tomllib.loads(text))
    assert proto.participants_per_session == 2 and proto.individual_mode == "simultaneous"

    @dataclasses.dataclass
    class Snap:
        x: float
        y: float

    # the resting live loop: its points stand still, lane 1 at x = 0.1
    loop = types.SimpleNamespace(lanes=((0,), (1,)), snapshot=Snap(0.0, 0.0),
                                 snapshot_of=lambda lane: Snap(0.1 * lane, 0.0)
                                 if lane < 2 else None)
    animated = bench_dyad.AnimatedLanes(loop)
    assert animated.lanes == ((0,), (1,))  # the rest passes through
    a, b = animated.snapshot_of(0), animated.snapshot_of(1)
    assert 0 < abs(a.x - 0.0) + abs(a.y) <= 0.03 and 0 < abs(b.x - 0.1) + abs(b.y) <= 0.03
    assert animated.snapshot_of(2) is None


def _tiny_runner(monkeypatch) -> list[bool]:
    """The real runner (``bench.run.main``) with one benchmark that takes no time; the
    list records each run of it."""
    import bench.run as runner

    ran: list[bool] = []

    def tiny(quick: bool) -> list[dict]:
        ran.append(quick)
        return [{"benchmark": "tiny", "value": 1.0, "unit": "s", "target": "<= 2"}]

    monkeypatch.setattr(runner, "load_registry", lambda _dir: {"tiny": tiny})
    return ran


def _tree_state() -> tuple[str, int]:
    """The checkout's ``git status`` and the committed results table's mtime."""
    status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"],
                            cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return status, (BENCH_DIR / "results" / "latest.md").stat().st_mtime_ns


def test_a_run_writes_its_table_outside_the_checkout_by_default(tmp_path, monkeypatch, capsys):
    import bench.run as runner

    ran = _tiny_runner(monkeypatch)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    before = _tree_state()
    assert runner.main(["tiny", "--quick"]) == 0 and ran == [True]
    written = tmp_path / "cache" / "station" / "bench" / "latest.md"
    assert "| tiny | 1 | s | <= 2 | yes |" in written.read_text()
    assert capsys.readouterr().err.strip().splitlines()[-1] == f"bench: written to {written}"
    assert _tree_state() == before  # the run left the source tree as it was


def test_out_puts_the_table_where_asked_and_refuses_a_file_before_running(
        tmp_path, monkeypatch, capsys):
    import bench.run as runner

    ran = _tiny_runner(monkeypatch)
    assert runner.main(["tiny", "--out", str(tmp_path / "a" / "b")]) == 0
    text = (tmp_path / "a" / "b" / "latest.md").read_text()
    assert f"--out {tmp_path / 'a' / 'b'}`" in text and "| tiny | 1 |" in text
    capsys.readouterr()
    (tmp_path / "file").write_text("x")
    assert runner.main(["tiny", "--out", str(tmp_path / "file")]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"bench: error: --out {tmp_path / 'file'}: exists and is not a folder"]
    assert ran == [False]  # refused before the benchmark ran
    assert (tmp_path / "file").read_text() == "x"


@pytest.mark.slow
def test_station_bench_passes_out_on_relative_to_where_it_was_given(tmp_path):
    (tmp_path / "taken").write_text("x")
    # the runner runs in the checkout's root: a relative --out is the user's, made absolute
    done = subprocess.run([sys.executable, "-m", "station", "bench", "store", "--out", "taken"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines()[-1] == (
        f"bench: error: --out {tmp_path / 'taken'}: exists and is not a folder")
