"""Realistic synthetic rows for the store's tests and benchmarks (labelled synthetic).

(bench/bench_store.py imports it from here: benchmarks run from a checkout.)

Nothing here touches the model code: trajectories are a minimum-jerk reach with a sideways
detour, sampled at 1 kHz, so sample values have the magnitudes and float precision of
real recordings (which is what the size benchmark needs).
"""

from __future__ import annotations

import datetime as _dt
import math
import random
from typing import Any

from station.store.db import Store

CONSENT_TEXT = "I agree to take part in the synthetic obstacle-avoidance study."
PROTOCOL_TEXT = 'name = "synthetic"\n[consent]\nversion = "1"\ntext = "' + CONSENT_TEXT + '"\n'


class FakeClock:
    """A clock for ``Store(clock=...)`` that starts at ``start`` and moves ``tick_s`` per call."""

    def __init__(self, start: str = "2026-01-01T09:00:00.000Z", tick_s: float = 0.001) -> None:
        self.current = _dt.datetime.fromisoformat(start.replace("Z", "+00:00"))
        self.tick = _dt.timedelta(seconds=tick_s)

    def __call__(self) -> _dt.datetime:
        now = self.current
        self.current += self.tick
        return now

    def advance(self, seconds: float) -> None:
        """Jump forward (e.g. over a 5-minute break)."""
        self.current += _dt.timedelta(seconds=seconds)


def make_trial_row(
    block_id: int, ordinal: int, *, distance_m: float = 0.15, width_m: float = 0.02,
    outcome: str = "success", started_at: str = "2026-01-01T00:00:00.000Z",
) -> dict[str, Any]:
    """A complete ``trials`` row (without ``n_samples``) for a horizontal reach."""
    half = 0.02
    return {
        "block_id": block_id, "ordinal": ordinal, "condition_index": ordinal % 9,
        "target_distance_m": distance_m, "target_width_m": width_m,
        "target_x": distance_m, "target_y": 0.0, "start_x": 0.0, "start_y": 0.0,
        "obstacle_ax": distance_m / 2, "obstacle_ay": -half,
        "obstacle_bx": distance_m / 2, "obstacle_by": half,
        "index_of_difficulty": math.log2(distance_m / width_m + 1),
        "outcome": outcome, "onset_s": 0.231, "target_entry_s": 0.912,
        "movement_time_s": 0.681, "side_passed": 1 if ordinal % 2 else -1,
        "min_clearance_m": 0.0123, "missed_deadlines": 0, "duration_s": 3.0,
        "started_at": started_at, "ended_at": started_at,
    }


def make_samples(
    n: int, *, seed: int = 0, distance_m: float = 0.15, rate_hz: float = 1000.0,
    partner: bool = True, dyad: bool = False,
) -> list[tuple]:
    """``n`` samples (tuples in ``SAMPLE_COLUMNS`` order) of a reach, dwell and return."""
    rng = random.Random(seed)
    reach_end, dwell_end = 0.4 * n, 0.6 * n
    side = 1.0 if seed % 2 else -1.0
    out = []
    for k in range(n):
        t = k / rate_hz
        if k < reach_end:
            phase, s = "reach", k / reach_end
        elif k < dwell_end:
            phase, s = "dwell", 1.0
        else:
            phase, s = "return", 1.0 - (k - dwell_end) / (n - dwell_end)
        blend = s**3 * (10 - 15 * s + 6 * s * s)
        x = distance_m * blend + rng.gauss(0.0, 2e-4)
        y = side * 0.03 * math.sin(math.pi * blend) + rng.gauss(0.0, 2e-4)
        vx = distance_m * 30 * s * s * (1 - s) ** 2 * rate_hz / max(reach_end, 1.0)
        vy = rng.gauss(0.0, 0.01)
        fhx, fhy = rng.gauss(2.0, 0.5), rng.gauss(0.0, 0.5)
        frx, fry = (rng.gauss(0.5, 0.2), rng.gauss(0.0, 0.2)) if partner else (0.0, 0.0)
        ref = (x + rng.gauss(0.0, 1e-3), y + rng.gauss(0.0, 1e-3)) if partner else (None, None)
        fh2 = (rng.gauss(1.0, 0.5), rng.gauss(0.0, 0.5)) if dyad else (None, None)
        out.append((t, phase, x, y, vx, vy, fhx, fhy, frx, fry, *ref, *fh2))
    return out


def populate(
    store: Store, *, n_sessions: int = 1, trials_per_block: int = 3, samples_per_trial: int = 40,
    seed: int = 0, code_prefix: str = "synthetic",
) -> dict[str, list[int]]:
    """Fill ``store`` with small complete synthetic sessions; return the ids made per table."""
    ids: dict[str, list[int]] = {k: [] for k in ("participants", "sessions", "blocks", "trials", "fits")}
    kinds = ("individual", "robot_follower", "robot_equal", "robot_leader")
    for i in range(n_sessions):
        pid = store.create_participant(f"{code_prefix}-{seed}-{i:03d}", synthetic=True)
        sid = store.create_session(pid, "hrc_obstacle", PROTOCOL_TEXT, list(kinds), seed + i,
                                   synthetic=True, input_source="simulated")
        store.record_consent(sid, pid, "1", CONSENT_TEXT, True)
        store.set_session_status(sid, "running")
        store.log_event(sid, "session_started", {"participant_code": f"{code_prefix}-{seed}-{i:03d}"})
        fit_id = None
        for ordinal, kind in enumerate(kinds):
            coefficient = {"robot_follower": 0.75, "robot_equal": 1.0, "robot_leader": 1.25}.get(kind)
            bid = store.create_block(sid, ordinal, kind, trials_per_block,
                                     leader_coefficient=coefficient, fit_id=fit_id)
            store.set_block_status(bid, "running")
            for t in range(trials_per_block):
                samples = make_samples(samples_per_trial, seed=seed * 1000 + t, partner=kind != "individual")
                ids["trials"].append(store.write_trial(make_trial_row(bid, t), samples))
            store.set_block_status(bid, "completed")
            store.record_tlx(sid, bid, pid, {"mental": 50, "physical": 25, "temporal": 40,
                                             "performance": 20, "effort": 55, "frustration": 10},
                             raw_score=33.333333333333336, weighted_score=None)
            if kind == "individual":
                fit_id = store.record_fit(sid, bid, {"lam": 0.02, "beta": 2.5}, 0.0042,
                                          n_trials=trials_per_block, fit_seconds=1.5, accepted=True)
                ids["fits"].append(fit_id)
            ids["blocks"].append(bid)
        store.record_tlx_pairs(sid, pid, [("mental", "physical", "mental", 0),
                                          ("temporal", "effort", "effort", 1)])
        store.set_session_status(sid, "completed", ended=True)
        ids["participants"].append(pid)
        ids["sessions"].append(sid)
    return ids


def raw_connection(store: Store):
    """The store's SQLite connection, for tests that check what the SQL layer itself does
    (pragmas, CHECK constraints, triggers, a full disk). The station's rooms never use it:
    they ask the store by its methods."""
    return store._conn  # noqa: SLF001 (tests of the store's own SQL)
