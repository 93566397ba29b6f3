"""``station export``: every table to CSV, JSON Lines or Parquet, plus a data dictionary.

The export holds participant data: the folder it creates is owner-only (0700) and every
file it writes is owner-only (0600), whatever the umask (:mod:`station.store.private`).

The export reads one consistent snapshot: all tables are read inside a single read
transaction of a read-only connection. In WAL mode that neither blocks nor is blocked by a
process that is recording at the same time, and rows committed after the export started
are not in it. Rows are streamed in chunks in rowid order (id order; samples in time order per trial),
so a multi-million-row ``samples`` table never sits in memory.
"""

from __future__ import annotations

import csv
import os
import sqlite3
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from station.errors import StoreError
from station.store.anonymize import DROPPED_COLUMNS, DROPPED_TABLES, Anonymizer, treatment
from station.store.db import Store
from station.store.dictionary import Column, columns_of, render_markdown
from station.store.errors import translate_sqlite_errors
from station.store.formats import EXTENSIONS, WriterFactory, writer_factory
from station.store.private import create_private_file, make_private_dir
from station.store.progress import ProgressBar
from station.store.schema import TABLES

#: ``progress(table, rows_done, rows_total)``
Progress = Callable[[str, int, int], None]

CHUNK_ROWS = 50_000


def export_database(
    db_path: str | Path,
    out_dir: str | Path,
    fmt: str = "csv",
    anonymize: bool = False,
    progress: Progress | None = None,
    keep_dates: bool = False,
) -> dict[str, int]:
    """Export every table of the database at ``db_path`` into ``out_dir``; rows per table.

    Writes ``<table>.<fmt>`` for each table of the schema, ``data_dictionary.csv`` and
    ``data_dictionary.md`` and a ``README.txt`` saying what the export is. With
    ``anonymize``, codes become P001... in a random order, times seconds since the
    session's start (``keep_dates``: as stored), lab free text and whatever links the
    export to its file are left out (see :mod:`station.store.anonymize`). Each file
    appears complete or not at all (written under a temporary name, then renamed).
    """
    if keep_dates and not anonymize:
        raise StoreError("--keep-dates only applies to an anonymized export (--anonymize); "
                         "a plain export keeps every date anyway")
    make_writer = writer_factory(fmt)
    excluded = DROPPED_COLUMNS if anonymize else frozenset()
    counts: dict[str, int] = {}
    exported: dict[str, list[Column]] = {}  # the anonymized columns (types of times changed)
    with Store.open(db_path, create=False, readonly=True) as store:
        out = _prepare_out_dir(Path(out_dir))
        try:
            with translate_sqlite_errors("exporting", str(db_path)), \
                    store._read_snapshot("exporting") as conn:  # noqa: SLF001 (same room)
                anonymizer = Anonymizer.from_connection(conn, keep_dates=keep_dates) \
                    if anonymize else None
                for table in TABLES:
                    if anonymize and table in DROPPED_TABLES:
                        excluded = excluded | {(table, c.name) for c in columns_of(table)}
                        continue
                    # the columns this file has (a file of an older schema lacks later ones)
                    present = {r[1] for r in conn.execute(f"PRAGMA table_info({table})")}
                    if not present:  # a table added by a later schema than the file's
                        excluded = excluded | {(table, c.name) for c in columns_of(table)}
                        continue
                    missing = {(table, c.name) for c in columns_of(table)
                               if c.name not in present}
                    excluded = excluded | missing
                    columns = [c for c in columns_of(table) if (table, c.name) not in excluded]
                    if anonymizer is not None:
                        columns = anonymizer.export_columns(table, columns)
                        exported[table] = columns
                    target = out / f"{table}.{EXTENSIONS[fmt]}"
                    counts[table] = _export_table(conn, table, columns, target, make_writer,
                                                  anonymizer, progress)
            _write_dictionary(out, excluded, exported if anonymize else None, keep_dates)
            _write_readme(out, fmt, anonymize, keep_dates, counts)
        except OSError as err:
            raise StoreError(f"cannot write the export into {out}: {err.strerror or err}") from err
    return counts


