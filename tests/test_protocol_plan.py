"""Conditions and trial planning: geometry, Fitts' ID, determinism of the shuffle."""

from __future__ import annotations

import math
from collections import Counter

import pytest

from station.protocol import conditions, load_protocol, parse_protocol, plan_block_trials
from station.protocol.models import Task


def test_nine_conditions_distance_major_with_shannon_id() -> None:
    conds = conditions(Task())
    assert len(conds) == 9
    assert [c.index for c in conds] == list(range(9))
    assert [(c.distance_m, c.width_m) for c in conds[:4]] == [(0.05, 0.01), (0.05, 0.02), (0.05, 0.03), (0.15, 0.01)]
    for c in conds:
        assert c.index_of_difficulty == pytest.approx(math.log2(c.distance_m / c.width_m + 1))
    assert conds[0].index_of_difficulty == pytest.approx(math.log2(6))


def test_geometry_targets_upwards_obstacle_perpendicular_at_midpoint() -> None:
    for c in conditions(Task()):
        sx, sy = c.start_m
        tx, ty = c.target_m
        assert (sx, sy) == (0.0, -0.12)
        assert tx == 0.0 and ty == pytest.approx(-0.12 + c.distance_m)
        (ax, ay), (bx, by) = c.obstacle_a_m, c.obstacle_b_m
        mx, my = (ax + bx) / 2, (ay + by) / 2
        assert math.hypot(mx - sx, my - sy) == pytest.approx(c.distance_m / 2) == pytest.approx(c.obstacle_distance_m)
        assert math.hypot(bx - ax, by - ay) == pytest.approx(0.04)
        # perpendicular: segment direction . start-target direction == 0
        assert (bx - ax) * (tx - sx) + (by - ay) * (ty - sy) == pytest.approx(0.0, abs=1e-15)
        assert c.target_radius_m == c.width_m / 2


def test_oblique_direction() -> None:
    c = conditions(Task(direction_deg=45.0, start_m=(0.1, 0.2)))[8]
    tx, ty = c.target_m
    assert tx - 0.1 == pytest.approx(0.25 / math.sqrt(2))
    assert ty - 0.2 == pytest.approx(0.25 / math.sqrt(2))


@pytest.mark.parametrize("name,block,expected", [
    ("hrc_obstacle", 0, 45), ("hrc_obstacle", 3, 45), ("dyad_obstacle", 1, 90), ("demo", 2, 9)])
def test_each_condition_exactly_repeats_times(name: str, block: int, expected: int) -> None:
    p = load_protocol(name).protocol
    trials = plan_block_trials(p, block, session_seed=11)
    assert len(trials) == expected
    assert [t.ordinal for t in trials] == list(range(expected))
    counts = Counter(t.condition.index for t in trials)
    assert counts == {i: p.blocks[block].repeats for i in range(9)}
    assert all(t.obstacles == p.blocks[block].obstacles for t in trials)


def test_same_seed_same_order_different_seed_or_block_different_order() -> None:
    p = load_protocol("hrc_obstacle").protocol
    order = lambda block, seed: [t.condition.index for t in plan_block_trials(p, block, seed)]  # noqa: E731
    assert order(1, 42) == order(1, 42)
    assert order(1, 42) != order(1, 43)
    assert order(1, 42) != order(2, 42)
    assert order(1, 42) != sorted(order(1, 42))  # actually shuffled
    assert order(0, -5) == order(0, -5)  # any int is a seed


def test_identical_blocks_in_two_protocols_shuffle_alike() -> None:
    """The order depends only on seed, block index and the conditions (nothing global)."""
    a = load_protocol("hrc_obstacle").protocol
    b = parse_protocol(a.model_dump(by_alias=True) | {"name": "copy"})
    assert plan_block_trials(a, 2, 7) == plan_block_trials(b, 2, 7)


def test_bad_block_index_and_seed() -> None:
    p = load_protocol("demo").protocol
    with pytest.raises(IndexError, match="4 blocks"):
        plan_block_trials(p, 4, 0)
    with pytest.raises(TypeError, match="session_seed"):
        plan_block_trials(p, 0, "1")  # type: ignore[arg-type]
