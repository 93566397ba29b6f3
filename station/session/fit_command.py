"""``station fit DB --out FILE.json [--session ID ...] [--blocks KIND ...]``: the OA model
fitted to stored trials, with the uncertainty of every quantity.

A *unit* is what one fit describes: by default each session's individual block(s) of one
participant (the fit the live station makes after the individual block; a dyad session
has one per person), with ``--blocks dyad`` each pair's coupled trials (the model of "a
typical pair", ``unit_kind`` "pair"), which a protocol can name as the robot partner's
model (``robot_model``, :mod:`station.protocol.robot_model`). A progress bar on a terminal
(stderr) counts the units.
Only successful trials with an obstacle enter (``station.model.fit_input.fit_usable``).
The fit is ``station.model.fit.fit_oa_params`` with the bounds of the session's own
protocol; the JSON holds per unit the parameters, the trajectory RMSE overall and per
trial, ``n_trials``, the fit time and each quantity's value, standard error, 95 % interval
(``ci95_low``, ``ci95_high``; trial bootstrap, docs/fit.md) and whether the data pin it
down (95 % interval narrower than the value).
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from station.errors import FitError, StationError
from station.model.fit import FitBounds, fit_oa_params, trajectory_rmse
from station.model.fit_input import observed_trials
from station.session.engine import SessionEngine
from station.store.db import Store
from station.store.rows import Block
from station.store.progress import ProgressBar
from station.vocabulary import BLOCK_KINDS, SESSION_STATUSES, BlockKind, BlockStatus


@dataclass(frozen=True)
class FitUnit:
    """The trials of one fit: a session's completed blocks of the chosen kinds, for one
    participant (a block done alone) or for the session's pair (a dyad block)."""

    session_id: int
    who: str
    block_ordinals: tuple[int, ...]
    block_ids: tuple[int, ...]
    #: "participant" (blocks one person did alone) or "pair" (a dyad's coupled blocks)
    unit_kind: str = "participant"


def _units(store: Store, session_ids: Sequence[int], kinds: Sequence[str]) -> list[FitUnit]:
    units: list[FitUnit] = []
    for sid in session_ids:
        row = store.get_session(sid)
        codes = {row.participant_id: store.get_participant(row.participant_id).code}
        if row.second_participant_id is not None:
            second = row.second_participant_id
            codes[second] = store.get_participant(second).code
        groups: dict[int | None, list[Block]] = {}
        for b in store.blocks_of(sid):
            if b.kind in kinds and b.status == BlockStatus.COMPLETED:
                groups.setdefault(b.participant_id, []).append(b)
        for pid, blocks in groups.items():
            pair = pid is None and len(codes) == 2
            who = codes.get(pid, "?") if pid is not None else "+".join(codes.values())
            units.append(FitUnit(sid, who, tuple(b.ordinal for b in blocks),
                                 tuple(b.id for b in blocks),
                                 "pair" if pair else "participant"))
    return units


def _fit_unit(store: Store, unit: FitUnit) -> dict[str, Any] | None:
    """One unit's fit as a JSON-ready dict; None when it has no usable trials."""
    engine = SessionEngine.load(store, unit.session_id)
    trials = [t for bid in unit.block_ids for t in observed_trials(store, bid)]
    if not trials:
        return None
    f, p = engine.protocol.fit, engine.protocol
    bounds = FitBounds(stiffness_range_s2=f.stiffness_range_s2,
                       damping_range_s=f.damping_range_s,
                       lam_range=f.lam_range, beta_range=f.beta_range)
    started = time.perf_counter()
    try:
        res = fit_oa_params(trials, bounds=bounds, max_evaluations=f.max_evaluations,
                            point_radius_m=p.task.point_radius_m,
                            onset_speed_m_per_s=p.timing.onset_speed_m_per_s)
    except FitError as err:
        return {"session_id": unit.session_id, "participant": unit.who,
                "unit_kind": unit.unit_kind, "blocks": list(unit.block_ordinals),
                "n_trials": len(trials), "error": str(err)}
    per_trial = [trajectory_rmse(res.params, [tr], point_radius_m=p.task.point_radius_m,
                                 onset_speed_m_per_s=p.timing.onset_speed_m_per_s)
                 for tr in trials]
    return {"session_id": unit.session_id, "participant": unit.who,
            "unit_kind": unit.unit_kind, "blocks": list(unit.block_ordinals),
            "n_trials": res.n_trials,
            "params": res.params.to_dict(), "rmse_m": res.rmse_m,
            "rmse_per_trial_m": per_trial,
            "fit_seconds": time.perf_counter() - started,
            "estimates": {name: e.stored() for name, e in res.estimates.items()}}


