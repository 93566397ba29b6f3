"""``station bench [names...] [--quick] [--out DIR]``: run the benchmarks of a source checkout.

The benchmarks and their runner are not part of the package: they live in the checkout's
``bench/`` folder (``python -m bench`` there, see ``bench/run.py``). This command finds
that folder - next to the imported ``station`` package, else in the working directory or
one of its parents - and runs the runner there in a child process with this interpreter
(``python -m bench`` in the checkout's root, so the checkout's ``station`` is the one
measured); its exit code is the command's. Without a checkout it says so in one line.
The table goes to ``DIR/latest.md``: by default a folder outside the checkout (the
runner's ``default_out_dir``, printed at the end), so a run never changes the source
tree; ``--out bench/results`` when the run is to be committed.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from station.errors import StationError

#: The checkout's ``bench/`` folder to use; None: look for one (:func:`find_bench_dir`).
BENCH_DIR: Path | None = None
_RUNNER = "run.py"


def find_bench_dir(cwd: Path | None = None) -> Path | None:
    """The ``bench/`` folder of a source checkout: next to the ``station`` package first
    (the checkout this code runs from), then in ``cwd`` or above; None if there is none."""
    package_root = Path(__file__).resolve().parent.parent
    here = Path.cwd() if cwd is None else cwd
    for root in (package_root, here, *here.parents):
        if (root / "bench" / _RUNNER).is_file():
            return root / "bench"
    return None


def bench_command(names: list[str], quick: bool, out: Path | None = None) -> int:
    """Run ``python -m bench`` in the checkout found; its exit code. ``out`` (relative to
    the working directory the command was given in) is passed on as an absolute path,
    since the runner runs in the checkout's root."""
    bench_dir = BENCH_DIR if BENCH_DIR is not None else find_bench_dir()
    if bench_dir is None or not (bench_dir / _RUNNER).is_file():
        where = bench_dir if bench_dir is not None else Path.cwd()
        raise StationError(f"no benchmarks at {where}: `station bench` runs the bench/ "
                           "folder of a source checkout (run it inside one)")
    env = dict(os.environ, STATION_BENCH_PROG="station bench")
    argv = [sys.executable, "-m", "bench", *names] + (["--quick"] if quick else [])
    if out is not None:
        argv += ["--out", str(Path(out).absolute())]
    return subprocess.run(argv, cwd=bench_dir.parent, env=env).returncode
