"""Helpers and fixtures shared by the whole test suite.

- :func:`wait_until` waits for a state instead of sleeping and hoping (the suite must hold
  on a machine at load 10).
- :data:`ROOT`, :data:`PROTOCOLS` name the checkout and its built-in protocol files.
- :func:`protocol_file` writes an inline TOML protocol into a temporary folder.

Hypothesis keeps no example database (it would write ``.hypothesis/`` into the checkout:
the suite leaves the working tree as it found it).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

from hypothesis import settings

ROOT = Path(__file__).resolve().parents[1]
"""The checkout the tests run from."""
PROTOCOLS = ROOT / "protocols"

settings.register_profile("station", database=None)
settings.load_profile("station")


def wait_until(predicate: Callable[[], object], timeout_s: float = 10.0, what: str = "the state",
               poll_s: float = 0.02):
    """Poll ``predicate`` until it returns a truthy value and return that value; raise
    AssertionError naming ``what`` when ``timeout_s`` passes first. The predicate is tried
    once more at the deadline, so a slow machine that got there just in time passes."""
    end = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= end:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(poll_s)


def protocol_file(folder: Path, text: str, name: str = "protocol.toml") -> Path:
    """Write an inline TOML protocol to ``folder/name`` and return its path."""
    path = Path(folder) / name
    path.write_text(text, encoding="utf-8")
    return path
