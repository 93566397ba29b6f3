"""The paper's directional findings, checked on the data the report was given (pure).

(a) IP is higher with a robot partner than alone: for every robot block kind in the data,
    the mean over units of the per-unit mean IP exceeds that of the individual block
    (also: how many participants with both blocks show it). Checked twice: ``a`` with MT
    from target onset (the reaction time included, as the station's MT and most likely the
    paper's figure) and ``a_mo`` with MT from movement onset (the reaction time removed;
    the robot partner has none, so only this one compares the movements themselves).
(b) Collisions are more frequent with a robot partner than alone: for every robot block
    kind, the collision rate k/n (pooled over units) exceeds the individual one (rates, not
    raw counts, so that blocks with fewer recorded trials compare fairly; with complete
    blocks of equal size the two are the same). The detail also gives the rate of all
    robot blocks pooled.
(c) Most collisions happen at the nearest obstacle distance: the nearest obstacle distance
    has more collisions than every other distance (all block kinds pooled).

(d) The weighted NASA-TLX rose with the robot for some participants and fell for others
    (the paper: 2 of 4 rose, 2 fell): per participant, the mean weighted TLX of their robot
    blocks against their individual block's.
(e) Those whose workload rose with the robot rated the individual block higher than those
    whose workload fell (the paper's observation): mean individual weighted TLX of the two
    groups.

Human dyads (sessions of two participants; :mod:`station.analysis.dyad`):

(f) The previous study's finding (Leskovar et al. 2021): the partner who performed better
    alone (higher individual IP, set 1) does more of the work when coupled (set 2): per
    pair, the partner with the higher individual IP has the larger mean work share. Holds
    when that is so in more than half of the pairs; the detail gives the count and the
    one-sided sign test p (could a coin give as many?).
(g) In the coupled set, collisions are most frequent at the nearest obstacle: as (c), on
    the ``dyad`` block's trials only.

Each check has a status: ``holds``, ``does not hold`` or ``cannot be checked`` with what is
missing; ``detail`` gives the numbers it was decided on.

Enough data (a verdict is only given when it rests on enough observations):

- (a): at least MIN_UNITS = 2 participants in the individual block and in every robot
  block kind compared;
- (b), (c): at least MIN_COLLISIONS = 5 collisions in the trials compared (the paper's
  Table 1 has 36); one collision more or less must not be able to flip the verdict
  between "holds" and "does not hold" by chance alone;
- (f): at least MIN_UNITS pairs with both individual IPs and a coupled work share;
  (g): as (c);
- (d): at least MIN_UNITS participants with a weighted TLX in the individual block and a
  robot block; (e): at least MIN_UNITS participants in each of the two groups.

With fewer the verdict is ``cannot be checked (n = k)`` with what k counts.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from station.analysis.metrics import spread
from station.vocabulary import ROBOT_KINDS, BlockKind

HOLDS = "holds"
FAILS = "does not hold"
UNKNOWN = "cannot be checked"
MIN_UNITS = 2
MIN_COLLISIONS = 5


@dataclass(frozen=True)
class Check:
    """One directional finding and its verdict on the data."""

    key: str
    claim: str
    status: str
    detail: str
    missing: tuple[str, ...] = ()
    #: set when the data are there but too few: e.g. "n = 1 collision; at least 5 needed"
    too_few: str = ""

    @property
    def verdict(self) -> str:
        """``holds`` / ``does not hold`` / ``cannot be checked (missing: ...)`` /
        ``cannot be checked (n = ...)``."""
        if self.status == UNKNOWN:
            if self.too_few:
                return f"{UNKNOWN} ({self.too_few})"
            return f"{UNKNOWN} (missing: {'; '.join(self.missing)})"
        return self.status


IP_DEFINITIONS = {
    "target_onset": ("a", "ip_bit_per_s",
                     "IP (MT from target onset, reaction time included) is higher with a robot "
                     "partner than alone, in every robot block type"),
    "movement_onset": ("a_mo", "ip_movement_onset_bit_per_s",
                       "IP (MT from movement onset, reaction time removed) is higher with a "
                       "robot partner than alone, in every robot block type"),
}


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
    n_min = min(len(by_kind[k]) for k in [BlockKind.INDIVIDUAL, *robots])
    if n_min < MIN_UNITS:
        return Check(key, claim, UNKNOWN, "", too_few=(
            f"n = {n_min} participant{'s' if n_min != 1 else ''} in a compared block type; "
            f"at least {MIN_UNITS} needed"))
    alone = by_kind[BlockKind.INDIVIDUAL]
    base = spread(alone.values())
    parts, ok = [f"individual {base.mean:.2f} bit/s (n={base.n})"], True
    for kind in robots:
        s = spread(by_kind[kind].values())
        both = [u for u in by_kind[kind] if u in alone]
        better = sum(by_kind[kind][u] > alone[u] for u in both)
        higher = s.mean > base.mean
        ok &= higher
        parts.append(f"{kind} {s.mean:.2f} bit/s (n={s.n}, {'higher' if higher else 'not higher'}; "
                     f"{better} of {len(both)} participants higher than alone)")
    absent = [k for k in ROBOT_KINDS if k not in robots]
    if absent:
        parts.append("not in the data: " + ", ".join(absent))
    return Check(key, claim, HOLDS if ok else FAILS, "; ".join(parts))


def check_collisions(counts: Mapping[tuple[str, str], tuple[int, int]]) -> Check:
    """(b) from ``(unit, kind) -> (k, n)`` (:func:`station.analysis.metrics.collision_counts`)."""
    claim = ("collisions are more frequent with a robot partner than alone, in every robot "
             "block type")
    pooled: dict[str, list[int]] = {}
    for (_, kind), (k, n) in counts.items():
        p = pooled.setdefault(kind, [0, 0])
        p[0] += k
        p[1] += n
    robots = [k for k in ROBOT_KINDS if pooled.get(k, [0, 0])[1] > 0]
    missing = []
    if pooled.get(BlockKind.INDIVIDUAL, [0, 0])[1] == 0:
        missing.append("individual block trials")
    if not robots:
        missing.append("robot block trials")
    if missing:
        return Check("b", claim, UNKNOWN, "", tuple(missing))

    def rate(kind: str) -> float:
        return pooled[kind][0] / pooled[kind][1]

    def text(kind: str) -> str:
        return f"{kind} {pooled[kind][0]}/{pooled[kind][1]} ({100 * rate(kind):.1f}%)"

    ok = all(rate(k) > rate(BlockKind.INDIVIDUAL) for k in robots)
    parts = [text(BlockKind.INDIVIDUAL)] + [text(k) for k in robots]
    k_all, n_all = (sum(pooled[k][i] for k in robots) for i in (0, 1))
    n_coll = k_all + pooled[BlockKind.INDIVIDUAL][0]
    if n_coll < MIN_COLLISIONS:
        return Check("b", claim, UNKNOWN, "; ".join(parts), too_few=(
            f"n = {n_coll} collision{'s' if n_coll != 1 else ''}; at least {MIN_COLLISIONS} "
            "needed"))
    parts.append(f"robot blocks pooled {k_all}/{n_all} ({100 * k_all / n_all:.1f}%)")
    absent = [k for k in ROBOT_KINDS if k not in robots]
    if absent:
        parts.append("not in the data: " + ", ".join(absent))
    return Check("b", claim, HOLDS if ok else FAILS, "; ".join(parts))


NEAREST_CLAIM = "most collisions happen at the nearest obstacle distance"
DYAD_NEAREST_CLAIM = ("in the coupled dyad set, collisions are most frequent at the nearest "
                      "obstacle")


def check_nearest(by_distance: Sequence[Mapping], key: str = "c",
                  claim: str = NEAREST_CLAIM) -> Check:
    """(c) from :func:`station.analysis.metrics.collisions_by_distance` rows (with ``key``
    and ``claim``: the same test on other rows, e.g. (g) on the dyad block's)."""
    totals: dict[float, list[int]] = {}
    for r in by_distance:
        t = totals.setdefault(r["obstacle_distance_m"], [0, 0])
        t[0] += r["collisions"]
        t[1] += r["trials"]
    n_coll = sum(v[0] for v in totals.values())
    n_trials = sum(v[1] for v in totals.values())
    if len(totals) < 2:
        return Check(key, claim, UNKNOWN, "", ("trials at more than one obstacle distance",))
    if n_coll == 0:
        return Check(key, claim, UNKNOWN, "",
                     (f"collisions (none of the {n_trials} counted trials ended in one)",))
    ds = sorted(totals)
    nearest = ds[0]
    ok = all(totals[nearest][0] > totals[d][0] for d in ds[1:])
    detail = "; ".join(f"o = {100 * d:.1f} cm: {totals[d][0]}/{totals[d][1]}" for d in ds)
    if n_coll < MIN_COLLISIONS:
        return Check(key, claim, UNKNOWN, detail, too_few=(
            f"n = {n_coll} collision{'s' if n_coll != 1 else ''}; at least {MIN_COLLISIONS} "
            "needed"))
    share = totals[nearest][0] / n_coll
    return Check(key, claim, HOLDS if ok else FAILS,
                 f"{detail} (nearest holds {100 * share:.0f}% of {n_coll} collisions)")


def _tlx_change(tlx_rows: Sequence[Mapping]) -> dict[str, tuple[float, float]]:
    """rater -> (individual weighted TLX, mean weighted TLX of their robot blocks), for the
    raters with a weighted score in both."""
    alone: dict[str, list[float]] = {}
    robot: dict[str, list[float]] = {}
    for r in tlx_rows:
        w = r.get("weighted")
        if w is None:
            continue
        if r["kind"] == BlockKind.INDIVIDUAL:
            alone.setdefault(r["rater"], []).append(float(w))
        elif r["kind"] in ROBOT_KINDS:
            robot.setdefault(r["rater"], []).append(float(w))
    return {u: (sum(alone[u]) / len(alone[u]), sum(robot[u]) / len(robot[u]))
            for u in alone if u in robot}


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
    return Check("d", claim, HOLDS if rose and fell else FAILS, detail)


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
    return Check("e", claim, HOLDS if m_rose > m_fell else FAILS, detail)


def sign_test_p(k: int, n: int) -> float:
    """One-sided sign test: P(X >= k) for X ~ Binomial(n, 1/2) (NaN for n = 0)."""
    return sum(math.comb(n, j) for j in range(k, n + 1)) / 2 ** n if n else math.nan


def check_dyad_nearest(by_distance: Sequence[Mapping]) -> Check:
    """(g): (c) on the coupled dyad block's rows only."""
    rows = [r for r in by_distance if r["kind"] == BlockKind.DYAD]
    if not rows:
        return Check("g", DYAD_NEAREST_CLAIM, UNKNOWN, "", ("coupled dyad trials",))
    return check_nearest(rows, "g", DYAD_NEAREST_CLAIM)


def check_better_alone_works_more(role_rows: Sequence[Mapping]) -> Check:
    """(f) from the ``dyad_roles.csv`` rows (:func:`station.analysis.dyad.role_rows`)."""
    claim = ("the partner who performed better alone (higher individual IP) does more of the "
             "work when coupled (previous study)")
    by_pair: dict[str, list[Mapping]] = {}
    for r in role_rows:
        by_pair.setdefault(r["pair"], []).append(r)
    if not by_pair:
        return Check("f", claim, UNKNOWN, "", ("dyad sessions (two participants coupled)",))
    usable, ties = [], 0
    for pair, (a, b) in ((p, rows) for p, rows in by_pair.items() if len(rows) == 2):
        ips, shares = (a["individual_ip_bit_per_s"], b["individual_ip_bit_per_s"]), \
            (a["work_share"], b["work_share"])
        if any(v is None or v != v for v in (*ips, *shares)):
            continue
        if ips[0] == ips[1]:
            ties += 1
            continue
        better = 0 if ips[0] > ips[1] else 1
        usable.append((pair, shares[better], shares[1 - better]))
    n = len(usable)
    if n == 0:
        return Check("f", claim, UNKNOWN, "", (
            "pairs with an individual IP for both partners and a work share of the coupled "
            "set (a successful coupled trial)",))
    k = sum(1 for _, mine, other in usable if mine > other)
    mean_better = sum(m for _, m, _ in usable) / n
    detail = (f"in {k} of {n} pair{'s' if n != 1 else ''} the partner with the higher "
              f"individual IP did more of the coupled work (mean work share of the better "
              f"partner {mean_better:.2f}; one-sided sign test p = {sign_test_p(k, n):.3g}"
              + (f"; {ties} pair(s) with equal IPs left out" if ties else "") + ")")
    if n < MIN_UNITS:
        return Check("f", claim, UNKNOWN, detail, too_few=(
            f"n = {n} pair; at least {MIN_UNITS} needed"))
    return Check("f", claim, HOLDS if 2 * k > n else FAILS, detail)