def _prepare_out_dir(out: Path) -> Path:
    if out.exists() and not out.is_dir():
        raise StoreError(f"export target {out} exists and is not a directory")
    try:
        make_private_dir(out)  # owner-only when the export creates it
    except OSError as err:
        raise StoreError(f"cannot create the export directory {out}: {err.strerror}") from err
    if not os.access(out, os.W_OK):
        raise StoreError(f"the export directory {out} is not writable")
    return out


def _export_table(
    conn: sqlite3.Connection, table: str, columns: list[Column], target: Path,
    make_writer: WriterFactory, anonymizer: Anonymizer | None, progress: Progress | None,
) -> int:
    names = [c.name for c in columns]
    total = conn.execute(f"SELECT count(*) FROM {table}").fetchone()[0]
    json_names = {c.name for c in columns if c.unit == "JSON"}
    transform = anonymizer.row_transform(table, names, json_names) if anonymizer else None
    if anonymizer is None:
        cursor = conn.execute(f"SELECT {', '.join(names)} FROM {table} ORDER BY rowid")
        chunks = iter(lambda: cursor.fetchmany(CHUNK_ROWS), [])
    else:
        chunks = _anonymized_chunks(conn, table, names, anonymizer)
    partial = target.with_name(target.name + ".partial")
    create_private_file(partial)  # owner-only before any row is written
    writer = make_writer(partial, columns)
    done = 0
    try:
        for rows in chunks:
            if transform is not None:
                rows = [transform(r) for r in rows]
            writer.write(rows)
            done += len(rows)
            if progress is not None:
                progress(table, done, total)
        writer.close()
    except BaseException:
        writer.close()
        partial.unlink(missing_ok=True)
        raise
    os.replace(partial, target)
    if progress is not None and total == 0:
        progress(table, 0, 0)
    return done


def _anonymized_chunks(conn: sqlite3.Connection, table: str, names: list[str],
                       anonymizer: Anonymizer) -> Iterator[list[Any]]:
    """The rows of ``table`` in the anonymized export's order (and only those it keeps).

    Every table but ``samples`` is small enough to sort in memory; ``samples`` is read
    trial by trial (its index on trial_id) in the trials' new order."""
    select = f"SELECT {', '.join(names)} FROM {table}"
    if table == "samples":
        trials = anonymizer.id_maps.get("trials", {})
        for trial_id in sorted(trials, key=lambda old: trials[old]):
            cursor = conn.execute(f"{select} WHERE trial_id = ? ORDER BY rowid", (trial_id,))
            while rows := cursor.fetchmany(CHUNK_ROWS):
                yield rows
        return
    rows = conn.execute(f"{select} ORDER BY rowid").fetchall()
    keep = anonymizer.keeps_row(table, names)
    if keep is not None:
        rows = [r for r in rows if keep(r)]
    order = anonymizer.row_order(table, names)
    if order is not None:
        rows.sort(key=order)
    for i in range(0, len(rows), CHUNK_ROWS):
        yield rows[i:i + CHUNK_ROWS]


