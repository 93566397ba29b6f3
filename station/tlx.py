"""NASA Task Load Index (Hart & Staveland 1988): scales, pairwise weights and scores (pure).

The full TLX has two parts:

Ratings
    six scales rated 0..100 in steps of 5 (21 marks). Every scale runs from low workload
    (0) to high workload (100); that includes *performance*, anchored Perfect/Good at 0 and
    Failure/Poor at 100, so it is **not** reversed when scores are computed. A scale counts
    as answered only once the participant has chosen a value (no value is preset, so the
    midpoint is a choice like any other): an unanswered scale is ``None``
    and a form with any ``None`` is rejected, naming the scales still to answer.
Pairwise comparisons
    the 15 unordered pairs of scales, each presented once (random order, random left/right);
    the participant picks the member that contributed more to the workload. A scale's weight
    is the number of times it was picked (0..5; the six weights sum to 15).

Scores: ``raw_score = mean(r_i)`` (the "raw TLX") and
``weighted_score = sum(w_i * r_i) / 15``, both on 0..100.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator, model_validator

from station.errors import StationError
from station.vocabulary import TLX_SCALES

SCALES: tuple[str, ...] = TLX_SCALES
"""The six subscales, in the order of the official form (and of the ``tlx`` table columns):
:data:`station.vocabulary.TLX_SCALES` under this module's short name."""

RATING_MIN = 0
RATING_MAX = 100
DEFAULT_STEP = 5
N_PAIRS = 15


class TlxError(StationError):
    """A TLX form or a set of ratings, weights or pair choices breaks a rule of the TLX."""


@dataclass(frozen=True)
class Scale:
    """One subscale as presented: official title, question, definition and anchors.

    ``anchors`` are the words at the ends of the rating line (0, 100) on the paper-and-pencil
    form; ``endpoints`` are those of the rating scale definitions.
    """

    name: str
    title: str
    question: str
    definition: str
    anchors: tuple[str, str]
    endpoints: tuple[str, str]


SCALE_INFO: dict[str, Scale] = {
    "mental": Scale(
        "mental", "Mental Demand", "How mentally demanding was the task?",
        "How much mental and perceptual activity was required (e.g., thinking, deciding, calculating, "
        "remembering, looking, searching, etc.)? Was the task easy or demanding, simple or complex, "
        "exacting or forgiving?",
        ("Very Low", "Very High"), ("Low", "High"),
    ),
    "physical": Scale(
        "physical", "Physical Demand", "How physically demanding was the task?",
        "How much physical activity was required (e.g., pushing, pulling, turning, controlling, "
        "activating, etc.)? Was the task easy or demanding, slow or brisk, slack or strenuous, "
        "restful or laborious?",
        ("Very Low", "Very High"), ("Low", "High"),
    ),
    "temporal": Scale(
        "temporal", "Temporal Demand", "How hurried or rushed was the pace of the task?",
        "How much time pressure did you feel due to the rate or pace at which the tasks or task "
        "elements occurred? Was the pace slow and leisurely or rapid and frantic?",
        ("Very Low", "Very High"), ("Low", "High"),
    ),
    "performance": Scale(
        "performance", "Performance", "How successful were you in accomplishing what you were asked to do?",
        "How successful do you think you were in accomplishing the goals of the task set by the "
        "experimenter (or yourself)? How satisfied were you with your performance in accomplishing "
        "these goals?",
        ("Perfect", "Failure"), ("Good", "Poor"),
    ),
    "effort": Scale(
        "effort", "Effort", "How hard did you have to work to accomplish your level of performance?",
        "How hard did you have to work (mentally and physically) to accomplish your level of performance?",
        ("Very Low", "Very High"), ("Low", "High"),
    ),
    "frustration": Scale(
        "frustration", "Frustration", "How insecure, discouraged, irritated, stressed, and annoyed were you?",
        "How insecure, discouraged, irritated, stressed and annoyed versus secure, gratified, content, "
        "relaxed and complacent did you feel during the task?",
        ("Very Low", "Very High"), ("Low", "High"),
    ),
}
"""Presentation texts of each scale (official NASA-TLX wording)."""

