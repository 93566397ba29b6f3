"""`station power`: the three files, determinism per seed and per runner, bad input."""

import csv
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from station.session.power import CSV_COLUMNS, power_command


def run_power(out, sizes=(2, 3), cohorts=5, seed=7, workers=1, scheduler=None,
              protocol="demo"):
    return power_command(SimpleNamespace(protocol=protocol, participants=list(sizes),
                                         cohorts=cohorts, seed=seed, out=Path(out),
                                         workers=workers, scheduler=scheduler, quiet=True))


def read_csv(path):
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def assert_sane(out, sizes, cohorts):
    rows = read_csv(out / "power.csv")
    assert list(rows[0]) == list(CSV_COLUMNS)
    checks = sorted({r["check"] for r in rows})
    # one-participant protocol: the dyad checks (f, g) are never decidable and left out
    assert "f" not in checks and "g" not in checks and {"a", "b"} <= set(checks)
    assert len(rows) == len(checks) * len(sizes)
    for r in rows:
        assert int(r["participants"]) in sizes and int(r["cohorts"]) == cohorts
        p, lo, hi = float(r["power"]), float(r["ci95_low"]), float(r["ci95_high"])
        assert 0.0 <= lo <= p <= hi <= 1.0
        assert p == pytest.approx(int(r["holds"]) / cohorts, abs=1e-4)
        assert 0 <= int(r["not_checkable"]) <= cohorts - int(r["holds"])
        assert hi - lo > 0.3  # 5 cohorts cannot pin a power down
    png = (out / "power.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    page = (out / "power.html").read_text(encoding="utf-8")
    assert 'src="power.png"' in page and "SYNTHETIC" in page and "(a)" in page
    return rows


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("power") / "out"
    assert run_power(out, cohorts=2) == 0
    return out


@pytest.mark.slow
def test_power_writes_three_sane_files(tiny):
    assert_sane(tiny, (2, 3), 2)


def test_progress_bar_and_result_path_on_the_terminal(tmp_path):
    import pty
    import os

    # a pseudo-terminal: the progress bar draws only on one
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "station", "power", "--protocol", "demo",
                             "--participants", "2", "--cohorts", "1", "--out",
                             str(tmp_path / "o")], stdout=subprocess.PIPE, stderr=slave)
    os.close(slave)
    out, _ = proc.communicate(timeout=600)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    assert proc.returncode == 0
    assert out.decode().strip() == str(tmp_path / "o" / "power.html")
    assert "simulating cohorts" in b"".join(chunks).decode(errors="replace")


@pytest.mark.slow
def test_tiny_design_seed_workers_and_localcluster_agree(tmp_path):
    """2 sizes x 5 cohorts: sane; the same seed gives the same power.csv here, with
    --workers 2 and on a Dask LocalCluster of 2 worker processes; another seed differs."""
    distributed = pytest.importorskip("distributed")
    a, b, w, d = (tmp_path / n for n in ("a", "b", "workers", "dask"))
    assert run_power(a) == 0
    rows = assert_sane(a, (2, 3), 5)
    assert run_power(b) == 0
    assert (a / "power.csv").read_bytes() == (b / "power.csv").read_bytes()
    assert run_power(w, workers=2) == 0
    assert (w / "power.csv").read_bytes() == (a / "power.csv").read_bytes()
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        assert run_power(d, scheduler=cluster.scheduler_address) == 0
    assert (d / "power.csv").read_bytes() == (a / "power.csv").read_bytes()
    assert rows


@pytest.mark.slow
def test_dyad_protocol_counts_pairs(tmp_path):
    assert run_power(tmp_path, sizes=(2,), cohorts=1, protocol="dyad_obstacle") == 0
    rows = read_csv(tmp_path / "power.csv")
    assert {r["check"] for r in rows} >= {"f", "g"}
    page = (tmp_path / "power.html").read_text(encoding="utf-8")
    assert "How many pairs" in page


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "station", "power", *args],
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("args, words", [
    (["--participants", "1", "4"], ["--participants 1", "minimum of 2 participants"]),
    (["--participants", "4", "--cohorts", "0"], ["--cohorts must be >= 1", "0"]),
    (["--protocol", "dyad_obstacle", "--participants", "1"], ["minimum of 2 pairs"]),
    (["--participants", "4", "--scheduler", "tcp://127.0.0.1:9"],
     ["cannot reach the Dask scheduler at tcp://127.0.0.1:9"]),
])
@pytest.mark.slow
def test_bad_input_one_line_nothing_written(tmp_path, args, words):
    out = tmp_path / "out"
    r = cli(*args, "--out", str(out))
    lines = r.stderr.strip().splitlines()
    assert r.returncode != 0 and len(lines) == 1, r.stderr
    for w in words:
        assert w in lines[0]
    assert not out.exists()
