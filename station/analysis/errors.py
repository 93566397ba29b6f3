"""Errors of the analysis and report (one-line messages for the CLI)."""

from __future__ import annotations

from station.errors import StationError


class ReportError(StationError):
    """The report cannot be made from the given input (the message says why)."""


class ParticipantCodeCollision(ReportError):
    """The same participant code occurs in databases of different stations."""
