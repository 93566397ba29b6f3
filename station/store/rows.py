"""The rows the store returns: one frozen dataclass per table (and per joined listing).

A row's fields are its table's columns, named and ordered as in the data dictionary
(:mod:`station.store.dictionary`, the one home of the columns); ``tests/test_store_rows.py``
checks every table row here against it, field for field, with the Python type each
dictionary type maps to. JSON columns (``block_order``, ``params``, ``detail``) come
decoded; 0/1 flags stay integers, as stored. A column that a schema migration added has
the value the migration gives older rows (``None``, or the column's default), so a file of
an older schema read as it is (read-only) gives the same rows as a migrated one.

Rows are built only by the store (:func:`row_from`); the other rooms read them by field.
"""

from __future__ import annotations

import dataclasses
import operator
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

R = TypeVar("R", bound="Row")


@dataclass(frozen=True, slots=True, kw_only=True)
class Row:
    """Base of every store row."""

    def as_dict(self) -> dict[str, Any]:
        """The row as a plain dict, column name -> value (views built from rows; JSON)."""
        names, values = _getters(type(self))
        return dict(zip(names, values(self)))


_FIELDS: dict[type, tuple[str, ...]] = {}


_GETTERS: dict[type, tuple[tuple[str, ...], Callable[[Any], tuple[Any, ...]]]] = {}


def _getters(cls: type[Row]) -> tuple[tuple[str, ...], Callable[[Any], tuple[Any, ...]]]:
    got = _GETTERS.get(cls)
    if got is None:
        names = field_names(cls)
        # (attrgetter of two or more names returns a tuple; every row class has two or more)
        got = _GETTERS[cls] = (names, operator.attrgetter(*names))
    return got


def field_names(cls: type[Row]) -> tuple[str, ...]:
    """The fields of a row class, in order (cached)."""
    names = _FIELDS.get(cls)
    if names is None:
        names = _FIELDS[cls] = tuple(f.name for f in dataclasses.fields(cls))
    return names


def row_from(cls: type[R], values: Mapping[str, Any]) -> R:
    """A ``cls`` row from a mapping of column names to values (as read, JSON decoded).

    A column the mapping lacks (a file of an older schema) takes the field's default; a
    mapping with a column the row does not know is a ``TypeError`` (the schema and the
    rows disagree, a bug)."""
    return cls(**values)


def rows_from(cls: type[R], names: Sequence[str], records: Iterable[Sequence[Any]]) -> list[R]:
    """``cls`` rows from records of the columns ``names`` (the store's reads): the same rows
    as :func:`row_from` of each record's mapping, made without the frozen ``__init__``
    (five times faster: the analysis reads every trial of a study this way). Each field is
    set through its slot; a field the columns lack takes its default."""
    setters, missing = _plan(cls, tuple(names))
    new = object.__new__
    out = []
    for record in records:
        row = new(cls)
        for put, value in zip(setters, record):
            put(row, value)
        for put, value in missing:
            put(row, value)
        out.append(row)
    return out


class ColumnMismatch(TypeError):
    """The columns read are not the row's (a bug, or a damaged file's schema)."""


_Setter = Callable[[Any, Any], None]
_PLANS: dict[tuple[type, tuple[str, ...]], tuple[list[_Setter], list[tuple[_Setter, Any]]]] = {}


def _plan(cls: type[Row], names: tuple[str, ...]
          ) -> tuple[list[_Setter], list[tuple[_Setter, Any]]]:
    plan = _PLANS.get((cls, names))
    if plan is None:
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = [n for n in names if n not in fields]
        if unknown or len(set(names)) != len(names):
            raise ColumnMismatch(f"{cls.__name__} has no field(s) {', '.join(unknown)} "
                            f"(columns {', '.join(names)})")
        # a slots class's field is a member descriptor: its __set__ skips the frozen check
        slot = {n: getattr(c, n) for c in reversed(cls.__mro__) for n in c.__dict__
                if n in fields}
        setters = [slot[n].__set__ for n in names]
        missing = []
        for name, f in fields.items():
            if name not in names:
                if f.default is dataclasses.MISSING:
                    raise ColumnMismatch(f"{cls.__name__} needs column {name!r} "
                                    f"(columns {', '.join(names)})")
                missing.append((slot[name].__set__, f.default))
        plan = _PLANS[(cls, names)] = (setters, missing)
    return plan


def view_row(cls: type[R], view: Mapping[str, Any]) -> R:
    """The ``cls`` row inside a view built from one (a dict of its columns and more keys,
    e.g. the analysis's pooled trials): its own columns, the other keys left out."""
    return cls(**{name: view[name] for name in field_names(cls)})


@dataclass(frozen=True, slots=True, kw_only=True)
class Participant(Row):
    """A ``participants`` row."""

    id: int
    code: str
    synthetic: int
    created_at: str


@dataclass(frozen=True, slots=True, kw_only=True)
class Session(Row):
    """A ``sessions`` row (``block_order`` decoded to a list of block kinds)."""

    id: int
    participant_id: int
    second_participant_id: int | None
    protocol_name: str
    protocol_sha256: str
    protocol_text: str
    block_order: list[str]
    seed: int
    status: str
    input_source: str
    synthetic: int
    started_at: str
    ended_at: str | None
    purpose: str = "study"  # schema 6; older sessions are study sessions


