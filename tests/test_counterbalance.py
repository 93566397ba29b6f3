"""Block order: balanced complete counterbalancing over completed sessions."""

from __future__ import annotations

import itertools
import tomllib
from collections import Counter

import pytest

from station.errors import ProtocolError
from station.protocol import (
    block_specs_in_order,
    canonical_orders,
    load_protocol,
    next_block_order,
    parse_protocol,
)

ROBOT = ("robot_follower", "robot_equal", "robot_leader")


@pytest.fixture
def hrc():
    return load_protocol("hrc_obstacle").protocol


def run_sessions(protocol, n: int) -> list[tuple[str, ...]]:
    completed: list[tuple[str, ...]] = []
    for _ in range(n):
        completed.append(next_block_order(protocol, completed))
    return completed


def test_six_sessions_use_all_six_orders_individual_first(hrc) -> None:
    orders = run_sessions(hrc, 6)
    assert len(set(orders)) == 6
    assert {o[1:] for o in orders} == set(itertools.permutations(ROBOT))
    assert all(o[0] == "individual" for o in orders)


def test_twelve_sessions_use_each_order_exactly_twice(hrc) -> None:
    counts = Counter(run_sessions(hrc, 12))
    assert len(counts) == 6 and set(counts.values()) == {2}


def test_first_session_runs_the_protocol_order_and_is_deterministic(hrc) -> None:
    assert next_block_order(hrc, []) == ("individual", *ROBOT)
    assert run_sessions(hrc, 7) == run_sessions(hrc, 7)
    assert run_sessions(hrc, 7)[6] == run_sessions(hrc, 1)[0]


def test_least_used_order_is_chosen(hrc) -> None:
    canon = canonical_orders(hrc)
    completed = [canon[0], canon[0], canon[1], canon[2], canon[3], canon[4], canon[5], canon[5], canon[1]]
    # counts: 0->2, 1->2, 2->1, 3->1, 4->1, 5->2: the first least used is canon[2]
    assert next_block_order(hrc, completed) == canon[2]


def test_foreign_orders_are_not_counted(hrc) -> None:
    foreign = [("individual", "dyad"), ("robot_equal", "individual", "robot_leader", "robot_follower")]
    assert next_block_order(hrc, foreign) == next_block_order(hrc, [])


def test_fixed_scheme_always_runs_protocol_order(hrc) -> None:
    fixed = parse_protocol(hrc.model_dump(by_alias=True) | {"counterbalancing": {"scheme": "fixed"}})
    assert run_sessions(fixed, 4) == [("individual", *ROBOT)] * 4


def test_blocks_outside_the_group_keep_their_position() -> None:
    data = tomllib.loads((load_protocol("demo").path).read_text(encoding="utf-8"))
    data["blocks"].insert(2, {"kind": "individual", "repeats": 1, "label": "Middle check"})
    p = parse_protocol(data)
    orders = run_sessions(p, 6)
    assert len(set(orders)) == 6
    assert all(o[0] == "individual" and o[2] == "individual" for o in orders)
    specs = block_specs_in_order(p, orders[3])
    assert specs[2].protocol_index == 2 and specs[2].block.label == "Middle check"


def test_block_specs_follow_the_order(hrc) -> None:
    order = ("individual", "robot_leader", "robot_follower", "robot_equal")
    specs = block_specs_in_order(hrc, order)
    assert [s.ordinal for s in specs] == [0, 1, 2, 3]
    assert [s.kind for s in specs] == list(order)
    assert [s.protocol_index for s in specs] == [0, 3, 1, 2]
    assert [s.block.leader_coefficient for s in specs] == [0.0, 1.25, 0.75, 1.0]


@pytest.mark.parametrize("order", [
    ("robot_leader", "individual", "robot_follower", "robot_equal"),
    ("individual", "robot_leader", "robot_leader", "robot_equal"),
    ("individual", "robot_leader", "robot_follower"),
    ("individual", "robot_leader", "robot_follower", "dyad"),
])
def test_block_specs_reject_orders_the_protocol_cannot_produce(hrc, order) -> None:
    with pytest.raises(ProtocolError, match="block order"):
        block_specs_in_order(hrc, order)
