"""Data quality and completeness of the pooled data, and the fitted OA models (pure).

Per session: blocks completed, trials recorded vs planned, aborted trials (and of them
those the external device's stream ended, ``aborted_device_stale``, those the loop
could not keep time in, ``aborted_missed_deadlines``, and those a device sending only
forces over the limit ended, ``aborted_device_over_limit``), timeouts, successes
without an MT, TLX forms present vs expected (one per completed block and rater
when the protocol collects the TLX), missed control-loop deadlines, interruptions and the
fit. A block one participant of a dyad did alone expects that participant's form
only (:func:`block_raters`). :func:`missing_notes` turns the gaps into sentences for the top of the report.
"""

from __future__ import annotations

import json

from collections.abc import Sequence

from station.analysis.load import Pooled
from station.analysis.metrics import kind_order
from station.vocabulary import BlockStatus, TrialAbortReason, TrialOutcome

COMPLETED = BlockStatus.COMPLETED


def short_station(station_id: str) -> str:
    """First 8 characters of a station UUID (enough to tell stations apart in a table)."""
    return station_id[:8]


def block_raters(session: dict, block: dict) -> list[str]:
    """Who rates ``block`` on the NASA-TLX: the one participant of a block done alone in
    a dyad session (``blocks.participant_id``, e.g. each person's individual block), else
    every participant of the session."""
    if block.get("participant_id") is not None and len(session["raters"]) > 1:
        return [block["unit"]]
    return list(session["raters"])


def session_quality(pooled: Pooled) -> list[dict]:
    """One row per session (see the module docstring)."""
    rows = []
    for s in pooled.sessions:
        blocks = [b for b in pooled.blocks if b["session_key"] == s["key"]]
        trials = [t for t in pooled.trials if t["session_key"] == s["key"]]
        forms = [f for f in pooled.tlx if f["session_key"] == s["key"]]
        fits = [f for f in pooled.fits if f["session_key"] == s["key"]]
        done = [b for b in blocks if b["status"] == COMPLETED]
        have = {(f["block_key"], f["rater"]) for f in forms}
        expected = [(b, r) for b in done for r in block_raters(s, b)] \
            if s["tlx_expected"] else []
        missing_tlx = [f"{b['kind']} ({r})" if len(s["raters"]) > 1 else b["kind"]
                       for b, r in expected if (b["key"], r) not in have]
        outcomes = [t["outcome"] for t in trials]
        fit = fits[-1] if fits else None
        rows.append({
            "unit": s["unit"], "station": short_station(s["station_id"]), "session_id": s["id"],
            "protocol": s["protocol_name"], "status": s["status"], "synthetic": int(s["synthetic"]),
            "blocks_completed": len(done), "blocks": len(blocks),
            "unfinished_blocks": ", ".join(f"{b['kind']} ({b['status']})" for b in blocks
                                           if b["status"] != COMPLETED),
            "trials": len(trials), "trials_planned": sum(b["n_trials_planned"] for b in blocks),
            **{o.value: outcomes.count(o) for o in TrialOutcome},
            # a file from before schema version 7 has no abort_reason: none counted
            "aborted_device_stale": sum(1 for t in trials if t.get("abort_reason")
                                        == TrialAbortReason.DEVICE_STALE),
            "aborted_missed_deadlines": sum(1 for t in trials if t.get("abort_reason")
                                            == TrialAbortReason.MISSED_DEADLINES),
            "aborted_device_over_limit": sum(1 for t in trials if t.get("abort_reason")
                                             == TrialAbortReason.DEVICE_OVER_LIMIT),
            "success_without_mt": sum(1 for t in trials if t["outcome"] == TrialOutcome.SUCCESS
                                      and not (t["movement_time_s"] or 0) > 0),
            "tlx_forms": len(forms),
            "tlx_expected": len(expected),
            "missing_tlx": ", ".join(missing_tlx),
            "missed_deadlines": sum(t["missed_deadlines"] for t in trials),
            "trials_with_missed_deadlines": sum(1 for t in trials if t["missed_deadlines"] > 0),
            "interruptions": s["interruptions"],
            "fit_rmse_mm": None if fit is None or fit["rmse_m"] is None else 1000 * fit["rmse_m"],
        })
    return rows


def missing_notes(pooled: Pooled, quality: Sequence[dict]) -> list[str]:
    """Sentences naming what is missing or unfinished (empty when the data is complete)."""
    notes = []
    if not pooled.sessions:
        notes.append("no session is used: every session in the databases is left out (see "
                     "Sessions left out)" if pooled.left_out else "the databases hold no session")
    for q in quality:
        who = f"{q['unit']} (session {q['session_id']}, station {q['station']})"
        if q["status"] != COMPLETED:
            notes.append(f"{who}: session is '{q['status']}', not completed")
        if q["unfinished_blocks"]:
            notes.append(f"{who}: blocks not completed: {q['unfinished_blocks']}")
        if q["trials"] < q["trials_planned"]:
            notes.append(f"{who}: {q['trials']} of {q['trials_planned']} planned trials recorded")
        if q["missing_tlx"]:
            notes.append(f"{who}: no NASA-TLX for {q['missing_tlx']}")
        if q["success_without_mt"]:
            notes.append(f"{who}: {q['success_without_mt']} successful trials without MT "
                         "(left out of IP)")
    planned = kind_order(k for s in pooled.sessions for k in (s["block_order"] or []))
    present = set(kind_order(t["kind"] for t in pooled.trials))
    absent = [k for k in planned if k not in present]
    if absent:
        notes.append("block kinds in the protocols but without any trial in the data: "
                     + ", ".join(absent))
    pairless = [f for f in pooled.tlx if f["weighted_score"] is None]
    if pairless:
        notes.append(f"{len(pairless)} TLX forms have no weighted score (no pairwise comparisons)")
    return notes


def _not_pinned(detail) -> str:
    """The fitted quantities whose 95 % interval is wider than their value (the fit's
    ``detail.estimates``; station.model.fit), or '-' if the fit has no uncertainty."""
    if isinstance(detail, str):
        try:
            detail = json.loads(detail)
        except ValueError:
            detail = None
    est = (detail or {}).get("estimates") if isinstance(detail, dict) else None
    if not est:
        return "-"
    return " ".join(k for k, e in est.items() if not e.get("pinned_down")) or "none"


def fit_rows(pooled: Pooled) -> list[dict]:
    """Every stored fit: unit, session, parameters (SI, as stored), RMSE, trials, decision."""
    rows = []
    for f in pooled.fits:
        rows.append({"unit": f["unit"], "station": short_station(f["key"][0]),
                     "session_id": f["session_key"][1], "fit_id": f["id"],
                     "rmse_mm": None if f["rmse_m"] is None else 1000 * f["rmse_m"],
                     "n_trials": f["n_trials"], "fit_seconds": f["fit_seconds"],
                     "accepted": f["accepted"],
                     "not_pinned_down": _not_pinned(f.get("detail")),
                     **{k: v for k, v in sorted(f["params"].items())}})
    return rows
