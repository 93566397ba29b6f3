"""Everything the report shows, computed from the pooled data (no file output here).

:func:`analyse` runs the metrics (:mod:`~station.analysis.metrics`), the directional checks
(:mod:`~station.analysis.checks`), data quality (:mod:`~station.analysis.quality`) and
the mean paths (:mod:`~station.analysis.paths`, which reads the needed samples).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from station.analysis import checks as chk
from station.analysis import dyad as dy
from station.analysis import metrics as m
from station.analysis import provenance as prov
from station.analysis import recovery as rec
from station.analysis.labels import kind_labels
from station.analysis.load import Pooled, read_paths
from station.analysis.paths import DistancePaths, mean_paths
from station.analysis.quality import fit_rows, missing_notes, session_quality
from station.model.oa import OAParams
from station.vocabulary import BlockKind, TrialOutcome


@dataclass
class Results:
    """The computed tables (lists of dicts), figure inputs, checks and notes."""

    pooled: Pooled
    ip_rows: list[dict]
    ip_summary: list[dict]
    collision_counts: dict
    collision_layout: list[dict]
    collisions_by_distance: list[dict]
    tlx_rows: list[dict]
    tlx_summary: list[dict]
    regressions: list[dict]
    fitts_points: dict[str, tuple[np.ndarray, np.ndarray]]
    fitts_points_movement_onset: dict[str, tuple[np.ndarray, np.ndarray]]
    paths: list[DistancePaths]
    fits: list[dict]
    quality: list[dict]
    checks: list[chk.Check]
    notes: list[str] = field(default_factory=list)
    #: synthetic data only (station.analysis.recovery): fitted vs true, held-out errors
    recovery: list[dict] = field(default_factory=list)
    held_out: list[dict] = field(default_factory=list)
    #: human dyads (station.analysis.dyad): one result per pair and its tables
    pairs: list[dy.PairResult] = field(default_factory=list)
    dyad_roles: list[dict] = field(default_factory=list)
    dyad_pairs: list[dict] = field(default_factory=list)
    dyad_trials: list[dict] = field(default_factory=list)
    #: what drove each robot block (station.analysis.provenance)
    robot_models: list[dict] = field(default_factory=list)

    @property
    def kind_labels(self) -> dict[str, str]:
        """Block kind -> label for figures and tables, with the coefficients K_l the pooled
        blocks stored (:func:`station.analysis.labels.kind_labels`)."""
        return kind_labels(self.pooled.blocks)

    @property
    def synthetic_label(self) -> str:
        """Empty for real data, else the marking for figures and HTML."""
        n, k = len(self.pooled.sessions), self.pooled.n_synthetic_sessions
        if k == 0:
            return ""
        if k == n:
            return "SYNTHETIC DATA (simulated participants)"
        return f"CONTAINS SYNTHETIC DATA ({k} of {n} sessions simulated)"


def analyse(pooled: Pooled, progress: Callable[[str], None] = lambda _: None,
            recovery_folds: int = 5) -> Results:
    """Compute every table, check and figure input of the report (``recovery_folds``: folds
    of the held-out recovery study on synthetic sessions; < 2 leaves it out)."""
    trials = pooled.trials
    ip_rows = m.ip_table(trials)
    counts = m.collision_counts(trials)
    kinds = m.kind_order([t["kind"] for t in trials]
                         + [k for s in pooled.sessions for k in (s["block_order"] or [])])
    by_distance = m.collisions_by_distance(trials)
    tlx_rows = m.tlx_forms(pooled.tlx, pooled.tlx_pairs)
    progress("reading the paths of the individual trials")
    notes: list[str] = []
    paths = _paths(pooled, _session_fits(pooled, notes))
    quality = session_quality(pooled)
    notes = missing_notes(pooled, quality) + notes
    mismatches = [r for r in tlx_rows if r["mismatch"]]
    if mismatches:
        notes.append(f"{len(mismatches)} TLX forms whose stored scores differ from the scores "
                     "recomputed from the ratings and pair choices (marked in the TLX table)")
    cases = rec.synthetic_cases(pooled) if pooled.n_synthetic_sessions else []
    recovery = rec.recovery_rows(cases)
    held_out = rec.held_out_rows(cases, recovery_folds, progress=progress)
    pairs = dy.analyse_pairs(pooled, ip_rows, counts, progress)
    roles = dy.role_rows(pairs)
    robot_models = prov.robot_model_rows(pooled)
    return Results(
        robot_models=robot_models, recovery=recovery, held_out=held_out, pairs=pairs, dyad_roles=roles,
        dyad_pairs=dy.pair_rows(pairs), dyad_trials=dy.trial_rows(pairs),
        pooled=pooled, ip_rows=ip_rows, ip_summary=m.ip_summary(ip_rows),
        collision_counts=counts,
        collision_layout=m.collision_layout(counts, pooled.block_units, kinds),
        collisions_by_distance=by_distance, tlx_rows=tlx_rows,
        tlx_summary=m.tlx_summary(tlx_rows), regressions=m.regressions_by_kind(trials),
        fitts_points=m.fitts_points(trials),
        fitts_points_movement_onset=m.fitts_points(trials, movement_onset=True), paths=paths, fits=_fits_with_use(fit_rows(pooled), robot_models), quality=quality,
        checks=chk.run_checks(chk.CheckInputs(
            ip_rows=ip_rows, collision_counts=counts,
            collisions_by_unit_distance=m.collisions_by_distance(trials, by_unit=True),
            tlx_rows=tlx_rows, role_rows=roles)),
        notes=notes)


def _fits_with_use(fits: list[dict], robot_models: list[dict]) -> list[dict]:
    """``fits.csv`` rows with ``drove_robot_blocks``: the robot block kinds each fit drove
    ("none (robot_model file)" where the protocol's file drove that session's robot)."""
    used = prov.drove(robot_models)
    by_file = {(r["station"], r["session_id"]) for r in robot_models
               if r["driven_by"] == prov.MODEL_FILE}
    for f in fits:
        kinds = used.get((f["station"], f["session_id"], f["fit_id"]), [])
        f["drove_robot_blocks"] = ", ".join(kinds) or (
            "none (robot_model file)" if (f["station"], f["session_id"]) in by_file else "none")
    return fits


def ip_both_definitions(trials: list[dict]) -> list[dict]:
    """Per block kind, IP under both MT definitions for the console's results table.

    ``trials``: trial rows as loaded (:mod:`station.analysis.load`; one session's or
    pooled). Each row: kind, n_trials, ip_bit_per_s (MT from target onset),
    ip_movement_onset_bit_per_s (MT from movement onset), their SDs over trials,
    n_trials_movement_onset and the mean reaction_time_s (see
    :func:`station.analysis.metrics.block_ip`).
    """
    kinds = m.kind_order(t["kind"] for t in trials)
    return [{"kind": k, **m.block_ip(t for t in trials if t["kind"] == k)} for k in kinds]


def _session_fits(pooled: Pooled, notes: list[str]) -> dict[tuple, dict]:
    """Session key -> the fit that drove its robot blocks (else the latest accepted, else
    the latest fit); fits whose parameters this version cannot read are noted and skipped."""
    used = Counter((b["session_key"], b["fit_id"]) for b in pooled.blocks if b["fit_id"])
    out = {}
    for s in pooled.sessions:
        mine = [f for f in pooled.fits if f["session_key"] == s["key"]]
        if not mine:
            continue
        driving = [f for f in mine if used[(s["key"], f["id"])]]
        accepted = [f for f in mine if f["accepted"] == 1]
        fit = (driving or accepted or mine)[-1]
        try:
            OAParams.from_dict(fit["params"])
        except (TypeError, ValueError) as err:
            notes.append(f"{s['unit']} (session {s['id']}): fit {fit['id']} has parameters "
                         f"this version cannot use ({err}); its model path is left out")
            continue
        out[s["key"]] = fit
    return out


def _paths(pooled: Pooled, fits: dict[tuple, dict]) -> list[DistancePaths]:
    chosen = [t for t in pooled.trials if t["kind"] == BlockKind.INDIVIDUAL and t["outcome"] == TrialOutcome.SUCCESS
              and t["has_obstacle"]]
    return mean_paths(chosen, read_paths(pooled, chosen), fits)