def _write_dictionary(out: Path, excluded: frozenset[tuple[str, str]],
                      exported: dict[str, list[Column]] | None = None,
                      keep_dates: bool = False) -> None:
    """``exported``: an anonymized export's columns per table (their types as written);
    the dictionary then says per column what the anonymization did."""
    # a table none of whose columns is exported is not documented either
    tables = [t for t in TABLES if any((t, c.name) not in excluded for c in columns_of(t))]
    if exported is not None:
        tables = [t for t in tables if t in exported]
        rows = [c for t in tables for c in exported[t]]
    else:
        rows = [c for t in tables for c in columns_of(t) if (c.table, c.name) not in excluded]
    partial = out / "data_dictionary.csv.partial"
    create_private_file(partial)
    with partial.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        if exported is None:
            writer.writerow(["table", "column", "type", "unit", "meaning"])
            writer.writerows([c.table, c.name, c.type, c.unit, c.meaning] for c in rows)
        else:
            writer.writerow(["table", "column", "type", "unit", "meaning", "anonymized"])
            writer.writerows([c.table, c.name, c.type, c.unit, c.meaning,
                              treatment(c.table, c.name, _unit_of(c), keep_dates=keep_dates)]
                             for c in rows)
    os.replace(partial, out / "data_dictionary.csv")
    text = "# Data dictionary\n\n" + render_markdown(
        tables, exclude=excluded, anonymized=exported is not None, keep_dates=keep_dates,
        columns=exported)
    partial_md = out / "data_dictionary.md.partial"
    create_private_file(partial_md)
    partial_md.write_text(text, encoding="utf-8")
    os.replace(partial_md, out / "data_dictionary.md")


def _unit_of(column: Column) -> str:
    """The stored unit of a column (an anonymized time column's is rewritten)."""
    return next((c.unit for c in columns_of(column.table) if c.name == column.name),
                column.unit)


README = """\
Export of a station database ({fmt}): one file per table, data_dictionary.csv and
data_dictionary.md (type, unit and meaning of every column{anon_dictionary}).

{what}
"""
README_PLAIN = """\
This export is NOT anonymized: it holds the participant codes, every time stamp, the
consent and protocol texts, the lab's notes and the station_id. Keep it as safe as the
database itself (the files are owner-only)."""
README_ANON = """\
This export is anonymized (station export --anonymize): participant codes are P001,
P002, ... in a random order drawn for this export and stored nowhere, and every id is
renumbered in that order; free text typed by the lab (exclusion reasons, notes) reads
[removed]; consent and protocol texts, session seeds, the station_id, host names,
addresses and file paths are left out; station-level events (no session) are left out.
{dates}"""
DATES_RELATIVE = """\
Times are seconds since the start of each row's session: no calendar date or time of day
is in this export."""
DATES_KEPT = """\
DATES ARE KEPT (--keep-dates): every time stamp is the calendar date and time as stored,
for the lab's own use. Dates and times of day can identify a participant together with a
booking calendar: do not share this export outside the lab."""


def _write_readme(out: Path, fmt: str, anonymize: bool, keep_dates: bool,
                  counts: dict[str, int]) -> None:
    what = README_ANON.format(dates=DATES_KEPT if keep_dates else DATES_RELATIVE) \
        if anonymize else README_PLAIN
    rows = "\n".join(f"  {t}: {n} rows" for t, n in counts.items())
    text = README.format(fmt=fmt, what=what, anon_dictionary=(
        ", and what the anonymization did to it" if anonymize else "")) + "\n" + rows + "\n"
    partial = out / "README.txt.partial"
    create_private_file(partial)
    partial.write_text(text, encoding="utf-8")
    os.replace(partial, out / "README.txt")


def export_command(db: Path, out: Path, fmt: str, anonymize: bool,
                   keep_dates: bool = False) -> int:
    """CLI entry of ``station export DB --out DIR --format F [--anonymize [--keep-dates]]``;
    exit code 0.

    Shows a progress bar on stderr and prints the rows per table and the output directory.
    """
    bar = ProgressBar(sys.stderr)
    try:
        counts = export_database(db, out, fmt, anonymize, progress=bar, keep_dates=keep_dates)
    finally:
        bar.finish()
    width = max(len(t) for t in counts)
    for table, n in counts.items():
        print(f"{table:<{width}}  {n:>10}")
    label = (f"{fmt}, anonymized" + (", dates kept" if keep_dates else "")) if anonymize else fmt
    print(f"exported {sum(counts.values())} rows of {len(counts)} tables ({label}) to {out}")
    return 0