def fit_command(db: Path, out: Path, session_ids: Sequence[int] | None,
                kinds: Sequence[str] | None) -> int:
    """CLI entry; exit code 0. Bad input raises StationError (one line at the CLI)."""
    kinds = tuple(kinds or (BlockKind.INDIVIDUAL,))
    unknown = [k for k in kinds if k not in BLOCK_KINDS]
    if unknown:
        raise StationError(f"unknown block kind {unknown[0]!r}; valid: {', '.join(BLOCK_KINDS)}")
    if not Path(db).is_file():
        raise StationError(f"{db}: no such database file")
    with Store.open(db, create=False, readonly=True) as store:
        stored = [r.id for r in store.sessions_with_status(*SESSION_STATUSES)]
        if not stored:
            raise StationError(f"{db} holds no session")
        if session_ids:
            missing = [s for s in session_ids if s not in stored]
            if missing:
                raise StationError(f"{db} has no session {missing[0]} (sessions: "
                                   f"{', '.join(map(str, stored))})")
        units = _units(store, list(session_ids or stored), kinds)
        bar = ProgressBar()
        fits = []
        for i, u in enumerate(units):
            bar("fitting", i, len(units))
            fit = _fit_unit(store, u)
            if fit is not None:
                fits.append(fit)
        bar("fitting", len(units), len(units))
        dyad_sessions = [u.session_id for u in units if u.unit_kind == "pair"] or [
            sid for sid in (session_ids or stored)
            if store.get_session(sid).second_participant_id is not None]
    if not fits:
        hint = ("; the individual blocks of a dyad protocol have no obstacles: --blocks dyad "
                "fits each pair's coupled trials" if dyad_sessions and BlockKind.DYAD not in kinds
                else "")
        raise StationError(f"no successful trials with an obstacle in the completed "
                           f"{'/'.join(kinds)} blocks of the chosen sessions{hint}")
    out = Path(out)
    partial = out.with_name(out.name + ".partial")
    try:
        partial.write_text(json.dumps({"database": str(db), "blocks": list(kinds),
                                       "fits": fits}, indent=1), encoding="utf-8")
        os.replace(partial, out)
    except OSError as err:
        raise StationError(f"cannot write {out}: {err.strerror or err}") from None
    w = max(16, *(len(f["participant"]) for f in fits))
    print(f"{'session':>7}  {'participant':<{w}} {'blocks':<8} {'n':>3} {'RMSE':>8} {'fit':>6}  "
          "not pinned down")
    for f in fits:
        blocks = ",".join(str(o + 1) for o in f["blocks"])
        if "error" in f:
            print(f"{f['session_id']:>7}  {f['participant']:<{w}} {blocks:<8} {f['n_trials']:>3}  "
                  f"fit failed: {f['error']}")
            continue
        loose = [n for n, e in f["estimates"].items() if not e["pinned_down"]]
        print(f"{f['session_id']:>7}  {f['participant']:<{w}} {blocks:<8} {f['n_trials']:>3} "
              f"{1000 * f['rmse_m']:>6.2f}mm {f['fit_seconds']:>5.1f}s  "
              f"{', '.join(loose) if loose else '-'}")
    print(f"wrote {len(fits)} fit(s) to {out}", file=sys.stderr)
    return 0
