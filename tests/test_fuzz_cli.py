"""Fuzzing the command line: random argv never gives a traceback, errors are one line.

``station.cli.main`` runs in-process on a few hundred seeded random argument vectors built
from the real commands and options mixed with odd values (negative, huge, non-numeric and
empty numbers; paths that do not exist, are directories, junk files, /dev/null, too long,
with newlines). For each: the exit code is an int; a failing command writes exactly one
``station: error: ...`` line to stderr (it may follow progress lines) and no traceback.

Commands that would run for long once their arguments are accepted are stopped right
there: ``serve`` at the point where it would start the station (its controller), the
``simulate`` session loop at the first session, and ``bench`` looks for benchmarks in an
empty directory (so it never overwrites ``bench/results``). Reaching those points counts
as "arguments accepted". A handful of cases also run as real subprocesses.
"""

from __future__ import annotations

import random
import subprocess
import sys
from pathlib import Path

import pytest

from station import bench as bench_module
from station.cli import main
from station.session import controller as session_controller
from station.session import simulate
from station.store import Store
from store_fixtures import populate

ROOT = Path(__file__).resolve().parents[1]


class _Reached(Exception):
    """Raised where a long-running command would start its real work."""


class _NoController:
    def __init__(self, *args, **kwargs):
        pass

    def start(self):
        raise _Reached("serve")


def _no_session(*args, **kwargs):
    raise _Reached("simulate")


@pytest.fixture
def sandbox(tmp_path, monkeypatch):
    """A working directory with good and bad inputs; long commands stubbed (see module doc)."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(session_controller, "StationController", _NoController)
    monkeypatch.setattr(simulate, "run_session", _no_session)
    empty = tmp_path / "no_benchmarks"
    empty.mkdir()
    monkeypatch.setattr(bench_module, "BENCH_DIR", empty)
    with Store.open(tmp_path / "good.db") as store:
        populate(store, trials_per_block=1, samples_per_trial=5)
    (tmp_path / "junk.db").write_bytes(b"this is not sqlite" * 50)
    (tmp_path / "half.db").write_bytes((tmp_path / "good.db").read_bytes()[:3000])
    (tmp_path / "adir").mkdir()
    (tmp_path / "proto.toml").write_text((ROOT / "protocols" / "demo.toml").read_text())
    (tmp_path / "bad.toml").write_text("name = [\n")
    return tmp_path


PATHS = ["good.db", "junk.db", "half.db", "adir", "missing.db", "nodir/x.db", "/dev/null", "",
         ".", "..", "x" * 300, "new\nline.db", "ünï.db", "-", "--", "proto.toml", "bad.toml",
         "/proc/version", "adir/", "out", "out/deeper"]
NUMBERS = ["0", "1", "-1", "65535", "65536", "99999999999999999999", "1e3", "nan", "abc", "",
           " 5", "0x10", "3.5", "-0", "8080", "10001"]
VALUES = PATHS + NUMBERS + ["demo", "hrc_obstacle", "dyad_obstacle", "nope", "csv", "jsonl",
                            "parquet", "xml", "127.0.0.1", "::1", "localhost", "0.0.0.0",
                            "999.1.1.1", "8.8.8.8", "check", "list", "sim_speed"]
COMMANDS = {
    "serve": ["--db", "--protocol", "--host", "--port", "--udp-port"],
    "simulate": ["--protocol", "--participants", "--seed", "--db", "--resume", "--quiet"],
    "export": ["--out", "--format", "--anonymize", "--keep-dates"],
    "report": ["--out", "--quiet"],
    "protocol": [],
    "bench": ["--quick"],
}
FLAGS = {"--resume", "--quiet", "--anonymize", "--keep-dates", "--quick", "--help", "-h"}


def _argv(rng: random.Random) -> list[str]:
    if rng.random() < 0.05:
        return [rng.choice(VALUES + ["--version", "-x", "servee", "EXPORT"])
                for _ in range(rng.randint(0, 3))]
    command = rng.choice(list(COMMANDS))
    argv = [command]
    if command == "protocol":
        argv.append(rng.choice(["check", "list", "show", ""]))
    if command in ("export", "report") or (command == "protocol" and argv[1] == "check"):
        for _ in range(rng.choice([0, 1, 1, 1, 2])):
            argv.append(rng.choice(PATHS if command != "report" else
                                   [p for p in PATHS if p != "good.db"]))
    options = COMMANDS[command] + ["--help", "--bogus"]
    for _ in range(rng.randint(0, 5)):
        opt = rng.choice(options) if rng.random() < 0.97 else "-h"
        argv.append(opt)
        if opt not in FLAGS and rng.random() < 0.9:
            argv.append(rng.choice(PATHS if opt in ("--db", "--out") else
                                   NUMBERS if opt in ("--port", "--udp-port", "--participants",
                                                      "--seed") else VALUES))
    if command == "report":  # a report of a good database is slow; those are tested elsewhere
        argv = [a for a in argv if a != "good.db"]
    if command == "serve" and "--udp-port" not in argv:
        # serve binds the device port at start-up: the default one (9870) may be held by a
        # station running on this machine, which is an error of its own (test_serve_device)
        argv += ["--udp-port", "0"]
    return argv


def _check(argv, code, out: str, err: str) -> None:
    assert isinstance(code, int), (argv, code)
    assert "Traceback" not in err and "Traceback" not in out, (argv, err)
    if code != 0:
        errors = [line for line in err.splitlines() if line.startswith("station: error:")]
        assert len(errors) == 1, (argv, err)
        assert err.rstrip("\n").splitlines()[-1] == errors[0], (argv, err)


def test_random_argv_in_process(sandbox, capsys):
    rng = random.Random(2024)
    seen = {"ok": 0, "error": 0, "reached": 0}
    for _ in range(400):
        argv = _argv(rng)
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
            code = exc.code
        except _Reached:
            seen["reached"] += 1
            capsys.readouterr()
            continue
        captured = capsys.readouterr()
        _check(argv, code, captured.out, captured.err)
        seen["ok" if code == 0 else "error"] += 1
    # the generator reaches every kind of outcome, so the checks above were exercised
    assert seen["error"] > 200 and seen["ok"] > 10 and seen["reached"] > 3, seen


@pytest.mark.parametrize("argv", [
    ["serve", "--host", "999.1.1.1", "--db", "s.db"],
    ["serve", "--host", "8.8.8.8", "--db", "s.db"],
    ["serve", "--db", "adir"],
    ["simulate", "--db", "s.db", "--seed", "-1"],
    ["simulate", "--db", "s.db", "--participants", "99999999999999"],
    ["export", "half.db", "--out", "o"],
    ["report", "junk.db", "--out", "o"],
    ["protocol", "check", "x" * 300],
    ["bogus"],
])
@pytest.mark.slow
def test_as_subprocesses(sandbox, argv):
    r = subprocess.run([sys.executable, "-m", "station", *argv], capture_output=True, text=True,
                       cwd=sandbox, timeout=60, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin"})
    assert r.returncode not in (0, None), r
    _check(argv, r.returncode, r.stdout, r.stderr)
    assert not (sandbox / "s.db").exists() or argv[0] == "simulate" and "--seed" not in argv
