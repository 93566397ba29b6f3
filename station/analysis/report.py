"""``station report DB [DB ...] --out DIR``: the pooled study report.

Reads the databases read-only (:mod:`~station.analysis.load`), computes the report
(:mod:`~station.analysis.results`) and writes into DIR:

- ``report.html``: self-contained (every figure embedded as a base64 PNG), opens offline;
- the figures as PNG (:data:`FIGURES`) and every table as CSV (:data:`TABLES`).

Missing data (an unfinished session, a missing TLX, only one block) never stops the
report: the sections say what is missing and the checks say what cannot be checked.
Progress goes to stderr, one line per step; the path of the HTML file to stdout.
"""

from __future__ import annotations

import csv
import os
import sys
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from pathlib import Path

from station.analysis import figures as fg
from station.analysis.checks import CHECK_COLUMNS
from station.analysis.dyad import ROLE_COLUMNS
from station.analysis import html as h
from station.analysis.errors import ReportError
from station.analysis.html_sections import people_text, sections
from station.analysis.load import load_pooled
from station.analysis.provenance import ROBOT_MODEL_COLUMNS
from station.analysis.results import Results, analyse
from station.analysis.selection import select_sessions
from station.store.private import create_private_file, make_private_dir
from station.vocabulary import BlockKind, TrialOutcome

FIGURES = {"ip": "ip.png", "collisions": "collisions_by_distance.png", "tlx": "tlx.png",
           "tlx_units": "tlx_participants.png", "fitts": "fitts_regression.png",
           "paths": "paths.png", "dyad_paths": "dyad_paths.png"}
TABLES = {"ip": "ip_per_participant.csv", "ip_summary": "ip_summary.csv",
          "collisions": "collisions_table.csv", "collisions_by_distance": "collisions_by_distance.csv",
          "tlx": "tlx_forms.csv", "tlx_summary": "tlx_summary.csv",
          "regression": "fitts_regression.csv", "fits": "fits.csv", "quality": "data_quality.csv",
          "checks": "checks.csv", "recovery": "recovery.csv",
          "held_out": "recovery_held_out.csv", "dyad_roles": "dyad_roles.csv",
          "dyad_pairs": "dyad_pairs.csv", "dyad_trials": "dyad_trials.csv",
          "robot_models": "robot_models.csv"}
#: The sessions the report left out and why (written next to :data:`TABLES`).
LEFT_OUT_TABLE = "sessions_left_out.csv"
LEFT_OUT_COLUMNS = ("unit", "station", "session_id", "status", "purpose", "synthetic", "why")


def _stderr(message: str) -> None:
    print(f"report: {message}", file=sys.stderr, flush=True)


def report_command(dbs: list[Path], out: Path, *, quiet: bool = False,
                   recovery_folds: int = 5, include: Collection[str] = ()) -> int:
    """Entry point of ``station report``: write the report of ``dbs`` into ``out``
    (``include``: reasons to leave a session out that are taken back, see
    :mod:`station.analysis.selection`)."""
    build_report(dbs, out, progress=(lambda _: None) if quiet else _stderr,
                 recovery_folds=recovery_folds, include=include)
    print(Path(out) / "report.html")
    return 0


def build_report(dbs: Sequence[Path], out: Path,
                 progress: Callable[[str], None] = _stderr, recovery_folds: int = 5,
                 include: Collection[str] = ()) -> Results:
    """Load, select (completed study sessions not excluded, plus what ``include`` takes
    back), analyse and write the report; return the computed :class:`Results`."""
    out = Path(out)
    _prepare(out)
    t0 = time.perf_counter()
    progress(f"loading {len(dbs)} database(s)")
    pooled = select_sessions(load_pooled([Path(d) for d in dbs]), include)
    if pooled.left_out:
        progress(f"{len(pooled.left_out)} session(s) left out (see sessions_left_out.csv)")
    write_left_out(out / LEFT_OUT_TABLE, pooled.left_out)
    progress(f"{len(pooled.sessions)} sessions, {len(pooled.trials)} trials; computing")
    results = analyse(pooled, progress, recovery_folds)
    progress("writing tables")
    write_tables(results, out)
    progress("drawing figures")
    figs = draw_figures(results, out)
    _private(out / "report.html").write_text(render_html(results, figs, [Path(d) for d in dbs]),
                                             encoding="utf-8")
    progress(f"done in {time.perf_counter() - t0:.1f} s: {out / 'report.html'}")
    return results


def _prepare(out: Path) -> None:
    """Create the output directory (or refuse a file or an unwritable place)."""
    if out.exists() and not out.is_dir():
        raise ReportError(f"--out {out} exists and is not a directory")
    try:
        make_private_dir(out)  # the report names participants: owner-only when created
    except OSError as err:
        raise ReportError(f"cannot create {out}: {err.strerror}") from err
    if not os.access(out, os.W_OK):
        raise ReportError(f"{out} is not writable")


def _private(path: Path) -> Path:
    """``path``, created owner-only before it is written: like the folder and the exports,
    every file of the report names participants (the mode does not follow the umask)."""
    create_private_file(path)
    return path


def write_csv(path: Path, rows: Sequence[Mapping], columns: Sequence[str] = ()) -> Path:
    """Rows (dicts) as CSV; columns are ``columns`` (the header even without rows), else
    the union of the keys in first-seen order."""
    cols = list(columns) or list(dict.fromkeys(k for r in rows for k in r))
    with _private(path).open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    return path


def write_left_out(path: Path, rows: Sequence[Mapping]) -> Path:
    """The sessions left out, as CSV (the header even when none was left out)."""
    with _private(path).open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=LEFT_OUT_COLUMNS)
        w.writeheader()
        w.writerows(rows)
    return path


