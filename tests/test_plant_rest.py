"""A point coasting to rest reaches exactly zero velocity, never a subnormal one.

Found walking a device session: in a break the point decayed under damping alone, its
velocity got stuck at 5e-324 (a subnormal times (1 - dt B / M) rounds back to itself), the
docs/udp.md minimal client sent ``-b vx`` (subnormal) and every packet was rejected as
malformed: the console said STALE and the participant "Device not connected" for good.
"""

import sys

from station.loop.udp_wire import plain_number as _plain
from station.model.plant import PointMass


def test_a_coasting_point_comes_to_exact_rest_without_subnormal_states():
    p = PointMass(2.0, 8.0, vx=0.3, vy=-0.2)
    for _ in range(400_000):  # 400 s at 1 kHz: far past the 700 e-folds to underflow
        p.step(0.0, 0.0, 0.001)
        for v in (p.vx, p.vy, p.x, p.y):
            assert v == 0.0 or abs(v) >= sys.float_info.min, v
    assert (p.vx, p.vy) == (0.0, 0.0)
    # what the minimal client of docs/udp.md sends in idle: -b v, a valid number
    assert _plain(-14.0 * p.vx) and _plain(-14.0 * p.vy)


def test_small_forces_still_move_the_point():
    p = PointMass(2.0, 8.0)
    p.step(1e-6, 0.0, 0.001)
    assert p.vx > 0.0
