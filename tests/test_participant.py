"""The simulated participant: Fitts behaviour alone, faster with a stronger robot partner."""

import numpy as np

from station.loop.core import StationCore, TrialSetup
from station.model.geometry import default_conditions
from station.model.participant import SimulatedParticipant, draw_population
from station.model.plant import PointMass
from station.model.trial import TrialRules


def run_block(traits, seed, leader_coefficient, repeats, obstacle=True):
    sp = SimulatedParticipant(traits, seed=seed)
    conds = default_conditions()
    plant = PointMass(2.0, 8.0)
    plant.place(conds[0].start_x, conds[0].start_y)
    core = StationCore(plant, 1e-3, [sp])
    out = []
    for _ in range(repeats):
        for ci, g in enumerate(conds):
            core.arm(TrialSetup(g, TrialRules(), obstacle=obstacle,
                                leader_coefficient=leader_coefficient,
                                partner_params=traits.oa))
            while (done := core.step()) is None:
                pass
            out.append((ci, done))
    return out


def test_population_members_differ_and_are_seeded():
    a, b = draw_population(3, seed=1), draw_population(3, seed=1)
    assert a == b
    assert len({p.oa for p in a}) == 3
    assert draw_population(3, seed=2) != a


def test_movement_time_decreases_with_leader_coefficient():
    people = draw_population(3, seed=11)
    means = []
    for k_l in (0.0, 0.75, 1.0, 1.25):
        mts = [d.movement_time_s for i, p in enumerate(people)
               for _, d in run_block(p, 100 + i, k_l, repeats=2) if d.outcome == "success"]
        means.append(np.mean(mts))
    assert means[0] > means[1] > means[2] > means[3], means


def test_alone_shows_fitts_behaviour():
    people = draw_population(2, seed=5)
    per_cond = {}
    for i, p in enumerate(people):
        for ci, d in run_block(p, 200 + i, 0.0, repeats=3):
            if d.outcome == "success":
                per_cond.setdefault(ci, []).append(d.movement_time_s)
    conds = default_conditions()
    ids = np.array([conds[c].index_of_difficulty for c in sorted(per_cond)])
    mt = np.array([np.mean(per_cond[c]) for c in sorted(per_cond)])
    assert len(ids) == 9
    slope, _ = np.polyfit(ids, mt, 1)
    r2 = np.corrcoef(ids, mt)[0, 1] ** 2
    assert slope > 0 and r2 >= 0.7, (slope, r2)


def test_participant_returns_to_start_and_dwells():
    p = draw_population(1, seed=3)[0]
    trials = run_block(p, 1, 0.0, repeats=1)
    for _, d in trials:
        phases = [s[1] for s in d.samples]
        assert phases[0] == "reach" and phases[-1] == "return"
        if d.outcome == "success":
            dwell = [s for s in d.samples if s[1] == "dwell"]
            assert dwell and dwell[-1][0] - d.movement_time_s >= 0.5 - 2e-3
        assert not d.return_timed_out
