"""The paper's directional findings, tested on the data the report was given (pure).

Every check is a one-sided test of one claim, with the participant (or, for the dyad
checks, the pair) as the unit: the claims are about people, and the trials of one person
are repeated measures of that person, not independent replications of the effect. Each
check gives an effect estimate with its two-sided 95 % interval, the one-sided p in the
claimed direction, the test and n. The tests and why they were chosen:
``docs/analysis.md``.

(a) IP is higher with a robot partner than alone, in every robot block type: per robot
    block type, the paired t-test (one-sided) of the per-participant mean IP against the
    same participant's individual block; estimate: mean paired difference [bit/s].
    Checked twice: ``a`` with MT from target onset (the reaction time included) and
    ``a_mo`` with MT from movement onset (the reaction time removed; the robot partner has
    none, so only this one compares the movements themselves).
(b) Collisions are more frequent with a robot partner than alone, in every robot block
    type: per robot block type, the exact sign test over participants of the collision
    rate k/n with the robot against alone (participants with equal rates left out);
    estimate: the share of participants whose rate rose (Clopper-Pearson interval).
(c) Most collisions happen at the nearest obstacle distance: per other distance, the
    exact sign test over participants of the collision rate at the nearest distance
    against that distance (all block types pooled); estimate: the share of participants
    with more collisions at the nearest distance.
(d) The weighted NASA-TLX rose with the robot for some participants and fell for others
    (the paper: 2 of 4 rose, 2 fell): OLS of each form's weighted TLX on a per-participant
    level and a per-participant robot effect (``w ~ 0 + C(rater) + C(rater):robot``),
    whose residual is the spread among a participant's robot-block forms; holds when at
    least one participant's rise and at least one participant's fall are each shown
    (one-sided t-tests of the robot effects, Holm over the participants of each
    direction; p = the larger of the two). Estimate: the share of participants whose TLX
    rose (Clopper-Pearson interval).
(e) Those whose workload rose with the robot rated the individual block higher than those
    whose workload fell: Welch's t-test (one-sided) of the individual block's weighted TLX
    of the two groups; estimate: difference of the group means.

Human dyads (sessions of two participants; :mod:`station.analysis.dyad`):

(f) The previous study's finding (Leskovar et al. 2021): the partner who performed better
    alone (higher individual IP, set 1) does more of the work when coupled (set 2): per
    pair, the better partner's share of the pair's summed work; the exact sign test over
    pairs of that share against 1/2. Estimate: the better partners' share of all the
    pairs' summed work, ``sum W_better / sum (W_1 + W_2)``, with the 95 % interval of that
    ratio (weighted least squares through the origin, the ratio estimator; t with n - 1
    df).
(g) In the coupled set, collisions are most frequent at the nearest obstacle: as (c), on
    the ``dyad`` block's trials only, pairs as the units.

A claim with the words "in every" (a, a_mo, b; (c) and (g) against every other distance)
is the intersection of one test per part; it holds when every part holds at the 5 % level
(the intersection-union test, Berger 1982: no correction is needed), so its p is the
largest part's p, and its estimate, interval and n are those of that part.

Verdict: ``holds`` when p < 0.05 (one-sided, in the claimed direction); else ``not shown
(p = ..., n = ...)`` with the direction of the estimate in words; ``cannot be checked``
with what is missing or too few. The eight checks are the paper's own claims, each
decided on its own at 5 %; ``p_holm`` gives their Holm-adjusted p over the checks of one
report for a reader who takes them as one family (the verdict does not use it).

Enough data (a verdict is only given when it rests on enough observations):

- (a): at least MIN_UNITS = 2 participants with the individual block and every robot
  block type compared;
- (b), (c), (g): at least MIN_COLLISIONS = 5 collisions in the trials compared (fewer can
  never give a sign test p < 0.05: each unit that differs needs a collision);
- (f): at least MIN_UNITS pairs with both individual IPs and a coupled work share;
- (d): at least MIN_UNITS participants with a weighted TLX in the individual block and a
  robot block, and a spread to test against (some participant with two robot-block
  forms); (e): at least MIN_UNITS participants in each of the two groups.

Entry points for other code (``station power``): :func:`inputs_from_pooled` or
:class:`CheckInputs`, then :func:`run_checks` -> list of :class:`Check`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy import stats

from station.vocabulary import ROBOT_KINDS, BlockKind

HOLDS = "holds"
NOT_SHOWN = "not shown"
UNKNOWN = "cannot be checked"
#: kept for code that imports it; no verdict is "does not hold" any more
FAILS = NOT_SHOWN
MIN_UNITS = 2
MIN_COLLISIONS = 5
ALPHA = 0.05

#: the words for the direction of an estimate against the claim
CLAIMED_WAY = "the data point the claimed way"
OTHER_WAY = "the data point the other way"
NO_WAY = "no difference either way"


@dataclass(frozen=True)
class Check:
    """One directional finding, its test and its verdict on the data."""

    key: str
    claim: str
    status: str  #: HOLDS, NOT_SHOWN or UNKNOWN
    detail: str
    missing: tuple[str, ...] = ()
    #: set when the data are there but too few: e.g. "n = 1 collision; at least 5 needed"
    too_few: str = ""
    estimate: float | None = None
    ci95_low: float | None = None
    ci95_high: float | None = None
    #: one-sided p in the claimed direction (None when not tested)
    p_value: float | None = None
    test: str = ""
    #: the units the p rests on (participants or pairs; of the deciding part)
    n: int | None = None
    #: what ``estimate`` measures, with its unit
    estimate_of: str = ""
    #: CLAIMED_WAY, OTHER_WAY or NO_WAY (empty when not tested)
    direction: str = ""
    #: Holm-adjusted p over the checks of one report (:func:`run_checks`); informative only
    p_holm: float | None = None

    @property
    def verdict(self) -> str:
        """``holds`` / ``not shown (p = ..., n = ...; direction)`` / ``cannot be checked
        (missing: ...)`` / ``cannot be checked (n = ...)``."""
        if self.status == UNKNOWN:
            if self.too_few:
                return f"{UNKNOWN} ({self.too_few})"
            return f"{UNKNOWN} (missing: {'; '.join(self.missing)})"
        if self.status == NOT_SHOWN:
            return f"{NOT_SHOWN} (p = {self.p_value:.3g}, n = {self.n}; {self.direction})"
        return self.status

    def row(self) -> dict:
        """The ``checks.csv`` row."""
        return {"key": self.key, "claim": self.claim, "verdict": self.verdict,
                "estimate": self.estimate, "ci95_low": self.ci95_low,
                "ci95_high": self.ci95_high, "p_value": self.p_value, "test": self.test,
                "n": self.n, "estimate_of": self.estimate_of, "p_holm": self.p_holm,
                "detail": self.detail}


#: The columns of ``checks.csv``, in order.
CHECK_COLUMNS = ("key", "claim", "verdict", "estimate", "ci95_low", "ci95_high", "p_value",
                 "test", "n", "estimate_of", "p_holm", "detail")


@dataclass(frozen=True)
class _Part:
    """One test of a claim (one robot block type, one distance)."""

    label: str
    estimate: float
    low: float
    high: float
    p: float
    n: int
    text: str


def _decided(key: str, claim: str, parts: Sequence[_Part], test: str, estimate_of: str,
             null: float, extra: str = "") -> Check:
    """The verdict of a claim made of ``parts`` (intersection-union: the largest p)."""
    # ties on p (e.g. p = 1 for a part with no unit that differs and for one against the
    # claim): the part resting on more units says more
    worst = max(parts, key=lambda p: (p.p, p.n))
    detail = "; ".join(p.text for p in parts) + (f"; {extra}" if extra else "")
    est = worst.estimate
    direction = (NO_WAY if not math.isfinite(est) or est == null
                 else CLAIMED_WAY if est > null else OTHER_WAY)
    status = HOLDS if worst.p < ALPHA else NOT_SHOWN
    return Check(key, claim, status, detail, estimate=est, ci95_low=worst.low,
                 ci95_high=worst.high, p_value=worst.p, test=test, n=worst.n,
                 estimate_of=estimate_of.format(part=worst.label), direction=direction)


def _paired_t(after: Sequence[float], before: Sequence[float]) -> tuple[float, float, float, float]:
    """(mean difference, 95 % low, high, one-sided p of after > before): the paired t-test
    (:func:`scipy.stats.ttest_rel`). NaN p when the differences have no spread."""
    a, b = np.asarray(after, float), np.asarray(before, float)
    d = a - b
    if d.size < 2 or np.ptp(d) == 0:
        return float(d.mean()) if d.size else math.nan, math.nan, math.nan, math.nan
    ci = stats.ttest_rel(a, b).confidence_interval(0.95)
    p = stats.ttest_rel(a, b, alternative="greater").pvalue
    return float(d.mean()), float(ci.low), float(ci.high), float(p)


def _sign_test(k: int, n: int) -> tuple[float, float, float, float]:
    """(share k/n, Clopper-Pearson 95 % low, high, one-sided p of share > 1/2):
    :func:`scipy.stats.binomtest`. With n = 0: share NaN, p = 1."""
    if n == 0:
        return math.nan, math.nan, math.nan, 1.0
    ci = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
    p = stats.binomtest(k, n, 0.5, alternative="greater").pvalue
    return k / n, float(ci.low), float(ci.high), float(p)


def sign_test_p(k: int, n: int) -> float:
    """One-sided sign test: P(X >= k) for X ~ Binomial(n, 1/2)
    (:func:`scipy.stats.binomtest`; NaN for n = 0)."""
    return float(stats.binomtest(k, n, 0.5, alternative="greater").pvalue) if n else math.nan


# -- (a) IP --------------------------------------------------------------------------------

IP_DEFINITIONS = {
    "target_onset": ("a", "ip_bit_per_s",
                     "IP (MT from target onset, reaction time included) is higher with a robot "
                     "partner than alone, in every robot block type"),
    "movement_onset": ("a_mo", "ip_movement_onset_bit_per_s",
                       "IP (MT from movement onset, reaction time removed) is higher with a "
                       "robot partner than alone, in every robot block type"),
}
PAIRED_T = ("paired t-test over participants (one-sided), per robot block type; "
            "intersection-union over the types")


def check_ip(ip_rows: Sequence[Mapping], definition: str = "target_onset") -> Check:
    """(a) from the per-unit IP table (:func:`station.analysis.metrics.ip_table`) for one
    MT definition (:data:`IP_DEFINITIONS`: ``target_onset`` or ``movement_onset``)."""
    key, column, claim = IP_DEFINITIONS[definition]
    by_kind: dict[str, dict[str, float]] = {}
    for r in ip_rows:
        v = r.get(column)
        if v is not None and v == v:  # NaN: no trial of this definition
            by_kind.setdefault(r["kind"], {})[r["unit"]] = v
    robots = [k for k in ROBOT_KINDS if by_kind.get(k)]
    missing = []
    if not by_kind.get(BlockKind.INDIVIDUAL):
        missing.append("individual block with successful trials")
    if not robots:
        missing.append("robot blocks with successful trials")
    if missing:
        return Check(key, claim, UNKNOWN, "", tuple(missing))
    alone = by_kind[BlockKind.INDIVIDUAL]
    both = {k: [u for u in by_kind[k] if u in alone] for k in robots}
    n_min = min(len(v) for v in both.values())
    if n_min < MIN_UNITS:
        return Check(key, claim, UNKNOWN, "", too_few=(
            f"n = {n_min} participant{'s' if n_min != 1 else ''} with the individual block "
            f"and a compared robot block type; at least {MIN_UNITS} needed"))
    parts = []
    for kind in robots:
        units = both[kind]
        mine, base = [by_kind[kind][u] for u in units], [alone[u] for u in units]
        est, lo, hi, p = _paired_t(mine, base)
        if p != p:
            return Check(key, claim, UNKNOWN, "", too_few=(
                f"the {kind} - individual differences of the n = {len(units)} participants "
                "are all equal: no spread to test against"))
        higher = sum(a > b for a, b in zip(mine, base))
        parts.append(_Part(kind, est, lo, hi, p, len(units), (
            f"{kind} - individual {est:+.3f} bit/s (95 % CI {lo:+.3f} to {hi:+.3f}; "
            f"p = {p:.3g}; {higher} of {len(units)} participants higher; mean "
            f"{np.mean(mine):.2f} vs {np.mean(base):.2f} bit/s)")))
    absent = [k for k in ROBOT_KINDS if k not in robots]
    return _decided(key, claim, parts, PAIRED_T,
                    "mean over participants of IP({part}) - IP(individual) [bit/s]", 0.0,
                    ("not in the data: " + ", ".join(absent)) if absent else "")


# -- (b) collisions with and without the robot ---------------------------------------------

SIGN_TEST = ("exact sign test over {units} (one-sided; equal rates left out), per {part}; "
             "intersection-union over the {parts}")


def check_collisions(counts: Mapping[tuple[str, str], tuple[int, int]]) -> Check:
    """(b) from ``(unit, kind) -> (k, n)`` (:func:`station.analysis.metrics.collision_counts`)."""
    claim = ("collisions are more frequent with a robot partner than alone, in every robot "
             "block type")
    pooled: dict[str, list[int]] = {}
    for (_, kind), (k, n) in counts.items():
        tally = pooled.setdefault(kind, [0, 0])
        tally[0] += k
        tally[1] += n
    robots = [k for k in ROBOT_KINDS if pooled.get(k, [0, 0])[1] > 0]
    missing = []
    if pooled.get(BlockKind.INDIVIDUAL, [0, 0])[1] == 0:
        missing.append("individual block trials")
    if not robots:
        missing.append("robot block trials")
    if missing:
        return Check("b", claim, UNKNOWN, "", tuple(missing))

    def text(kind: str) -> str:
        k, n = pooled[kind]
        return f"{kind} {k}/{n} ({100 * k / n:.1f}%)"

    rates = "pooled: " + ", ".join(text(k) for k in [BlockKind.INDIVIDUAL, *robots])
    n_coll = sum(pooled[k][0] for k in [BlockKind.INDIVIDUAL, *robots])
    if n_coll < MIN_COLLISIONS:
        return Check("b", claim, UNKNOWN, rates, too_few=(
            f"n = {n_coll} collision{'s' if n_coll != 1 else ''}; at least {MIN_COLLISIONS} "
            "needed"))
    units_alone = {u: kn for (u, kind), kn in counts.items()
                   if kind == BlockKind.INDIVIDUAL and kn[1] > 0}
    parts = []
    for kind in robots:
        diffs = [counts[(u, kind)][0] / counts[(u, kind)][1] - k / n
                 for u, (k, n) in units_alone.items()
                 if counts.get((u, kind), (0, 0))[1] > 0]
        up, down = sum(d > 0 for d in diffs), sum(d < 0 for d in diffs)
        est, lo, hi, p = _sign_test(up, up + down)
        parts.append(_Part(kind, est, lo, hi, p, up + down, (
            f"{kind}: rate higher than alone for {up}, lower for {down}, equal for "
            f"{len(diffs) - up - down} of {len(diffs)} participants (p = {p:.3g}; mean rate "
            f"difference {100 * np.mean(diffs) if diffs else math.nan:+.1f} percentage "
            "points)")))
    absent = [k for k in ROBOT_KINDS if k not in robots]
    extra = rates + (("; not in the data: " + ", ".join(absent)) if absent else "")
    return _decided("b", claim, parts,
                    SIGN_TEST.format(units="participants", part="robot block type",
                                     parts="types"),
                    "share of the participants whose collision rate with {part} is higher "
                    "than alone (of those whose rate differs)", 0.5, extra)


# -- (c), (g) collisions by obstacle distance ----------------------------------------------

NEAREST_CLAIM = "most collisions happen at the nearest obstacle distance"
DYAD_NEAREST_CLAIM = ("in the coupled dyad set, collisions are most frequent at the nearest "
                      "obstacle")


def check_nearest(by_unit_distance: Sequence[Mapping], key: str = "c",
                  claim: str = NEAREST_CLAIM, units: str | None = None) -> Check:
    """(c) from per-unit rows ``unit, obstacle_distance_m, collisions, trials``
    (:func:`station.analysis.metrics.collisions_by_distance` with ``by_unit=True``; rows of
    one unit and distance are summed, so every block type is pooled); with ``key``,
    ``claim`` and ``units`` the same test on other rows, e.g. (g) on the dyad block's."""
    cells: dict[tuple[str, float], list[int]] = {}
    for r in by_unit_distance:
        c = cells.setdefault((r["unit"], r["obstacle_distance_m"]), [0, 0])
        c[0] += r["collisions"]
        c[1] += r["trials"]
    totals: dict[float, list[int]] = {}
    for (_, d), (k, n) in cells.items():
        t = totals.setdefault(d, [0, 0])
        t[0] += k
        t[1] += n
    n_coll = sum(v[0] for v in totals.values())
    n_trials = sum(v[1] for v in totals.values())
    if len(totals) < 2:
        return Check(key, claim, UNKNOWN, "", ("trials at more than one obstacle distance",))
    if n_coll == 0:
        return Check(key, claim, UNKNOWN, "",
                     (f"collisions (none of the {n_trials} counted trials ended in one)",))
    ds = sorted(totals)
    nearest = ds[0]
    pooled = "pooled: " + "; ".join(f"o = {100 * d:.1f} cm: {totals[d][0]}/{totals[d][1]}"
                                    for d in ds)
    if n_coll < MIN_COLLISIONS:
        return Check(key, claim, UNKNOWN, pooled, too_few=(
            f"n = {n_coll} collision{'s' if n_coll != 1 else ''}; at least {MIN_COLLISIONS} "
            "needed"))
    who = sorted({u for u, _ in cells})
    if units is None:  # a pair's unit is "A+B"
        pairs = sum("+" in u for u in who)
        units = ("pairs" if pairs == len(who) else "participants" if not pairs
                 else "participants and pairs")
    parts = []
    for d in ds[1:]:
        diffs = []
        for u in who:
            a, b = cells.get((u, nearest)), cells.get((u, d))
            if a and b and a[1] > 0 and b[1] > 0:
                diffs.append(a[0] / a[1] - b[0] / b[1])
        up, down = sum(x > 0 for x in diffs), sum(x < 0 for x in diffs)
        est, lo, hi, p = _sign_test(up, up + down)
        parts.append(_Part(f"o = {100 * d:.1f} cm", est, lo, hi, p, up + down, (
            f"o = {100 * nearest:.1f} cm vs {100 * d:.1f} cm: more at the nearest for {up}, "
            f"fewer for {down}, equal for {len(diffs) - up - down} of {len(diffs)} {units} "
            f"(p = {p:.3g})")))
    share = totals[nearest][0] / n_coll
    return _decided(key, claim, parts,
                    SIGN_TEST.format(units=units, part="other distance", parts="distances"),
                    f"share of the {units} with a higher collision rate at the nearest "
                    "distance than at {part} (of those whose rates differ)", 0.5,
                    f"{pooled} (the nearest holds {100 * share:.0f}% of {n_coll} collisions)")


