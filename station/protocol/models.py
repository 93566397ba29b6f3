"""Pydantic models of a study protocol: everything the model, the loop and the session need.

A protocol is one TOML file (see ``protocols/*.toml``). Every table is a model with
``extra="forbid"`` (an unknown or misspelt key is an error, never silently ignored) and
strict types (``"5"`` is not a number, ``1`` is not ``true``; integers are accepted where
a float is expected). Physical quantities carry their SI unit in the key name
(``_m``, ``_s``, ``_kg``, ``_hz``, ...). Every default below is the value the paper uses or,
where the paper gives none, the value our prototype showed to work.

Rules that involve several keys (geometry of the obstacle against the start and the target,
the order of blocks, who can fit the robot partner) are checked by model validators and
reported with the key path they concern, e.g. ``blocks[0].kind``. Load files through
:func:`station.protocol.load_protocol`, which turns every problem into a
:class:`~station.errors.ProtocolError` with one line per problem.

Block kinds (``Block.kind``):

``individual``
    the participant alone; the first individual block is where the robot partner's OA
    parameters are fitted from.
``robot_follower`` / ``robot_equal`` / ``robot_leader``
    the participant with the robot partner, ``F_r = K_l (K_p (p_t - p) + K_d (v_t - v))``
    with ``K_l`` = 0.75 / 1.0 / 1.25 by default (the paper's sign is reversed there; with
    positive gains its form pushes away from the plan).
``dyad``
    two participants drive one point, ``F = F_h1 + F_h2``.
"""

from __future__ import annotations

import hashlib
import math
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    Strict,
    field_validator,
    model_validator,
)

from station.protocol._issues import Issue, RuleViolations, format_value
from station.vocabulary import BLOCK_KINDS, INDIVIDUAL_MODES, ROBOT_KINDS, BlockKind, IndividualMode
from station.vocabulary import ROBOT_MODEL_SIDES, RobotModelSide

BlockKindName = Literal[BLOCK_KINDS]  # type: ignore[valid-type]
"""The five kinds of block as the protocol file spells them (the values of
:class:`station.vocabulary.BlockKind`; a ``Literal`` so that pydantic's strict mode takes
the plain strings of a TOML file)."""

DEFAULT_LEADER_COEFFICIENTS: dict[str, float] = {
    BlockKind.INDIVIDUAL: 0.0,
    BlockKind.ROBOT_FOLLOWER: 0.75,
    BlockKind.ROBOT_EQUAL: 1.0,
    BlockKind.ROBOT_LEADER: 1.25,
    BlockKind.DYAD: 0.0,
}
"""``K_l`` used when a block does not set ``leader_coefficient`` (the paper's values)."""

MAX_COUNTERBALANCED_BLOCKS = 6
"""Largest counterbalanced group for ``balanced_complete`` (6! = 720 orders to balance)."""
MIN_FIT_TRIALS = 3
"""The fewest successful trials the OA fit runs on (station.model.fit.fit_oa_params)."""

_SFloat = Annotated[float, Strict()]

MAX_TRIALS_PER_BLOCK = 10_000
"""Largest block (conditions x repeats): a block of a day's length at ~1 trial per 5 s."""
MAX_CONDITIONS = 20
"""Most distances, and most widths, a task may list."""
MAX_BLOCKS = 50
"""Most blocks a protocol may list."""
MAX_TASK_M = 1.0
"""Largest length in the task plane [m] (a browser screen or a device's reach is smaller)."""
_TaskLength = Annotated[float, Strict(), Field(gt=0, le=MAX_TASK_M)]
_TaskLengths = Annotated[tuple[_TaskLength, ...],
                         Field(strict=False, min_length=1, max_length=MAX_CONDITIONS)]
_TaskCoordinate = Annotated[float, Strict(), Field(ge=-MAX_TASK_M, le=MAX_TASK_M)]
_TaskPoint = Annotated[tuple[_TaskCoordinate, _TaskCoordinate], Field(strict=False)]
MAX_FIT_BOUND = 1e6
"""Largest bound of a fit range (the paper's values are below 1000)."""
_FitBound = Annotated[float, Strict(), Field(le=MAX_FIT_BOUND)]


def _ordered_range(value: tuple[float, float]) -> tuple[float, float]:
    lo, hi = value
    if not lo < hi:
        raise ValueError("must be [low, high] with low < high")
    return value


