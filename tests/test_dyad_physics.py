"""The physics of a dyad block, end to end: two hands of known force drive one point
through the engine, the loop core and the store, and the stored samples obey the plant.

The dyad block of a real session (``dyad_obstacle`` with one repeat per condition) is
driven by a :class:`~station.loop.core.StationCore` with two inputs: a spring towards the
goal (a position- and velocity-dependent force) and a constant push during the reach and
dwell. Each input keeps the forces it gave. The stored samples must hold the first
input's forces in fhx/fhy and the second's in fh2x/fh2y, and the stored states must follow
the plant (:mod:`station.model.plant`), semi-implicit Euler for ``M a = F_h1 + F_h2 - B v``:

    v_k = v_{k-1} + dt (F1_k + F2_k - B v_{k-1}) / M,    x_k = x_{k-1} + dt v_k

where sample k holds the state after step k and the forces applied in that step
(computed from the state of sample k-1).

Tolerance: the update is exact arithmetic on doubles, so recovering the force from the
stored state by finite differences, ``M (v_k - v_{k-1}) / dt``, is off only by rounding,
about ``M eps |v| / dt`` (2e-13 N at 0.5 m/s), and by the plant's rest clamp (a speed
below 1e-15 m/s is set to 0: ``M 1e-15 / dt`` = 2e-12 N). 1e-9 N is far above both and
eight orders below the forces involved (a missing second force fails by > 0.1 N).
"""

from __future__ import annotations

import numpy as np
import pytest

from test_dyad_engine import Spring, drive, dyad_protocol, hands
from station.model.plant import REST_SPEED_M_PER_S
from station.session.engine import SessionEngine
from station.store.db import Store

FORCE_TOL_N = 1e-9
PUSH_N = (0.35, -0.2)


class Recording:
    """Wraps an input and keeps the forces it gave during the trials, one list per trial."""

    def __init__(self, source):
        self.source = source
        self.trials: list[list[tuple[float, float]]] = []
        self.in_trial = False

    def set_rest(self, x, y):
        if hasattr(self.source, "set_rest"):
            self.source.set_rest(x, y)

    def begin_trial(self, *args):
        self.source.begin_trial(*args)
        self.trials.append([])
        self.in_trial = True

    def end_trial(self):
        self.source.end_trial()
        self.in_trial = False

    def force(self, *args):
        f = self.source.force(*args)
        if self.in_trial:
            self.trials[-1].append(f)
        return f


class Push:
    """A constant push ``PUSH_N`` during the reach and the dwell, nothing otherwise."""

    def set_rest(self, x, y):
        pass

    def begin_trial(self, *args):
        pass

    def end_trial(self):
        pass

    def force(self, t, dt, phase, x, y, vx, vy):
        return PUSH_N if phase in ("reach", "dwell") else (0.0, 0.0)


def test_the_dyad_block_stores_both_forces_and_obeys_the_plant(tmp_path):
    loaded = dyad_protocol(tmp_path)
    p = loaded.protocol
    m, b, dt = p.plant.mass_kg, p.plant.damping_n_s_per_m, 1.0 / p.loop.rate_hz
    assert p.loop.recording_stride == 1  # every step is a sample: differences are steps
    first, second = Recording(Spring(40.0, 12.0)), Recording(Push())
    with Store.open(tmp_path / "physics.db") as store:
        e = SessionEngine.create(store, loaded, "A", 3, second_participant_code="B",
                                 input_source="simulated", synthetic=True)
        e.consent(True, True)
        e.start_block()
        for block in e.block_group():
            drive(e, block)
        e.finish_block()
        dyad = e.start_block()
        assert dyad.kind == "dyad" and e.drivers(dyad) == e.participant_ids
        drive(e, dyad, inputs=lambda _e, _b: [first, second])
        e.finish_block()
        assert e.status == "completed"
        trials = store.trials_of(dyad.id)
        assert len(trials) == 9 == len(first.trials) == len(second.trials)
        residual_without_second = 0.0
        for trial, f1, f2 in zip(trials, first.trials, second.trials):
            s = store.samples_of(trial.id)
            rows = np.array([r[2:10] + r[12:14] for r in s], dtype=float)
            x, y, vx, vy, fhx, fhy, frx, fry, fh2x, fh2y = rows.T
            # one force call per step of the trial; sample 0 is the state at target onset
            assert len(s) == len(f1) + 1 == len(f2) + 1
            assert (fhx[0], fhy[0], fh2x[0], fh2y[0]) == (0.0, 0.0, 0.0, 0.0)
            assert list(zip(fhx[1:], fhy[1:])) == f1
            assert list(zip(fh2x[1:], fh2y[1:])) == f2
            assert np.all(frx == 0.0) and np.all(fry == 0.0)  # no robot in a dyad block
            pushed = [r[1] in ("reach", "dwell") for r in s[1:]]
            assert all((tuple(f) == PUSH_N) == on for f, on in zip(f2, pushed))
            # M a = F_h1 + F_h2 - B v, with the plant's semi-implicit Euler step
            for v, f_sum, pos in ((vx, fhx + fh2x, x), (vy, fhy + fh2y, y)):
                ma = m * np.diff(v) / dt
                assert np.max(np.abs(ma - (f_sum[1:] - b * v[:-1]))) < FORCE_TOL_N
                # the position moves with the new velocity (semi-implicit, not explicit)
                assert np.max(np.abs(np.diff(pos) - dt * v[1:])) < 1e-15 + 4 * np.finfo(
                    float).eps * np.max(np.abs(pos))
            residual_without_second = max(residual_without_second, float(np.max(np.abs(
                m * np.diff(vx) / dt - (fhx[1:] - b * vx[:-1])))))
        assert residual_without_second == pytest.approx(PUSH_N[0], abs=FORCE_TOL_N)
        assert REST_SPEED_M_PER_S * m / dt < FORCE_TOL_N / 100


def test_each_participant_alone_moves_their_own_point(tmp_path):
    """In the simultaneous individual group each block has one driver: its samples carry
    that participant's force in fhx/fhy and no second force."""
    loaded = dyad_protocol(tmp_path)
    with Store.open(tmp_path / "alone.db") as store:
        e = SessionEngine.create(store, loaded, "A", 4, second_participant_code="B",
                                 input_source="simulated", synthetic=True)
        e.consent(True, True)
        e.start_block()
        for block in e.block_group():
            assert len(hands(e, block)) == 1
            drive(e, block, 2)
            for t in store.trials_of(block.id):
                s = store.samples_of(t.id)
                assert all(r[12] is None and r[13] is None for r in s)
                assert any(r[7] != 0.0 for r in s)  # the targets lie along +y
