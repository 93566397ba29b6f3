"""The station's SQLite store: schema, transactional writes, queries and export.

``Store.open(path)`` gives the one object that owns the database connection; see
:mod:`station.store.db`. :func:`export_database` writes every table plus a data
dictionary (:mod:`station.store.dictionary`).
"""

from station.store.clock import iso_utc, parse_iso_utc, utc_now
from station.store.db import Store
from station.store.errors import (
    ConstraintError,
    DuplicateParticipantError,
    DuplicateTrialError,
    NewerSchemaError,
    NotAStationDatabaseError,
    StoreBusyError,
    StoreFullError,
    StoreReadOnlyError,
    UnknownRowError,
)
from station.store.export import export_database
from station.store.schema import SAMPLE_COLUMNS, SCHEMA_VERSION, TABLES

__all__ = [
    "ConstraintError",
    "DuplicateParticipantError",
    "DuplicateTrialError",
    "NewerSchemaError",
    "NotAStationDatabaseError",
    "SAMPLE_COLUMNS",
    "SCHEMA_VERSION",
    "Store",
    "StoreBusyError",
    "StoreFullError",
    "StoreReadOnlyError",
    "TABLES",
    "UnknownRowError",
    "export_database",
    "iso_utc",
    "parse_iso_utc",
    "utc_now",
]
