"""The database schema: DDL of every table, its version, and the vocabularies it enforces.

One SQLite file per station. The schema is built by an ordered list of migrations; the
number of applied migrations is kept in ``PRAGMA user_version`` and each one is recorded in
the ``migrations`` table. ``PRAGMA application_id`` marks the file as a station database.

Conventions enforced by the DDL (and relied on by the exporters):

- timestamps are ISO-8601 UTC text with milliseconds (``2026-01-31T09:15:02.125Z``);
- JSON columns hold valid JSON text (``CHECK json_valid``);
- booleans are INTEGER 0/1;
- TEXT columns never hold the empty string, so an empty CSV field always means NULL.
"""

from __future__ import annotations

from typing import NamedTuple

from station.vocabulary import (
    BLOCK_KINDS,
    CLOCK_READING_REASONS,
    BLOCK_STATUSES,
    INPUT_SOURCES,
    SAMPLE_COLUMNS,
    SAMPLE_PHASES,
    SESSION_STATUSES,
    TLX_SCALES,
    TRIAL_OUTCOMES,
    UNFINISHED_SESSION_STATUSES,
)

#: ``PRAGMA application_id`` of a station database (ASCII "STN1").
APPLICATION_ID = 0x53544E31

# The vocabularies the DDL enforces come from the one vocabulary of the station; they are
# re-exported here for the readers of the schema.
__all__ = [
    "APPLICATION_ID", "BLOCK_KINDS", "BLOCK_STATUSES", "INPUT_SOURCES", "MIGRATIONS",
    "Migration", "SAMPLE_COLUMNS", "SAMPLE_PHASES", "SCHEMA_VERSION", "SESSION_STATUSES",
    "TABLES", "TLX_SCALES", "TRIAL_OUTCOMES", "UNFINISHED_SESSION_STATUSES",
]


def _one_of(column: str, values: tuple[str, ...]) -> str:
    # An OR chain, not IN (...): SQLite evaluates a CHECK with an IN list ~2x slower,
    # which halves the sample insert rate.
    return " OR ".join(f"{column} = '{v}'" for v in values)


def _rating(scale: str) -> str:
    return (
        f"{scale} INTEGER NOT NULL CHECK (typeof({scale}) = 'integer' "
        f"AND {scale} BETWEEN 0 AND 100 AND {scale} % 5 = 0)"
    )


_JSON_OBJECT = "CASE WHEN json_valid({c}) THEN json_type({c}) = 'object' ELSE 0 END"
_JSON_ARRAY = "CASE WHEN json_valid({c}) THEN json_type({c}) = 'array' ELSE 0 END"

