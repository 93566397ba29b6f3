"""Wall-clock timestamps as stored: ISO-8601 UTC text with milliseconds."""

from __future__ import annotations

import datetime as _dt
from collections.abc import Callable

#: A clock returns the current time; naive datetimes are taken to be UTC.
Clock = Callable[[], _dt.datetime]


def utc_now() -> _dt.datetime:
    """The real current time, timezone-aware UTC (the default clock of a ``Store``)."""
    return _dt.datetime.now(_dt.timezone.utc)


def iso_utc(moment: _dt.datetime) -> str:
    """Format ``moment`` as ``YYYY-MM-DDTHH:MM:SS.mmmZ`` in UTC (milliseconds truncated)."""
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=_dt.timezone.utc)
    utc = moment.astimezone(_dt.timezone.utc)
    return utc.strftime("%Y-%m-%dT%H:%M:%S.") + f"{utc.microsecond // 1000:03d}Z"


def parse_iso_utc(text: str) -> _dt.datetime:
    """Inverse of :func:`iso_utc`: a stored timestamp as an aware UTC datetime."""
    return _dt.datetime.fromisoformat(text.replace("Z", "+00:00"))
