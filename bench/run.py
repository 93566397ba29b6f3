"""The benchmark runner: ``python -m bench [names...] [--quick] [--out DIR]`` from a source
checkout (or ``python bench/run.py ...``; ``station bench`` runs this too, when it finds a checkout).
It prints a Markdown table and saves it.

The benchmarks are the files ``bench/bench_*.py`` next to this one, imported by name (this
folder is put on ``sys.path``, so they share ``bench/_common.py``). A file contributes
either

* ``BENCHMARKS``: a dict name -> ``fn(quick: bool) -> rows`` (e.g. ``bench/bench_model.py``:
  ``sim_speed``, ``runner_lateness``, ``fit_time``), or
* ``run(quick: bool) -> rows``: one benchmark named after the file without ``bench_``
  (``bench/bench_store.py`` -> ``store``).

A row is ``{"benchmark", "value", "unit", "target", "note"}`` (missing keys are blank).
Targets of the form ``>= x`` / ``<= x`` / ``> x`` / ``< x`` are checked into the ``met``
column. The table is printed and written to ``DIR/latest.md`` with the date, host, CPU
model and command; ``DIR`` is :func:`default_out_dir` (the user's cache, outside the
checkout, so a run never changes the source tree) unless ``--out DIR`` is given
(``--out bench/results`` for a run that is to be committed); an unusable ``DIR`` is one
``bench: error:`` line and exit code 2 before anything runs. A benchmark that raises gives
one ``failed`` row and the command exits 1; missed targets are reported, not turned into
a failing exit code; an unknown benchmark name is one ``bench: error:`` line and exit
code 2.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import importlib
import os
import platform
import re
import sys
import time
import traceback
from pathlib import Path
from typing import Callable

BENCH_DIR = Path(__file__).resolve().parent
COLUMNS = ("benchmark", "value", "unit", "target", "met", "note")

BenchFn = Callable[[bool], list]


def _failing(message: str) -> BenchFn:
    def fn(quick: bool) -> list:
        raise RuntimeError(message)
    return fn


def load_registry(bench_dir: Path = BENCH_DIR) -> dict[str, BenchFn]:
    """Name -> benchmark function, from ``bench_dir/bench_*.py`` in file-name order.

    A file that cannot be imported registers one benchmark (named after it) that fails
    with the import error, so the other benchmarks still run.
    """
    registry: dict[str, BenchFn] = {}
    if str(bench_dir) not in sys.path:  # the files share helpers (bench/_common.py)
        sys.path.insert(0, str(bench_dir))
    for path in sorted(bench_dir.glob("bench_*.py")):
        stem = path.stem.removeprefix("bench_")
        try:
            module = importlib.import_module(path.stem)
        except Exception as err:  # another file's bug must not hide the other benchmarks
            registry[stem] = _failing(f"cannot load {path.name}: {type(err).__name__}: {err}")
            continue
        table = getattr(module, "BENCHMARKS", None)
        if isinstance(table, dict):
            registry.update(table)
        elif callable(getattr(module, "run", None)):
            registry[stem] = module.run
    return registry


def _fmt(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool) or isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if value != value or value in (float("inf"), float("-inf")):
            return str(value)
        return f"{value:.4g}" if abs(value) < 1e5 else f"{value:,.0f}"
    return str(value)


_TARGET = re.compile(r"^\s*(>=|<=|>|<)\s*([-+]?[0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)")


def target_met(value, target) -> str:
    """``yes``/``no`` for a numeric value and a target like ``>= 200``; blank otherwise."""
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not target:
        return ""
    m = _TARGET.match(str(target))
    if not m:
        return ""
    op, bound = m.group(1), float(m.group(2))
    ok = {">=": value >= bound, "<=": value <= bound, ">": value > bound,
          "<": value < bound}[op]
    return "yes" if ok else "no"


def markdown_table(rows: list[dict]) -> str:
    """The rows as a Markdown table (COLUMNS)."""
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "|".join("---" for _ in COLUMNS) + "|"]
    for r in rows:
        cells = [_fmt(r.get("benchmark")), _fmt(r.get("value")), _fmt(r.get("unit")),
                 _fmt(r.get("target")), target_met(r.get("value"), r.get("target")),
                 _fmt(r.get("note"))]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines)


def cpu_model() -> str:
    """The CPU model name from /proc/cpuinfo (``platform.processor()`` elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _header(command: str) -> str:
    import numpy

    now = _dt.datetime.now().astimezone().isoformat(timespec="seconds")
    return "\n".join([
        "# station benchmarks",
        "",
        f"- date: {now}",
        f"- host: {platform.node()}",
        f"- cpu: {cpu_model()} ({os.cpu_count()} logical CPUs)",
        f"- python: {platform.python_version()}, numpy {numpy.__version__}, "
        f"{platform.system()} {platform.release()}",
        f"- load average (1 min) at the start: {_load()}",
        f"- command: `{command}`",
    ])


def _load() -> str:
    try:
        return f"{os.getloadavg()[0]:.2f}"
    except OSError:
        return "unknown"


def default_out_dir() -> Path:
    """Where a run's table goes without ``--out``: ``$XDG_CACHE_HOME/station/bench``
    (``~/.cache/station/bench`` when the variable is unset), outside the checkout."""
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache) / "station" / "bench"


