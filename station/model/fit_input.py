"""Stored trials as fit input: the one converter from a recorded trial to an ObservedTrial.

The live fit (:mod:`station.session.engine`, ``station fit``), the recovery study
(:mod:`station.analysis.recovery`) and the human dyads' pair model
(:mod:`station.analysis.dyad`) all turn stored trials into
:class:`~station.model.fit.ObservedTrial` here, so they fit the same trials the same way.

A trial is fit input when it is a success with a movement onset and an obstacle of
non-zero length (the fit needs the obstacle geometry: :func:`fit_usable`); its path is the
reach and dwell samples (the return, without obstacle, is left out). Pure: the trial and
its samples are given (the store's ``Trial`` rows and ``samples_of`` tuples fit the
protocols below); :func:`observed_trials` reads them through the reader it is given.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from station.model.fit import ObservedTrial
from station.model.geometry import TrialGeometry
from station.vocabulary import Phase, SampleColumn, TrialOutcome


class StoredTrial(Protocol):
    """What the converter reads of a stored trial (the ``trials`` columns of that name)."""

    @property
    def id(self) -> int: ...
    @property
    def outcome(self) -> str: ...
    @property
    def onset_s(self) -> float | None: ...
    @property
    def side_passed(self) -> int | None: ...
    @property
    def start_x(self) -> float: ...
    @property
    def start_y(self) -> float: ...
    @property
    def target_x(self) -> float: ...
    @property
    def target_y(self) -> float: ...
    @property
    def target_width_m(self) -> float: ...
    @property
    def obstacle_ax(self) -> float | None: ...
    @property
    def obstacle_ay(self) -> float | None: ...
    @property
    def obstacle_bx(self) -> float | None: ...
    @property
    def obstacle_by(self) -> float | None: ...


class TrialReader(Protocol):
    """Where :func:`observed_trials` reads a block's trials and their samples (the store)."""

    def trials_of(self, block_id: int) -> Sequence[StoredTrial]: ...
    def samples_of(self, trial_id: int) -> Sequence[tuple[Any, ...]]: ...


def fit_usable(trial: StoredTrial) -> bool:
    """True for a stored trial the fit can use: a success with a movement onset and an
    obstacle of non-zero length (the fit needs the obstacle geometry)."""
    if trial.outcome != TrialOutcome.SUCCESS or trial.onset_s is None:
        return False
    if trial.obstacle_ax is None:
        return False
    return (trial.obstacle_ax, trial.obstacle_ay) != (trial.obstacle_bx, trial.obstacle_by)


def reach_and_dwell(samples: Sequence[tuple[Any, ...]]) -> np.ndarray:
    """``(n, 3)`` array of ``t, x, y`` [s, m, m] of the reach and dwell samples, in the
    samples' order (tuples in ``SAMPLE_COLUMNS`` order, as the store returns them)."""
    return np.array([(s[SampleColumn.T], s[SampleColumn.X], s[SampleColumn.Y])
                     for s in samples if s[SampleColumn.PHASE] != Phase.RETURN], dtype=float)


def observed_trial(trial: StoredTrial, txy: np.ndarray) -> ObservedTrial | None:
    """The fit input of one stored trial from its reach and dwell positions ``txy``
    (:func:`reach_and_dwell`); None when the fit cannot use it (:func:`fit_usable`, or
    fewer than two positions)."""
    if not fit_usable(trial) or trial.onset_s is None or len(txy) < 2:
        return None
    geom = TrialGeometry(trial.start_x, trial.start_y, trial.target_x, trial.target_y,
                         trial.target_width_m, _m(trial.obstacle_ax), _m(trial.obstacle_ay),
                         _m(trial.obstacle_bx), _m(trial.obstacle_by), has_obstacle=True)
    if geom.obstacle_length_m == 0.0:
        return None
    return ObservedTrial(geom, True, txy[:, 0], txy[:, 1], txy[:, 2],
                         onset_s=float(trial.onset_s), end_s=float(txy[-1, 0]),
                         side=trial.side_passed)


def _m(value: float | None) -> float:
    # a stored obstacle has all four ends or none (fit_usable checked it has one)
    return 0.0 if value is None else value


def observed_trials(reader: TrialReader, block_id: int) -> list[ObservedTrial]:
    """The block's trials the fit can use, as fit input, in ordinal order."""
    out = []
    for trial in reader.trials_of(block_id):
        if fit_usable(trial):  # (only these: the others' samples are not read)
            observed = observed_trial(trial, reach_and_dwell(reader.samples_of(trial.id)))
            if observed is not None:
                out.append(observed)
    return out
