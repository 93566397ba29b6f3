"""Fuzzing protocol files: mutations of the built-ins never raise anything but ProtocolError.

Two generators, thousands of cases each:

* structural (hypothesis): the parsed TOML of a built-in protocol with random edits at
  random key paths — values replaced by values of any TOML type (and None, NaN, inf, huge
  numbers, nested tables), keys deleted, unknown keys added, block lists emptied or
  extended. ``parse_protocol`` either returns a Protocol or raises ProtocolError; a
  protocol that validates must also plan (block order, trial plans, trial rules) without
  any other exception.
* textual (seeded): the file's bytes with random flips, deletions, duplicated lines,
  inserted characters, invalid UTF-8 and truncation, written to a file and loaded with
  ``load_protocol`` (the path the CLI takes): only ProtocolError.
"""

from __future__ import annotations

import copy
import math
import random
import tomllib

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from station.errors import ProtocolError, StationError
from station.protocol.load import builtin_dir, list_builtin, load_protocol, parse_protocol
from station.protocol.plan import block_specs_in_order, next_block_order, plan_block_trials
from station.session.engine import rules_of

BUILTINS = {name: (builtin_dir() / f"{name}.toml").read_text(encoding="utf-8")
            for name in list_builtin()}
PARSED = {name: tomllib.loads(text) for name, text in BUILTINS.items()}
MAX_PLANNED_TRIALS = 20_000  # plan only protocols of a plausible size (the plan is a list)

_scalars = (st.none() | st.booleans() | st.integers(-10**12, 10**12)
            | st.sampled_from([0, 1, -1, 2**63, -2**63, 10**30])
            | st.floats(allow_nan=True, allow_infinity=True)
            | st.sampled_from([0.0, -0.0, 1e-300, 1e300, math.nan, math.inf, -math.inf])
            | st.text(max_size=20)
            | st.sampled_from(["", " ", "individual", "robot_leader", "dyad", "fixed",
                               "balanced_complete", "once_per_session", "never", "\x00",
                               "é", "1", "true"]))
VALUES = st.recursive(_scalars, lambda inner: st.lists(inner, max_size=4)
                      | st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=8)


def _paths(node, prefix=()):
    """Every key path of a TOML tree (tables and lists)."""
    out = [prefix]
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, prefix + (i,))
    return out


def _container(tree, path):
    node = tree
    for key in path[:-1]:
        node = node[key]
    return node, path[-1]


def _mutate(tree, data) -> None:
    """One random edit of ``tree`` in place, choices drawn from hypothesis ``data``."""
    paths = [p for p in _paths(tree) if p]
    path = data.draw(st.sampled_from(paths))
    parent, key = _container(tree, path)
    op = data.draw(st.sampled_from(["replace", "nudge", "nudge", "delete", "add", "grow",
                                     "empty"]))
    value = parent[key]
    if op == "nudge" and isinstance(value, (int, float)) and not isinstance(value, bool):
        # a number of the same type: mostly plausible, sometimes extreme (stays valid TOML)
        parent[key] = type(value)(data.draw(st.sampled_from(
            [0, 1, 2, 3, 5, 9, 10, 100, 1000, -1, 10**6]) if isinstance(value, int) else
            st.floats(-1e3, 1e3) | st.sampled_from([0.0, 1e-9, 1e9, -0.0, math.inf, math.nan])))
    elif op in ("replace", "nudge"):
        parent[key] = data.draw(VALUES)
    elif op == "delete":
        del parent[key]
    elif op == "add":
        target = parent[key] if isinstance(parent[key], dict) else parent
        if isinstance(target, dict):
            target[data.draw(st.text(max_size=10))] = data.draw(VALUES)
        else:
            target.append(data.draw(VALUES))
    elif op == "grow":
        value = parent[key]
        if isinstance(value, list) and value:
            value.extend(copy.deepcopy(value[: data.draw(st.integers(1, 3))]))
        else:
            parent[key] = [value, value]
    else:
        parent[key] = type(parent[key])() if isinstance(parent[key], (list, dict, str)) else 0


def _plan_everything(protocol) -> None:
    """What the session engine does with a validated protocol, short of running it."""
    if protocol.total_trials > MAX_PLANNED_TRIALS:
        return
    order = next_block_order(protocol, [])
    schedule = block_specs_in_order(protocol, order)
    for sb in schedule:
        plan = plan_block_trials(protocol, sb.protocol_index, 12345)
        assert len(plan) == protocol.block_trial_count(sb.protocol_index)
    rules_of(protocol)


@settings(max_examples=3000, deadline=None, database=None,
          suppress_health_check=list(HealthCheck))
