"""Table writers for the export formats (CSV, JSON Lines, Parquet) and a typed CSV reader.

CSV convention: a header row of column names; NULL is an empty field. The schema forbids
empty strings in TEXT columns, so an empty field always means NULL and the reverse mapping
(:func:`read_csv`) is exact. Floats are written with ``repr`` (shortest round-trip form).
JSON columns stay JSON text in every format, as in the database.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

from station.errors import StoreError
from station.store.dictionary import Column, columns_of

EXTENSIONS = {"csv": "csv", "jsonl": "jsonl", "parquet": "parquet"}


class TableWriter(Protocol):
    """Receives the rows of one table in chunks, then is closed once."""

    def write(self, rows: Sequence[tuple[Any, ...]]) -> None: ...

    def close(self) -> None: ...


class CsvWriter:
    """``<table>.csv``: header row, NULL as an empty field."""

    def __init__(self, path: Path, columns: Sequence[Column]) -> None:
        self._fh = path.open("w", newline="", encoding="utf-8")
        self._csv = csv.writer(self._fh, lineterminator="\n")
        self._csv.writerow([c.name for c in columns])

    def write(self, rows: Sequence[tuple[Any, ...]]) -> None:
        self._csv.writerows(rows)

    def close(self) -> None:
        self._fh.close()


class JsonlWriter:
    """``<table>.jsonl``: one JSON object per row, NULL as ``null``."""

    def __init__(self, path: Path, columns: Sequence[Column]) -> None:
        self._fh = path.open("w", encoding="utf-8")
        self._names = [c.name for c in columns]

    def write(self, rows: Sequence[tuple[Any, ...]]) -> None:
        names, dumps = self._names, json.dumps
        self._fh.write("".join(dumps(dict(zip(names, row))) + "\n" for row in rows))

    def close(self) -> None:
        self._fh.close()


class ParquetWriter:
    """``<table>.parquet``: typed columns (INTEGER int64, REAL float64, TEXT string), zstd."""

    _TYPES = {"INTEGER": "int64", "REAL": "float64", "TEXT": "string"}

    def __init__(self, path: Path, columns: Sequence[Column]) -> None:
        pa, pq = import_pyarrow()
        self._pa = pa
        self._columns = list(columns)
        self._schema = pa.schema([(c.name, getattr(pa, self._TYPES[c.type])()) for c in columns])
        self._writer = pq.ParquetWriter(str(path), self._schema, compression="zstd")
        self._wrote = False

    def write(self, rows: Sequence[tuple[Any, ...]]) -> None:
        pa = self._pa
        arrays = []
        for i, (column, field) in enumerate(zip(self._columns, self._schema)):
            try:
                arrays.append(pa.array([r[i] for r in rows], type=field.type))
            except (pa.ArrowInvalid, pa.ArrowTypeError) as err:
                raise StoreError(
                    f"{column.table}.{column.name} holds a value that is not {column.type}: {err}"
                ) from err
        self._writer.write_table(pa.Table.from_arrays(arrays, schema=self._schema))
        self._wrote = True

    def close(self) -> None:
        if not self._wrote:
            self._writer.write_table(self._schema.empty_table())
        self._writer.close()


def import_pyarrow() -> tuple[Any, Any]:
    """``(pyarrow, pyarrow.parquet)``, or a StoreError that says how to install them."""
    try:
        import pyarrow
        import pyarrow.parquet
    except ImportError as err:
        raise StoreError(
            "Parquet export needs pyarrow, an optional extra: pip install 'station[parquet]'"
        ) from err
    return pyarrow, pyarrow.parquet


WriterFactory = Callable[[Path, Sequence[Column]], TableWriter]


def writer_factory(fmt: str) -> WriterFactory:
    """The writer class of format ``fmt``; checks optional dependencies up front."""
    if fmt == "csv":
        return CsvWriter
    if fmt == "jsonl":
        return JsonlWriter
    if fmt == "parquet":
        import_pyarrow()
        return ParquetWriter
    raise StoreError(f"unknown export format {fmt!r}; choose one of: {', '.join(EXTENSIONS)}")


def read_csv(path: Path, table: str) -> list[dict[str, Any]]:
    """Read an exported ``<table>.csv`` back with the dictionary's types (empty -> None)."""
    types = {c.name: c.type for c in columns_of(table)}
    convert = {"INTEGER": int, "REAL": float, "TEXT": str}
    with Path(path).open(newline="", encoding="utf-8") as fh:
        return [
            {k: (None if v == "" else convert[types[k]](v)) for k, v in row.items()}
            for row in csv.DictReader(fh)
        ]
