"""Problems found in a protocol, each tied to a key path such as ``blocks[2].kind``.

Field-level problems come from pydantic (``ValidationError.errors()``); rules that need
several fields (geometry, block order) are raised from model validators as
:class:`RuleViolations`, which carries its own key paths relative to the model that raised
it. :func:`issues_from_validation_error` merges both into one flat list of :class:`Issue`.
"""

from __future__ import annotations

import json
import math
import typing
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo
from pydantic_core import ErrorDetails

from station.errors import ProtocolError

Loc = tuple[str | int, ...]


def format_path(loc: Iterable[str | int]) -> str:
    """``("blocks", 2, "kind")`` -> ``"blocks[2].kind"``; the empty path is ``"(top level)"``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out or "(top level)"


def format_value(value: object, limit: int = 60) -> str:
    """A value written the way it would appear in TOML (strings quoted, booleans lower case)."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, str):
        text = json.dumps(value, ensure_ascii=False)
    elif isinstance(value, float):
        text = repr(value) if math.isfinite(value) else str(value)
    elif isinstance(value, (list, tuple)):
        text = "[" + ", ".join(format_value(v, limit) for v in value) + "]"
    elif isinstance(value, dict):
        text = "a table {" + ", ".join(str(k) for k in value) + "}"
    else:
        text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


@dataclass(frozen=True)
class Issue:
    """One problem: where (key path, as a tuple) and what (a sentence fragment)."""

    loc: Loc
    message: str

    @property
    def path(self) -> str:
        return format_path(self.loc)

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"


class RuleViolations(ValueError):
    """Raised by a model validator with every cross-field rule the model breaks.

    ``issues`` hold paths relative to the model that raised; pydantic reports the
    exception at that model's location, which is prepended when the issues are flattened.
    """

    def __init__(self, issues: Sequence[Issue]) -> None:
        self.issues = tuple(issues)
        super().__init__("; ".join(str(i) for i in self.issues))


class ProtocolValidationError(ProtocolError):
    """A protocol breaks one or more rules; ``issues`` lists them, ``source`` names the file.

    ``str(err)`` is one line per issue, each ``<source>: <key path>: <problem>``.
    """

    def __init__(self, source: str, issues: Sequence[Issue]) -> None:
        self.source = source
        self.issues = tuple(issues)
        super().__init__("\n".join(f"{source}: {issue}" for issue in self.issues))


def _model_in(annotation: object) -> type[BaseModel] | None:
    """The pydantic model class an annotation holds directly or as a sequence item."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        found = _model_in(arg)
        if found is not None:
            return found
    return None


def _fields_by_key(model: type[BaseModel]) -> dict[str, FieldInfo]:
    return {(info.alias or name): info for name, info in model.model_fields.items()}


def _model_at(root: type[BaseModel], loc: Loc) -> type[BaseModel] | None:
    """The model class of the table found at ``loc`` (``root`` for the empty path)."""
    model: type[BaseModel] | None = root
    for part in loc:
        if isinstance(part, int):
            continue
        if model is None:
            return None
        field = _fields_by_key(model).get(part)
        model = _model_in(field.annotation) if field is not None else None
    return model


def _field_at(root: type[BaseModel], loc: Loc) -> FieldInfo | None:
    """The field of the last key in ``loc`` (list indices after it are ignored)."""
    keys = [(i, part) for i, part in enumerate(loc) if isinstance(part, str)]
    if not keys:
        return None
    last, key = keys[-1]
    owner = _model_at(root, loc[:last])
    return _fields_by_key(owner).get(key) if owner is not None else None


def _fixed_length(field: FieldInfo | None) -> int | None:
    """N for a field typed ``tuple[X, Y]`` (fixed length), else None."""
    if field is None:
        return None
    annotation = field.annotation
    if typing.get_origin(annotation) is tuple:
        args = typing.get_args(annotation)
        if args and Ellipsis not in args:
            return len(args)
    return None


def _message(err: ErrorDetails, root: type[BaseModel]) -> str:
    """Turn one pydantic error dict into a plain sentence about the key."""
    kind = err["type"]
    ctx = err.get("ctx") or {}
    loc = tuple(err["loc"])
    got = f" (got {format_value(err.get('input'))})"
    if kind == "missing":
        return "is required"
    if kind == "extra_forbidden":
        owner = _model_at(root, loc[:-1])
        allowed = sorted(_fields_by_key(owner)) if owner is not None else []
        hint = f" (allowed keys: {', '.join(allowed)})" if allowed else ""
        return f"unknown key{hint}"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {"greater_than": ">", "greater_than_equal": ">=",
              "less_than": "<", "less_than_equal": "<="}[kind]
        bound = next(iter(ctx.values()))
        bound_text = f"{bound:g}" if isinstance(bound, float) else format_value(bound)
        return f"must be {op} {bound_text}{got}"
    if kind == "finite_number":
        return f"must be a finite number{got}"
    if kind in ("int_type", "int_from_float", "int_parsing"):
        return f"must be an integer{got}"
    if kind in ("float_type", "float_parsing"):
        return f"must be a number{got}"
    if kind in ("bool_type", "bool_parsing"):
        return f"must be true or false{got}"
    if kind in ("string_type",):
        return f"must be a string{got}"
    if kind in ("tuple_type", "list_type"):
        return f"must be an array{got}"
    if kind in ("model_type", "dict_type", "model_attributes_type"):
        return f"must be a table{got}"
    if kind == "literal_error":
        return f"must be one of {ctx.get('expected')}{got}"
    if kind in ("too_short", "too_long"):
        n = _fixed_length(_field_at(root, loc))
        if n is not None:
            return f"must have exactly {n} items{got}"
        if kind == "too_short":
            k = ctx.get("min_length")
            return f"must have at least {k} item{'s' if k != 1 else ''}{got}"
        return f"must have at most {ctx.get('max_length')} items{got}"
    if kind == "string_too_short":
        return "must not be empty"
    if kind == "string_too_long":
        return f"must be at most {ctx.get('max_length')} characters long{got}"
    if kind == "string_pattern_mismatch":
        return f"must match the pattern {ctx.get('pattern')}{got}"
    if kind == "value_error":
        text = str(ctx.get("error", err["msg"]))
        return f"{text}{got}"
    return f"{err['msg']}{got}"


def issues_from_validation_error(exc: ValidationError, root: type[BaseModel]) -> list[Issue]:
    """Flatten a pydantic ``ValidationError`` raised while validating ``root``."""
    issues: list[Issue] = []
    errors = exc.errors(include_url=False)
    for err in errors:
        loc = tuple(err["loc"])
        if err["type"] == "too_short" and any(
                len(other["loc"]) > len(loc) and tuple(other["loc"][:len(loc)]) == loc
                for other in errors):
            continue  # an array whose only items were refused: the items' lines say why
        error = (err.get("ctx") or {}).get("error")
        if err["type"] == "value_error" and isinstance(error, RuleViolations):
            new = [Issue(loc + i.loc, i.message) for i in error.issues]
        elif err["type"] == "missing" and loc and isinstance(loc[-1], int):
            # A fixed-length array with too few items: pydantic names the missing index.
            n = _fixed_length(_field_at(root, loc[:-1]))
            count = f"exactly {n}" if n is not None else f"more than {loc[-1]}"
            new = [Issue(loc[:-1], f"must have {count} items (got {format_value(err.get('input'))})")]
        else:
            new = [Issue(loc, _message(err, root))]
        issues.extend(i for i in new if i not in issues)
    return issues
