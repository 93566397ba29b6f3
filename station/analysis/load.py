"""Pooled, read-only load of station databases into plain Python structures.

Several files (one per rig or site) are read with :meth:`Store.open` in read-only mode
(SQLite URI ``mode=ro``; nothing is ever written) and pooled into one :class:`Pooled`:
lists of plain dicts, one per session, block, trial, TLX form, TLX pair choice and fit.

Identity rules
    A session is identified by ``(station_id, sessions.id)``, where ``station_id`` is the
    UUID in the file's ``meta`` table. The same session found in several files of one
    station (the same file given twice, a backup next to the live file) is taken once:
    from the copy with the most trials (ties: the first file given).
    Participant codes are unique within a station. A code that occurs in files of
    *different* stations would merge two people into one; that is an error naming the codes.

The analysis unit (``unit``) is the participant code of a session, or ``"A+B"`` for a
human dyad (``sessions.second_participant_id``); a block one participant of a dyad session
does alone (``blocks.participant_id``, the individual blocks) is that participant's. The 1 kHz samples are not loaded here;
:func:`read_paths` reads the positions of selected trials on demand.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from station.analysis.errors import ParticipantCodeCollision, ReportError
from station.errors import StationError
from station.protocol.robot_model import ROBOT_MODEL_EVENT
from station.store.db import Store
from station.vocabulary import Phase

Key = tuple[str, int]
#: The phases a path figure draws (the return, without obstacle, is left out).
_PATH_PHASES = (Phase.REACH, Phase.DWELL)


@dataclass
class Source:
    """One database file given to the report."""

    path: Path
    station_id: str
    sessions: int = 0  #: sessions taken from this file
    duplicates: int = 0  #: sessions skipped because another file of the station had them


@dataclass
class Pooled:
    """Everything the report needs from the pooled files (samples excepted).

    Rows are dicts with the database columns plus ``key`` / ``session_key`` /
    ``block_key`` (``(station_id, id)`` tuples), ``unit`` and, for blocks, trials and
    TLX forms, the block ``kind``.
    """

    sources: list[Source]
    sessions: list[dict] = field(default_factory=list)
    blocks: list[dict] = field(default_factory=list)
    trials: list[dict] = field(default_factory=list)
    tlx: list[dict] = field(default_factory=list)
    tlx_pairs: list[dict] = field(default_factory=list)
    fits: list[dict] = field(default_factory=list)
    #: sessions the results leave out, one row each with ``why``
    #: (:func:`station.analysis.selection.select_sessions`; empty before a selection)
    left_out: list[dict] = field(default_factory=list)
    #: the reasons to leave a session out that were included anyway (``report --include``)
    included: tuple[str, ...] = ()

    @property
    def units(self) -> list[str]:
        """Analysis units in order of first appearance."""
        return list(dict.fromkeys(s["unit"] for s in self.sessions))

    @property
    def block_units(self) -> list[str]:
        """The units of the blocks in order of first appearance: a dyad session's pair and
        each person of its blocks done alone (the columns of a per-unit block table)."""
        return list(dict.fromkeys(
            [u for s in self.sessions
             for u in [*(b["unit"] for b in self.blocks if b["session_key"] == s["key"]),
                       s["unit"]]]))

    @property
    def people(self) -> list[str]:
        """Participant codes (people, not units: a pair's session counts two), in order of
        first appearance."""
        codes = []
        for s in self.sessions:
            codes.append(s["participant"])
            if s.get("second_participant") is not None:
                codes.append(s["second_participant"])
        return list(dict.fromkeys(codes))

    @property
    def pairs(self) -> list[str]:
        """The units of the dyad sessions (``"A+B"``), in order of first appearance."""
        return list(dict.fromkeys(s["unit"] for s in self.sessions
                                  if s.get("second_participant") is not None))

    @property
    def n_synthetic_sessions(self) -> int:
        return sum(1 for s in self.sessions if s["synthetic"])


@dataclass
class _DbRows:
    source: Source
    codes: dict[int, str]
    synthetic_codes: set[str]
    sessions: list[dict]
    blocks: list[dict]
    trials: list[dict]
    tlx: list[dict]
    tlx_pairs: list[dict]
    fits: list[dict]


def open_readonly(path: Path) -> Store:
    """Open an existing station database read-only (``StoreError`` names what is wrong)."""
    return Store.open(Path(path), create=False, readonly=True)


def load_pooled(paths: Sequence[Path]) -> Pooled:
    """Read and pool the databases at ``paths`` (see the module docstring for the rules).

    Raises :class:`ReportError` without paths, :class:`ParticipantCodeCollision` when a
    code occurs in files of different stations, and the store's ``StoreError`` for a file
    that is missing or not a station database.
    """
    if not paths:
        raise ReportError("no database given")
    per_db = [_read_db(Path(p)) for p in paths]
    _check_codes(per_db)
    return _merge(per_db)


def load_session(path: Path, session_id: int) -> Pooled:
    """One session of one database, in the same structures as :func:`load_pooled`."""
    rows = _read_db(Path(path), session_id=session_id)
    if not rows.sessions:
        raise ReportError(f"there is no session with id {session_id} in {path}")
    return _merge([rows])


def read_paths(pooled: Pooled, trials: Iterable[dict]) -> dict[Key, np.ndarray]:
    """Reach + dwell positions of ``trials``: trial key -> array (n, 3) of ``t, x, y``
    [s, m, m] in time order (the return phase, without obstacle, is left out)."""
    by_source: dict[int, list[int]] = {}
    for t in trials:
        by_source.setdefault(t["source"], []).append(t["id"])
    out: dict[Key, np.ndarray] = {}
    for index, ids in by_source.items():
        src = pooled.sources[index]
        with open_readonly(src.path) as store:
            rows = store.sample_positions(ids, _PATH_PHASES)
        out.update(_split_by_trial(src.station_id, rows))
    return out


def _split_by_trial(station_id: str, rows: list[tuple]) -> dict[Key, np.ndarray]:
    if not rows:
        return {}
    a = np.asarray(rows, dtype=float)
    a = a[np.lexsort((a[:, 1], a[:, 0]))]
    ids, starts = np.unique(a[:, 0], return_index=True)
    parts = np.split(a[:, 1:], starts[1:])
    return {(station_id, int(i)): p for i, p in zip(ids, parts)}


def _read_db(path: Path, session_id: int | None = None) -> _DbRows:
    """Every row the report uses from one file (one session's rows with ``session_id``)."""
    with open_readonly(path) as store:
        rows = store.analysis_rows(session_id)
        # the robot_model file each robot block ran on, as stored at session creation
        models = {s.id: {int(ev.detail["block_id"]): ev.detail
                         for ev in store.events_of(s.id) if ev.kind == ROBOT_MODEL_EVENT}
                  for s in rows.sessions}
    station_id = rows.station_id or f"file:{path.resolve()}"
    codes = {p.id: p.code for p in rows.participants}
    synthetic = {p.code for p in rows.participants if p.synthetic}
    # the pooled views are dicts: the columns plus what the report adds to them
    sessions = [dict(s.as_dict(),
                     interruptions=int(rows.interruptions.get(s.id, 0)),
                     excluded=rows.exclusions.get(s.id),  # the reason, or None
                     robot_models=models.get(s.id, {}))  # block id -> robot_model_loaded detail
                for s in rows.sessions]
    return _DbRows(Source(path, station_id), codes, synthetic, sessions,
                   [b.as_dict() for b in rows.blocks], [t.as_dict() for t in rows.trials],
                   [f.as_dict() for f in rows.tlx], [p.as_dict() for p in rows.tlx_pairs],
                   [f.as_dict() for f in rows.fits])


def _check_codes(per_db: list[_DbRows]) -> None:
    """Raise when a participant code is used by sessions in files of different stations."""
    seen: dict[str, tuple[str, Path]] = {}
    clashes: dict[str, set[Path]] = {}
    for db in per_db:
        used = {db.codes.get(s["participant_id"], "?") for s in db.sessions}
        used |= {db.codes.get(s["second_participant_id"], "?") for s in db.sessions
                 if s.get("second_participant_id") is not None}
        used.discard("?")  # a session whose participant row is missing names no code
        for code in used:
            if code in seen and seen[code][0] != db.source.station_id:
                clashes.setdefault(code, {seen[code][1]}).add(db.source.path)
            seen.setdefault(code, (db.source.station_id, db.source.path))
    if clashes:
        names = ", ".join(sorted(clashes))
        files = sorted({str(p) for ps in clashes.values() for p in ps})
        raise ParticipantCodeCollision(
            f"participant code(s) {names} occur in databases of different stations "
            f"({', '.join(files)}); rename them in one station before pooling")


def _merge(per_db: list[_DbRows]) -> Pooled:
    pooled = Pooled(sources=[db.source for db in per_db])
    chosen: dict[Key, int] = {}
    n_trials: list[dict[int, int]] = [{} for _ in per_db]
    for i, db in enumerate(per_db):
        for t in db.trials:
            n_trials[i][t["session_id"]] = n_trials[i].get(t["session_id"], 0) + 1
        for s in db.sessions:
            key = (db.source.station_id, s["id"])
            prev = chosen.get(key)
            if prev is None or n_trials[i].get(s["id"], 0) > n_trials[prev].get(s["id"], 0):
                chosen[key] = i
    for i, db in enumerate(per_db):
        _add_db(pooled, i, db, {sid for (st, sid), j in chosen.items()
                                if j == i and st == db.source.station_id})
    return pooled


def _add_db(pooled: Pooled, index: int, db: _DbRows, take: set[int]) -> None:
    st = db.source.station_id
    sessions = {}
    for s in db.sessions:
        if s["id"] not in take:
            db.source.duplicates += 1
            continue
        db.source.sessions += 1
        sessions[s["id"]] = _session_row(s, st, index, db)
        pooled.sessions.append(sessions[s["id"]])
    blocks = {}
    for b in db.blocks:
        of = sessions.get(b["session_id"])
        if of is not None:
            # a block done alone in a dyad session is that participant's, not the pair's
            alone = b.get("participant_id")
            unit = of["unit"] if alone is None else db.codes.get(alone, "?")
            blocks[b["id"]] = dict(b, key=(st, b["id"]), session_key=of["key"], unit=unit,
                                   synthetic=of["synthetic"])
            pooled.blocks.append(blocks[b["id"]])
    for t in db.trials:
        blk = blocks.get(t["block_id"])
        if blk is not None:
            pooled.trials.append(_trial_row(t, blk, index))
    for f in db.tlx:
        blk = blocks.get(f["block_id"])
        if blk is not None:
            pooled.tlx.append(dict(f, key=(st, f["id"]), session_key=blk["session_key"],
                                   block_key=blk["key"], kind=blk["kind"], unit=blk["unit"],
                                   block_ordinal=blk["ordinal"],
                                   rater=db.codes.get(f["participant_id"], "?")))
    for p in db.tlx_pairs:
        if p["session_id"] in sessions:
            blk = blocks.get(p["block_id"])
            pooled.tlx_pairs.append(dict(p, session_key=(st, p["session_id"]),
                                         block_key=None if blk is None else blk["key"],
                                         block_ordinal=None if blk is None else blk["ordinal"],
                                         rater=db.codes.get(p["participant_id"], "?")))
    for f in db.fits:
        fit_session = sessions.get(f["session_id"])
        if fit_session is not None:
            pooled.fits.append(_fit_row(f, fit_session))


def _session_row(s: dict, station_id: str, index: int, db: _DbRows) -> dict:
    first = db.codes.get(s["participant_id"], "?")
    second = db.codes.get(s["second_participant_id"]) if s.get("second_participant_id") else None
    unit = first if second is None else f"{first}+{second}"
    synthetic = bool(s["synthetic"]) or first in db.synthetic_codes or (
        second is not None and second in db.synthetic_codes)
    settings = protocol_settings(s.get("protocol_text"))
    order = s.get("block_order")
    return dict(s, block_order=json.loads(order) if isinstance(order, str) else order,
                key=(station_id, s["id"]), station_id=station_id, source=index,
                participant=first, second_participant=second, unit=unit,
                synthetic=synthetic, raters=[first] if second is None else [first, second],
                **settings)


def _trial_row(t: dict, b: dict, index: int) -> dict:
    has_obstacle = t["obstacle_ax"] is not None
    if has_obstacle:
        mx = 0.5 * (t["obstacle_ax"] + t["obstacle_bx"])
        my = 0.5 * (t["obstacle_ay"] + t["obstacle_by"])
        o = math.hypot(mx - t["start_x"], my - t["start_y"])
    else:
        o = None
    return dict(t, key=(b["key"][0], t["id"]), block_key=b["key"], session_key=b["session_key"],
                unit=b["unit"], kind=b["kind"], block_ordinal=b["ordinal"],
                leader_coefficient=b["leader_coefficient"], source=index,
                has_obstacle=has_obstacle, obstacle_distance_m=o, synthetic=b["synthetic"])


def _fit_row(f: dict, s: dict) -> dict:
    params = f["params"]
    if isinstance(params, str):
        params = json.loads(params)
    return dict(f, key=(s["station_id"], f["id"]), session_key=s["key"], unit=s["unit"],
                params=params)


_SETTINGS_CACHE: dict[str, dict[str, Any]] = {}


def protocol_settings(text: str | None) -> dict[str, Any]:
    """What the protocol stored with a session says about TLX and geometry.

    ``tlx_expected`` (a TLX form after every completed block), ``tlx_pairwise`` (the 15
    comparisons are made, so a weighted score exists), ``point_radius_m``. Falls back to
    the protocol defaults when the stored text cannot be parsed by this version.
    """
    defaults = {"tlx_expected": True, "tlx_pairwise": True, "point_radius_m": 0.004,
                "protocol_parsed": False}
    if not text:
        return defaults
    if text in _SETTINGS_CACHE:
        return _SETTINGS_CACHE[text]
    from station.protocol.load import parse_protocol

    try:
        p = parse_protocol(tomllib.loads(text))
    except (StationError, tomllib.TOMLDecodeError, ValueError):
        result = defaults
    else:
        result = {"tlx_expected": bool(p.tlx.enabled and p.break_.tlx),
                  "tlx_pairwise": p.tlx.pairwise != "never",
                  "point_radius_m": float(p.task.point_radius_m), "protocol_parsed": True}
    _SETTINGS_CACHE[text] = result
    return result
