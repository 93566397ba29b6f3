"""The station's vocabulary: every name that more than one room uses, defined once.

This module sits at the bottom of the house (it imports nothing of the station), so the
model, the protocol, the store, the loop, the analysis, the session and the UI all import
their names from here instead of spelling them again.

The enums are ``StrEnum``: a member *is* its string (``BlockKind.INDIVIDUAL == "individual"``),
so the values stored in SQLite, written in protocol TOML files and sent over the wire are
exactly the member values, and code that still compares against the plain string keeps
working while it is moved over. The tuples next to them give the canonical order (the order
of the schema's CHECK constraints, the columns of a table, the official form).
"""

from __future__ import annotations

from enum import IntEnum, StrEnum


class BlockKind(StrEnum):
    """The five kinds of block (the ``blocks.kind`` column)."""

    INDIVIDUAL = "individual"
    ROBOT_FOLLOWER = "robot_follower"
    ROBOT_EQUAL = "robot_equal"
    ROBOT_LEADER = "robot_leader"
    DYAD = "dyad"

    @property
    def has_robot(self) -> bool:
        """A robot partner acts in this block (it needs a fitted OA model)."""
        return self in ROBOT_KINDS


BLOCK_KINDS: tuple[str, ...] = tuple(k.value for k in BlockKind)
#: Kinds with a robot partner, in the order of increasing leader coefficient.
ROBOT_KINDS: tuple[BlockKind, ...] = (BlockKind.ROBOT_FOLLOWER, BlockKind.ROBOT_EQUAL,
                                      BlockKind.ROBOT_LEADER)


class IndividualMode(StrEnum):
    """How the two participants of a human dyad session do their individual block (the
    protocol's ``individual_mode``): ``simultaneous``, both at the same time, each on a
    point, screen and trial order of their own (the paper's two separate haptic
    interfaces); ``in_turn``, one after the other."""

    SIMULTANEOUS = "simultaneous"
    IN_TURN = "in_turn"


INDIVIDUAL_MODES: tuple[str, ...] = tuple(m.value for m in IndividualMode)


class RobotModelSide(StrEnum):
    """Which side a protocol's ``robot_model`` file passes the obstacle on (the protocol's
    ``robot_model_side``): ``model``, the side in the file (the side the fitted pair
    preferred); ``participant``, the file's model mirrored to the side the participant
    preferred in their individual block (their own fit's side)."""

    MODEL = "model"
    PARTICIPANT = "participant"


ROBOT_MODEL_SIDES: tuple[str, ...] = tuple(m.value for m in RobotModelSide)


class SessionStatus(StrEnum):
    """The life cycle of a session (the ``sessions.status`` column)."""

    REGISTERED = "registered"
    CONSENTED = "consented"
    RUNNING = "running"
    PAUSED = "paused"
    BREAK = "break"
    FITTING = "fitting"
    COMPLETED = "completed"
    DECLINED = "declined"
    ABORTED = "aborted"
    INTERRUPTED = "interrupted"


SESSION_STATUSES: tuple[str, ...] = tuple(s.value for s in SessionStatus)
#: Statuses a session can be resumed from.
UNFINISHED_SESSION_STATUSES: tuple[str, ...] = (
    SessionStatus.CONSENTED, SessionStatus.RUNNING, SessionStatus.PAUSED, SessionStatus.BREAK,
    SessionStatus.FITTING, SessionStatus.INTERRUPTED)
#: Statuses after which nothing more happens in a session.
ENDED_SESSION_STATUSES: tuple[str, ...] = (
    SessionStatus.COMPLETED, SessionStatus.DECLINED, SessionStatus.ABORTED)


class PauseReason(StrEnum):
    """Why a block was paused (``session_paused`` events' ``reason``), as it happened."""

    OPERATOR = "operator"
    PARTICIPANT_DISCONNECTED = "participant_disconnected"
    STORAGE_FAILED = "storage_failed"
    DEVICE_STALE = "device_stale"
    MISSED_DEADLINES = "missed_deadlines"

    @property
    def description(self) -> str:
        """The reason in words, as the console shows it."""
        return {PauseReason.OPERATOR: "the operator paused the block",
                PauseReason.PARTICIPANT_DISCONNECTED: "the participant's page disconnected",
                PauseReason.STORAGE_FAILED: "storing the trials failed",
                PauseReason.DEVICE_STALE: "the device's stream stopped (no packet for longer "
                                          "than device.max_gap_s in a reach); the block goes "
                                          "on by itself once the stream is back",
                PauseReason.MISSED_DEADLINES: "the control loop missed loop.max_missed_per_trial "
                                              "deadlines in one trial (the machine is "
                                              "overloaded); the trial is repeated at the end of "
                                              "the block"}[self]


class TrialAbortReason(StrEnum):
    """Why a trial ended ``aborted`` (the ``trials.abort_reason`` column; null for other
    outcomes, and for an aborted trial of a file written before the column existed)."""

    OPERATOR = "operator"  # the operator paused the block or aborted the session
    PARTICIPANT_DISCONNECTED = "participant_disconnected"
    DEVICE_STALE = "device_stale"  # a reach-phase gap of the device stream > device.max_gap_s
    MISSED_DEADLINES = "missed_deadlines"  # the loop missed loop.max_missed_per_trial deadlines
    #: the device sent only forces over --device-max-force for longer than the stale limit
    DEVICE_OVER_LIMIT = "device_over_limit"


