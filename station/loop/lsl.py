"""Lab Streaming Layer outlets of the station: the recorded state at the loop's rate and
the session's markers, for LabRecorder to record beside EEG, EMG and motion capture.

``pylsl`` is an optional dependency (``pip install 'station[lsl]'``): nothing here imports
it at module level, and :func:`require_pylsl` turns its absence into one
:class:`LslUnavailable` error naming what to install.

Clocks. The loop stamps every recorded sample with ``time.monotonic()`` at the step that
recorded it (the *station clock*). On Linux that is ``CLOCK_MONOTONIC``, the clock liblsl's
``local_clock()`` reads (``std::chrono::steady_clock``), so the stamps are LSL times as
they are; :func:`measure_clocks` measures the three clocks side by side (station, LSL,
Unix wall clock) so that the store keeps the mapping on every platform, and so that a
researcher can place stored samples on an XDF file's time axis afterwards.
"""

from __future__ import annotations

import hashlib
import math
import sys
import time
from dataclasses import dataclass
from types import ModuleType
from typing import Sequence

import numpy as np

from station.errors import StationError
from station.vocabulary import PHASE_CODES, SampleColumn

#: What to install when pylsl is missing (the one-line error says it).
INSTALL_HINT = "pip install 'station[lsl]'"

STATE_STREAM_TYPE = "Kinematics"  # the state stream's LSL type (position, velocity, force)
MARKER_STREAM_TYPE = "Markers"  # LabRecorder's and most viewers' type for event strings


class LslUnavailable(StationError):
    """LSL was asked for but ``pylsl`` (or its liblsl) cannot be loaded."""


def require_pylsl() -> ModuleType:
    """The ``pylsl`` module, or :class:`LslUnavailable` saying what to install."""
    try:
        import pylsl
    except Exception as err:  # ImportError, or liblsl failing to load (OSError/RuntimeError)
        raise LslUnavailable(f"LSL needs pylsl, which cannot be imported ({type(err).__name__}"
                             f": {err}); install it with {INSTALL_HINT}") from None
    return pylsl


@dataclass(frozen=True)
class StateChannel:
    """One channel of the state stream: its label, unit and the sample column it comes from
    (``SampleColumn.PHASE`` is sent as its integer code)."""

    label: str
    unit: str
    column: SampleColumn


#: The state stream's channels, in order. ``phase`` carries the integer code of
#: :data:`station.vocabulary.PHASE_CODES`; ``ref_*`` and ``fh2*`` are NaN when absent
#: (no robot partner acting, no second participant).
STATE_CHANNELS: tuple[StateChannel, ...] = (
    StateChannel("t", "s", SampleColumn.T),
    StateChannel("x", "m", SampleColumn.X),
    StateChannel("y", "m", SampleColumn.Y),
    StateChannel("vx", "m/s", SampleColumn.VX),
    StateChannel("vy", "m/s", SampleColumn.VY),
    StateChannel("fhx", "N", SampleColumn.FHX),
    StateChannel("fhy", "N", SampleColumn.FHY),
    StateChannel("frx", "N", SampleColumn.FRX),
    StateChannel("fry", "N", SampleColumn.FRY),
    StateChannel("ref_x", "m", SampleColumn.REF_X),
    StateChannel("ref_y", "m", SampleColumn.REF_Y),
    StateChannel("fh2x", "N", SampleColumn.FH2X),
    StateChannel("fh2y", "N", SampleColumn.FH2Y),
    StateChannel("phase", "code", SampleColumn.PHASE),
)
STATE_LABELS: tuple[str, ...] = tuple(c.label for c in STATE_CHANNELS)


@dataclass(frozen=True)
class ClockReading:
    """The station clock, the LSL clock and the Unix wall clock read at one moment.

    ``station_s`` is the midpoint of two ``time.monotonic()`` reads that bracket the other
    two; ``uncertainty_s`` is their distance (the reading is good to half of it).
    ``lsl_s`` is None when pylsl is not installed.
    """

    station_s: float
    lsl_s: float | None
    unix_s: float
    uncertainty_s: float

    @property
    def lsl_minus_station_s(self) -> float | None:
        """Add to a station-clock time to get the LSL time (about 0 on Linux)."""
        return None if self.lsl_s is None else self.lsl_s - self.station_s


def measure_clocks(tries: int = 5) -> ClockReading:
    """Read the three clocks side by side; the tightest of ``tries`` brackets is kept (a
    preemption between the reads would widen one)."""
    try:
        from pylsl import local_clock
    except Exception:  # no pylsl: the mapping to Unix time is still worth keeping
        local_clock = None
    best = None
    for _ in range(max(1, tries)):
        a = time.monotonic()
        lsl = local_clock() if local_clock is not None else None
        unix = time.time()
        b = time.monotonic()
        if best is None or b - a < best.uncertainty_s:
            best = ClockReading((a + b) / 2, lsl, unix, b - a)
    assert best is not None  # at least one try
    return best