def check_dyad_nearest(by_unit_distance: Sequence[Mapping]) -> Check:
    """(g): (c) on the coupled dyad block's rows only, pairs as the units."""
    rows = [r for r in by_unit_distance if r["kind"] == BlockKind.DYAD]
    if not rows:
        return Check("g", DYAD_NEAREST_CLAIM, UNKNOWN, "", ("coupled dyad trials",))
    return check_nearest(rows, "g", DYAD_NEAREST_CLAIM, units="pairs")


# -- (d), (e) NASA-TLX -------------------------------------------------------------------------

def _tlx_forms(tlx_rows: Sequence[Mapping]) -> list[tuple[str, bool, float]]:
    """(rater, robot block?, weighted TLX) of the forms with a weighted score."""
    return [(r["rater"], r["kind"] in ROBOT_KINDS, float(r["weighted"])) for r in tlx_rows
            if r.get("weighted") is not None
            and (r["kind"] == BlockKind.INDIVIDUAL or r["kind"] in ROBOT_KINDS)]


def _tlx_change(tlx_rows: Sequence[Mapping]) -> dict[str, tuple[float, float]]:
    """rater -> (individual weighted TLX, mean weighted TLX of their robot blocks), for the
    raters with a weighted score in both."""
    alone: dict[str, list[float]] = {}
    robot: dict[str, list[float]] = {}
    for rater, is_robot, w in _tlx_forms(tlx_rows):
        (robot if is_robot else alone).setdefault(rater, []).append(w)
    return {u: (sum(alone[u]) / len(alone[u]), sum(robot[u]) / len(robot[u]))
            for u in alone if u in robot}