_Range = Annotated[tuple[_FitBound, _FitBound], Field(strict=False), AfterValidator(_ordered_range)]


class _Table(BaseModel):
    """Common configuration: unknown keys rejected, strict types, finite floats, immutable."""

    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        frozen=True,
        allow_inf_nan=False,
        populate_by_name=True,
    )


class Consent(_Table):
    """``[consent]``: the informed-consent text shown before the session starts, per input.

    How the participant moves the point (and so what they consent to) depends on the
    session's input source: a drag in the browser page, or the handle of the external
    device. ``by_input`` holds a full text per input source; an input source without one
    gets ``text``. The session records ``version``, the text shown (the one for its input
    source, :meth:`text_for`) and that text's SHA-256 with the participant's answer, so a
    changed text, in any variant, must get a new version.
    """

    version: str = Field(min_length=1, description="Version label of the consent texts, e.g. "
                         "'2024-05-v1' (one label for all variants; change it when any text changes).")
    text: str = Field(min_length=1, description="Full consent text (multi-line) shown to the "
                      "participant when `consent.by_input` has no text for the session's input "
                      "source.")
    by_input: dict[str, str] = Field(
        default_factory=dict,
        description="Consent text per input source, replacing `text` for sessions with that "
                    "input: `browser` (the participant drags the point with the mouse or a "
                    "finger in the browser page; no robot moves), `device` (the participant "
                    "holds the handle of the external device, e.g. the robot arm, which "
                    "exerts forces), `simulated` (a simulated participant; only for demos "
                    "and tests). Write each text for what that input really involves "
                    "(handle, forces, emergency stop only where there are any). The text "
                    "shown is the text stored and hashed.",
    )

    @field_validator("version", "text")
    @classmethod
    def _not_blank(cls, value: str) -> str:
        if not value.strip():
            raise ValueError("must not be blank")
        return value

    @field_validator("by_input")
    @classmethod
    def _known_inputs(cls, value: dict[str, str]) -> dict[str, str]:
        from station.vocabulary import INPUT_SOURCES

        for key, text in value.items():
            if key not in INPUT_SOURCES:
                raise ValueError(f"{key!r} is not an input source (one of {', '.join(INPUT_SOURCES)})")
            if not text.strip():
                raise ValueError(f"the text for {key!r} must not be blank")
        return value

    def text_for(self, input_source: str) -> str:
        """The consent text shown (and stored) for a session whose input is ``input_source``."""
        return self.by_input.get(str(input_source), self.text)

    def text_sha256(self, input_source: str) -> str:
        """SHA-256 (hex) of the UTF-8 consent text for ``input_source``, as stored with the answer."""
        return hashlib.sha256(self.text_for(input_source).encode("utf-8")).hexdigest()


