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
from typing import Any, Callable

from hypothesis import settings

from station.store.rows import Block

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


# -- the live station: store + controller (+ the viser app), as `station serve` builds it --
import pytest  # noqa: E402 - appended section


class LiveStation:
    """A running station on one database: ``store``, ``controller`` and, unless started
    without, the viser ``app`` (its ``url`` and ``token``). :meth:`close` stops all."""

    def __init__(self, db: Path, protocol: str = "demo", *, protocol_text: str | None = None,
                 port: int | None = 18_650):
        from station.protocol.load import load_protocol
        from station.session.controller import StationController
        from station.store.db import Store

        self.db = Path(db)
        self.loaded = load_protocol(protocol_file(self.db.parent, protocol_text, protocol)
                                    if protocol_text else protocol)
        self.store = Store.open(self.db)
        self.controller = StationController(self.store, self.loaded,
                                            protocols={self.loaded.name: self.loaded},
                                            udp_port=0)
        self.controller.start()
        self.app = None
        if port is not None:
            from station.ui.app import StationApp

            self.app = StationApp(self.controller, self.db, host="127.0.0.1", port=port)
            self.app.start()

    def close(self) -> None:
        self.controller.stop()
        if self.controller.loop is not None:
            self.controller.loop.stop()
        if self.app is not None:
            self.app.stop()
        self.store.close()


@pytest.fixture
def live_station(tmp_path):
    """``live_station(protocol="demo", protocol_text=None, port=18_650)``: a
    :class:`LiveStation` on a new database in ``tmp_path`` (``port=None``: no app), closed
    at the end of the test. ``protocol`` is a built-in name, or with ``protocol_text`` the
    file name the inline TOML protocol is written to."""
    made: list[LiveStation] = []

    def make(protocol: str = "demo", *, protocol_text: str | None = None,
             port: int | None = 18_650) -> LiveStation:
        station = LiveStation(tmp_path / f"station{len(made) or ''}.db", protocol,
                              protocol_text=protocol_text, port=port)
        made.append(station)
        return station

    yield make
    for station in made:
        station.close()


#: Module fixtures that simulate whole sessions (tens of seconds once per module): every
#: test that uses one is ``slow``, so the fast subset (``-m "not slow"``) never builds them.
SIMULATING_FIXTURES = frozenset({"hrc", "hrc_report", "demos", "hrc_db"})


def pytest_collection_modifyitems(config, items):
    import pytest

    for item in items:
        if SIMULATING_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)


def assert_block_trials_intact(conn, block_id: int, planned: int, *,
                               samples_required: bool = False) -> None:
    """A block's stored trials are the planned ordinals plus one per aborted (repeated)
    trial, none missing and none twice, and each trial has exactly ``n_samples`` samples
    (at least one with ``samples_required``): what a kill and a resume must not break."""
    ordinals = [r[0] for r in conn.execute(
        "SELECT ordinal FROM trials WHERE block_id = ? ORDER BY ordinal", (block_id,))]
    aborted = conn.execute("SELECT COUNT(*) FROM trials WHERE block_id = ? AND "
                           "outcome = 'aborted'", (block_id,)).fetchone()[0]
    assert ordinals == list(range(planned + aborted))  # none missing, none twice
    for tid, n in conn.execute("SELECT id, n_samples FROM trials WHERE block_id = ?",
                               (block_id,)).fetchall():
        stored = conn.execute("SELECT COUNT(*) FROM samples WHERE trial_id = ?",
                              (tid,)).fetchone()[0]
        assert stored == n and (n > 0 or not samples_required)


def device_controller(folder: Path, protocol_text: str, name: str):
    """A started StationController on an inline protocol with its device socket bound
    first, as `station serve` binds it (a generator for a fixture: yields, then stops)."""
    from station.loop.udp_input import open_socket
    from station.protocol.load import load_protocol
    from station.session.controller import StationController
    from station.store.db import Store

    sock = open_socket("127.0.0.1", 0)
    store = Store.open(Path(folder) / f"{Path(name).stem}.db")
    loaded = load_protocol(protocol_file(folder, protocol_text, name))
    c = StationController(store, loaded, protocols={loaded.name: loaded}, udp_socket=sock)
    c.start()
    yield c
    c.stop()
    store.close()
    sock.close()


