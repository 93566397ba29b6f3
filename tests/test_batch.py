"""The batch kernel (station/loop/batch.py) against the scalar core, and the compiled fit loop.

Equivalence: the same trials (outcome, MT, onset, side passed, clearance, duration, every
recorded sample) from the batch kernel as from StationCore stepping SimulatedParticipant,
RobotPartner and PointMass; and the same database from ``station simulate --engine batch``
as from the scalar engine (apart from wall-clock stamps).
"""

import sqlite3
from types import SimpleNamespace

import numpy as np
import pytest

from station.loop import batch
from station.model import fit_kernel
from station.model.participant import draw_population
from station.protocol.load import load_protocol
from station.session.power import person_trial_jobs
from station.session.simulate import simulate_command


def trial_key(d):
    return (d.outcome, d.movement_time_s, d.onset_s, d.target_entry_s, d.side_passed,
            d.min_clearance_m, d.duration_s, d.return_timed_out)


def compare(jobs, *, samples):
    """(batch, scalar) FinishedTrials of the jobs."""
    got = batch.simulate_trials(jobs, keep_samples=samples)
    ref = [batch._scalar(j) for j in jobs]
    return got, ref


def test_kernel_is_compiled_here():
    # the test extra installs numba: CI measures the compiled kernel, not the fallback
    assert batch.COMPILED and fit_kernel.COMPILED


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.slow
def test_batch_trials_equal_scalar_trials_with_samples(seed):
    """Every 4th trial of a full hrc_obstacle person (all four block kinds, partner on):
    identical outcomes, times, side, clearance and samples."""
    loaded = load_protocol("hrc_obstacle")
    person = draw_population(1, seed)[0]
    jobs = person_trial_jobs(loaded, person, seed, 1)[::4]
    assert {j.setup.leader_coefficient for j in jobs} == {0.0, 0.75, 1.0, 1.25}
    got, ref = compare(jobs, samples=True)
    assert [trial_key(d) for d in got] == [trial_key(d) for d in ref]
    for a, b in zip(got, ref):
        assert a.samples == b.samples
    outcomes = {d.outcome for d in ref}
    assert "success" in outcomes


@pytest.mark.slow
def test_outcomes_only_batch_equals_samples_batch(monkeypatch):
    loaded = load_protocol("demo")
    people = draw_population(3, 9)
    jobs = [j for k, p in enumerate(people) for j in person_trial_jobs(loaded, p, 9, k + 1)]
    with_samples = batch.simulate_trials(jobs, keep_samples=True)
    without = batch.simulate_trials(jobs)
    assert [trial_key(d) for d in with_samples] == [trial_key(d) for d in without]
    assert all(d.samples == [] for d in without)
    # in chunks (plans shared across chunk boundaries): the same trials, in the jobs' order
    monkeypatch.setattr(batch, "CHUNK_TRIALS", 7)
    chunked = batch.simulate_trials(jobs)
    assert [trial_key(d) for d in chunked] == [trial_key(d) for d in without]
    assert [d.setup for d in chunked] == [j.setup for j in jobs]


def test_noise_past_the_first_block_is_the_same_stream():
    """A trial that needs more unit normals than the first block is rerun with more: the
    kernel's answer is the scalar one (here forced with a block too small for any trial)."""
    loaded = load_protocol("demo")
    person = draw_population(1, 4)[0]
    jobs = person_trial_jobs(loaded, person, 4, 1)[:3]
    got = batch.simulate_trials(jobs, noise_blocks=0)  # 0 blocks: every trial reruns
    assert [trial_key(d) for d in got] == [trial_key(batch._scalar(j)) for j in jobs]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [11, 12, 13])
def test_three_seeds_eight_people_equivalence(seed):
    """The issue's criterion: 3 seeds x 8 people, every trial of hrc_obstacle. Measured:
    100 % identical (outcome, MT, side, collisions); the criterion is >= 99 % and MT within
    1 ms on the identical ones."""
    loaded = load_protocol("hrc_obstacle")
    people = draw_population(8, seed)
    jobs = [j for k, p in enumerate(people) for j in person_trial_jobs(loaded, p, seed, k + 1)]
    got, ref = compare(jobs, samples=False)
    same = sum(trial_key(a) == trial_key(b) for a, b in zip(got, ref))
    assert same / len(ref) >= 0.99
    for a, b in zip(got, ref):
        if a.outcome == b.outcome and a.movement_time_s is not None:
            assert abs(a.movement_time_s - b.movement_time_s) <= 1e-3
    # and in fact all of them
    assert same == len(ref)