@dataclass(frozen=True, slots=True, kw_only=True)
class Consent(Row):
    """A ``consents`` row."""

    id: int
    session_id: int
    participant_id: int
    consent_version: str
    consent_text: str
    text_sha256: str
    agreed: int
    at: str
    method: str = "screen"  # schema 8
    confirmed_by: str | None = None  # schema 8


@dataclass(frozen=True, slots=True, kw_only=True)
class Block(Row):
    """A ``blocks`` row."""

    id: int
    session_id: int
    ordinal: int
    kind: str
    leader_coefficient: float | None
    n_trials_planned: int
    obstacles: int
    show_partner_plan: int
    fit_id: int | None
    status: str
    started_at: str | None
    ended_at: str | None
    participant_id: int | None = None  # schema 2


@dataclass(frozen=True, slots=True, kw_only=True)
class Fit(Row):
    """A ``fits`` row (``params`` and ``detail`` decoded)."""

    id: int
    session_id: int
    source_block_id: int
    params: dict[str, Any]
    rmse_m: float | None
    n_trials: int
    fit_seconds: float | None
    accepted: int | None
    detail: dict[str, Any]
    created_at: str


@dataclass(frozen=True, slots=True, kw_only=True)
class Trial(Row):
    """A ``trials`` row: one finished trial."""

    id: int
    block_id: int
    ordinal: int
    condition_index: int
    repeat_of_ordinal: int | None
    target_distance_m: float
    target_width_m: float
    target_x: float
    target_y: float
    start_x: float
    start_y: float
    obstacle_ax: float | None
    obstacle_ay: float | None
    obstacle_bx: float | None
    obstacle_by: float | None
    index_of_difficulty: float
    outcome: str
    onset_s: float | None
    target_entry_s: float | None
    movement_time_s: float | None
    side_passed: int | None
    min_clearance_m: float | None
    missed_deadlines: int
    n_samples: int
    duration_s: float
    started_at: str
    ended_at: str
    onset_clock_s: float | None = None  # schema 4
    device_stale_s: float | None = None  # schema 7
    device_longest_gap_s: float | None = None
    device_received: int | None = None
    device_malformed: int | None = None
    device_out_of_order: int | None = None
    device_foreign: int | None = None
    device_over_limit: int | None = None  # schema 8
    abort_reason: str | None = None  # schema 7


@dataclass(frozen=True, slots=True, kw_only=True)
class SessionTrial(Trial):
    """A trial with its block's session (:meth:`Store.analysis_rows`)."""

    session_id: int


@dataclass(frozen=True, slots=True, kw_only=True)
class Tlx(Row):
    """A ``tlx`` row: one NASA-TLX form."""

    id: int
    session_id: int
    block_id: int
    participant_id: int
    mental: int
    physical: int
    temporal: int
    performance: int
    effort: int
    frustration: int
    raw_score: float
    weighted_score: float | None
    submitted_at: str

    def rating(self, scale: str) -> int:
        """The rating of one of :data:`~station.vocabulary.TLX_SCALES`."""
        value: int = getattr(self, scale)
        return value


@dataclass(frozen=True, slots=True, kw_only=True)
class TlxPair(Row):
    """A ``tlx_pairs`` row: one pairwise comparison choice."""

    id: int
    session_id: int
    participant_id: int
    block_id: int | None
    presented_index: int
    scale_a: str
    scale_b: str
    chosen: str
    at: str


@dataclass(frozen=True, slots=True, kw_only=True)
class Event(Row):
    """An ``events`` row (``detail`` decoded)."""

    id: int
    session_id: int | None
    at: str
    kind: str
    detail: dict[str, Any]


@dataclass(frozen=True, slots=True, kw_only=True)
class ClockReading(Row):
    """A ``clock_readings`` row."""

    id: int
    session_id: int
    block_id: int | None
    reason: str
    station_clock_s: float
    lsl_clock_s: float | None
    unix_s: float
    uncertainty_s: float
    at: str


@dataclass(frozen=True, slots=True, kw_only=True)
class SyntheticTruth(Row):
    """A ``synthetic_truth`` row (``params`` decoded)."""

    participant_id: int
    generator: str
    params: dict[str, Any]
    created_at: str


#: The row class of each table the store returns rows of (a test checks them against the
#: data dictionary).
TABLE_ROWS: dict[str, type[Row]] = {
    "participants": Participant, "sessions": Session, "consents": Consent, "blocks": Block,
    "fits": Fit, "trials": Trial, "tlx": Tlx, "tlx_pairs": TlxPair, "events": Event,
    "clock_readings": ClockReading, "synthetic_truth": SyntheticTruth,
}


# -- listings: sessions joined with their participants' codes --------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class SessionListing(Row):
    """A session with its participants' codes (:meth:`Store.sessions_with_status`)."""

    id: int
    code: str  #: the first participant's
    codes: str  #: ``"A"``, or ``"A + B"`` for two participants
    protocol_name: str
    status: str
    started_at: str
    input_source: str
    synthetic: int


@dataclass(frozen=True, slots=True, kw_only=True)
class SessionOverview(Row):
    """One line per session (:meth:`Store.session_overview`)."""

    id: int
    codes: str
    status: str
    block_order: list[str]
    n_trials: int  #: trials stored


@dataclass(frozen=True, slots=True, kw_only=True)
class SessionPurposeRow(Row):
    """A session's purpose with its codes (:meth:`Store.session_purposes`)."""

    id: int
    code: str
    codes: str
    purpose: str
    status: str
