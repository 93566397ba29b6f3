"""Checks and conversions of values before they are bound to SQL parameters."""

from __future__ import annotations

import datetime
import hashlib
import json
from collections.abc import Sequence
from typing import Any

from station.store.clock import iso_utc
from station.store.errors import ConstraintError

INT64_RANGE = (-(2**63), 2**63 - 1)


def plain(value: Any) -> Any:
    """numpy scalars -> Python scalars (sqlite3 cannot bind numpy integers); datetimes -> text."""
    if isinstance(value, datetime.datetime):
        return iso_utc(value)
    if hasattr(value, "item") and not isinstance(value, (int, float, str, bytes)):
        return value.item()
    return value


def require_in(value: Any, allowed: Sequence[str], what: str) -> None:
    """Raise ConstraintError unless ``value`` is one of ``allowed`` (the message lists them)."""
    if value not in allowed:
        raise ConstraintError(f"{what} {value!r} is not one of: {', '.join(allowed)}")


def require_text(value: Any, what: str) -> None:
    """Raise ConstraintError unless ``value`` is a non-empty string."""
    if not isinstance(value, str) or not value:
        raise ConstraintError(f"{what} must be a non-empty string, got {value!r}")


def to_json(value: Any, what: str) -> str:
    """Compact, key-sorted, strictly valid JSON text (no NaN), or ConstraintError.

    numpy scalars and arrays are accepted (stored as numbers and lists).
    """
    try:
        return json.dumps(value, sort_keys=True, allow_nan=False, separators=(",", ":"),
                          default=_numpy_to_json)
    except (TypeError, ValueError) as err:
        raise ConstraintError(f"{what} cannot be stored as JSON: {err}") from err


def _numpy_to_json(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def sha256_hex(text: str) -> str:
    """SHA-256 of the UTF-8 encoding of ``text``, as 64 hex digits."""
    return hashlib.sha256(text.encode("utf-8")).hexdigest()

