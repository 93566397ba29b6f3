"""What drove the robot in each robot block: the participant's own fit or a protocol's
``robot_model`` file (pure; ``robot_models.csv``).

A robot block runs the OA parameters of the session's accepted fit of the individual block
(``blocks.fit_id``) unless the protocol named a ``robot_model`` file: then the session
stored, at creation, one ``robot_model_loaded`` event per robot block with the file's path,
SHA-256, whose fit it is and its parameters (:mod:`station.protocol.robot_model`), and the
``robot_model_side`` it ran with. Under ``robot_model_side = "participant"`` the file's
model is mirrored to the side of the participant's own fit (``params.side``); under
``"model"`` (and in sessions stored before the setting existed) it keeps the file's side.
The rows here restate exactly what :meth:`station.session.engine.SessionEngine.trial_setup`
gave the robot.
"""

from __future__ import annotations

import json
from collections.abc import Mapping

from station.analysis.load import Pooled
from station.analysis.quality import short_station
from station.vocabulary import COUNTED_OUTCOMES, ROBOT_KINDS, RobotModelSide, TrialOutcome

OWN_FIT = "participant's own fit"
MODEL_FILE = "robot_model file"

#: The columns of ``robot_models.csv``, one row per robot block.
ROBOT_MODEL_COLUMNS = (
    "unit", "station", "session_id", "block_ordinal", "kind", "leader_coefficient",
    "driven_by", "fit_id", "model_file", "model_path", "model_sha256", "model_unit",
    "model_unit_kind", "model_session_id", "model_database", "model_n_trials",
    "robot_model_side", "model_side", "participant_side", "robot_side", "robot_params",
    "collisions")


def _side(params: Mapping | None) -> int | None:
    if not params or params.get("side") not in (1, -1):
        return None
    return int(params["side"])


def robot_model_rows(pooled: Pooled) -> list[dict]:
    """One row per robot block of the pooled sessions (:data:`ROBOT_MODEL_COLUMNS`):
    what drove the robot, the parameters it ran (``robot_params``, JSON, SI units) and the
    block's collisions k/n."""
    fits = {(f["session_key"], f["id"]): f for f in pooled.fits}
    sessions = {s["key"]: s for s in pooled.sessions}
    counted: dict[tuple, list[int]] = {}
    for t in pooled.trials:
        if t["outcome"] in COUNTED_OUTCOMES:
            c = counted.setdefault(t["block_key"], [0, 0])
            c[0] += t["outcome"] == TrialOutcome.COLLISION
            c[1] += 1
    rows = []
    for b in pooled.blocks:
        if b["kind"] not in ROBOT_KINDS:
            continue
        s = sessions[b["session_key"]]
        fit = fits.get((b["session_key"], b["fit_id"])) if b["fit_id"] else None
        own = fit["params"] if fit else None
        event = (s.get("robot_models") or {}).get(int(b["id"]))
        k, n = counted.get(b["key"], (0, 0))
        row = {"unit": b["unit"], "station": short_station(s["station_id"]),
               "session_id": s["id"], "block_ordinal": b["ordinal"], "kind": b["kind"],
               "leader_coefficient": b["leader_coefficient"], "fit_id": b["fit_id"],
               "participant_side": _side(own), "collisions": f"{k}/{n}"}
        if event is None:
            row.update(driven_by=OWN_FIT, robot_side=_side(own),
                       robot_params=json.dumps(own, sort_keys=True) if own else None)
        else:
            mode = event.get("side_mode", RobotModelSide.MODEL.value)
            params = dict(event["params"])
            model_side = _side(params)
            if mode == RobotModelSide.PARTICIPANT and _side(own) is not None:
                params["side"] = _side(own)
            row.update(driven_by=MODEL_FILE, model_file=event["source"],
                       model_path=event["path"], model_sha256=event["sha256"],
                       model_unit=event["unit"], model_unit_kind=event["unit_kind"],
                       model_session_id=event.get("session_id"),
                       model_database=event.get("database"),
                       model_n_trials=event.get("n_trials"), robot_model_side=mode,
                       model_side=model_side, robot_side=_side(params),
                       robot_params=json.dumps(params, sort_keys=True))
        rows.append({c: row.get(c) for c in ROBOT_MODEL_COLUMNS})
    return rows


def drove(rows: list[dict]) -> dict[tuple[str, int, int], list[str]]:
    """(station, session id, fit id) -> the robot block kinds that fit drove."""
    out: dict[tuple[str, int, int], list[str]] = {}
    for r in rows:
        if r["driven_by"] == OWN_FIT and r["fit_id"] is not None:
            out.setdefault((r["station"], r["session_id"], r["fit_id"]), []).append(r["kind"])
    return out
