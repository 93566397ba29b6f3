"""Analysis of station databases: the pooled report and per-session summaries.

Modules: :mod:`~station.analysis.load` (pooled read-only load), :mod:`~.metrics` (pure
IP, collision, TLX, regression and path functions), :mod:`~.checks` (the paper's
directional findings), :mod:`~.quality` (completeness), :mod:`~.paths` (mean paths),
:mod:`~.results` (everything computed), :mod:`~.figures`, :mod:`~.html`,
:mod:`~.html_sections` and :mod:`~.report` (``station report``), :mod:`~.summary`
(``session_summary`` for the operator console).

The names below are imported on first use, so that ``session_summary`` (operator console)
does not pull in matplotlib.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "ParticipantCodeCollision": "station.analysis.errors",
    "ReportError": "station.analysis.errors",
    "build_report": "station.analysis.report",
    "report_command": "station.analysis.report",
    "session_summary": "station.analysis.summary",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'station.analysis' has no attribute {name!r}")