def _rows(db, sql):
    conn = sqlite3.connect(db)
    try:
        return conn.execute(sql).fetchall()
    finally:
        conn.close()


#: everything but ids and wall-clock stamps
_TRIALS = ("SELECT s.seed, b.ordinal, b.kind, t.ordinal, t.condition_index, t.outcome, "
           "t.onset_s, t.target_entry_s, t.movement_time_s, t.side_passed, t.min_clearance_m, "
           "t.n_samples, t.duration_s, t.missed_deadlines FROM trials t JOIN blocks b ON "
           "b.id = t.block_id JOIN sessions s ON s.id = b.session_id ORDER BY s.id, b.ordinal, "
           "t.ordinal")
_SAMPLES = "SELECT * FROM samples ORDER BY trial_id, rowid"
_OTHER = {
    "fits": "SELECT session_id, source_block_id, params, rmse_m, n_trials, accepted, detail "
            "FROM fits ORDER BY id",
    "tlx": "SELECT session_id, block_id, participant_id, mental, physical, temporal, "
           "performance, effort, frustration, raw_score, weighted_score FROM tlx ORDER BY id",
    "tlx_pairs": "SELECT session_id, participant_id, block_id, presented_index, scale_a, "
                 "scale_b, chosen FROM tlx_pairs ORDER BY id",
    "blocks": "SELECT session_id, ordinal, kind, leader_coefficient, fit_id, status, "
              "participant_id FROM blocks ORDER BY id",
    "synthetic_truth": "SELECT participant_id, generator, params FROM synthetic_truth",
    "sessions": "SELECT participant_id, second_participant_id, protocol_name, protocol_sha256, "
                "block_order, seed, status, input_source, synthetic, purpose FROM sessions",
}


def _simulate(db, protocol, n, seed, engine):
    return simulate_command(SimpleNamespace(protocol=protocol, participants=n, seed=seed,
                                            db=db, resume=False, quiet=True, engine=engine))


def assert_same_database(a, b):
    ta, tb = _rows(a, _TRIALS), _rows(b, _TRIALS)
    assert len(ta) == len(tb) and ta == tb
    sa, sb = _rows(a, _SAMPLES), _rows(b, _SAMPLES)
    assert len(sa) == len(sb) and sa == sb
    for name, sql in _OTHER.items():
        assert _rows(a, sql) == _rows(b, sql), name


@pytest.mark.slow
def test_engine_batch_writes_the_scalar_database_demo(tmp_path):
    for engine in ("scalar", "batch"):
        assert _simulate(tmp_path / f"{engine}.db", "demo", 2, 21, engine) == 0
    assert_same_database(tmp_path / "scalar.db", tmp_path / "batch.db")
    assert _rows(tmp_path / "batch.db", "SELECT COUNT(*) FROM samples")[0][0] > 10_000


@pytest.mark.slow
@pytest.mark.parametrize("protocol", ["hrc_obstacle", "dyad_obstacle"])
def test_engine_batch_writes_the_scalar_database(tmp_path, protocol):
    """A 2-person cohort (one pair for the dyad protocol: two drivers, effort shares)."""
    for engine in ("scalar", "batch"):
        assert _simulate(tmp_path / f"{engine}.db", protocol, 2, 5, engine) == 0
    assert_same_database(tmp_path / "scalar.db", tmp_path / "batch.db")


def test_engine_batch_refuses_realtime(tmp_path, capsys):
    from station.cli import main

    code = main(["simulate", "--protocol", "demo", "--db", str(tmp_path / "x.db"),
                 "--engine", "batch", "--realtime"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1 and "real-time" in err[0]
    assert not (tmp_path / "x.db").exists()


@pytest.mark.slow
def test_compiled_fit_loop_gives_the_numpy_floats(tmp_path, monkeypatch):
    """The fit with the compiled step loop and with the numpy loop: the same parameters."""
    from station.model.fit import fit_oa_params
    from station.model.fit_input import observed_trials
    from station.store.db import Store

    db = tmp_path / "d.db"
    assert _simulate(db, "demo", 1, 8, "batch") == 0
    store = Store.open(db)
    try:
        block = [b for b in store.blocks_of(1) if b.kind == "individual"][0]
        trials = observed_trials(store, block.id)
    finally:
        store.close()
    fits = {}
    for compiled in (True, False):
        monkeypatch.setattr(fit_kernel, "COMPILED", compiled)
        fits[compiled] = fit_oa_params(trials, max_evaluations=60)
    assert fits[True].params == fits[False].params
    assert fits[True].rmse_m == fits[False].rmse_m
    assert np.isfinite(fits[True].rmse_m)