SCHEMA_V1 = f"""
CREATE TABLE meta (
    key TEXT PRIMARY KEY CHECK (key <> ''),
    value TEXT NOT NULL CHECK (value <> '')
);

CREATE TABLE migrations (
    version INTEGER PRIMARY KEY CHECK (version >= 1),
    name TEXT NOT NULL UNIQUE CHECK (name <> ''),
    applied_at TEXT NOT NULL CHECK (applied_at <> '')
);

CREATE TABLE participants (
    id INTEGER PRIMARY KEY,
    code TEXT NOT NULL UNIQUE CHECK (code <> ''),
    synthetic INTEGER NOT NULL DEFAULT 0 CHECK (synthetic IN (0, 1)),
    created_at TEXT NOT NULL CHECK (created_at <> '')
);

CREATE TABLE sessions (
    id INTEGER PRIMARY KEY,
    participant_id INTEGER NOT NULL REFERENCES participants(id),
    second_participant_id INTEGER REFERENCES participants(id),
    protocol_name TEXT NOT NULL CHECK (protocol_name <> ''),
    protocol_sha256 TEXT NOT NULL CHECK (length(protocol_sha256) = 64),
    protocol_text TEXT NOT NULL CHECK (protocol_text <> ''),
    block_order TEXT NOT NULL CHECK ({_JSON_ARRAY.format(c="block_order")}),
    seed INTEGER NOT NULL,
    status TEXT NOT NULL DEFAULT 'registered' CHECK ({_one_of('status', SESSION_STATUSES)}),
    input_source TEXT NOT NULL CHECK (input_source <> ''),
    synthetic INTEGER NOT NULL DEFAULT 0 CHECK (synthetic IN (0, 1)),
    started_at TEXT NOT NULL CHECK (started_at <> ''),
    ended_at TEXT CHECK (ended_at <> ''),
    CHECK (second_participant_id IS NULL OR second_participant_id <> participant_id)
);
CREATE INDEX sessions_participant ON sessions(participant_id);
CREATE INDEX sessions_status ON sessions(status);

CREATE TABLE consents (
    id INTEGER PRIMARY KEY,
    session_id INTEGER NOT NULL REFERENCES sessions(id),
    participant_id INTEGER NOT NULL REFERENCES participants(id),
    consent_version TEXT NOT NULL CHECK (consent_version <> ''),
    consent_text TEXT NOT NULL CHECK (consent_text <> ''),
    text_sha256 TEXT NOT NULL CHECK (length(text_sha256) = 64),
    agreed INTEGER NOT NULL CHECK (agreed IN (0, 1)),
    at TEXT NOT NULL CHECK (at <> '')
);
CREATE INDEX consents_session ON consents(session_id);

CREATE TABLE blocks (
    id INTEGER PRIMARY KEY,
    session_id INTEGER NOT NULL REFERENCES sessions(id),
    ordinal INTEGER NOT NULL CHECK (ordinal >= 0),
    kind TEXT NOT NULL CHECK ({_one_of('kind', BLOCK_KINDS)}),
    leader_coefficient REAL CHECK (leader_coefficient > 0),
    n_trials_planned INTEGER NOT NULL CHECK (n_trials_planned >= 0),
    obstacles INTEGER NOT NULL DEFAULT 1 CHECK (obstacles IN (0, 1)),
    show_partner_plan INTEGER NOT NULL DEFAULT 0 CHECK (show_partner_plan IN (0, 1)),
    fit_id INTEGER REFERENCES fits(id),
    status TEXT NOT NULL DEFAULT 'pending' CHECK ({_one_of('status', BLOCK_STATUSES)}),
    started_at TEXT CHECK (started_at <> ''),
    ended_at TEXT CHECK (ended_at <> ''),
    UNIQUE (session_id, ordinal)
);

CREATE TABLE fits (
    id INTEGER PRIMARY KEY,
    session_id INTEGER NOT NULL REFERENCES sessions(id),
    source_block_id INTEGER NOT NULL REFERENCES blocks(id),
    params TEXT NOT NULL CHECK ({_JSON_OBJECT.format(c="params")}),
    rmse_m REAL CHECK (rmse_m >= 0),
    n_trials INTEGER NOT NULL CHECK (n_trials >= 0),
    fit_seconds REAL CHECK (fit_seconds >= 0),
    accepted INTEGER CHECK (accepted IN (0, 1)),
    detail TEXT NOT NULL DEFAULT '{{}}' CHECK ({_JSON_OBJECT.format(c="detail")}),
    created_at TEXT NOT NULL CHECK (created_at <> '')
);
CREATE INDEX fits_session ON fits(session_id);

CREATE TABLE trials (
    id INTEGER PRIMARY KEY,
    block_id INTEGER NOT NULL REFERENCES blocks(id),
    ordinal INTEGER NOT NULL CHECK (ordinal >= 0),
    condition_index INTEGER CHECK (condition_index >= 0),
    repeat_of_ordinal INTEGER CHECK (repeat_of_ordinal >= 0),
    target_distance_m REAL NOT NULL CHECK (target_distance_m > 0),
    target_width_m REAL NOT NULL CHECK (target_width_m > 0),
    target_x REAL NOT NULL,
    target_y REAL NOT NULL,
    start_x REAL NOT NULL,
    start_y REAL NOT NULL,
    obstacle_ax REAL,
    obstacle_ay REAL,
    obstacle_bx REAL,
    obstacle_by REAL,
    index_of_difficulty REAL NOT NULL CHECK (index_of_difficulty >= 0),
    outcome TEXT NOT NULL CHECK ({_one_of('outcome', TRIAL_OUTCOMES)}),
    onset_s REAL,
    target_entry_s REAL,
    movement_time_s REAL CHECK (movement_time_s >= 0),
    side_passed INTEGER CHECK (side_passed IN (-1, 1)),
    min_clearance_m REAL,
    missed_deadlines INTEGER NOT NULL DEFAULT 0 CHECK (missed_deadlines >= 0),
    n_samples INTEGER NOT NULL CHECK (n_samples >= 0),
    duration_s REAL CHECK (duration_s >= 0),
    started_at TEXT NOT NULL CHECK (started_at <> ''),
    ended_at TEXT NOT NULL CHECK (ended_at <> ''),
    UNIQUE (block_id, ordinal),
    CHECK ((obstacle_ax IS NULL) = (obstacle_ay IS NULL)
       AND (obstacle_ax IS NULL) = (obstacle_bx IS NULL)
       AND (obstacle_ax IS NULL) = (obstacle_by IS NULL))
);

CREATE TABLE samples (
    trial_id INTEGER NOT NULL REFERENCES trials(id),
    t REAL NOT NULL,
    phase TEXT NOT NULL CHECK ({_one_of('phase', SAMPLE_PHASES)}),
    x REAL NOT NULL,
    y REAL NOT NULL,
    vx REAL NOT NULL,
    vy REAL NOT NULL,
    fhx REAL NOT NULL,
    fhy REAL NOT NULL,
    frx REAL NOT NULL,
    fry REAL NOT NULL,
    ref_x REAL,
    ref_y REAL,
    fh2x REAL,
    fh2y REAL
);
CREATE INDEX samples_trial ON samples(trial_id);

CREATE TABLE tlx (
    id INTEGER PRIMARY KEY,
    session_id INTEGER NOT NULL REFERENCES sessions(id),
    block_id INTEGER NOT NULL REFERENCES blocks(id),
    participant_id INTEGER NOT NULL REFERENCES participants(id),
    {", ".join(_rating(s) for s in TLX_SCALES)},
    raw_score REAL NOT NULL CHECK (raw_score BETWEEN 0 AND 100),
    weighted_score REAL CHECK (weighted_score BETWEEN 0 AND 100),
    submitted_at TEXT NOT NULL CHECK (submitted_at <> ''),
    UNIQUE (block_id, participant_id)
);
CREATE INDEX tlx_session ON tlx(session_id);

CREATE TABLE tlx_pairs (
    id INTEGER PRIMARY KEY,
    session_id INTEGER NOT NULL REFERENCES sessions(id),
    participant_id INTEGER NOT NULL REFERENCES participants(id),
    block_id INTEGER REFERENCES blocks(id),
    presented_index INTEGER NOT NULL CHECK (presented_index >= 0),
    scale_a TEXT NOT NULL CHECK ({_one_of('scale_a', TLX_SCALES)}),
    scale_b TEXT NOT NULL CHECK (({_one_of('scale_b', TLX_SCALES)}) AND scale_b <> scale_a),
    chosen TEXT NOT NULL CHECK (chosen IN (scale_a, scale_b)),
    at TEXT NOT NULL CHECK (at <> '')
);
CREATE INDEX tlx_pairs_session ON tlx_pairs(session_id);

CREATE TABLE events (
    id INTEGER PRIMARY KEY,
    session_id INTEGER REFERENCES sessions(id),
    at TEXT NOT NULL CHECK (at <> ''),
    kind TEXT NOT NULL CHECK (kind <> ''),
    detail TEXT NOT NULL DEFAULT '{{}}' CHECK ({_JSON_OBJECT.format(c="detail")})
);
CREATE INDEX events_session ON events(session_id);
"""