def _unusable(folder: Path) -> str:
    """Why ``folder`` cannot take the results (created if missing), or ''."""
    if folder.exists() and not folder.is_dir():
        return "exists and is not a folder"
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        return f"cannot create it ({err.strerror})"
    return "" if os.access(folder, os.W_OK) else "not writable"


def run_benchmarks(registry: dict[str, BenchFn], names: list[str], quick: bool,
                   progress=None) -> tuple[list[dict], bool]:
    """Run the named benchmarks; returns the rows and whether all of them ran.

    Whatever a benchmark prints goes to ``progress`` (stderr), so stdout carries only the
    table.
    """
    progress = sys.stderr if progress is None else progress
    rows: list[dict] = []
    ok = True
    for name in names:
        print(f"bench: {name} ...", file=progress, flush=True)
        t0 = time.perf_counter()
        try:
            with contextlib.redirect_stdout(progress):
                got = list(registry[name](quick))
        except Exception as err:
            ok = False
            detail = traceback.format_exception_only(type(err), err)[-1].strip()
            rows.append({"benchmark": name, "value": None, "unit": "", "target": "",
                         "note": f"failed: {detail}"})
            continue
        print(f"bench: {name} done in {time.perf_counter() - t0:.1f} s", file=progress,
              flush=True)
        rows.extend(got)
    return rows, ok


def main(argv: list[str] | None = None, prog: str = "python -m bench") -> int:
    """Run the selected benchmarks (default: all), print the table, save it; exit code."""
    parser = argparse.ArgumentParser(prog=prog, description="run the station's benchmarks "
                                     "and print a results table")
    parser.add_argument("names", nargs="*", help="benchmarks to run (default: all)")
    parser.add_argument("--quick", action="store_true", help="shorter runs (smoke tests)")
    parser.add_argument("--out", type=Path, metavar="DIR", default=None,
                        help=f"folder for latest.md (default: {default_out_dir()}, outside "
                             "the checkout; bench/results for a run to commit)".replace("%", "%%"))
    args = parser.parse_args(argv)
    root = BENCH_DIR.parent
    if (root / "station").is_dir() and str(root) not in sys.path:
        # run as a file (python bench/run.py): measure this checkout's station
        sys.path.insert(0, str(root))
    registry = load_registry(BENCH_DIR)
    unknown = [n for n in args.names if n not in registry]
    if unknown:
        print(f"bench: error: unknown benchmark(s): {', '.join(unknown)}; valid: "
              f"{', '.join(registry) or '(none found in ' + str(BENCH_DIR) + ')'}",
              file=sys.stderr)
        return 2
    selected = list(dict.fromkeys(args.names)) if args.names else list(registry)
    out_dir = args.out if args.out is not None else default_out_dir()
    out = out_dir / "latest.md"
    refusal = _unusable(out_dir)  # refused before the benchmarks run, not after
    if refusal:
        given = "--out" if args.out is not None else "results folder"
        print(f"bench: error: {given} {out_dir}: {refusal}", file=sys.stderr)
        return 2
    command = " ".join([prog, *args.names] + (["--quick"] if args.quick else [])
                       + ([f"--out {args.out}"] if args.out is not None else []))
    header = _header(command)
    t0 = time.perf_counter()
    rows, ok = run_benchmarks(registry, selected, args.quick)
    header += (f"\n- load average (1 min) at the end: {_load()}; "
               f"total {time.perf_counter() - t0:.0f} s")
    text = header + "\n\n" + markdown_table(rows) + "\n"
    print(markdown_table(rows))
    out.write_text(text, encoding="utf-8")
    print(f"bench: written to {out}", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(prog=os.environ.get("STATION_BENCH_PROG", "python bench/run.py")))