class Task(_Table):
    """``[task]``: the target conditions and the geometry of the task plane.

    The conditions are the product ``distances_m x widths_m`` (distance-major: condition
    ``i * len(widths_m) + j`` has ``distances_m[i]`` and ``widths_m[j]``). The target is a disc
    of diameter W whose centre lies D from the start in ``direction_deg``; the obstacle is a
    segment of ``obstacle_length_m`` perpendicular to the start-target line, centred on its
    midpoint (so ``o = D / 2``). The controlled point is a disc of ``point_radius_m``; it
    touches the obstacle when the segment comes within that radius of its centre.

    Geometry rules: a point resting anywhere in the start zone must not touch the obstacle,
    ``D / 2 > start_radius_m + point_radius_m``, and a point whose centre is anywhere inside
    a target must not touch it either, ``D / 2 - W / 2 > point_radius_m``; both hold for every
    distance and width (the shortest distance with the widest target binds). Distances and
    widths must not repeat (each condition is distinct).
    """

    distances_m: _TaskLengths = Field(
        (0.05, 0.15, 0.25), description="Start-to-target-centre distances D [m], each > 0, no repeats."
    )
    widths_m: _TaskLengths = Field(
        (0.01, 0.02, 0.03), description="Target disc diameters W [m], each > 0, no repeats; ID = log2(D/W + 1)."
    )
    start_m: _TaskPoint = Field((0.0, -0.12), description="Centre (x, y) of the start dot in the task plane [m], each within +-1 m.")
    direction_deg: float = Field(
        90.0, ge=-360.0, le=360.0,
        description="Direction from the start to every target [deg], counter-clockwise from +x.",
    )
    obstacle_length_m: float = Field(
        0.04, gt=0, le=MAX_TASK_M, description="Length of the obstacle segment [m], perpendicular to the start-target line."
    )
    point_radius_m: float = Field(0.004, gt=0, le=0.1, description="Radius of the controlled point's disc [m].")
    start_radius_m: float = Field(
        0.008, gt=0, le=0.1, description="The point is 'at start' when its centre is within this distance of the start [m]."
    )

    @model_validator(mode="after")
    def _check_geometry(self) -> Task:
        issues: list[Issue] = []
        for key in ("distances_m", "widths_m"):
            values = getattr(self, key)
            for i, value in enumerate(values):
                first = values.index(value)
                if first != i:
                    issues.append(Issue((key, i), f"repeats {key}[{first}] ({format_value(value)}); "
                                                   "each condition must be distinct"))
        clearance = self.start_radius_m + self.point_radius_m
        for i, d in enumerate(self.distances_m):
            if not d / 2 > clearance:
                issues.append(Issue(
                    ("distances_m", i),
                    f"the obstacle at D/2 = {d / 2:.4g} m would touch a point resting at the start "
                    f"(needs D/2 > start_radius_m + point_radius_m = {clearance:.4g} m) (got {d!r})",
                ))
        d_min = min(self.distances_m)
        i_min = self.distances_m.index(d_min)
        for j, w in enumerate(self.widths_m):
            gap = d_min / 2 - w / 2
            if not gap > self.point_radius_m:
                issues.append(Issue(
                    ("widths_m", j),
                    f"a target this wide at the shortest distance (distances_m[{i_min}] = {d_min!r}) reaches "
                    f"within point_radius_m = {self.point_radius_m!r} m of the obstacle, so the point "
                    f"could not dwell in it without touching (needs D/2 - W/2 > point_radius_m) (got {w!r})",
                ))
        if issues:
            raise RuleViolations(issues)
        return self

    @property
    def n_conditions(self) -> int:
        """Number of target conditions, ``len(distances_m) * len(widths_m)``."""
        return len(self.distances_m) * len(self.widths_m)


class Timing(_Table):
    """``[timing]``: the phases of one trial.

    A trial: the point rests within ``start_radius_m`` of the start for ``hold_at_start_s``
    -> target and obstacle appear (target onset, t = 0 of the samples) -> reach -> the point's
    centre stays inside the target disc for ``dwell_s`` without a break -> the target
    disappears -> return to the start. The trial times out when the dwell is not complete
    ``reach_timeout_s`` after target onset. Movement time MT (Fitts) runs from target onset to
    the start of the successful dwell (see station.model.fitts for why target onset); the
    movement onset, the first sample whose speed exceeds ``onset_speed_m_per_s``, is stored
    per trial as well.
    """

    hold_at_start_s: float = Field(
        0.5, gt=0, le=60, description="Time the point must rest at the start before the target appears [s]."
    )
    dwell_s: float = Field(0.5, gt=0, le=60, description="Uninterrupted time inside the target that completes a reach [s].")
    reach_timeout_s: float = Field(
        6.0, gt=0, le=600, description="Limit from target onset to a completed dwell; later is outcome 'timeout' [s]."
    )
    return_timeout_s: float = Field(
        10.0, gt=0, le=600, description="Longest return phase recorded after the target disappears [s]."
    )
    onset_speed_m_per_s: float = Field(
        0.05, gt=0, le=10, description="Speed threshold that marks movement onset (stored as trials.onset_s) [m/s]."
    )
    get_ready_s: float = Field(
        3.0, ge=0, le=60,
        description="'Get ready' before each block's first trial, from when the participant's page shows the task [s].",
    )

    @model_validator(mode="after")
    def _check(self) -> Timing:
        if not self.dwell_s < self.reach_timeout_s:
            raise RuleViolations([Issue(
                ("dwell_s",),
                f"must be < reach_timeout_s ({self.reach_timeout_s!r}): the timeout includes the dwell "
                f"(got {self.dwell_s!r})",
            )])
        return self


