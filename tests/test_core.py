"""The loop core: hold -> reach -> dwell -> return, collisions, timeouts, aborts, samples."""

import pytest

from station.loop.core import SAMPLE_COLUMNS, StationCore, TrialSetup
from station.model.geometry import make_geometry, path_touches_obstacle
from station.model.oa import OAParams
from station.model.participant import ParticipantTraits, SimulatedParticipant
from station.model.plant import PointMass, stable_step
from station.model.trial import TrialRules


class Still:
    """An input that does nothing (the participant lets go)."""

    def begin_trial(self, *a): pass
    def end_trial(self): pass
    def force(self, t, dt, phase, x, y, vx, vy): return 0.0, 0.0


def make_core(inputs, start=(0.0, 0.0)):
    plant = PointMass(2.0, 8.0)
    plant.place(*start)
    return StationCore(plant, 1e-3, inputs)


def run(core, setup, max_steps=200_000):
    core.arm(setup)
    for _ in range(max_steps):
        done = core.step()
        if done is not None:
            return done
    raise AssertionError("trial did not end")


def test_success_trial_phases_and_samples():
    g = make_geometry(0.15, 0.02)
    core = make_core([SimulatedParticipant(ParticipantTraits(oa=OAParams()), seed=1)])
    d = run(core, TrialSetup(g, TrialRules(), hold_at_start_s=0.5))
    assert d.outcome == "success"
    assert d.samples[0][:2] == (0.0, "reach") and len(d.samples[0]) == len(SAMPLE_COLUMNS)
    phases = [s[1] for s in d.samples]
    first = {p: phases.index(p) for p in ("reach", "dwell", "return")}
    assert first["reach"] < first["dwell"] < first["return"]
    assert d.movement_time_s == pytest.approx(
        [s[0] for s in d.samples if s[1] == "dwell"][0], abs=1.5e-3)
    assert 0.1 < d.onset_s < d.movement_time_s
    assert abs(d.samples[-1][0] - d.duration_s) < 1e-9
    # 1 kHz: one sample per step
    assert len(d.samples) == pytest.approx(d.duration_s * 1000 + 1, abs=1)


def test_collision_exactly_when_the_stored_path_touches():
    g = make_geometry(0.15, 0.02, obstacle_length_m=0.06)
    blind = OAParams(l1=0.0, l2=0.0)  # no field: runs straight into the obstacle
    core = make_core([SimulatedParticipant(ParticipantTraits(oa=blind), seed=2)])
    d = run(core, TrialSetup(g, TrialRules()))
    assert d.outcome == "collision" and d.movement_time_s is None
    live = [s for s in d.samples if s[1] in ("reach", "dwell")]
    assert path_touches_obstacle([s[2] for s in live], [s[3] for s in live], g, 0.004)
    ok = run(core, TrialSetup(g, TrialRules(), obstacle=False))
    assert ok.outcome == "success"


def test_timeout_and_abort():
    g = make_geometry(0.15, 0.02)
    core = make_core([Still()])
    rules = TrialRules(reach_timeout_s=0.3, return_timeout_s=0.2)
    d = run(core, TrialSetup(g, rules, hold_at_start_s=0.1))
    assert d.outcome == "timeout" and not d.return_timed_out  # still at the start
    assert d.duration_s == pytest.approx(0.3, abs=2e-3)
    core.arm(TrialSetup(g, rules, hold_at_start_s=0.1))
    for _ in range(150):
        core.step()
    a = core.abort()
    assert a.outcome == "aborted" and a.movement_time_s is None
    assert core.mode == "idle"


def test_target_waits_for_the_hold_at_start():
    g = make_geometry(0.15, 0.02)
    core = make_core([Still()], start=(0.05, 0.0))  # away from the start disc
    core.arm(TrialSetup(g, TrialRules(), hold_at_start_s=0.1))
    for _ in range(1000):
        assert core.step() is None
    assert core.mode == "hold"


def test_missed_deadlines_are_counted_into_the_trial():
    g = make_geometry(0.05, 0.03)
    core = make_core([SimulatedParticipant(ParticipantTraits(oa=OAParams()), seed=3)])
    core.arm(TrialSetup(g, TrialRules(), hold_at_start_s=0.0))
    core.step()
    core.note_missed_deadlines(7)
    while (d := core.step()) is None:
        pass
    assert d.missed_deadlines == 7


def test_plant_stability_rule():
    assert stable_step(2.0, 8.0, 1000.0, 1e-3)
    assert not stable_step(2.0, 8.0, 1e7, 1e-3)
    with pytest.raises(ValueError):
        PointMass(0.0, 1.0)