TLX_SPLIT_TEST = ("OLS w ~ 0 + C(rater) + C(rater):robot; one-sided t-test of each "
                  "participant's robot effect, Holm over the participants of each direction; "
                  "intersection-union over rise and fall")


def check_tlx_split(tlx_rows: Sequence[Mapping]) -> Check:
    """(d) from the TLX form rows (:func:`station.analysis.metrics.tlx_forms`)."""
    claim = ("the weighted NASA-TLX rose with the robot for some participants and fell for "
             "others (paper: 2 of 4 rose, 2 fell)")
    change = _tlx_change(tlx_rows)
    if not change:
        return Check("d", claim, UNKNOWN, "",
                     ("weighted NASA-TLX of an individual and a robot block of one participant",))
    rose = sorted(u for u, (a, b) in change.items() if b > a)
    fell = sorted(u for u, (a, b) in change.items() if b < a)
    same = len(change) - len(rose) - len(fell)
    detail = (f"rose for {len(rose)}, fell for {len(fell)}, unchanged for {same} of "
              f"{len(change)} participants (robot blocks' mean vs individual block)")
    if len(change) < MIN_UNITS:
        return Check("d", claim, UNKNOWN, detail, too_few=(
            f"n = {len(change)} participant; at least {MIN_UNITS} needed"))
    forms = [f for f in _tlx_forms(tlx_rows) if f[0] in change]
    df_resid = len(forms) - 2 * len(change)
    if df_resid < 1:
        return Check("d", claim, UNKNOWN, detail, too_few=(
            "no participant with two or more robot-block forms: no spread to test a "
            "participant's change against"))
    effects = _tlx_robot_effects(forms, sorted(change))
    from statsmodels.stats.multitest import multipletests

    def shown(direction: int) -> tuple[float, str]:
        ps = [stats.t.sf(direction * t, df_resid) for _, _, t in effects.values()]
        adjusted = multipletests(ps, method="holm")[1]
        best = int(np.argmin(adjusted))
        return float(adjusted[best]), list(effects)[best]

    p_rise, who_rise = shown(+1)
    p_fall, who_fall = shown(-1)
    p = max(p_rise, p_fall)
    est, lo, hi, _ = _sign_test(len(rose), len(rose) + len(fell))
    detail += (f"; clearest rise {who_rise} {effects[who_rise][0]:+.1f} (Holm p = "
               f"{p_rise:.3g}), clearest fall {who_fall} {effects[who_fall][0]:+.1f} (Holm p = "
               f"{p_fall:.3g}); residual SD {effects[who_rise][1]:.1f} ({df_resid} df, the "
               "spread among a participant's robot-block forms)")
    n = len(change)
    direction = f"rose for {len(rose)}, fell for {len(fell)}"
    return Check("d", claim, HOLDS if p < ALPHA and rose and fell else NOT_SHOWN, detail,
                 estimate=est, ci95_low=lo, ci95_high=hi, p_value=p, test=TLX_SPLIT_TEST,
                 n=n, estimate_of="share of the participants whose weighted TLX rose with the "
                                  "robot (Clopper-Pearson interval)", direction=direction)