class Plant(_Table):
    """``[plant]``: the virtual dynamic model ``M a = F_h + F_r - B v`` (the paper gives no values)."""

    mass_kg: float = Field(2.0, gt=0, le=1000, description="Virtual mass M of the controlled point [kg].")
    damping_n_s_per_m: float = Field(8.0, ge=0, le=1e5, description="Viscous damping B of the controlled point [N s/m].")


class Partner(_Table):
    """``[partner]``: robot partner impedance, ``F_r = K_l (K_p (p_t - p) + K_d (v_t - v))``.

    ``p_t``, ``v_t`` are the OA model's plan with the participant's fitted parameters; ``K_l``
    is the block's ``leader_coefficient``.
    """

    kp_n_per_m: float = Field(150.0, gt=0, le=1e6, description="Stiffness K_p pulling the point towards the plan [N/m].")
    kd_n_s_per_m: float = Field(12.0, ge=0, le=1e5, description="Damping K_d on the velocity error to the plan [N s/m].")
    start_delay_s: float = Field(
        0.0, ge=0, le=2.0,
        description="Delay from target onset to the start of the robot's plan [s] (0: the robot has no reaction time).",
    )
    phase_stop_gain_per_m2: float = Field(
        0.0, ge=0, le=1e7,
        description="Phase stopping of the robot's plan (Ijspeert et al. 2013): the plan's "
                    "time runs at 1 / (1 + a_e |p - p_t|^2) of the clock, so the plan waits "
                    "for a point that lags [1/m^2]; 0: the paper's plan, driven by time alone.",
    )


class Loop(_Table):
    """``[loop]``: the fixed-rate backend loop and its rule for missed deadlines.

    Step k is due at ``t0 + k / rate_hz``. A step that starts late but less than one period
    late runs at once, on the same schedule. When a stall lets deadlines pass (a step would
    start more than one period late), one step runs in place of them with the nominal step
    ``1 / rate_hz`` (the loop never runs a burst of steps to catch up), the passed deadlines
    are counted as missed (``trials.missed_deadlines``) and the schedule is re-anchored.
    When one trial has counted ``max_missed_per_trial`` missed deadlines, the trial ends
    with outcome ``aborted`` (``abort_reason`` ``missed_deadlines``; it is repeated at the
    end of the block) and the block pauses until the operator continues it.
    Samples are recorded every ``rate_hz / recording_rate_hz`` steps.
    """

    rate_hz: int = Field(1000, gt=0, le=10000, description="Control and integration rate [Hz], 1..10000.")
    recording_rate_hz: int = Field(1000, gt=0, le=10000, description="Sample recording rate [Hz]; must divide rate_hz.")
    late_tolerance_s: float = Field(
        0.0005, gt=0, le=1.0, description="Not used by the loop (a deadline is missed when its step would start more than one period late, see above); kept so that protocol files that set it still load [s]; < 1/rate_hz."
    )
    max_missed_per_trial: int = Field(
        600, ge=1, le=10_000_000, description="Missed deadlines in one trial that abort it (repeated at the end of the block) and pause the block [count]."
    )

    @model_validator(mode="after")
    def _check(self) -> Loop:
        issues: list[Issue] = []
        if self.rate_hz % self.recording_rate_hz != 0:
            issues.append(Issue(("recording_rate_hz",),
                                f"must divide rate_hz ({self.rate_hz}) so samples fall on loop steps "
                                f"(got {self.recording_rate_hz})"))
        if not self.late_tolerance_s < 1.0 / self.rate_hz:
            issues.append(Issue(("late_tolerance_s",),
                                f"must be < one loop period, 1/rate_hz = {1.0 / self.rate_hz:.6g} s "
                                f"(got {self.late_tolerance_s!r})"))
        if issues:
            raise RuleViolations(issues)
        return self

    @property
    def period_s(self) -> float:
        """Nominal step ``1 / rate_hz`` [s]."""
        return 1.0 / self.rate_hz

    @property
    def recording_stride(self) -> int:
        """Loop steps per recorded sample, ``rate_hz // recording_rate_hz``."""
        return self.rate_hz // self.recording_rate_hz


class Device(_Table):
    """``[device]``: what a session with the external device input (UDP, docs/udp.md)
    does when the device's stream stops.

    The stream of a slot is *stale* when its last valid packet is older than 50 ms (F_h is
    then 0). A gap in the reach phase longer than ``max_gap_s`` ends the trial ``aborted``
    (``trials.abort_reason`` ``device_stale``); it is repeated at the end of the block, and
    the block pauses until the stream is back, then goes on by itself.
    """

    max_gap_s: float = Field(
        0.1, gt=0, le=10.0,
        description="Longest gap of the device stream in a reach before the trial is aborted "
                    "(device_stale) and repeated [s], 0 < max_gap_s <= 10.",
    )