PAIRWISE_INSTRUCTION = (
    "For each pair, choose the factor that was the more important contributor to the workload "
    "of the task you just performed."
)

ALL_PAIRS: tuple[tuple[str, str], ...] = tuple(itertools.combinations(SCALES, 2))
"""The 15 unordered pairs, each as ``(a, b)`` with ``a`` before ``b`` in :data:`SCALES`."""


class PairChoice(NamedTuple):
    """One answered comparison as shown (``scale_a`` left, ``scale_b`` right) and the pick."""

    scale_a: str
    scale_b: str
    chosen: str


def _pair_key(a: str, b: str) -> tuple[str, str]:
    """The canonical (SCALES-ordered) form of an unordered pair."""
    return (a, b) if SCALES.index(a) < SCALES.index(b) else (b, a)


def presentation_order(rng: np.random.Generator) -> list[tuple[str, str]]:
    """All 15 pairs in a random order, each with its two members in random left/right order."""
    order = rng.permutation(len(ALL_PAIRS))
    flips = rng.integers(0, 2, size=len(ALL_PAIRS))
    out: list[tuple[str, str]] = []
    for index, flip in zip(order, flips):
        a, b = ALL_PAIRS[int(index)]
        out.append((b, a) if flip else (a, b))
    return out


def _as_choice(item: Any, position: int) -> PairChoice:
    if isinstance(item, Mapping):
        try:
            return PairChoice(item["scale_a"], item["scale_b"], item["chosen"])
        except KeyError as exc:
            raise TlxError(f"pair choice {position}: missing {exc.args[0]!r}") from None
    try:
        a, b, chosen = item
    except (TypeError, ValueError):
        raise TlxError(f"pair choice {position}: must be (scale_a, scale_b, chosen) (got {item!r})") from None
    return PairChoice(a, b, chosen)


def check_choices(choices: Iterable[Any]) -> list[PairChoice]:
    """Validate a complete set of pairwise comparisons; returns them as :class:`PairChoice`.

    Rules: each item names two different scales and a ``chosen`` scale that is one of the two;
    every one of the 15 unordered pairs is answered exactly once (either left/right order).
    Items may be ``(scale_a, scale_b, chosen)`` tuples or mappings with those keys.
    """
    if isinstance(choices, (str, bytes, Mapping)) or not isinstance(choices, Iterable):
        raise TlxError(f"pair choices must be a list of (scale_a, scale_b, chosen) "
                       f"(got {_short(choices)})")
    checked: list[PairChoice] = []
    seen: dict[tuple[str, str], int] = {}
    problems: list[str] = []
    for position, item in enumerate(choices):
        choice = _as_choice(item, position)
        bad = [s for s in (choice.scale_a, choice.scale_b) if s not in SCALES]
        if bad:
            problems.append(f"pair choice {position}: unknown scale {bad[0]!r} (scales: {', '.join(SCALES)})")
            continue
        if choice.scale_a == choice.scale_b:
            problems.append(f"pair choice {position}: compares {choice.scale_a!r} with itself")
            continue
        if choice.chosen not in (choice.scale_a, choice.scale_b):
            problems.append(f"pair choice {position}: chosen {choice.chosen!r} is not one of "
                            f"{choice.scale_a!r} and {choice.scale_b!r}")
            continue
        key = _pair_key(choice.scale_a, choice.scale_b)
        if key in seen:
            problems.append(f"pair choice {position}: pair {key[0]}/{key[1]} was already answered "
                            f"in pair choice {seen[key]}")
            continue
        seen[key] = position
        checked.append(choice)
    missing = [f"{a}/{b}" for a, b in ALL_PAIRS if (a, b) not in seen]
    if missing:
        problems.append(f"{len(missing)} of the {N_PAIRS} pairs not answered: {', '.join(missing)}")
    if problems:
        raise TlxError("; ".join(problems))
    return checked


