"""Shared by the LSL tests: liblsl kept on this machine, pylsl (or a skip), a tiny protocol.

Import this before anything that loads pylsl: ``LSLAPICFG`` points liblsl to a
configuration with ``ResolveScope = machine`` and ``KnownPeers = {127.0.0.1}`` (liblsl
reads it when it loads), so no test stream leaves this machine. The LSL tests run in CI
(which installs ``.[test]``, pylsl included); elsewhere they skip when pylsl is missing.
"""

from __future__ import annotations

import os
import tempfile
import uuid
from pathlib import Path

import pytest

_CFG_DIR = tempfile.mkdtemp(prefix="station-lsl-")
LSL_API_CFG = Path(_CFG_DIR) / "lsl_api.cfg"
LSL_API_CFG.write_text("[multicast]\nResolveScope = machine\n[lab]\nKnownPeers = {127.0.0.1}\n"
                       "[log]\nlevel = -2\n", encoding="utf-8")
os.environ.setdefault("LSLAPICFG", str(LSL_API_CFG))

try:
    import pylsl  # noqa: F401 - loaded here, after LSLAPICFG
except ImportError:
    if os.environ.get("CI") == "true":
        raise
    pytest.skip("pylsl is not installed (pip install 'station[lsl]')", allow_module_level=True)

TINY = """
name = "lsl_tiny"
title = "Two trials for the LSL tests"
description = "One individual block of two trials."
participants_per_session = 1

[consent]
version = "t-1"
text = "A test."

[task]
distances_m = [0.15]
widths_m = [0.02, 0.03]

[break]
duration_s = 5.0
tlx = true

[tlx]
enabled = true
pairwise = "once_per_session"

[[blocks]]
kind = "individual"
repeats = 1
"""


def stream_name() -> str:
    """A stream name no other test (or engineer) on this machine uses."""
    return f"station_test_{uuid.uuid4().hex[:8]}"
