"""Fitts' law quantities (Shannon formulation, MacKenzie 1992).

Movement time (MT) used everywhere in station: from *target onset* to the *start of the
successful dwell*, i.e. the last entry of the point's centre into the target disc before
the dwell time elapsed inside it. Trials without a successful dwell (collision, timeout,
aborted) have no MT and are excluded from IP.

Why target onset and not movement onset: with a robot partner the point starts moving
when the *robot* starts (it tracks the target from its onset, without a human reaction
time), so "movement onset" would measure different things in different blocks. Timing
from target onset is the same quantity in every block. The movement onset (first sample
whose speed exceeds ``timing.onset_speed_m_per_s``, default 0.05 m/s) is stored per trial
as ``onset_s`` so that onset-based MT (``movement_time_s - onset_s``) can be computed too.
"""

from __future__ import annotations

import math


def index_of_difficulty(distance_m: float, width_m: float) -> float:
    """Shannon index of difficulty, ``ID = log2(D / W + 1)`` [bit].

    Parameters
    ----------
    distance_m : start-to-target distance D [m], > 0.
    width_m : target width W (disc diameter) [m], > 0.
    """
    if not (distance_m > 0 and width_m > 0):
        raise ValueError(f"distance_m and width_m must be > 0 (got {distance_m}, {width_m})")
    return math.log2(distance_m / width_m + 1.0)


def index_of_performance(index_of_difficulty_bits: float, movement_time_s: float) -> float:
    """Fitts' index of performance ``IP = ID / MT`` [bit/s]."""
    if not movement_time_s > 0:
        raise ValueError(f"movement_time_s must be > 0 (got {movement_time_s})")
    return index_of_difficulty_bits / movement_time_s