@pytest.mark.slow
@given(name=st.sampled_from(sorted(PARSED)), n_edits=st.integers(1, 4), data=st.data())
def test_structural_mutations_raise_only_protocol_errors(name, n_edits, data):
    tree = copy.deepcopy(PARSED[name])
    for _ in range(n_edits):
        _mutate(tree, data)
    try:
        protocol = parse_protocol(tree, source="fuzz")
    except ProtocolError as err:
        message = str(err)
        assert message.startswith("fuzz") and "Traceback" not in message
        return
    try:
        _plan_everything(protocol)
    except StationError:
        pass


def _numeric_paths(tree):
    out = []
    for path in _paths(tree):
        if path:
            parent, key = _container(tree, path)
            v = parent[key]
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                out.append(path)
    return out


@settings(max_examples=1500, deadline=None, database=None,
          suppress_health_check=list(HealthCheck))
@pytest.mark.slow
@given(name=st.sampled_from(sorted(PARSED)), data=st.data())
def test_plausible_numeric_edits_validate_or_fail_cleanly_and_valid_ones_plan(name, data):
    """Numbers changed to other plausible numbers: many stay valid and reach the planner."""
    tree = copy.deepcopy(PARSED[name])
    for path in data.draw(st.lists(st.sampled_from(_numeric_paths(tree)), min_size=1,
                                   max_size=3)):
        parent, key = _container(tree, path)
        old = parent[key]
        factor = data.draw(st.sampled_from([0.5, 0.9, 1.1, 2.0, 3.0, 0.0, -1.0, 10.0]))
        parent[key] = type(old)(old * factor) if isinstance(old, float) else \
            max(-5, int(round(old * factor)))
    try:
        protocol = parse_protocol(tree, source="fuzz")
    except ProtocolError:
        return
    try:
        _plan_everything(protocol)
    except StationError:
        pass


def _mutate_text(raw: bytes, rng: random.Random) -> bytes:
    data = bytearray(raw)
    for _ in range(rng.randint(1, 6)):
        op = rng.randrange(7)
        i = rng.randrange(len(data) + 1)
        if op == 0 and data:  # flip a byte
            data[min(i, len(data) - 1)] = rng.randrange(256)
        elif op == 1:  # delete a range
            del data[i:i + rng.randint(1, 40)]
        elif op == 2:  # insert TOML-ish characters
            data[i:i] = rng.choice([b"=", b"[", b"]", b'"', b"'", b"\n", b"[[blocks]]\n",
                                    b"#", b"\\", b"{", b"}", b",", b"nan", b"inf", b"-1",
                                    b"1e999", b"\x00", b"\xff\xfe", b"\xc3("])
        elif op == 3:  # duplicate a line
            lines = bytes(data).split(b"\n")
            k = rng.randrange(len(lines))
            lines.insert(k, lines[k])
            data = bytearray(b"\n".join(lines))
        elif op == 4:  # truncate
            del data[i:]
        elif op == 5:  # replace a number by another
            digits = [k for k, b in enumerate(data) if chr(b).isdigit()]
            if digits:
                k = rng.choice(digits)
                data[k:k + 1] = str(rng.choice([0, 9, 99999999, -5])).encode()
        else:  # swap two lines
            lines = bytes(data).split(b"\n")
            a, b = rng.randrange(len(lines)), rng.randrange(len(lines))
            lines[a], lines[b] = lines[b], lines[a]
            data = bytearray(b"\n".join(lines))
    return bytes(data)


@pytest.mark.parametrize("name", sorted(BUILTINS))
@pytest.mark.slow
def test_textual_mutations_of_the_file_raise_only_protocol_errors(tmp_path, name):
    rng = random.Random(f"protocol-text-{name}")
    raw = BUILTINS[name].encode("utf-8")
    path = tmp_path / "mutated.toml"
    outcomes = {"valid": 0, "error": 0}
    for _ in range(1500):
        path.write_bytes(_mutate_text(raw, rng))
        try:
            loaded = load_protocol(path)
        except ProtocolError as err:
            assert str(err).startswith("mutated.toml") or str(path) in str(err)
            outcomes["error"] += 1
            continue
        outcomes["valid"] += 1
        try:
            _plan_everything(loaded.protocol)
        except StationError:
            pass
    assert outcomes["error"] > 100 and outcomes["valid"] > 0, outcomes  # both kinds were hit


@pytest.mark.parametrize("bad", ["", " ", "no_such_protocol", "a\x00b", "a\x00b.toml", "/",
                                 ".", "..", "x" * 5000, "/dev/null", "/proc/self/mem"])
def test_odd_protocol_names_and_paths_raise_protocol_errors(bad):
    with pytest.raises(ProtocolError):
        load_protocol(bad)
