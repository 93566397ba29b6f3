"""What crosses the loop process's boundary, typed: the child's configuration (pickled to
the ``spawn`` child once), the commands of the command pipe (parent -> child) and the
results of the result pipe (child -> parent). Shared memory has its own layouts
(:mod:`station.loop.shared`).

Each message is a frozen dataclass; the child dispatches a command by its type, the parent
a result by its type. A command's :attr:`command` is the :class:`LoopCommand` member that
:meth:`LoopProcess.post <station.loop.process.LoopProcess.post>` takes for it.

The child unpickles these types, so this module imports nothing heavy (the loop's own
types only for the type checker): a message never makes the loop import the session
engine, pydantic or the UI in the middle of a step.
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, Any, Callable, ClassVar, Union

if TYPE_CHECKING:
    from station.loop.core import FinishedTrial, TrialSetup

#: Samples per result message while a trial runs (~65 kB pickled, ~0.2 ms to pickle): a
#: whole trial's samples in one message (~400 kB) blocked the loop 3-20 ms at trial ends.
SAMPLE_CHUNK = 500

#: The kinds of input spec :class:`~station.loop.process.LoopProcess` takes:
#: ``("browser",)``, ``("simulated", traits, seed)``, ``("device", DeviceSpec)`` (or
#: ``("device", host, port)``).
INPUT_KINDS = ("browser", "simulated", "device")


class LoopCommand(StrEnum):
    """What the loop process does at the start of its next step (the public names of the
    commands; :meth:`LoopProcess.post` turns each into its message below).

    A ``StrEnum``: a member *is* its string, so callers that still post plain strings
    (``loop.post("arm", setup)``) keep working; ``post`` refuses an unknown one in the
    parent, before anything crosses the pipe."""

    #: arm a trial: ``post(ARM, setup)`` on lane 0, ``post(ARM, setup, lane)`` or
    #: :meth:`LoopProcess.arm` on another (ignored while that lane runs a trial, or when
    #: the lane is not in force)
    ARM = "arm"
    #: end the running trials of every lane as aborted (each is handed back like a
    #: finished one); ``post(ABORT, lane)`` one lane's
    ABORT = "abort"
    #: take back the armed trials (of every lane, or ``post(DISARM, lane)``: one) whose
    #: target has not appeared yet
    DISARM = "disarm"
    #: which inputs drive which lane: ``post(SET_LANES, lanes)`` =
    #: :meth:`LoopProcess.set_lanes` (applied once every lane is idle)
    SET_LANES = "set_lanes"
    #: restart the lateness statistics (``LoopProcess.stats.reset`` waits for it)
    RESET_STATS = "reset_stats"
    #: stop stepping; the process stays (benchmarks run a bare loop meanwhile)
    PAUSE_RUNNER = "pause_runner"
    #: step again after PAUSE_RUNNER
    RESUME_RUNNER = "resume_runner"
    #: end the process once the last results are written
    STOP = "stop"


# -- the child's configuration (spawn) --------------------------------------------------
@dataclass(frozen=True)
class DeviceSpec:
    """An external device input of a loop process (``("device", spec)``).

    ``sock``: a socket bound by the parent (``station serve`` binds the port at start-up,
    :func:`station.loop.udp_input.open_socket`); the spawned child receives a duplicate of
    its descriptor and reads it. Without one the child binds ``host:port`` itself.
    ``sock_b`` / ``port_b``: participant B's own port (bound by the parent, or a port for
    the child to bind; None: none), whose packets are all slot 1's. Two device inputs
    share one link: they must name the same ``host``, ``port``, ``sock``, ``sock_b`` and
    ``port_b``, and the link's limits (``max_force_n``, ``max_position_m``,
    ``stale_after_s``) are the first device input's."""

    host: str = "127.0.0.1"
    port: int = 9870
    sock: Any = None  # a bound socket.socket (typed Any: pickled by multiprocessing)
    sock_b: Any = None
    port_b: int | None = None
    max_force_n: float = 200.0
    max_position_m: float = 2.0
    stale_after_s: float = 0.05
    #: a reach-phase gap longer than this aborts the trial (protocol device.max_gap_s)
    max_gap_s: float = float("inf")
    #: the slots the session uses with one ``input_spec`` (packets for another slot are
    #: counted ``wrong_slot``); with ``inputs=`` the slots in use are the device inputs'
    #: indices and this is not read
    slots: tuple[int, ...] = (0,)
    #: the task area (x_min, y_min, x_max, y_max) [m] the virtual wall keeps the point in
    #: outside trials; None: no wall
    area_m: tuple[float, float, float, float] | None = None


@dataclass(frozen=True)
class BrowserInput:
    """The browser handle as an input (``("browser",)``): its position comes through
    shared memory (``HandleField``)."""


@dataclass(frozen=True)
class SimulatedInput:
    """A simulated participant as an input (``("simulated", traits, seed)``)."""

    traits: Any  # station.model.participant.ParticipantTraits (imported in the child only)
    seed: int


InputSpec = Union[BrowserInput, SimulatedInput, DeviceSpec]


def input_spec(spec: tuple[Any, ...] | InputSpec) -> InputSpec:
    """The typed spec of ``("browser",)``, ``("simulated", traits, seed)``, ``("device",
    DeviceSpec)`` or ``("device", host, port)`` (a typed spec as it is); ValueError for
    anything else."""
    if isinstance(spec, (BrowserInput, SimulatedInput, DeviceSpec)):
        return spec
    if isinstance(spec, tuple) and spec:
        if spec[0] == "browser":
            return BrowserInput()
        if spec[0] == "simulated" and len(spec) == 3:
            return SimulatedInput(spec[1], spec[2])
        if spec[0] == "device" and len(spec) == 2 and isinstance(spec[1], DeviceSpec):
            return spec[1]
        if spec[0] == "device" and len(spec) >= 3:
            return DeviceSpec(host=spec[1], port=spec[2])
    raise ValueError(f"unknown input spec {spec!r} (kinds: {', '.join(INPUT_KINDS)})")