def write_tables(r: Results, out: Path) -> None:
    """Every table of the report as CSV in ``out`` (names in :data:`TABLES`)."""
    tables = {
        "ip": r.ip_rows, "ip_summary": r.ip_summary, "collisions": r.collision_layout,
        "collisions_by_distance": r.collisions_by_distance, "tlx": r.tlx_rows,
        "tlx_summary": r.tlx_summary, "regression": r.regressions, "fits": r.fits,
        "quality": r.quality, "recovery": r.recovery, "held_out": r.held_out,
        "checks": [c.row() for c in r.checks],
        "dyad_pairs": r.dyad_pairs, "dyad_trials": r.dyad_trials,
    }
    for name, rows in tables.items():
        write_csv(out / TABLES[name], rows, CHECK_COLUMNS if name == "checks" else ())
    write_csv(out / TABLES["dyad_roles"], r.dyad_roles, ROLE_COLUMNS)
    write_csv(out / TABLES["robot_models"], r.robot_models, ROBOT_MODEL_COLUMNS)


def _counts(r: Results) -> dict[str, int]:
    """How much data went in: units, sessions, trials, forms, files."""
    p = r.pooled
    return {"units": len(p.units), "sessions": len(p.sessions), "trials": len(p.trials),
            "ip_trials": sum(x["n_trials"] for x in r.ip_rows),
            "forms": len(r.tlx_rows), "raters": len({x["rater"] for x in r.tlx_rows}),
            "counted": sum(n for _, n in r.collision_counts.values()),
            "files": len(p.sources)}


def figure_notes(r: Results) -> dict[str, str]:
    """The 'which data went in' footer of every figure."""
    c = _counts(r)
    n = h.count
    base = (f"{people_text(r.pooled)}, {n(c['sessions'], 'session')} from "
            f"{n(c['files'], 'database')}")
    ip = f"{base}; {c['ip_trials']} successful trials with MT (of {n(c['trials'], 'trial')})"
    path_trials = sum(p.n_trials for p in r.paths)
    models = len({u for p in r.paths for u in p.model})
    forms = f"{n(c['raters'], 'rater')}, {n(c['forms'], 'TLX form')}"
    coupled = sum(p.n_trials for pr in r.pairs for p in pr.paths)
    fitted = sum(1 for pr in r.pairs if pr.fit)
    return {
        "ip": ip + "; IP = ID/MT per trial, mean per participant; bars: mean ± SD over "
              "participants; left MT from target onset, right from movement onset (MT - RT)",
        "collisions": f"{base}; {c['counted']} trials counted (success, collision, timeout; "
                      "aborted trials are repeated and not counted)",
        "tlx": f"{forms}; {base}",
        "tlx_units": f"{forms}; {base}; weighted = sum(w r)/15",
        "fitts": ip + "; lines: least squares MT = a + b ID",
        "paths": f"{base}; {path_trials} successful individual trials with an obstacle"
                 + paths_left_out(r) + "; model: "
                 f"{n(models, 'fitted session')} (noise-free rollout from rest); positions in cm",
        "dyad_paths": f"{base}; {coupled} successful coupled trials (set 2, with obstacles); "
                      "model: the OA model fitted to each pair's coupled trials "
                      f"({n(fitted, 'pair')} fitted; noise-free rollout from rest); positions "
                      "in cm",
    }


def paths_left_out(r: Results) -> str:
    """The successful individual trials the path figure does not draw because they had no
    obstacle (a dyad's set 1): ' (N without an obstacle not drawn)', or ''."""
    n = sum(1 for t in r.pooled.trials if t["kind"] == BlockKind.INDIVIDUAL
            and t["outcome"] == TrialOutcome.SUCCESS and not t["has_obstacle"])
    return f" ({n} without an obstacle not drawn)" if n else ""


def draw_figures(r: Results, out: Path) -> dict[str, Path]:
    """Every figure of the report as PNG in ``out`` (names in :data:`FIGURES`)."""
    notes, syn, labels = figure_notes(r), r.synthetic_label, r.kind_labels
    path = {k: _private(out / name) for k, name in FIGURES.items()}  # every figure is drawn
    return {
        "ip": fg.ip_figure(r.ip_rows, r.ip_summary, path["ip"], notes["ip"], syn,
                           labels=labels),
        "collisions": fg.collisions_figure(r.collisions_by_distance, path["collisions"],
                                           notes["collisions"], syn, labels=labels),
        "tlx": fg.tlx_figure(r.tlx_summary, path["tlx"], notes["tlx"], syn, labels=labels),
        "tlx_units": fg.tlx_units_figure(r.tlx_rows, path["tlx_units"],
                                         notes["tlx_units"], syn, labels=labels),
        "fitts": fg.fitts_figure(r.fitts_points, r.regressions, path["fitts"],
                                 notes["fitts"], syn, r.fitts_points_movement_onset,
                                 labels=labels),
        "paths": fg.paths_figure(r.paths, path["paths"], notes["paths"], syn),
        "dyad_paths": fg.dyad_paths_figure(r.pairs, path["dyad_paths"],
                                           notes["dyad_paths"], syn),
    }


def render_html(r: Results, figs: Mapping[str, Path], dbs: Sequence[Path]) -> str:
    """The report page (see :mod:`station.analysis.html_sections` for the sections)."""
    title = "Obstacle-avoidance HRC study: report"
    return h.page(title, sections(r, figs, dbs, figure_notes(r), TABLES), r.synthetic_label)