class Counterbalancing(_Table):
    """``[counterbalancing]``: how the blocks marked ``counterbalance = true`` are ordered.

    ``balanced_complete``: every permutation of the counterbalanced group is used once before
    any is used twice, counted over the completed sessions of this protocol (3 robot blocks ->
    all 6 orders); blocks not in the group keep their protocol position.
    ``fixed``: every session runs the blocks in protocol order (the flags are ignored).
    """

    scheme: Literal["balanced_complete", "fixed"] = Field(
        "balanced_complete", description="'balanced_complete' or 'fixed' (protocol order)."
    )


class Break(_Table):
    """``[break]``: the rest after every block; the NASA-TLX ratings are filled in during it."""

    duration_s: float = Field(300.0, gt=0, le=3600,
                              description="Length of the rest after each block [s], at most 1 h.")
    tlx: bool = Field(True, description="The NASA-TLX ratings form opens at the start of each break.")


class TlxSettings(_Table):
    """``[tlx]``: the NASA-TLX (six ratings per block, and the 15 pairwise comparisons).

    ``pairwise = "once_per_session"``: the 15 comparisons are presented once, in the break
    after the first block (after its ratings), and their weights apply to every block of the
    session, so each block's weighted score exists as soon as it is rated. ``"never"`` gives
    the raw TLX only (the weighted score stays empty).
    """

    enabled: bool = Field(True, description="Collect the NASA-TLX at all.")
    pairwise: Literal["once_per_session", "never"] = Field(
        "once_per_session", description="When the 15 pairwise comparisons are made."
    )
    step: int = Field(
        5, gt=0, le=50, description="Rating resolution on the 0..100 scale [points]; must divide 100 (official: 5)."
    )

    @field_validator("step")
    @classmethod
    def _divides_100(cls, value: int) -> int:
        if 100 % value != 0:
            raise ValueError("must divide 100 so both ends of the scale can be chosen")
        return value


class Fit(_Table):
    """``[fit]``: bounds of the per-participant OA parameter fit, on interpretable quantities.

    The fit (successful trials of the first individual block) keeps, at the ID and obstacle
    distance o of every condition: the DMP stiffness ``K = a_K ID + b_K`` inside
    ``stiffness_range_s2``, the damping ``D = a_D ID`` inside ``damping_range_s``,
    ``lam = l1 / o + l2`` inside ``lam_range`` and ``beta = c2 o^2 + c1 o + c0`` inside
    ``beta_range``. beta must stay > 1: for beta <= 1 the Park field is discontinuous at
    theta = pi/2, so the lower bound of ``beta_range`` must be > 1.
    """

    stiffness_range_s2: _Range = Field((20.0, 600.0), description="Allowed DMP stiffness K [1/s^2], low > 0, high <= 1e6.")
    damping_range_s: _Range = Field((2.0, 60.0), description="Allowed DMP damping D [1/s], low > 0, high <= 1e6.")
    lam_range: _Range = Field((0.0, 0.2), description="Allowed field strength lam [-], low >= 0, high <= 1e6.")
    beta_range: _Range = Field((1.2, 8.0), description="Allowed field exponent beta [-], low > 1, high <= 1e6.")
    max_evaluations: int = Field(400, ge=1, le=100_000, description="Budget of objective evaluations of the optimiser.")
    min_successful_trials: int = Field(
        9, ge=1, le=MAX_TRIALS_PER_BLOCK, description="Successful individual trials needed before the fit runs [trials]."
    )

    @field_validator("stiffness_range_s2", "damping_range_s")
    @classmethod
    def _positive_low(cls, value: tuple[float, float]) -> tuple[float, float]:
        if not value[0] > 0:
            raise ValueError("the lower bound must be > 0")
        return value

    @field_validator("lam_range")
    @classmethod
    def _nonnegative_low(cls, value: tuple[float, float]) -> tuple[float, float]:
        if value[0] < 0:
            raise ValueError("the lower bound must be >= 0 (a negative lam attracts the point to the obstacle)")
        return value

    @field_validator("beta_range")
    @classmethod
    def _beta_above_one(cls, value: tuple[float, float]) -> tuple[float, float]:
        if not value[0] > 1.0:
            raise ValueError(
                "the lower bound must be > 1: beta <= 1 makes the Park field discontinuous at theta = pi/2"
            )
        return value