@dataclass(frozen=True)
class ChildConfig:
    """What the loop process is built from (pickled to the ``spawn`` child)."""

    rate_hz: int
    mass_kg: float
    damping_n_s_per_m: float
    #: the one input's spec (typed, or a tuple :func:`input_spec` takes); None with
    #: ``inputs``
    input_spec: InputSpec | tuple[Any, ...] | None
    record_every: int
    start_xy: tuple[float, float]
    snapshot_every: int
    realtime: bool
    #: stamp each recorded sample with the station clock (time.monotonic()) of its step
    stamp_clock: bool = True
    #: a trial that has missed this many deadlines ends aborted (protocol
    #: loop.max_missed_per_trial); None: no limit
    max_missed_per_trial: int | None = None
    #: the specs of the inputs by index (participant slot), when built with ``inputs=``
    inputs: tuple[InputSpec | tuple[Any, ...], ...] | None = None

    @property
    def input_specs(self) -> tuple[InputSpec, ...]:
        """The typed specs of the inputs by index."""
        if self.inputs is not None:
            return tuple(input_spec(s) for s in self.inputs)
        assert self.input_spec is not None  # LoopProcess checks one of the two is given
        return (input_spec(self.input_spec),)


# -- the command pipe (parent -> child) -------------------------------------------------
@dataclass(frozen=True)
class ArmTrial:
    """Arm ``setup`` on ``lane``; ``tag_id`` stands for the setup's tag, which stays in
    the parent (pickled, the tag would make the loop import the session engine)."""

    command: ClassVar[LoopCommand] = LoopCommand.ARM
    setup: TrialSetup
    tag_id: int
    lane: int = 0


@dataclass(frozen=True)
class AbortTrial:
    """End the running trial of ``lane`` (None: of every lane) as aborted."""

    command: ClassVar[LoopCommand] = LoopCommand.ABORT
    lane: int | None = None


@dataclass(frozen=True)
class DisarmTrial:
    """Take back the armed, not yet started trial of ``lane`` (None: of every lane)."""

    command: ClassVar[LoopCommand] = LoopCommand.DISARM
    lane: int | None = None


@dataclass(frozen=True)
class SetLanes:
    """Put ``lanes`` (input indices per lane, checked by the parent) in force once every
    lane is idle; ``request_id`` is published when they are."""

    command: ClassVar[LoopCommand] = LoopCommand.SET_LANES
    lanes: tuple[tuple[int, ...], ...]
    request_id: int


@dataclass(frozen=True)
class ResetStats:
    """Restart the lateness statistics, then publish ``reset_seq`` (the parent waits)."""

    command: ClassVar[LoopCommand] = LoopCommand.RESET_STATS
    reset_seq: float


@dataclass(frozen=True)
class PauseRunner:
    command: ClassVar[LoopCommand] = LoopCommand.PAUSE_RUNNER


@dataclass(frozen=True)
class ResumeRunner:
    command: ClassVar[LoopCommand] = LoopCommand.RESUME_RUNNER


@dataclass(frozen=True)
class StopLoop:
    command: ClassVar[LoopCommand] = LoopCommand.STOP


Command = Union[ArmTrial, AbortTrial, DisarmTrial, SetLanes, ResetStats, PauseRunner,
                ResumeRunner, StopLoop]

#: The message of each command that ``post`` sends as it is (ARM and SET_LANES have
#: their own methods: a tag id, a request id).
PLAIN_COMMANDS: dict[LoopCommand, Callable[..., Command]] = {
    LoopCommand.ABORT: AbortTrial, LoopCommand.DISARM: DisarmTrial,
    LoopCommand.RESET_STATS: ResetStats, LoopCommand.PAUSE_RUNNER: PauseRunner,
    LoopCommand.RESUME_RUNNER: ResumeRunner, LoopCommand.STOP: StopLoop}


# -- the result pipe (child -> parent) --------------------------------------------------
@dataclass(frozen=True)
class LoopReady:
    """The child is built and runs (its first message)."""

    port: int  # the device link's UDP port (0: no device input)
    scheduling: str  # what the operating system granted (station.loop.priority)
    python_threads: int  # Python threads in the child (1: the loop)


@dataclass(frozen=True)
class LoopFailed:
    """The child could not be built (its only message): ``"Type: message"``."""

    error: str


@dataclass(frozen=True)
class SampleChunk:
    """:data:`SAMPLE_CHUNK` samples of the running trial of ``lane`` (tag ``tag_id``),
    with their step times (``stamp_clock``) and their device packets' sequence numbers
    (flat pairs, -1 for none; with a device input), each None when not kept."""

    tag_id: int
    samples: list[Any]
    stamps: array[float] | None
    lane: int
    seqs: array[int] | None


@dataclass(frozen=True)
class TrialEnded:
    """A finished trial; ``done`` carries only what the chunks did not (its ``clock_s``
    and ``device_seq`` the rest's), ``n_samples`` the whole trial's count."""

    tag_id: int
    done: FinishedTrial
    n_samples: int


@dataclass(frozen=True)
class ArmIgnored:
    """An ``ArmTrial`` the loop did not take (its lane ran a trial, or was not in force)."""

    tag_id: int
    lane: int


Result = Union[LoopReady, LoopFailed, SampleChunk, TrialEnded, ArmIgnored]