def weights(choices: Iterable[Any]) -> dict[str, int]:
    """Each scale's weight: how often it was chosen in the 15 comparisons (0..5, sum 15)."""
    counts = {scale: 0 for scale in SCALES}
    for choice in check_choices(choices):
        counts[choice.chosen] += 1
    return counts


def _check_ratings(ratings: Mapping[str, Any]) -> dict[str, float]:
    keys = set(ratings)
    missing = [s for s in SCALES if s not in keys]
    extra = sorted(keys - set(SCALES))
    problems = []
    if missing:
        problems.append(f"missing ratings: {', '.join(missing)}")
    if extra:
        problems.append(f"unknown scales: {', '.join(extra)} (scales: {', '.join(SCALES)})")
    unanswered = [s for s in SCALES if s in keys and ratings[s] is None]
    if unanswered:
        problems.append(f"not answered: {', '.join(unanswered)}")
    out: dict[str, float] = {}
    for s in SCALES:
        value = ratings.get(s)
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            problems.append(f"{s}: rating must be a number (got {value!r})")
        elif not RATING_MIN <= value <= RATING_MAX:
            problems.append(f"{s}: rating must be in {RATING_MIN}..{RATING_MAX} (got {value!r})")
        else:
            out[s] = float(value)
    if problems:
        raise TlxError("; ".join(problems))
    return out


def _check_weights(w: Mapping[str, Any]) -> dict[str, int]:
    problems = []
    if set(w) != set(SCALES):
        problems.append(f"weights must have exactly the scales {', '.join(SCALES)} (got {', '.join(w)})")
    else:
        for s in SCALES:
            value = w[s]
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= value <= 5:
                problems.append(f"{s}: weight must be an integer 0..5 (got {value!r})")
        if not problems and sum(int(w[s]) for s in SCALES) != N_PAIRS:
            problems.append(f"weights must sum to {N_PAIRS} (got {sum(int(w[s]) for s in SCALES)})")
    if problems:
        raise TlxError("; ".join(problems))
    return {s: int(w[s]) for s in SCALES}


def raw_score(ratings: Mapping[str, Any]) -> float:
    """Raw TLX: the mean of the six ratings (0..100)."""
    r = _check_ratings(ratings)
    return sum(r[s] for s in SCALES) / len(SCALES)


def weighted_score(ratings: Mapping[str, Any], weights: Mapping[str, Any]) -> float:
    """Weighted TLX: ``sum(w_i * r_i) / 15`` over the six scales (0..100)."""
    r = _check_ratings(ratings)
    w = _check_weights(weights)
    return sum(w[s] * r[s] for s in SCALES) / N_PAIRS