TRIAL_ABORT_REASONS: tuple[str, ...] = tuple(r.value for r in TrialAbortReason)


class BlockStatus(StrEnum):
    """The ``blocks.status`` column."""

    PENDING = "pending"
    RUNNING = "running"
    PAUSED = "paused"
    COMPLETED = "completed"
    ABORTED = "aborted"


BLOCK_STATUSES: tuple[str, ...] = tuple(s.value for s in BlockStatus)


class TrialOutcome(StrEnum):
    """How a trial ended (the ``trials.outcome`` column)."""

    SUCCESS = "success"
    COLLISION = "collision"
    TIMEOUT = "timeout"
    ABORTED = "aborted"


TRIAL_OUTCOMES: tuple[str, ...] = tuple(o.value for o in TrialOutcome)
#: Outcomes that count for a block's results (an aborted trial is repeated instead).
COUNTED_OUTCOMES: tuple[str, ...] = (TrialOutcome.SUCCESS, TrialOutcome.COLLISION,
                                     TrialOutcome.TIMEOUT)


class Phase(StrEnum):
    """Phases of the control loop's step: a trial's phases plus what the loop does between
    trials. The loop compares plain strings on its hot path (``phase is REACH``), so it
    uses the module-level constants below, which are the member values themselves."""

    IDLE = "idle"
    HOLD = "hold"
    REACH = "reach"
    DWELL = "dwell"
    RETURN = "return"
    DONE = "done"


#: Every phase, in the order of their integer codes (shared memory, the UDP reply).
PHASES: tuple[str, ...] = tuple(p.value for p in Phase)
#: The integer code of each phase on the wire and in shared memory (``done`` has none on
#: the wire: a device never sees it).
PHASE_CODES: dict[str, int] = {p: i for i, p in enumerate(PHASES)}
#: Phases a stored sample can have (the ``samples.phase`` column).
SAMPLE_PHASES: tuple[str, ...] = (Phase.REACH.value, Phase.DWELL.value, Phase.RETURN.value)


class InputSource(StrEnum):
    """Who moves the participant's handle (the ``sessions.input_source`` column)."""

    BROWSER = "browser"
    DEVICE = "device"
    SIMULATED = "simulated"

    @property
    def description(self) -> str:
        return INPUT_SOURCE_DESCRIPTIONS[self]


INPUT_SOURCES: tuple[str, ...] = tuple(s.value for s in InputSource)
INPUT_SOURCE_DESCRIPTIONS: dict[InputSource, str] = {
    InputSource.BROWSER: "browser drag",
    InputSource.DEVICE: "external device (UDP)",
    InputSource.SIMULATED: "simulated participant (demo)",
}


#: The six NASA-TLX subscales, in the order of the official form (and of the ``tlx`` table).
TLX_SCALES: tuple[str, ...] = ("mental", "physical", "temporal", "performance", "effort",
                               "frustration")
#: The abbreviations used in the TLX literature and in the report's tables.
TLX_ABBREVIATIONS: dict[str, str] = {"mental": "MD", "physical": "PD", "temporal": "TD",
                                     "performance": "PE", "effort": "EF", "frustration": "FR"}


class SampleColumn(IntEnum):
    """Index of each field in a recorded sample tuple (the ``samples`` table's columns
    after ``trial_id``, in this order)."""

    T = 0
    PHASE = 1
    X = 2
    Y = 3
    VX = 4
    VY = 5
    FHX = 6
    FHY = 7
    FRX = 8
    FRY = 9
    REF_X = 10
    REF_Y = 11
    FH2X = 12
    FH2Y = 13


class ConsentMethod(StrEnum):
    """How a consent answer was given (the ``consents.method`` column)."""

    SCREEN = "screen"
    PAPER = "paper"

    @property
    def description(self) -> str:
        return {"screen": "the participant's own answer to the form on their screen (a "
                          "simulated participant's answer is stored so too)",
                "paper": "the participant signed a paper form; the operator recorded it "
                         "(station ctl consent --on-paper)"}[self.value]


CONSENT_METHODS: tuple[str, ...] = tuple(m.value for m in ConsentMethod)


class ClockReadingReason(StrEnum):
    """When the station read its clocks side by side (the ``clock_readings.reason`` column)."""

    SESSION_START = "session_start"
    BLOCK_START = "block_start"


CLOCK_READING_REASONS: tuple[str, ...] = tuple(r.value for r in ClockReadingReason)


#: Column names of a sample tuple, in order (``trial_id`` is added by the store).
SAMPLE_COLUMNS: tuple[str, ...] = tuple(c.name.lower() for c in SampleColumn)


class SessionPurpose(StrEnum):
    """Why a session was run (the ``sessions.purpose`` column): only ``study`` sessions are
    the study's data; pilots, tests and demos are kept but left out of results by default."""

    STUDY = "study"
    PILOT = "pilot"
    TEST = "test"
    DEMO = "demo"


SESSION_PURPOSES: tuple[str, ...] = tuple(p.value for p in SessionPurpose)
