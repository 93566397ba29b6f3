"""Protocol validation: every bad protocol is a ProtocolError whose message names the key."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import pytest

from station.errors import ProtocolError
from station.protocol import (
    DEFAULT_LEADER_COEFFICIENTS,
    Protocol,
    ProtocolValidationError,
    load_protocol,
    parse_protocol,
)

GOOD = """\
name = "mini"
title = "Minimal protocol"
description = "Individual block then two robot blocks."

[consent]
version = "v1"
text = \"\"\"
You may stop at any time.
\"\"\"

[task]
distances_m = [0.05, 0.15, 0.25]
widths_m = [0.01, 0.02, 0.03]

[loop]
rate_hz = 1000
recording_rate_hz = 500

[fit]
beta_range = [1.2, 8.0]

[[blocks]]
kind = "individual"

[[blocks]]
kind = "robot_follower"

[[blocks]]
kind = "robot_leader"
"""


def write(tmp_path: Path, text: str, name: str = "p.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def edited(old: str, new: str) -> str:
    if old not in GOOD:
        raise ValueError(f"test bug: {old!r} is not in GOOD")
    return GOOD.replace(old, new, 1)


def test_good_minimal_protocol_loads_with_documented_defaults(tmp_path: Path) -> None:
    p = load_protocol(write(tmp_path, GOOD)).protocol
    assert [b.kind for b in p.blocks] == ["individual", "robot_follower", "robot_leader"]
    assert [b.leader_coefficient for b in p.blocks] == [0.0, 0.75, 1.25]
    assert [b.counterbalance for b in p.blocks] == [False, True, True]
    assert all(b.repeats == 5 and b.obstacles and not b.show_partner_plan for b in p.blocks)
    assert p.timing.hold_at_start_s == 0.5 and p.timing.dwell_s == 0.5
    assert p.plant.mass_kg == 2.0 and p.partner.kp_n_per_m == 150.0
    assert p.loop.recording_stride == 2
    assert p.break_.duration_s == 300.0 and p.tlx.pairwise == "once_per_session"
    assert p.task.start_m == (0.0, -0.12) and p.task.direction_deg == 90.0
    assert p.counterbalancing.scheme == "balanced_complete"
    assert p.total_trials == 3 * 45


# (replace this, with this) -> key path the message must name
BAD_CASES = {
    "unknown top-level key": (('name = "mini"', 'name = "mini"\ncolour = "red"'), "colour: unknown key"),
    "unknown key in a table": (("[task]", "[task]\nwidht_m = 0.02"), "task.widht_m: unknown key"),
    "unknown key in a block": (('kind = "robot_leader"', 'kind = "robot_leader"\nleader = 2'),
                               "blocks[2].leader: unknown key"),
    "wrong type string for int": (("rate_hz = 1000", 'rate_hz = "1000"'), "loop.rate_hz: must be an integer"),
    "wrong type float for int": (("rate_hz = 1000", "rate_hz = 1000.5"), "loop.rate_hz: must be an integer"),
    "wrong type int for bool": (('kind = "robot_leader"', 'kind = "robot_leader"\nobstacles = 1'),
                                "blocks[2].obstacles: must be true or false"),
    "wrong type table": (("[fit]", "[fit]\nmax_evaluations = [1]"), "fit.max_evaluations: must be an integer"),
    "negative width": (("widths_m = [0.01, 0.02, 0.03]", "widths_m = [0.01, -0.01, 0.03]"),
                       "task.widths_m[1]: must be > 0 (got -0.01)"),
    "zero distance": (("distances_m = [0.05, 0.15, 0.25]", "distances_m = [0.0, 0.15, 0.25]"),
                      "task.distances_m[0]: must be > 0"),
    "empty widths": (("widths_m = [0.01, 0.02, 0.03]", "widths_m = []"), "task.widths_m: must have at least 1"),
    "repeated width": (("widths_m = [0.01, 0.02, 0.03]", "widths_m = [0.01, 0.02, 0.01]"),
                       "task.widths_m[2]: repeats widths_m[0]"),
    "non-positive mass": (("[loop]", "[plant]\nmass_kg = 0\n\n[loop]"), "plant.mass_kg: must be > 0"),
    "non-positive duration": (("[loop]", "[break]\nduration_s = -5\n\n[loop]"), "break.duration_s: must be > 0"),
    "nan duration": (("[loop]", "[timing]\ndwell_s = nan\n\n[loop]"), "timing.dwell_s: must be a finite number"),
    "dwell longer than timeout": (("[loop]", "[timing]\ndwell_s = 7.0\n\n[loop]"), "timing.dwell_s: must be <"),
    "beta lower bound is 1": (("beta_range = [1.2, 8.0]", "beta_range = [1.0, 8.0]"),
                              "fit.beta_range: the lower bound must be > 1"),
    "beta lower bound below 1": (("beta_range = [1.2, 8.0]", "beta_range = [0.5, 8.0]"),
                                 "fit.beta_range: the lower bound must be > 1"),
    "range lo >= hi": (("beta_range = [1.2, 8.0]", "beta_range = [8.0, 8.0]"),
                       "fit.beta_range: must be [low, high] with low < high"),
    "range with one value": (("beta_range = [1.2, 8.0]", "beta_range = [1.2]"),
                             "fit.beta_range: must have exactly 2 items"),
    "negative lam": (("beta_range = [1.2, 8.0]", "beta_range = [1.2, 8.0]\nlam_range = [-0.1, 0.2]"),
                     "fit.lam_range: the lower bound must be >= 0"),
    "recording rate not dividing": (("recording_rate_hz = 500", "recording_rate_hz = 300"),
                                    "loop.recording_rate_hz: must divide rate_hz"),
    "first block not individual": (('kind = "individual"', 'kind = "robot_equal"'), "blocks[0].kind: must be 'individual'"),
    "first block without obstacles": (('kind = "individual"', 'kind = "individual"\nobstacles = false'),
                                      "blocks[0].obstacles: must be true"),
    "robot block with zero K_l": (('kind = "robot_follower"', 'kind = "robot_follower"\nleader_coefficient = 0.0'),
                                  "blocks[1].leader_coefficient: must be > 0"),
    "individual with K_l": (('kind = "individual"', 'kind = "individual"\nleader_coefficient = 1.0'),
                            "blocks[0].leader_coefficient: must be 0"),
    "unknown block kind": (('kind = "robot_leader"', 'kind = "robot_boss"'), "blocks[2].kind: must be one of"),
    "duplicate counterbalanced kind": (('kind = "robot_leader"', 'kind = "robot_follower"'),
                                       "blocks[2].kind: repeats blocks[1].kind 'robot_follower'"),
    "partner plan without robot": (('kind = "individual"', 'kind = "individual"\nshow_partner_plan = true'),
                                   "blocks[0].show_partner_plan: only robot blocks"),
    "dyad without 2 participants": (('kind = "robot_follower"\n\n[[blocks]]\nkind = "robot_leader"', 'kind = "dyad"'),
                                    "participants_per_session: must be 2 because blocks[1] is a dyad block"),
    "robot blocks with 2 participants": (('description = "Individual block then two robot blocks."',
                                          'description = "x"\nparticipants_per_session = 2'),
                                         "participants_per_session: must be 1"),
    "three participants": (('description = "Individual block then two robot blocks."',
                            'description = "x"\nparticipants_per_session = 3'),
                           "participants_per_session: must be <= 2"),
    "wide target touches obstacle": (("widths_m = [0.01, 0.02, 0.03]", "widths_m = [0.01, 0.02, 0.045]"),
                                     "task.widths_m[2]: a target this wide at the shortest distance"),
    "obstacle covers start": (("[task]", "[task]\nstart_radius_m = 0.025"),
                              "task.distances_m[0]: the obstacle at D/2 = 0.025 m would touch"),
    "min trials above the fitted block": (("[fit]", "[fit]\nmin_successful_trials = 46"),
                                          "fit.min_successful_trials: must be <= the 45 trials"),
    "tlx contradiction": (("[loop]", "[tlx]\nenabled = false\n\n[loop]"), "break.tlx: is true but tlx.enabled is false"),
    "bad tlx step": (("[loop]", "[tlx]\nstep = 7\n\n[loop]"), "tlx.step: must divide 100"),
    "bad scheme": (("[loop]", '[counterbalancing]\nscheme = "random"\n\n[loop]'), "counterbalancing.scheme: must be one of"),
    "bad name": (('name = "mini"', 'name = "Mini Protocol"'), "name: must match"),
    "missing consent text": (('text = """\nYou may stop at any time.\n"""', ""), "consent.text: is required"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES), ids=str)
def test_bad_protocol_is_rejected_naming_the_key(tmp_path: Path, case: str) -> None:
    (old, new), expected = BAD_CASES[case]
    path = write(tmp_path, edited(old, new))
    with pytest.raises(ProtocolError) as info:
        load_protocol(path)
    message = str(info.value)
    assert "Traceback" not in message
    for line in message.splitlines():
        assert line.startswith(f"{path}: ") or line.startswith(f"{path.name}: "), line
    assert expected in message, message


def test_missing_blocks_and_empty_blocks_are_rejected() -> None:
    data = tomllib.loads(GOOD)
    no_blocks = {k: v for k, v in data.items() if k != "blocks"}
    with pytest.raises(ProtocolError, match=r"^x\.toml: blocks: is required$"):
        parse_protocol(no_blocks, "x.toml")
    with pytest.raises(ProtocolError, match=r"^x\.toml: blocks: must have at least 1 item"):
        parse_protocol({**data, "blocks": []}, "x.toml")


def test_several_problems_give_one_line_each_and_issues() -> None:
    data = tomllib.loads(GOOD)
    data["task"]["widths_m"] = [0.01, -0.02, "big"]
    data["loop"]["rate_hz"] = "fast"
    data["blocks"][1]["colour"] = "red"
    with pytest.raises(ProtocolValidationError) as info:
        parse_protocol(data, "f.toml")
    paths = [issue.path for issue in info.value.issues]
    assert paths == ["task.widths_m[1]", "task.widths_m[2]", "loop.rate_hz", "blocks[1].colour"]
    assert len(str(info.value).splitlines()) == 4
    assert "allowed keys: counterbalance, kind, label" in str(info.value)


def test_table_given_as_a_value_is_rejected() -> None:
    data = tomllib.loads(GOOD)
    data["plant"] = 3
    with pytest.raises(ProtocolError, match=r"plant: must be a table \(got 3\)"):
        parse_protocol(data, "x.toml")


def test_dyad_protocol_with_two_participants_is_valid() -> None:
    data = tomllib.loads(GOOD)
    data["participants_per_session"] = 2
    data["blocks"] = [{"kind": "individual", "obstacles": False}, {"kind": "dyad"}]
    data["counterbalancing"] = {"scheme": "fixed"}
    p = parse_protocol(data)
    assert [b.kind for b in p.blocks] == ["individual", "dyad"]
    assert p.blocks[1].leader_coefficient == 0.0 and not p.blocks[1].counterbalance


def test_leader_coefficients_default_by_kind_and_can_be_overridden() -> None:
    data = tomllib.loads(GOOD)
    data["blocks"].append({"kind": "robot_equal", "leader_coefficient": 1.1, "label": "Equal-ish"})
    p = parse_protocol(data)
    assert p.blocks[3].leader_coefficient == 1.1
    assert p.blocks[1].leader_coefficient == DEFAULT_LEADER_COEFFICIENTS["robot_follower"]
    assert p.blocks[3].display_label == "Equal-ish"
    assert p.blocks[2].display_label == "Robot leader (K_l = 1.25)"


def test_integers_are_accepted_for_floats() -> None:
    data = tomllib.loads(GOOD)
    data["plant"] = {"mass_kg": 3, "damping_n_s_per_m": 0}
    p = parse_protocol(data)
    assert p.plant.mass_kg == 3.0 and isinstance(p.plant.mass_kg, float)


def test_protocol_models_are_immutable_and_described() -> None:
    p = parse_protocol(tomllib.loads(GOOD))
    with pytest.raises(Exception):
        p.plant.mass_kg = 5.0  # type: ignore[misc]

    seen: list[str] = []

    def walk(model: type) -> None:
        seen.append(model.__name__)
        for name, field in model.model_fields.items():
            assert field.description, f"{model.__name__}.{name} has no description"
            for arg in getattr(field.annotation, "__args__", ()) + (field.annotation,):
                if isinstance(arg, type) and issubclass(arg, Protocol.__mro__[1]) and arg is not model:
                    walk(arg)

    walk(Protocol)
    assert {"Protocol", "Task", "Timing", "Loop", "Fit", "Block", "Consent", "Break"} <= set(seen)


def test_direct_construction_checks_the_same_rules() -> None:
    data = copy.deepcopy(tomllib.loads(GOOD))
    data["blocks"][0]["kind"] = "robot_equal"
    with pytest.raises(ValueError, match="blocks\\[0\\].kind"):
        Protocol.model_validate(data)