class _Form(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class TlxRatingsForm(_Form):
    """The six ratings as submitted by the participant's screen.

    Each scale is an integer 0..100 that is a multiple of the step (5, or
    ``context={"step": n}`` at validation) or ``None`` while no value was chosen on it.
    A form with any ``None`` is rejected with the names of the unanswered scales.
    """

    mental: int | None = Field(None, ge=RATING_MIN, le=RATING_MAX, description="Mental Demand rating, 0..100.")
    physical: int | None = Field(None, ge=RATING_MIN, le=RATING_MAX, description="Physical Demand rating, 0..100.")
    temporal: int | None = Field(None, ge=RATING_MIN, le=RATING_MAX, description="Temporal Demand rating, 0..100.")
    performance: int | None = Field(
        None, ge=RATING_MIN, le=RATING_MAX, description="Performance rating, 0 = Perfect/Good .. 100 = Failure/Poor."
    )
    effort: int | None = Field(None, ge=RATING_MIN, le=RATING_MAX, description="Effort rating, 0..100.")
    frustration: int | None = Field(None, ge=RATING_MIN, le=RATING_MAX, description="Frustration rating, 0..100.")

    @field_validator(*SCALES)
    @classmethod
    def _on_step(cls, value: int | None, info: ValidationInfo) -> int | None:
        step = (info.context or {}).get("step", DEFAULT_STEP)
        if value is not None and value % step != 0:
            raise ValueError(f"must be a multiple of {step}")
        return value

    @model_validator(mode="after")
    def _all_answered(self) -> TlxRatingsForm:
        unanswered = [s for s in SCALES if getattr(self, s) is None]
        if unanswered:
            raise ValueError(f"not answered yet: {', '.join(unanswered)} (choose a value on each scale)")
        return self

    def ratings(self) -> dict[str, int]:
        """The six ratings as a dict in :data:`SCALES` order."""
        return {s: int(getattr(self, s)) for s in SCALES}


class PairChoiceModel(_Form):
    """One pairwise comparison as submitted: shown left/right and the scale picked."""

    scale_a: str = Field(description="Scale shown first (left).")
    scale_b: str = Field(description="Scale shown second (right).")
    chosen: str = Field(description="The scale picked as the larger contributor to workload.")


class TlxPairsForm(_Form):
    """All 15 pairwise comparisons as submitted; validated with :func:`check_choices`."""

    choices: tuple[PairChoiceModel, ...] = Field(
        strict=False, description="The 15 answered comparisons, in presentation order."
    )

    @model_validator(mode="after")
    def _complete(self) -> TlxPairsForm:
        try:
            check_choices(self.pair_choices())
        except TlxError as exc:
            raise ValueError(str(exc)) from None
        return self

    def pair_choices(self) -> list[PairChoice]:
        """The comparisons as :class:`PairChoice` tuples (every one is kept)."""
        return [PairChoice(c.scale_a, c.scale_b, c.chosen) for c in self.choices]

    def weights(self) -> dict[str, int]:
        """Weights from these comparisons (see :func:`weights`)."""
        return weights(self.pair_choices())


def _form_message(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors(include_url=False):
        # field names come from the submission: keep odd ones (newlines, blanks) on one line
        where = ".".join(str(p) if str(p).isidentifier() or isinstance(p, int) else repr(p)
                         for p in err["loc"])
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            msg = "unknown field"
        elif err["type"] == "int_type":
            msg = f"must be an integer (got {err.get('input')!r})"
        elif err["type"] in ("less_than_equal", "greater_than_equal"):
            msg = f"must be in {RATING_MIN}..{RATING_MAX} (got {err.get('input')!r})"
        parts.append(f"{where}: {msg}" if where else msg)
    return "; ".join(parts)


def _short(value: Any) -> str:
    """``repr`` of a submitted value, cut to one short line for an error message."""
    text = repr(value).replace("\n", " ")
    return text if len(text) <= 60 else text[:57] + "..."


def parse_ratings(data: Mapping[str, Any], step: int = DEFAULT_STEP) -> dict[str, int]:
    """Validate a submitted ratings form (see :class:`TlxRatingsForm`); raises :class:`TlxError`.

    Anything that is not a mapping of the six scale names is refused with a TlxError too
    (never a TypeError), so a malformed submission can never crash the caller.
    """
    if not isinstance(data, Mapping):
        raise TlxError(f"TLX ratings: must be a mapping of the six scales to ratings "
                       f"(got {_short(data)})")
    try:
        return TlxRatingsForm.model_validate(dict(data), context={"step": step}).ratings()
    except ValidationError as exc:
        raise TlxError(f"TLX ratings: {_form_message(exc)}") from None


@dataclass(frozen=True)
class TlxResult:
    """One block's TLX: the ratings, the session's weights (None if never compared), scores."""

    ratings: dict[str, float]
    weights: dict[str, int] | None
    raw_score: float
    weighted_score: float | None


def score(ratings: Mapping[str, Any], weights: Mapping[str, Any] | None = None) -> TlxResult:
    """Raw score always; weighted score when the pairwise weights are known."""
    r = _check_ratings(ratings)
    w = _check_weights(weights) if weights is not None else None
    return TlxResult(
        ratings=r,
        weights=w,
        raw_score=raw_score(r),
        weighted_score=weighted_score(r, w) if w is not None else None,
    )
