"""Every numeric field of a protocol has a sane bound, and a protocol file nested too deep
is refused: each with one line naming what is wrong (``station protocol check``)."""

from __future__ import annotations

import copy
import tomllib
import typing

import pytest
from pydantic import BaseModel

from conftest import PROTOCOLS
from station.cli import main
from station.protocol import ProtocolValidationError, parse_protocol
from station.protocol.models import MAX_TRIALS_PER_BLOCK, Block, Protocol

HUGE_FLOAT = 1e308
HUGE_INT = 1_000_000_000


def _base() -> dict:
    return tomllib.loads((PROTOCOLS / "demo.toml").read_text(encoding="utf-8"))


def _leaf(annotation):
    """(kind, arity) of a numeric field's annotation: ("float"|"int", None | n | "many")."""
    while typing.get_origin(annotation) is typing.Annotated:
        annotation = typing.get_args(annotation)[0]
    if annotation in (int, float):
        return annotation.__name__, None
    if typing.get_origin(annotation) is tuple:
        args = typing.get_args(annotation)
        inner = _leaf(args[0])
        if inner is None or inner[1] is not None:
            return None
        return inner[0], ("many" if args[-1] is Ellipsis else len(args))
    return None


def _numeric_fields(model: type[BaseModel], prefix: tuple = ()):
    """(TOML key path, kind, arity) of every numeric field below ``model``."""
    for name, field in model.model_fields.items():
        key = field.alias or name
        annotation = field.annotation
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            yield from _numeric_fields(annotation, prefix + (key,))
            continue
        leaf = _leaf(annotation)
        if leaf is not None:
            yield prefix + (key,), *leaf


FIELDS = sorted(_numeric_fields(Protocol)) + sorted(
    (("blocks", 1) + path, kind, arity) for path, kind, arity in _numeric_fields(Block))


def _set(data: dict, path: tuple, value) -> None:
    node = data
    for part in path[:-1]:
        node = node.setdefault(part, {}) if isinstance(part, str) else node[part]
    node[path[-1]] = value


def _dotted(path: tuple) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else part)
    return out


def test_every_numeric_field_is_found():
    names = {_dotted(p) for p, _, _ in FIELDS}
    assert {"break.duration_s", "blocks[1].repeats", "task.distances_m", "fit.lam_range",
            "timing.reach_timeout_s", "plant.mass_kg", "loop.rate_hz"} <= names
    assert len(FIELDS) >= 30


@pytest.mark.parametrize("path, kind, arity", FIELDS, ids=[_dotted(p) for p, _, _ in FIELDS])
def test_every_numeric_field_has_an_upper_bound_named_in_one_line(path, kind, arity):
    huge = HUGE_FLOAT if kind == "float" else HUGE_INT
    if arity is None:
        value = huge
    elif arity == "many":
        value = [huge]
    else:  # a (low, high) range or an (x, y) point: the second number too large
        value = [0.0 if path[-1] == "start_m" else 1.5, huge]
    data = copy.deepcopy(_base())
    _set(data, path, value)
    with pytest.raises(ProtocolValidationError) as refused:
        parse_protocol(data, "p.toml")
    text = str(refused.value)
    assert _dotted(path) in text, text
    named = [line for line in text.splitlines() if _dotted(path) in line]
    assert len(named) == 1, text


@pytest.mark.parametrize("edit, key, needle", [
    ({"repeats": 1_000_000}, "blocks[0].repeats", "must be <= 10000 (got 1000000)"),
    ({"repeats": 2000}, "blocks[0].repeats", f"at most {MAX_TRIALS_PER_BLOCK}"),
])
def test_trials_per_block_are_bounded(edit, key, needle):
    data = _base()
    data["blocks"][0].update(edit)
    with pytest.raises(ProtocolValidationError) as refused:
        parse_protocol(data, "p.toml")
    line = next(x for x in str(refused.value).splitlines() if key in x)
    assert needle in line


def test_a_break_of_more_than_an_hour_and_the_largest_double_are_refused():
    for value in (3601.0, 1e308):
        data = _base()
        data.setdefault("break", {})["duration_s"] = value
        with pytest.raises(ProtocolValidationError, match=r"break\.duration_s"):
            parse_protocol(data, "p.toml")
    data = _base()
    data.setdefault("break", {})["duration_s"] = 3600.0
    assert parse_protocol(data).break_.duration_s == 3600.0


@pytest.mark.parametrize("text", [
    "x = " + "[" * 5000 + "]" * 5000,
    "x = " + "{a = " * 5000 + "1" + "}" * 5000,
    "x = " + "[" * 10 + "]" * 10,
])
def test_deep_nesting_gives_one_line(tmp_path, capsys, text):
    path = tmp_path / "deep.toml"
    path.write_text((PROTOCOLS / "demo.toml").read_text(encoding="utf-8").replace(
        "[consent]", text + "\n\n[consent]", 1), encoding="utf-8")
    assert main(["protocol", "check", str(path)]) != 0
    out = capsys.readouterr()
    assert out.err.count("\n") == 1 and "nested" in out.err, out.err[:500]
    assert "Traceback" not in out.err and "RecursionError" not in out.err


def test_the_built_in_protocols_are_within_the_bounds(capsys):
    for name in ("demo", "hrc_obstacle", "dyad_obstacle"):
        assert main(["protocol", "check", name]) == 0
    capsys.readouterr()