def _tlx_robot_effects(forms, raters) -> dict[str, tuple[float, float, float]]:
    """rater -> (robot effect b_i [TLX points], residual SD, t of b_i) of the OLS
    ``w_ij = a_i + b_i robot_ij + e_ij`` (statsmodels)."""
    from statsmodels.regression.linear_model import OLS

    index = {u: i for i, u in enumerate(raters)}
    x = np.zeros((len(forms), 2 * len(raters)))
    for row, (u, is_robot, _) in enumerate(forms):
        x[row, index[u]] = 1.0
        x[row, len(raters) + index[u]] = float(is_robot)
    fit = OLS(np.array([w for *_, w in forms]), x).fit()
    sd = float(np.sqrt(fit.scale))
    return {u: (float(fit.params[len(raters) + i]), sd, float(fit.tvalues[len(raters) + i]))
            for u, i in index.items()}


def check_tlx_riser_baseline(tlx_rows: Sequence[Mapping]) -> Check:
    """(e) from the TLX form rows (:func:`station.analysis.metrics.tlx_forms`)."""
    claim = ("participants whose weighted NASA-TLX rose with the robot rated the individual "
             "block higher than those whose workload fell (paper's observation)")
    change = _tlx_change(tlx_rows)
    rose = [a for a, b in change.values() if b > a]
    fell = [a for a, b in change.values() if b < a]
    if not rose or not fell:
        return Check("e", claim, UNKNOWN, f"rose for {len(rose)}, fell for {len(fell)}",
                     ("participants in both groups (workload rose / fell with the robot)",))
    m_rose, m_fell = sum(rose) / len(rose), sum(fell) / len(fell)
    detail = (f"individual block weighted TLX: rose group {m_rose:.1f} (n={len(rose)}), "
              f"fell group {m_fell:.1f} (n={len(fell)})")
    n_min = min(len(rose), len(fell))
    if n_min < MIN_UNITS:
        return Check("e", claim, UNKNOWN, detail, too_few=(
            f"n = {n_min} participant in the smaller group; at least {MIN_UNITS} needed"))
    if np.ptp(rose) == 0 and np.ptp(fell) == 0:
        return Check("e", claim, UNKNOWN, detail, too_few=(
            "no spread within either group to test against"))
    ci = stats.ttest_ind(rose, fell, equal_var=False).confidence_interval(0.95)
    p = float(stats.ttest_ind(rose, fell, equal_var=False, alternative="greater").pvalue)
    part = _Part("", m_rose - m_fell, float(ci.low), float(ci.high), p, len(rose) + len(fell),
                 f"{detail}; difference {m_rose - m_fell:+.1f} (95 % CI {ci.low:+.1f} to "
                 f"{ci.high:+.1f}; p = {p:.3g})")
    return _decided("e", claim, [part], "Welch's t-test (one-sided), rose vs fell group",
                    "mean individual-block weighted TLX of the rose group minus the fell "
                    "group [TLX points]", 0.0)