# -- a device session: its protocol and the client printed in docs/udp.md ------------------

def device_protocol(name: str, *, title: str, description: str, consent_version: str,
                    consent_text: str, repeats: int, reach_timeout_s: float = 6.0,
                    return_timeout_s: float = 4.0, get_ready_s: float = 0.0) -> str:
    """The TOML of a short device test protocol: one individual block of ``repeats`` trials
    at D = 0.15 m, W = 0.03 m with the obstacle, no TLX, and a device gap limit of 0.3 s
    (a loaded test machine can hold a client process up for 0.1 s now and then; the tests'
    own stalls are far longer than this limit)."""
    return f"""
name = "{name}"
title = "{title}"
description = "{description}"
participants_per_session = 1

[consent]
version = "{consent_version}"
text = "{consent_text}"

[task]
distances_m = [0.15]
widths_m = [0.03]

[timing]
hold_at_start_s = 0.2
dwell_s = 0.2
reach_timeout_s = {reach_timeout_s}
return_timeout_s = {return_timeout_s}
get_ready_s = {get_ready_s}

[tlx]
enabled = false

[break]
tlx = false

[device]
max_gap_s = 0.3

[[blocks]]
kind = "individual"
repeats = {repeats}
"""


def doc_client_code() -> str:
    """The python block under "A minimal client" in docs/udp.md, as printed
    (``examples/udp_minimal_client.py`` is the same code)."""
    import re

    text = (ROOT / "docs" / "udp.md").read_text(encoding="utf-8")
    section = text[text.index("## A minimal client"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


#: Runs the doc's client in its own process, as a device's driver would: argv is the client's
#: code file, the port, the file the sent forces go to, "steady" or "stall" (silent for 0.8 s
#: from 0.25 s into the second trial's reach) and the longest it plays [s]; it stops once
#: ``<out>.stop`` exists. It writes every force it sent in order, one ``fx fy`` line each:
#: the client sends sequence numbers 0, 1, 2, ... so the line number is the packet's.
DOC_CLIENT_DRIVER = r"""
import os, sys
code, port, out, mode, seconds = (sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4],
                                  float(sys.argv[5]))
ns = {}
exec(compile(open(code).read(), code, "exec"), ns)
log, stall, reaches = [], {}, [0, False]

def silent(t, state):
    # silent for 0.8 s from 0.25 s into the second trial's reach
    reach = state is not None and state[2] == 2
    if reach and not reaches[1]:
        reaches[0] += 1
        stall.setdefault("reach_t%d" % reaches[0], t)
    reaches[1] = reach
    if mode == "stall" and "until" not in stall and reaches[0] == 2 and reach and \
            t - stall["reach_t2"] >= 0.25:
        stall["until"] = t + 0.8
    return "until" in stall and t < stall["until"]

ns["play"](port=port, seconds=seconds, on_send=lambda fx, fy: log.append((fx, fy)),
           silent=silent, until=lambda: os.path.exists(out + ".stop"))
with open(out, "w") as f:
    f.write("\n".join(f"{fx!r} {fy!r}" for fx, fy in log))
"""


def start_doc_client(code: Path, port: int, out: Path, mode: str = "steady",
                     seconds: float = 120.0, cwd: Path | None = None):
    """The doc's client (the code file ``code``) playing on ``port`` in its own process
    (:data:`DOC_CLIENT_DRIVER`); touch ``<out>.stop`` to end it, then read ``out``."""
    import subprocess
    import sys

    return subprocess.Popen([sys.executable, "-c", DOC_CLIENT_DRIVER, str(code), str(port),
                             str(out), mode, str(seconds)], cwd=cwd)


def block_row(**given: Any) -> Block:
    """A ``blocks`` row with the fields a test names (the rest: a pending block of session 7)."""
    row: dict[str, Any] = dict(
        id=given.get("ordinal", 0) + 1, session_id=7, ordinal=0, kind="individual",
        leader_coefficient=None, n_trials_planned=9, obstacles=1, show_partner_plan=0,
        fit_id=None, status="pending", started_at=None, ended_at=None)
    return Block(**{**row, **given})
