"""The simulated participant: Fitts behaviour alone, faster with a stronger robot partner."""

import numpy as np
import pytest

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


@pytest.mark.slow
def test_movement_time_decreases_with_leader_coefficient():
    people = draw_population(3, seed=11)
    means = []
    for k_l in (0.0, 0.75, 1.0, 1.25):
        mts = [d.movement_time_s for i, p in enumerate(people)
               for _, d in run_block(p, 100 + i, k_l, repeats=2) if d.outcome == "success"]
        means.append(np.mean(mts))
    assert means[0] > means[1] > means[2] > means[3], means


@pytest.mark.slow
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


# -- the interaction mechanisms (station.model.participant docstring, items 1-5) -----------

import dataclasses  # noqa: E402

from station.model.participant import NEAREST_OBSTACLE_M  # noqa: E402


def _near_far():
    conds = default_conditions()
    near = [g for g in conds if abs(g.obstacle_distance_m - NEAREST_OBSTACLE_M) < 1e-9]
    far = [g for g in conds if g.obstacle_distance_m > 0.1]
    return near, far


def test_side_choice_is_less_consistent_near_and_adopts_a_shown_side():
    p = dataclasses.replace(draw_population(1, seed=3)[0], other_side_probability=0.3,
                            adopt_shown_side_probability=0.9)
    near, far = _near_far()

    def other_share(g, shown=None, n=2000):
        sp = SimulatedParticipant(p, seed=1, shown_partner_side=shown)
        flips = 0
        for _ in range(n):
            sp.begin_trial(g, True, 0.004)
            flips += sp.chosen_side != p.oa.side
        return flips / n

    assert abs(other_share(near[0]) - 0.3) < 0.04
    assert abs(other_share(far[0]) - 0.3 * NEAREST_OBSTACLE_M / far[0].obstacle_distance_m) < 0.02
    # the robot's plan shown on the other side: adopted 9 times in 10 (plus own choice)
    shown = -p.oa.side
    assert abs(other_share(near[0], shown) - (0.3 + 0.7 * 0.9)) < 0.04


def _near_trials(traits, partner_side, k_l, n=15, seed=0, far=False):
    near, far_ = _near_far()
    near = far_ if far else near
    partner = dataclasses.replace(traits.oa, side=partner_side)
    out = []
    for i in range(n):
        g = near[i % len(near)]
        sp = SimulatedParticipant(traits, seed=seed + i)
        plant = PointMass(2.0, 8.0)
        plant.place(g.start_x, g.start_y)
        core = StationCore(plant, 1e-3, [sp])
        core.arm(TrialSetup(g, TrialRules(), obstacle=True, leader_coefficient=k_l,
                            partner_params=partner))
        while (done := core.step()) is None:
            pass
        out.append((done, sp))
    return out


@pytest.mark.slow
def test_a_robot_pushing_to_the_other_side_causes_near_obstacle_collisions():
    """Outcomes from the dynamics only: the same person, the same trials; only the robot's
    side differs. Never alone, often when the robot pushes the other way."""
    p = dataclasses.replace(draw_population(1, seed=3)[0], other_side_probability=0.0,
                            arm_stiffness_n_per_m=300.0)
    alone = _near_trials(p, p.oa.side, 0.0)
    same = _near_trials(p, p.oa.side, 1.25)
    other = _near_trials(p, -p.oa.side, 1.25)

    def n_coll(res):
        return sum(d.outcome == "collision" for d, _ in res)

    assert n_coll(alone) == 0
    assert n_coll(other) >= 5 and n_coll(other) > n_coll(same), (n_coll(same), n_coll(other))


@pytest.mark.slow
def test_plan_is_corrected_only_after_the_delay():
    p = dataclasses.replace(draw_population(1, seed=3)[0], other_side_probability=0.0,
                            arm_stiffness_n_per_m=300.0, correction_delay_s=0.25)
    corrected = 0
    # a robot on the same side but ahead in time (no reaction time): the plan is re-timed
    for done, sp in _near_trials(p, p.oa.side, 1.25, n=6, far=True):
        if sp.first_correction_s is not None:
            corrected += 1
            # nothing seen before the movement start + one perception delay
            assert sp.first_correction_s >= sp.onset_s + 0.25 - 1e-9
    assert corrected >= 3
    # a stiff arm resists: the point stays nearer the person's own plan
    stiff = dataclasses.replace(p, arm_stiffness_n_per_m=3000.0)
    res = _near_trials(stiff, -p.oa.side, 1.25)
    assert sum(d.outcome == "collision" for d, _ in res) <= 2


def test_truth_holds_the_generator_parameters():
    p = draw_population(2, seed=4)[1]
    t = p.truth()
    assert t["oa.a_k"] == p.oa.a_k and t["arm_stiffness_n_per_m"] == p.arm_stiffness_n_per_m
    assert t["other_side_probability"] == p.other_side_probability