# -- (f) dyads ---------------------------------------------------------------------------------

F_TEST = ("exact sign test over pairs (one-sided) of the better partner's share of the "
          "pair's summed work against 1/2; interval: ratio estimator (WLS through the "
          "origin, t with n - 1 df)")


def ratio_interval(numerator: Sequence[float], denominator: Sequence[float]
                   ) -> tuple[float, float, float]:
    """(sum y / sum x, 95 % low, high): the ratio estimator as weighted least squares of
    ``y = R x + e`` through the origin with Var(e) proportional to x (weights 1/x), whose
    estimate is exactly sum y / sum x (statsmodels WLS; t with n - 1 df). ``x`` > 0."""
    from statsmodels.regression.linear_model import WLS

    y, x = np.asarray(numerator, float), np.asarray(denominator, float)
    fit = WLS(y, x[:, None], weights=1.0 / x).fit()
    lo, hi = fit.conf_int(0.05)[0]
    return float(fit.params[0]), float(lo), float(hi)


def check_better_alone_works_more(role_rows: Sequence[Mapping]) -> Check:
    """(f) from the ``dyad_roles.csv`` rows (:func:`station.analysis.dyad.role_rows`: each
    person's summed work ``work_j`` over the pair's coupled trials with a share)."""
    claim = ("the partner who performed better alone (higher individual IP) does more of the "
             "work when coupled (previous study)")
    by_pair: dict[str, list[Mapping]] = {}
    for r in role_rows:
        by_pair.setdefault(r["pair"], []).append(r)
    if not by_pair:
        return Check("f", claim, UNKNOWN, "", ("dyad sessions (two participants coupled)",))
    usable: list[tuple[str, float, float]] = []
    ties = 0
    for pair, (a, b) in ((p, rows) for p, rows in by_pair.items() if len(rows) == 2):
        ips: tuple[Any, Any] = (a["individual_ip_bit_per_s"], b["individual_ip_bit_per_s"])
        work: tuple[Any, Any] = (a.get("work_j"), b.get("work_j"))
        if any(v is None or v != v for v in (*ips, *work)) or not work[0] + work[1] > 0:
            continue
        if ips[0] == ips[1]:
            ties += 1
            continue
        better = 0 if ips[0] > ips[1] else 1
        usable.append((pair, work[better], work[0] + work[1]))
    n = len(usable)
    if n == 0:
        return Check("f", claim, UNKNOWN, "", (
            "pairs with an individual IP for both partners and a work share of the coupled "
            "set (a successful coupled trial)",))
    shares = [w / total for _, w, total in usable]
    k = sum(s > 0.5 for s in shares)
    m = sum(s != 0.5 for s in shares)
    tie_text = f"; {ties} pair(s) with equal IPs left out" if ties else ""
    detail = (f"in {k} of {n} pair{'s' if n != 1 else ''} the partner with the higher "
              f"individual IP did more of the pair's summed coupled work (median share "
              f"{np.median(shares):.2f}; per pair "
              + ", ".join(f"{p} {s:.2f}" for (p, _, _), s in zip(usable, shares))
              + tie_text + ")")
    if n < MIN_UNITS:
        return Check("f", claim, UNKNOWN, detail, too_few=(
            f"n = {n} pair; at least {MIN_UNITS} needed"))
    est, lo, hi = ratio_interval([w for _, w, _ in usable], [t for _, _, t in usable])
    p = sign_test_p(k, m) if m else 1.0
    part = _Part("", est, lo, hi, p, m, detail + f"; sign test p = {p:.3g}")
    return _decided("f", claim, [part], F_TEST,
                    "the better partners' share of all pairs' summed coupled work, "
                    "sum W_better / sum (W_1 + W_2)", 0.5)


