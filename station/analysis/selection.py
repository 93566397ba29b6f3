"""Which sessions the study's results use: completed study sessions that are not excluded.

A session is left out of the results for each of these reasons that applies to it (the
names ``station report --include`` takes back):

- ``aborted``, ``interrupted``, ``declined``: its status;
- ``unfinished``: still registered, consented, running, paused, in a break or fitting;
- ``pilot``, ``test``, ``demo``: its purpose (``sessions.purpose``) is not ``study``;
- ``excluded``: an operator excluded it, with a reason (``session_excluded`` event).

A session comes back only when every reason it has is included. Synthetic sessions
(``station simulate``) are judged like any other: the simulator stores them as completed
study sessions unless told otherwise, so a simulated cohort reports as before, marked
synthetic.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import replace

from station.analysis.load import Pooled
from station.vocabulary import SessionPurpose, SessionStatus

#: Every reason a session can be left out for, in the order the report lists them.
LEFT_OUT_REASONS: tuple[str, ...] = (
    SessionStatus.ABORTED.value, SessionStatus.INTERRUPTED.value, SessionStatus.DECLINED.value,
    "unfinished", SessionPurpose.PILOT.value, SessionPurpose.TEST.value,
    SessionPurpose.DEMO.value, "excluded")

_BY_STATUS = {SessionStatus.ABORTED: "aborted", SessionStatus.INTERRUPTED: "interrupted",
              SessionStatus.DECLINED: "declined", SessionStatus.COMPLETED: None}


def left_out_reasons(session: dict) -> list[str]:
    """The reasons (:data:`LEFT_OUT_REASONS`) a pooled session is left out for; empty for
    a completed study session that is not excluded."""
    reasons = []
    status = _BY_STATUS.get(session["status"], "unfinished")
    if status is not None:
        reasons.append(status)
    purpose = session.get("purpose") or SessionPurpose.STUDY
    if purpose != SessionPurpose.STUDY:
        reasons.append(str(purpose))
    if session.get("excluded") is not None:
        reasons.append("excluded")
    return reasons


def _why(session: dict, reasons: list[str]) -> str:
    return "; ".join(f"excluded: {session['excluded']}" if r == "excluded"
                     else f"purpose {r}" if r in SessionPurpose.__members__.values()
                     else r for r in reasons)


def select_sessions(pooled: Pooled, include: Collection[str] = ()) -> Pooled:
    """The pooled data of the sessions the results use, with ``left_out`` listing the
    others and why. ``include``: reasons whose sessions are used anyway."""
    unknown = sorted(set(include) - set(LEFT_OUT_REASONS))
    if unknown:
        raise ValueError(f"unknown reasons to include: {', '.join(unknown)}; "
                         f"valid: {', '.join(LEFT_OUT_REASONS)}")
    keep, left_out = set(), []
    for s in pooled.sessions:
        reasons = left_out_reasons(s)
        if set(reasons) <= set(include):
            keep.add(s["key"])
            continue
        pooled.sources[s["source"]].sessions -= 1
        left_out.append({"unit": s["unit"], "station": s["station_id"][:8], "session_id": s["id"],
                         "status": s["status"], "purpose": s.get("purpose") or "study",
                         "synthetic": int(bool(s["synthetic"])), "why": _why(s, reasons)})
    return replace(
        pooled,
        sessions=[s for s in pooled.sessions if s["key"] in keep],
        blocks=[b for b in pooled.blocks if b["session_key"] in keep],
        trials=[t for t in pooled.trials if t["session_key"] in keep],
        tlx=[f for f in pooled.tlx if f["session_key"] in keep],
        tlx_pairs=[p for p in pooled.tlx_pairs if p["session_key"] in keep],
        fits=[f for f in pooled.fits if f["session_key"] in keep],
        left_out=pooled.left_out + left_out,
        included=tuple(sorted(set(include))))