class Migration(NamedTuple):
    """One schema step: applied in ``version`` order, each in its own transaction."""

    version: int
    name: str
    sql: str


#: Version 2: who does a block alone in a two-participant session (the individual blocks
#: of a human dyad); null: the session's participant(s), as before.
SCHEMA_V2 = """
ALTER TABLE blocks ADD COLUMN participant_id INTEGER REFERENCES participants(id);
"""

#: Version 3: the input source is one of the station's (browser, device, simulated). Early
#: stores defaulted it to ``"mouse"``, written only by callers that did not name a source:
#: the station's own paths always name one (the controller its source, ``station simulate``
#: ``simulated``), so a stored ``"mouse"`` is a synthetic session (tests, benchmarks:
#: ``simulated``) or otherwise a session driven from the browser (``browser``).
#: Triggers, not a CHECK: SQLite adds a CHECK to an existing column only by rebuilding the
#: table (and ``sessions`` has six child tables), while ``CREATE TRIGGER ... RAISE(ABORT)``
#: is a plain, documented schema change that guards every later insert and update the same
#: way in new and in migrated files. The values are spelt out (a migration is history; a
#: test keeps them equal to ``INPUT_SOURCES``). Values other than ``"mouse"`` that an old
#: file may hold are kept as they are: their meaning is unknown.
SCHEMA_V3 = """
UPDATE sessions SET input_source = CASE WHEN synthetic = 1 THEN 'simulated' ELSE 'browser' END
    WHERE input_source = 'mouse';
CREATE TRIGGER sessions_input_source_insert BEFORE INSERT ON sessions
WHEN NOT (NEW.input_source = 'browser' OR NEW.input_source = 'device'
          OR NEW.input_source = 'simulated')
BEGIN
    SELECT RAISE(ABORT, 'sessions.input_source must be one of: browser, device, simulated');
END;
CREATE TRIGGER sessions_input_source_update BEFORE UPDATE OF input_source ON sessions
WHEN NOT (NEW.input_source = 'browser' OR NEW.input_source = 'device'
          OR NEW.input_source = 'simulated')
BEGIN
    SELECT RAISE(ABORT, 'sessions.input_source must be one of: browser, device, simulated');
END;
"""