# -- all checks --------------------------------------------------------------------------------

@dataclass(frozen=True)
class CheckInputs:
    """What the checks are computed from (plain rows, as the report computes them)."""

    #: :func:`station.analysis.metrics.ip_table`
    ip_rows: Sequence[Mapping]
    #: :func:`station.analysis.metrics.collision_counts`: (unit, kind) -> (k, n)
    collision_counts: Mapping[tuple[str, str], tuple[int, int]]
    #: :func:`station.analysis.metrics.collisions_by_distance` with ``by_unit=True``
    collisions_by_unit_distance: Sequence[Mapping]
    #: :func:`station.analysis.metrics.tlx_forms`
    tlx_rows: Sequence[Mapping]
    #: :func:`station.analysis.dyad.role_rows` (empty: (f) cannot be checked)
    role_rows: Sequence[Mapping] = field(default_factory=tuple)


def inputs_from_pooled(pooled, role_rows: Sequence[Mapping] = ()) -> CheckInputs:
    """:class:`CheckInputs` of a :class:`station.analysis.load.Pooled` (after
    :func:`station.analysis.selection.select_sessions`); the dyad roles need the samples
    (:func:`station.analysis.dyad.analyse_pairs`), so they are passed in."""
    from station.analysis import metrics as m

    return CheckInputs(ip_rows=m.ip_table(pooled.trials),
                       collision_counts=m.collision_counts(pooled.trials),
                       collisions_by_unit_distance=m.collisions_by_distance(pooled.trials,
                                                                            by_unit=True),
                       tlx_rows=m.tlx_forms(pooled.tlx, pooled.tlx_pairs), role_rows=role_rows)


def run_checks(inputs: CheckInputs) -> list[Check]:
    """The eight checks (a, a_mo, b, c, d, e, f, g), with ``p_holm`` over those tested."""
    checks = [check_ip(inputs.ip_rows, "target_onset"),
              check_ip(inputs.ip_rows, "movement_onset"),
              check_collisions(inputs.collision_counts),
              check_nearest(inputs.collisions_by_unit_distance),
              check_tlx_split(inputs.tlx_rows), check_tlx_riser_baseline(inputs.tlx_rows),
              check_better_alone_works_more(inputs.role_rows),
              check_dyad_nearest(inputs.collisions_by_unit_distance)]
    return with_holm(checks)


def with_holm(checks: Sequence[Check]) -> list[Check]:
    """``checks`` with ``p_holm``: Holm's step-down adjustment (statsmodels
    ``multipletests``) over the checks that have a p."""
    tested = [i for i, c in enumerate(checks) if c.p_value is not None]
    out = list(checks)
    if tested:
        from statsmodels.stats.multitest import multipletests

        adjusted = multipletests([checks[i].p_value for i in tested], method="holm")[1]
        for i, p in zip(tested, adjusted):
            out[i] = replace(checks[i], p_holm=float(p))
    return out

