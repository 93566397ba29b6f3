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