def _clock_readings_sql() -> str:
    """The DDL of the clock mapping (a function: it does not depend on its number)."""
    return f"""
CREATE TABLE clock_readings (
    id INTEGER PRIMARY KEY,
    session_id INTEGER NOT NULL REFERENCES sessions(id),
    block_id INTEGER REFERENCES blocks(id),
    reason TEXT NOT NULL CHECK ({_one_of('reason', CLOCK_READING_REASONS)}),
    station_clock_s REAL NOT NULL,
    lsl_clock_s REAL,
    unix_s REAL NOT NULL,
    uncertainty_s REAL NOT NULL CHECK (uncertainty_s >= 0),
    at TEXT NOT NULL CHECK (at <> '')
);
CREATE INDEX clock_readings_session ON clock_readings(session_id);
ALTER TABLE trials ADD COLUMN onset_clock_s REAL;
ALTER TABLE samples ADD COLUMN clock_s REAL;
"""


#: The mapping between the station clock (the loop's ``time.monotonic()``), the Lab
#: Streaming Layer clock and the Unix wall clock, read at session start and at every block
#: start, and the station clock at each sample's step (and at each trial's target onset), so
#: that stored samples can be placed on an XDF recording's time axis to the sample.
SCHEMA_CLOCK_READINGS = _clock_readings_sql()

#: Version 5: the true generator parameters of each simulated participant (station
#: simulate), so that a recovery study can be run from the database alone; no row for a
#: real participant; left out of anonymized exports (station.store.anonymize).
SCHEMA_SYNTHETIC_TRUTH = f"""
CREATE TABLE synthetic_truth (
    participant_id INTEGER PRIMARY KEY REFERENCES participants(id),
    generator TEXT NOT NULL CHECK (generator <> ''),
    params TEXT NOT NULL CHECK ({_JSON_OBJECT.format(c="params")}),
    created_at TEXT NOT NULL CHECK (created_at <> '')
);
"""

#: Version 6: why a session was run (study, pilot, test, demo); a session stored before
#: is a study session. A CHECK on the added column, which SQLite accepts for ADD COLUMN
#: (and checks on every later insert and update); the values are spelt out (a migration is
#: history; a test keeps them equal to ``SESSION_PURPOSES``).
SCHEMA_SESSION_PURPOSE = """
ALTER TABLE sessions ADD COLUMN purpose TEXT NOT NULL DEFAULT 'study' CHECK (purpose = 'study' OR purpose = 'pilot' OR purpose = 'test' OR purpose = 'demo');
"""

