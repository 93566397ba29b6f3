"""Per-session results for the operator console: IP, collisions and TLX per block.

:func:`session_summary` reads one session of one database read-only and returns plain,
JSON-serialisable values (block ordinals as keys), using the report's definitions
(:mod:`station.analysis.metrics`): IP = ID/MT over successful trials, with MT from target
onset (``ip_bit_per_s``) and from movement onset (``ip_movement_onset_bit_per_s``) plus the
mean reaction time, collisions k/n over
trials ending success/collision/timeout, TLX raw and weighted recomputed from the stored
ratings and pair choices.
"""

from __future__ import annotations

from pathlib import Path

from station.analysis import metrics as m
from station.analysis.load import load_session
from station.analysis.selection import left_out_reasons
from station.vocabulary import COUNTED_OUTCOMES, TLX_SCALES, TrialOutcome


def session_summary(db_path: Path, session_id: int) -> dict:
    """IP, collisions and NASA-TLX per block of one session.

    Returns ``{"session_id", "unit", "status", "synthetic", "blocks": [...],
    "ip_by_block", "collisions_by_block", "tlx_by_block", "tlx_by_rater", "purpose",
    "left_out"}``; in a two-participant session each block names whose it is (``who``: A,
    B, or None for the block both drive) and ``tlx_by_rater`` lists each participant's
    (letter, raw, weighted) per block ordinal
    (``left_out``: why the study's results leave the session out, empty if they use it); the three ``*_by_block`` maps
    are keyed by block ordinal. Raises ``ReportError`` for an unknown session and the
    store's ``StoreError`` for an unusable file.
    """
    pooled = load_session(Path(db_path), int(session_id))
    s = pooled.sessions[0]
    # a two-participant session: participant A (first) and B, as the live station names them
    letters = {s["participant_id"]: "A"}
    if s.get("second_participant_id") is not None:
        letters[s["second_participant_id"]] = "B"
    letter_of_code = {s.get("participant"): "A", s.get("second_participant"): "B"}
    all_forms = m.tlx_forms(pooled.tlx, pooled.tlx_pairs)
    tlx = {}
    for r in all_forms:  # the first participant's form of each block (one participant: it)
        if r["block_ordinal"] not in tlx or r.get("rater") == s.get("participant"):
            tlx[r["block_ordinal"]] = r
    by_rater: dict[int, list] = {}
    for r in all_forms:
        by_rater.setdefault(r["block_ordinal"], []).append(
            (letter_of_code.get(r.get("rater"), r.get("rater")), r["raw"], r["weighted"]))
    blocks, ip, coll, forms = [], {}, {}, {}
    for b in pooled.blocks:
        o = b["ordinal"]
        trials = [t for t in pooled.trials if t["block_key"] == b["key"]]
        blocks.append({"ordinal": o, "kind": b["kind"], "status": b["status"],
                       "trials": len(trials), "trials_planned": b["n_trials_planned"],
                       "who": letters.get(b.get("participant_id"))
                       if len(letters) > 1 else None})
        both = m.block_ip(trials)
        n, n_mo = both["n_trials"], both["n_trials_movement_onset"]
        ip[o] = {"kind": b["kind"], "ip_bit_per_s": None if n == 0 else both["ip_bit_per_s"],
                 "ip_sd_bit_per_s": None if n < 2 else both["ip_sd_bit_per_s"], "n_trials": n,
                 "ip_movement_onset_bit_per_s":
                     None if n_mo == 0 else both["ip_movement_onset_bit_per_s"],
                 "ip_movement_onset_sd_bit_per_s":
                     None if n_mo < 2 else both["ip_movement_onset_sd_bit_per_s"],
                 "n_trials_movement_onset": n_mo,
                 "reaction_time_s": None if n == 0 else both["reaction_time_s"]}
        counted = [t for t in trials if t["outcome"] in COUNTED_OUTCOMES]
        k = sum(t["outcome"] == TrialOutcome.COLLISION for t in counted)
        coll[o] = {"kind": b["kind"], "collisions": k, "trials": len(counted),
                   "text": f"{k}/{len(counted)}"}
        f = tlx.get(o)
        forms[o] = None if f is None else {
            "kind": b["kind"], "ratings": {sc: f[sc] for sc in TLX_SCALES},
            "raw": f["raw"], "weighted": f["weighted"], "mismatch": f["mismatch"]}
    return {"session_id": s["id"], "unit": s["unit"], "status": s["status"],
            "synthetic": bool(s["synthetic"]), "blocks": blocks, "ip_by_block": ip,
            "collisions_by_block": coll, "tlx_by_block": forms,
            "tlx_by_rater": {o: sorted(v, key=lambda x: str(x[0])) for o, v in by_rater.items()
                             if len(letters) > 1},
            "purpose": s["purpose"], "left_out": left_out_reasons(s)}
