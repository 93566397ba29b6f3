"""The robot partner's model named by a protocol (``robot_model = "typical_pair.json"``).

By default the robot partner runs the OA model fitted to the participant's own individual
block. A protocol may instead name a ``station fit`` JSON file, on a robot block or at
protocol level (the block's wins): the study design in which the robot behaves like a
typical human pair (``station fit DB --blocks dyad --session ID``). The fit after the
individual block still runs and is stored; only the robot's parameters change.

The file must hold exactly one successful fit (``fits[0].params``, OA parameters as
:meth:`station.model.oa.OAParams.to_dict` writes them). A relative path is read from the
protocol file's folder. The file is read when the protocol is loaded (``station protocol
check``, ``station serve``, ``station simulate``); a bad file is one error line naming it.
A session stores the model it was created with (event :data:`ROBOT_MODEL_EVENT`, with the
file's SHA-256), so a resumed session and its analysis never read the file again.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from station.errors import ProtocolError
from station.model.oa import OAParams
from station.vocabulary import RobotModelSide

#: The event a session logs at creation for each robot block driven by a robot_model file.
ROBOT_MODEL_EVENT = "robot_model_loaded"


@dataclass(frozen=True)
class RobotModel:
    """One robot_model file's fit: whose model it is and its OA parameters."""

    source: str  #: the path as the protocol names it
    path: str  #: the file read (absolute)
    sha256: str  #: hex digest of the file's bytes
    unit: str  #: who the fit describes (a participant code, or "A+B" for a pair)
    unit_kind: str  #: "participant" or "pair"
    session_id: int | None  #: the fitted session in the fit's database
    database: str  #: the database the fit was made from
    n_trials: int
    rmse_m: float | None
    params: OAParams
    #: the protocol's ``robot_model_side`` (:class:`station.vocabulary.RobotModelSide`); a
    #: session stored before the setting existed ran the file's side: "model"
    side_mode: str = RobotModelSide.MODEL.value

    def params_for(self, participant_side: int) -> OAParams:
        """The parameters that drive the robot of a participant whose own fit passes on
        ``participant_side`` (+1/-1): the file's, mirrored to that side under
        ``side_mode = "participant"`` (the obstacle lies on the start-target line, so the
        mirrored model is the same model reflected about that line)."""
        if self.side_mode == RobotModelSide.PARTICIPANT and participant_side in (1, -1):
            return replace(self.params, side=int(participant_side))
        return self.params

    def describe(self) -> str:
        """E.g. ``typical_pair.json (pair SIM-1-001+SIM-1-002, 76 trials, RMSE 2.19 mm)``."""
        rmse = "" if self.rmse_m is None else f", RMSE {1000 * self.rmse_m:.2f} mm"
        return f"{self.source} ({self.unit_kind} {self.unit}, {self.n_trials} trials{rmse})"

    def to_event(self, block_ordinal: int) -> dict[str, Any]:
        """The detail of the :data:`ROBOT_MODEL_EVENT` of one robot block."""
        return {"block_ordinal": block_ordinal, "source": self.source, "path": self.path,
                "sha256": self.sha256, "unit": self.unit, "unit_kind": self.unit_kind,
                "session_id": self.session_id, "database": self.database,
                "n_trials": self.n_trials, "rmse_m": self.rmse_m,
                "params": self.params.to_dict(), "side_mode": self.side_mode}

    @classmethod
    def from_event(cls, detail: dict[str, Any]) -> "RobotModel":
        return cls(source=detail["source"], path=detail["path"], sha256=detail["sha256"],
                   unit=detail["unit"], unit_kind=detail["unit_kind"],
                   session_id=detail.get("session_id"), database=detail.get("database", ""),
                   n_trials=int(detail["n_trials"]), rmse_m=detail.get("rmse_m"),
                   params=OAParams.from_dict(detail["params"]),
                   side_mode=detail.get("side_mode", RobotModelSide.MODEL.value))


def read_robot_model(source: str, base_dir: Path, where: str) -> RobotModel:
    """Read and check one robot_model file (``where``: the protocol key, for the error
    line). Raises :class:`ProtocolError` with one line naming the file and the problem."""
    path = Path(source).expanduser()
    if not path.is_absolute():
        path = base_dir / path

    def bad(problem: str) -> ProtocolError:
        return ProtocolError(f"{where}: {source}: {problem}")

    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise bad("no such file (a `station fit` JSON; a relative path is read from "
                  "the protocol file's folder)") from None
    except OSError as err:
        raise bad(f"cannot read: {err.strerror or err}") from None
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise bad(f"not a JSON file ({err})") from None
    except RecursionError:
        raise bad("not a `station fit` file (values nested too deep)") from None
    fits = data.get("fits") if isinstance(data, dict) else None
    if not isinstance(fits, list):
        raise bad("not a `station fit` file (no \"fits\" list)") from None
    good = [f for f in fits if isinstance(f, dict) and isinstance(f.get("params"), dict)]
    if len(good) != 1:
        names = ", ".join(str(f.get("participant", "?")) for f in good) or "none"
        raise bad(f"holds {len(good)} successful fits ({names}); the robot needs "
                  "exactly one: write one unit's fit with `station fit ... --session ID`") from None
    fit = good[0]
    try:
        params = OAParams.from_dict(fit["params"])
    except (TypeError, ValueError) as err:
        raise bad(f"its parameters are not OA parameters ({err})") from None
    values = [getattr(params, k) for k in params.__dataclass_fields__]
    if not all(math.isfinite(v) for v in values) or params.side not in (1, -1):
        raise bad("its parameters are not finite numbers with side +1 or -1") from None
    rmse = fit.get("rmse_m")
    unit = str(fit.get("participant", "?"))
    # files written before station fit named the unit kind: a pair's unit is "A+B"
    kind = fit.get("unit_kind") or ("pair" if "+" in unit else "participant")
    return RobotModel(source=source, path=str(path.resolve()),
                      sha256=hashlib.sha256(raw).hexdigest(),
                      unit=unit, unit_kind=str(kind),
                      session_id=fit.get("session_id"), database=str(data.get("database", "")),
                      n_trials=int(fit.get("n_trials", 0)),
                      rmse_m=None if rmse is None else float(rmse), params=params)


def robot_models(protocol, base_dir: Path, protocol_source: str = "<protocol>"
                 ) -> dict[int, RobotModel]:
    """Protocol block index -> the :class:`RobotModel` that drives that robot block, for
    the blocks with a robot_model (their own, else the protocol's); each file read once."""
    read: dict[str, RobotModel] = {}
    out: dict[int, RobotModel] = {}
    for i, block in enumerate(protocol.blocks):
        source = protocol.robot_model_for(i)
        if source is None:
            continue
        where = f"{protocol_source}: " + (f"blocks[{i}].robot_model" if block.robot_model
                                          else "robot_model")
        if source not in read:
            read[source] = replace(read_robot_model(source, base_dir, where),
                                   side_mode=str(protocol.robot_model_side))
        out[i] = read[source]
    return out