class Block(_Table):
    """``[[blocks]]``: one block of trials, the conditions x ``repeats`` in shuffled order.

    ``leader_coefficient`` (K_l) defaults by kind: 0.75 robot_follower, 1.0 robot_equal,
    1.25 robot_leader, 0 for individual and dyad (no robot); robot blocks need K_l > 0 and the
    others K_l = 0. ``counterbalance`` defaults to true for robot kinds and false otherwise.
    ``show_partner_plan`` draws the robot's planned path on the participant's screen during
    the reach, so only robot blocks may set it.
    """

    kind: BlockKindName = Field(description=f"{', '.join(BLOCK_KINDS[:-1])} or {BLOCK_KINDS[-1]}.")
    leader_coefficient: float = Field(
        0.0, ge=0, le=10, description="K_l scaling the robot partner's force [-], 0..10; default by kind."
    )
    repeats: int = Field(5, ge=1, le=MAX_TRIALS_PER_BLOCK,
                         description="Times each condition occurs in the block [count]; the "
                                     f"block's conditions x repeats at most {MAX_TRIALS_PER_BLOCK}.")
    obstacles: bool = Field(True, description="Show the obstacle in every trial of the block.")
    show_partner_plan: bool = Field(False, description="Draw the robot's planned path during the reach.")
    counterbalance: bool = Field(
        False, description="Block belongs to the permuted group; default true for robot kinds."
    )
    label: str | None = Field(None, min_length=1, description="Name shown to the operator; default from kind.")
    robot_model: str | None = Field(
        None, min_length=1,
        description="Robot blocks only: a `station fit` JSON file (one fit; path relative to the "
                    "protocol file) whose OA parameters drive the robot instead of the participant's "
                    "own fit; overrides the protocol-level robot_model.")

    @model_validator(mode="before")
    @classmethod
    def _defaults_by_kind(cls, data: Any) -> Any:
        if isinstance(data, dict) and isinstance(data.get("kind"), str):
            kind = data["kind"]
            if kind in DEFAULT_LEADER_COEFFICIENTS:
                data = dict(data)
                data.setdefault("leader_coefficient", DEFAULT_LEADER_COEFFICIENTS[kind])
                data.setdefault("counterbalance", kind in ROBOT_KINDS)
        return data

    @model_validator(mode="after")
    def _check(self) -> Block:
        issues: list[Issue] = []
        if self.has_robot:
            if not self.leader_coefficient > 0:
                issues.append(Issue(("leader_coefficient",),
                                    f"must be > 0 for a {self.kind} block (got {self.leader_coefficient!r})"))
        else:
            if self.leader_coefficient != 0:
                issues.append(Issue(("leader_coefficient",),
                                    f"must be 0 for a {self.kind} block, which has no robot partner "
                                    f"(got {self.leader_coefficient!r})"))
            if self.show_partner_plan:
                issues.append(Issue(("show_partner_plan",),
                                    f"only robot blocks have a partner plan to show (kind is {self.kind!r})"))
            if self.robot_model is not None:
                issues.append(Issue(("robot_model",),
                                    f"only robot blocks have a robot partner to drive (kind is {self.kind!r})"))
        if issues:
            raise RuleViolations(issues)
        return self

    @property
    def has_robot(self) -> bool:
        """True for robot_follower, robot_equal and robot_leader."""
        return self.kind in ROBOT_KINDS

    @property
    def display_label(self) -> str:
        """``label`` if set, else e.g. ``"Robot leader (K_l = 1.25)"``."""
        if self.label:
            return self.label
        text = self.kind.replace("_", " ").capitalize()
        return f"{text} (K_l = {self.leader_coefficient:g})" if self.has_robot else text


