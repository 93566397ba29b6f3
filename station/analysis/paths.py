"""Mean movement paths per target distance: participants' individual trials and the fitted
OA model (the paper's motion figure). Pure numerics; samples are passed in.

Frame: every path is expressed in the trial's own start->target frame, progress
s = (x - start).u / D (0 at the start, 1 at the target centre) and the lateral offset
(positive left of the start->target direction), then resampled on a common grid of s
(:func:`station.analysis.metrics.resample_lateral`).

Side alignment: the obstacle sits on the start-target line, so paths pass it on either
side and a plain mean would cancel out. Right-passing paths (``trials.side_passed = -1``;
when unknown, the sign of the offset at the obstacle) are mirrored onto the left side
before averaging; the model's paths are mirrored when its fitted ``side`` is -1. The
figure caption says how many human trials were mirrored.

The resampled path stops where the path last gained progress; the rest of the reach and
dwell (at the target, often sideways) is summarised by the path's end position, which the
figure joins to the curve.

Human mean: per unit the mean over its successful individual trials at that distance
(all widths), then the mean over units. Model: per session the noise-free rollout of its
fit (:func:`station.model.oa.rollout`, from rest at the start, no reaction time) for each
condition of that distance in the session's trials, averaged over the widths, then over
sessions.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from station.analysis.metrics import end_point, mean_path, resample_lateral, to_frame
from station.model.geometry import TrialGeometry
from station.model.oa import OAParams, rollout

GRID = np.linspace(0.0, 1.0, 101)
ROLLOUT_S = 3.0  # long enough for the fitted models to settle in every target (MT ~ 1 s)


@dataclass
class DistancePaths:
    """Mean paths at one target distance (lateral offsets in metres on ``GRID``)."""

    distance_m: float
    obstacle: tuple[float, float, float, float]  # (lateral_a, along_a, lateral_b, along_b) [m]
    widths_m: list[float]
    human: dict[str, np.ndarray] = field(default_factory=dict)
    model: dict[str, np.ndarray] = field(default_factory=dict)
    human_end: dict[str, tuple[float, float]] = field(default_factory=dict)
    model_end: dict[str, tuple[float, float]] = field(default_factory=dict)
    n_trials: int = 0
    n_mirrored: int = 0

    def mean(self, which: str) -> tuple[np.ndarray, tuple[float, float]]:
        """Mean over units of the lateral paths and of the end positions (lateral, progress)."""
        paths = self.human if which == "human" else self.model
        ends = self.human_end if which == "human" else self.model_end
        if not paths:
            return np.full(GRID.size, np.nan), (np.nan, np.nan)
        e = np.mean(list(ends.values()), axis=0)
        return mean_path(list(paths.values()))[0], (float(e[0]), float(e[1]))


def geometry_of(trial: Mapping) -> TrialGeometry:
    """The trial's geometry from its row (metres, task plane)."""
    return TrialGeometry(trial["start_x"], trial["start_y"], trial["target_x"], trial["target_y"],
                         trial["target_width_m"], trial["obstacle_ax"], trial["obstacle_ay"],
                         trial["obstacle_bx"], trial["obstacle_by"])


def _obstacle_in_frame(trial: Mapping) -> tuple[float, float, float, float]:
    ends = np.array([[trial["obstacle_ax"], trial["obstacle_ay"]],
                     [trial["obstacle_bx"], trial["obstacle_by"]]])
    start, target = (trial["start_x"], trial["start_y"]), (trial["target_x"], trial["target_y"])
    s, lat = to_frame(ends, start, target)
    d = float(trial["target_distance_m"])
    return float(lat[0]), float(s[0] * d), float(lat[1]), float(s[1] * d)


def _mirror(trial: Mapping, xy: np.ndarray) -> bool:
    if trial.get("side_passed") is not None:
        return trial["side_passed"] == -1
    start, target = (trial["start_x"], trial["start_y"]), (trial["target_x"], trial["target_y"])
    s, lat = to_frame(xy, start, target)
    past = np.nonzero(s >= 0.5)[0]
    return bool(past.size and lat[past[0]] < 0)


def mean_paths(trials: Sequence[Mapping], samples: Mapping[tuple, np.ndarray],
               fits: Mapping[tuple, Mapping]) -> list[DistancePaths]:
    """Mean paths per target distance.

    ``trials``: successful individual trials with an obstacle; ``samples``: trial key ->
    (n, 3) ``t, x, y`` of reach + dwell; ``fits``: session key -> fit row (``params`` dict).
    """
    out = []
    for d in sorted({round(t["target_distance_m"], 6) for t in trials}):
        mine = [t for t in trials if round(t["target_distance_m"], 6) == d]
        dp = DistancePaths(d, _obstacle_in_frame(mine[0]),
                           sorted({t["target_width_m"] for t in mine}))
        per_unit: dict[str, list[np.ndarray]] = {}
        ends: dict[str, list[tuple[float, float]]] = {}
        for t in mine:
            xy = samples.get(t["key"])
            if xy is None or len(xy) < 2:
                continue
            xy = xy[:, 1:3]
            flip = _mirror(t, xy)
            dp.n_mirrored += flip
            dp.n_trials += 1
            ax = ((t["start_x"], t["start_y"]), (t["target_x"], t["target_y"]))
            per_unit.setdefault(t["unit"], []).append(resample_lateral(xy, *ax, GRID, flip))
            ends.setdefault(t["unit"], []).append(end_point(xy, *ax, flip))
        dp.human = {u: mean_path(p)[0] for u, p in per_unit.items()}
        dp.human_end = {u: tuple(np.mean(e, axis=0)) for u, e in ends.items()}
        dp.model, dp.model_end = _model_paths(mine, fits)
        out.append(dp)
    return out


def _model_paths(trials: Sequence[Mapping], fits: Mapping[tuple, Mapping]):
    """Per session with a fit: the rollout averaged over the widths of these trials
    (lateral paths and end positions, keyed by unit; a unit's later sessions get
    ``unit sN`` keys)."""
    conditions: dict[tuple, dict[float, Mapping]] = {}
    for t in trials:
        conditions.setdefault(t["session_key"], {}).setdefault(t["target_width_m"], t)
    out, out_end = {}, {}
    for session_key, by_width in conditions.items():
        fit = fits.get(session_key)
        if fit is None:
            continue
        params = OAParams.from_dict(fit["params"])
        flip = params.side == -1
        paths, ends = [], []
        for t in by_width.values():
            _, xs, ys, _, _ = rollout(params, geometry_of(t), ROLLOUT_S)
            xy = np.column_stack((xs, ys))
            ax = ((t["start_x"], t["start_y"]), (t["target_x"], t["target_y"]))
            paths.append(resample_lateral(xy, *ax, GRID, flip))
            ends.append(end_point(xy, *ax, flip))
        key = fit["unit"] if fit["unit"] not in out else f"{fit['unit']} s{session_key[1]}"
        out[key] = mean_path(paths)[0]
        out_end[key] = tuple(np.mean(ends, axis=0))
    return out, out_end