#: Version 7: why an aborted trial was aborted, and the external device's record of each
#: trial of a device session (null without a device, and for trials stored before): time
#: stale and longest gap of the stream in the reach phase, packet counts during the trial.
#: The abort reasons are spelt out (a migration is history; a test keeps them equal to
#: ``TRIAL_ABORT_REASONS``).
SCHEMA_DEVICE_RECORD = """
ALTER TABLE trials ADD COLUMN abort_reason TEXT CHECK (abort_reason IS NULL OR abort_reason = 'operator' OR abort_reason = 'participant_disconnected' OR abort_reason = 'device_stale' OR abort_reason = 'missed_deadlines');
ALTER TABLE trials ADD COLUMN device_stale_s REAL CHECK (device_stale_s >= 0);
ALTER TABLE trials ADD COLUMN device_longest_gap_s REAL CHECK (device_longest_gap_s >= 0);
ALTER TABLE trials ADD COLUMN device_received INTEGER CHECK (device_received >= 0);
ALTER TABLE trials ADD COLUMN device_malformed INTEGER CHECK (device_malformed >= 0);
ALTER TABLE trials ADD COLUMN device_out_of_order INTEGER CHECK (device_out_of_order >= 0);
ALTER TABLE trials ADD COLUMN device_foreign INTEGER CHECK (device_foreign >= 0);
"""

#: Version 8: (a) each sample's ``device_seq`` / ``device2_seq``: the sequence number of
#: the device packet whose force is the sample's fhx/fhy (fh2x/fh2y), null for other inputs
#: and while the stream is stale; (b) how a consent answer was given (``method``: on the
#: participant's screen, or a signed paper form recorded by the operator, who is named in
#: ``confirmed_by``); (c) ``device_over_limit``: the trial's count of device packets over
#: the force or position limit, and among the abort reasons. SQLite cannot
#: change a column's CHECK in place, so (c) moves ``abort_reason`` through a scratch
#: column (ADD, copy, DROP, ADD with the new CHECK, copy back, DROP; DROP COLUMN needs
#: SQLite 3.35): the column ends up last, in new and migrated files alike. Values spelt
#: out (a migration is history; a test keeps them equal to the vocabulary).
SCHEMA_DEVICE_SEQ_PAPER_CONSENT = """
ALTER TABLE samples ADD COLUMN device_seq INTEGER CHECK (device_seq BETWEEN 0 AND 4294967295);
ALTER TABLE samples ADD COLUMN device2_seq INTEGER CHECK (device2_seq BETWEEN 0 AND 4294967295);
ALTER TABLE consents ADD COLUMN method TEXT NOT NULL DEFAULT 'screen' CHECK (method = 'screen' OR method = 'paper');
ALTER TABLE consents ADD COLUMN confirmed_by TEXT CHECK (confirmed_by <> '');
ALTER TABLE trials ADD COLUMN device_over_limit INTEGER CHECK (device_over_limit >= 0);
ALTER TABLE trials ADD COLUMN abort_reason_v7 TEXT;
UPDATE trials SET abort_reason_v7 = abort_reason;
ALTER TABLE trials DROP COLUMN abort_reason;
ALTER TABLE trials ADD COLUMN abort_reason TEXT CHECK (abort_reason IS NULL OR abort_reason = 'operator' OR abort_reason = 'participant_disconnected' OR abort_reason = 'device_stale' OR abort_reason = 'missed_deadlines' OR abort_reason = 'device_over_limit');
UPDATE trials SET abort_reason = abort_reason_v7;
ALTER TABLE trials DROP COLUMN abort_reason_v7;
"""

#: Every migration, in order. Append only; never edit one that has shipped.
MIGRATIONS: tuple[Migration, ...] = (
    Migration(1, "initial_schema", SCHEMA_V1),
    Migration(2, "block_participant", SCHEMA_V2),
    Migration(3, "input_source_vocabulary", SCHEMA_V3),
    # the number is the only thing tied to the order: renumber freely before it ships
    Migration(4, "clock_readings", SCHEMA_CLOCK_READINGS),
    Migration(5, "synthetic_truth", SCHEMA_SYNTHETIC_TRUTH),
    Migration(6, "session_purpose", SCHEMA_SESSION_PURPOSE),
    Migration(7, "device_record", SCHEMA_DEVICE_RECORD),
    Migration(8, "device_seq_paper_consent", SCHEMA_DEVICE_SEQ_PAPER_CONSENT),
)

#: The schema version this code writes (``PRAGMA user_version`` of an up-to-date file).
SCHEMA_VERSION = MIGRATIONS[-1].version

#: Tables in export order (parents before children).
TABLES = (
    "meta", "migrations", "participants", "sessions", "consents", "blocks", "fits",
    "trials", "samples", "tlx", "tlx_pairs", "events", "clock_readings", "synthetic_truth",
)