class Protocol(_Table):
    """A whole study protocol (one TOML file).

    Rules across tables:

    * at least one block; if any block has a robot partner, ``blocks[0]`` is an
      ``individual`` block with obstacles that is not counterbalanced (the partner is fitted
      from it), it has at least ``fit.min_successful_trials`` trials (at least 3: the OA fit
      runs on no fewer), and the session has one participant;
    * a ``dyad`` block needs ``participants_per_session = 2``; ``individual_mode`` says whether
      the two then do the individual blocks at the same time or in turn (ignored with one);
    * the counterbalanced group holds each kind at most once (orders are recorded by kind)
      and, for ``balanced_complete``, at most 6 blocks;
    * ``break.tlx`` and ``tlx.enabled`` agree (the TLX is filled in during the breaks).
    """

    name: str = Field(
        pattern=r"^[a-z][a-z0-9_]*$", max_length=64,
        description="Identifier stored with every session (lowercase letters, digits, '_').",
    )
    title: str = Field(min_length=1, description="One-line title shown to the operator.")
    description: str = Field(min_length=1, description="What the protocol is for (free text).")
    participants_per_session: int = Field(
        1, ge=1, le=2, description="Participants in one session: 1, or 2 for a human dyad driving one point."
    )
    individual_mode: Literal[INDIVIDUAL_MODES] = Field(  # type: ignore[valid-type]
        IndividualMode.SIMULTANEOUS.value,
        description="With participants_per_session = 2: how the two participants do the "
                    "individual blocks. 'simultaneous': both at the same time, each on a point, "
                    "screen and trial order of their own (two separate haptic interfaces); "
                    "'in_turn': the first participant's block, then the second's. Ignored with "
                    "one participant.",
    )
    consent: Consent = Field(description="Informed-consent text and version.")
    task: Task = Field(default_factory=Task, description="Target conditions and geometry.")
    timing: Timing = Field(default_factory=Timing, description="Trial phases and timeouts.")
    plant: Plant = Field(default_factory=Plant, description="Virtual dynamic model.")
    partner: Partner = Field(default_factory=Partner, description="Robot partner impedance.")
    loop: Loop = Field(default_factory=Loop, description="Backend loop rates and deadline rule.")
    device: Device = Field(default_factory=Device,
                           description="The external device input's stall rule.")
    counterbalancing: Counterbalancing = Field(
        default_factory=Counterbalancing, description="Block order across sessions."
    )
    break_: Break = Field(default_factory=Break, alias="break", description="Rest after each block.")
    tlx: TlxSettings = Field(default_factory=TlxSettings, description="NASA-TLX settings.")
    fit: Fit = Field(default_factory=Fit, description="Bounds of the OA parameter fit.")
    robot_model: str | None = Field(
        None, min_length=1,
        description="A `station fit` JSON file (one fit, e.g. of a human pair's coupled trials; "
                    "path relative to the protocol file) whose OA parameters drive the robot in every "
                    "robot block instead of the participant's own fit (the fit after the individual "
                    "block still runs and is stored).")
    robot_model_side: Literal[ROBOT_MODEL_SIDES] = Field(  # type: ignore[valid-type]
        RobotModelSide.PARTICIPANT.value,
        description="With a robot_model file: which side of the obstacle the robot's model "
                    "passes on. 'participant': the file's model mirrored to the side the "
                    "participant preferred in their individual block (their own fit's side), so "
                    "that the robot's role, not a clash of sides, is what differs between "
                    "participants; 'model': the side in the file (the fitted pair's). A session "
                    "stores the side it used with the model (docs/analysis.md).")
    blocks: Annotated[tuple[Block, ...], Field(strict=False, min_length=1,
                                               max_length=MAX_BLOCKS)] = Field(
        description="The blocks in protocol order ([[blocks]] tables)."
    )

    @model_validator(mode="after")
    def _check(self) -> Protocol:
        issues: list[Issue] = []
        for i, block in enumerate(self.blocks):
            n = self.task.n_conditions * block.repeats
            if n > MAX_TRIALS_PER_BLOCK:
                issues.append(Issue(("blocks", i, "repeats"),
                                    f"gives {self.task.n_conditions} conditions x {block.repeats} "
                                    f"repeats = {n} trials; a block has at most "
                                    f"{MAX_TRIALS_PER_BLOCK}"))
        robot = [i for i, b in enumerate(self.blocks) if b.has_robot]
        if robot:
            first = self.blocks[0]
            if first.kind != BlockKind.INDIVIDUAL:
                issues.append(Issue(("blocks", 0, "kind"),
                                    "must be 'individual' in a protocol with robot blocks: the robot partner "
                                    f"is fitted from the first block (got {first.kind!r})"))
            else:
                if first.counterbalance:
                    issues.append(Issue(("blocks", 0, "counterbalance"),
                                        "must be false: the individual block the partner is fitted from "
                                        "must stay first"))
                if not first.obstacles:
                    issues.append(Issue(("blocks", 0, "obstacles"),
                                        "must be true: the partner's obstacle-avoidance parameters are "
                                        "fitted from this block"))
                n_first = self.task.n_conditions * first.repeats
                if self.fit.min_successful_trials < MIN_FIT_TRIALS:
                    issues.append(Issue(("fit", "min_successful_trials"),
                                        f"must be >= {MIN_FIT_TRIALS}: the OA fit cannot run on fewer "
                                        f"successful trials (got {self.fit.min_successful_trials})"))
                if self.fit.min_successful_trials > n_first:
                    issues.append(Issue(("fit", "min_successful_trials"),
                                        f"must be <= the {n_first} trials of blocks[0], the block the partner "
                                        f"is fitted from (got {self.fit.min_successful_trials})"))
            if self.participants_per_session != 1:
                issues.append(Issue(("participants_per_session",),
                                    f"must be 1 because blocks[{robot[0]}] is a {self.blocks[robot[0]].kind} "
                                    f"block (the partner is fitted to one participant) "
                                    f"(got {self.participants_per_session})"))
        if self.robot_model is not None and not robot:
            issues.append(Issue(("robot_model",),
                                "names the robot partner's model, but the protocol has no robot block"))
        for i, block in enumerate(self.blocks):
            if block.kind == BlockKind.DYAD and self.participants_per_session != 2:
                issues.append(Issue(("participants_per_session",),
                                    f"must be 2 because blocks[{i}] is a dyad block "
                                    f"(got {self.participants_per_session})"))
                break
        group = self.counterbalanced_indices
        seen: dict[str, int] = {}
        for i in group:
            kind = self.blocks[i].kind
            if kind in seen:
                issues.append(Issue(("blocks", i, "kind"),
                                    f"repeats blocks[{seen[kind]}].kind {kind!r} inside the counterbalanced "
                                    "group; block orders are recorded by kind, so each counterbalanced "
                                    "kind must be unique"))
            else:
                seen[kind] = i
        if self.counterbalancing.scheme == "balanced_complete" and len(group) > MAX_COUNTERBALANCED_BLOCKS:
            issues.append(Issue(("counterbalancing", "scheme"),
                                f"'balanced_complete' balances all n! orders of the counterbalanced group; "
                                f"{len(group)} blocks need {math.factorial(len(group))} sessions "
                                f"(at most {MAX_COUNTERBALANCED_BLOCKS} blocks)"))
        if self.break_.tlx and not self.tlx.enabled:
            issues.append(Issue(("break", "tlx"),
                                "is true but tlx.enabled is false; set both to false to run without the TLX"))
        if self.tlx.enabled and not self.break_.tlx:
            issues.append(Issue(("break", "tlx"),
                                "is false but tlx.enabled is true; the TLX is filled in during the breaks, "
                                "so no ratings would be collected (set tlx.enabled = false to run without it)"))
        if issues:
            raise RuleViolations(issues)
        return self

    @property
    def counterbalanced_indices(self) -> tuple[int, ...]:
        """Protocol indices of the blocks marked ``counterbalance = true``, in protocol order."""
        return tuple(i for i, b in enumerate(self.blocks) if b.counterbalance)

    def robot_model_for(self, block_index: int) -> str | None:
        """The ``robot_model`` file named for ``blocks[block_index]`` (its own, else the
        protocol's; None for a block that is not a robot block or without one)."""
        block = self.blocks[block_index]
        if not block.has_robot:
            return None
        return block.robot_model or self.robot_model

    @property
    def has_robot_blocks(self) -> bool:
        """True when any block has a robot partner (the session must then fit the OA model)."""
        return any(b.has_robot for b in self.blocks)

    def block_trial_count(self, block_index: int) -> int:
        """Trials in ``blocks[block_index]``: conditions x repeats."""
        return self.task.n_conditions * self.blocks[block_index].repeats

    @property
    def total_trials(self) -> int:
        """Trials in a whole session, summed over all blocks."""
        return sum(self.block_trial_count(i) for i in range(len(self.blocks)))