def source_id(station_id: str, stream: str) -> str:
    """A source id stable per station database (its ``meta.station_id``), so a restarted
    station is the same stream to LabRecorder (it reconnects by source id)."""
    digest = hashlib.sha256(f"{station_id}/{stream}".encode()).hexdigest()[:16]
    return f"station-{stream}-{digest}"


def state_rows(samples: Sequence[Sequence]) -> np.ndarray:
    """Recorded sample tuples (SAMPLE_COLUMNS order) as the state stream's float64 rows
    (STATE_CHANNELS order; None -> NaN, the phase -> its code)."""
    codes = PHASE_CODES
    nan = math.nan
    out = np.empty((len(samples), len(STATE_CHANNELS)), dtype=np.float64)
    cols = [c.column for c in STATE_CHANNELS]
    phase_col = SampleColumn.PHASE
    for i, s in enumerate(samples):
        out[i] = [codes[s[c]] if c == phase_col else (nan if s[c] is None else s[c])
                  for c in cols]
    return out


class LslOutlets:
    """The station's two LSL outlets, open for the object's lifetime.

    * ``state``: :data:`STATE_CHANNELS`, double precision, nominal rate ``rate_hz`` (the
      loop's recording rate). Only recorded samples are pushed (the trials' samples; there
      is none between trials), each with its own timestamp: the LSL time of the step that
      recorded it.
    * ``markers``: one string channel, irregular rate (grammar in docs/lsl.md).

    :meth:`push_samples` is thread-safe in liblsl; call it from wherever the samples
    arrive (the loop process's parent), never from the loop itself.
    """

    def __init__(self, station_id: str, *, rate_hz: float, name: str = "station"):
        pylsl = require_pylsl()
        self._pylsl = pylsl
        self.name = name
        self.state_name, self.markers_name = f"{name}_state", f"{name}_markers"
        info = pylsl.StreamInfo(self.state_name, STATE_STREAM_TYPE, len(STATE_CHANNELS),
                                float(rate_hz), pylsl.cf_double64,
                                source_id(station_id, "state"))
        desc = info.desc()
        desc.append_child_value("manufacturer", "station")
        channels = desc.append_child("channels")
        for c in STATE_CHANNELS:
            ch = channels.append_child("channel")
            ch.append_child_value("label", c.label)
            ch.append_child_value("unit", c.unit)
            ch.append_child_value("type", "Phase" if c.column == SampleColumn.PHASE
                                  else "Kinematics")
        phases = desc.append_child("phase_codes")
        for phase, code in PHASE_CODES.items():
            phases.append_child_value(phase, str(code))
        self.state = pylsl.StreamOutlet(info, chunk_size=0, max_buffered=360)
        minfo = pylsl.StreamInfo(self.markers_name, MARKER_STREAM_TYPE, 1,
                                 pylsl.IRREGULAR_RATE, pylsl.cf_string,
                                 source_id(station_id, "markers"))
        minfo.desc().append_child_value("manufacturer", "station")
        self.markers = pylsl.StreamOutlet(minfo, chunk_size=0, max_buffered=360)
        # station clock -> LSL clock: the same clock on Linux (kept exact, no measuring
        # noise added to every stamp); elsewhere the offset measured now
        self.lsl_minus_station_s: float = 0.0
        if not sys.platform.startswith("linux"):
            offset = measure_clocks().lsl_minus_station_s
            assert offset is not None  # pylsl is imported here: its clock was read
            self.lsl_minus_station_s = offset
        self.samples_pushed = 0
        self.markers_pushed = 0

    def local_clock(self) -> float:
        """The LSL clock now [s]."""
        return self._pylsl.local_clock()

    def push_samples(self, samples: Sequence[Sequence], stamps_s: Sequence[float]) -> None:
        """Push recorded samples with their step times on the station clock."""
        if not len(samples):
            return
        if len(stamps_s) != len(samples):
            raise ValueError(f"{len(samples)} samples but {len(stamps_s)} timestamps")
        offset = self.lsl_minus_station_s
        stamps = list(stamps_s) if offset == 0.0 else [s + offset for s in stamps_s]
        self.state.push_chunk(state_rows(samples), stamps)
        self.samples_pushed += len(samples)

    def push_marker(self, text: str, stamp_s: float | None = None) -> None:
        """Push one marker stamped ``stamp_s`` on the station clock (None: now)."""
        stamp = self.local_clock() if stamp_s is None else stamp_s + self.lsl_minus_station_s
        self.markers.push_sample([text], stamp)
        self.markers_pushed += 1

    def wait_for_consumers(self, timeout_s: float) -> bool:
        """Wait until both streams have a consumer (e.g. LabRecorder recording them);
        False if ``timeout_s`` passed first."""
        end = time.monotonic() + timeout_s
        for outlet in (self.state, self.markers):
            if not outlet.wait_for_consumers(max(0.0, end - time.monotonic())):
                return False
        return True

    def close(self) -> None:
        """Close both outlets (LabRecorder sees the streams disappear)."""
        self.state = self.markers = None
