"""The paper's directional findings, checked on the data the report was given (pure).

(a) IP is higher with a robot partner than alone: for every robot block kind in the data,
    the mean over units of the per-unit mean IP exceeds that of the individual block
    (also: how many participants with both blocks show it).
(b) Collisions are more frequent with a robot partner than alone: for every robot block
    kind, the collision rate k/n (pooled over units) exceeds the individual one (rates, not
    raw counts, so that blocks with fewer recorded trials compare fairly; with complete
    blocks of equal size the two are the same). The detail also gives the rate of all
    robot blocks pooled.
(c) Most collisions happen at the nearest obstacle distance: the nearest obstacle distance
    has more collisions than every other distance (all block kinds pooled).

Each check has a status: ``holds``, ``does not hold`` or ``cannot be checked`` with what is
missing; ``detail`` gives the numbers it was decided on.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from station.analysis.metrics import spread
from station.vocabulary import ROBOT_KINDS, BlockKind

HOLDS = "holds"
FAILS = "does not hold"
UNKNOWN = "cannot be checked"


@dataclass(frozen=True)
class Check:
    """One directional finding and its verdict on the data."""

    key: str
    claim: str
    status: str
    detail: str
    missing: tuple[str, ...] = ()

    @property
    def verdict(self) -> str:
        """``holds`` / ``does not hold`` / ``cannot be checked (missing: ...)``."""
        if self.status == UNKNOWN:
            return f"{UNKNOWN} (missing: {'; '.join(self.missing)})"
        return self.status


def check_ip(ip_rows: Sequence[Mapping]) -> Check:
    """(a) from the per-unit IP table (:func:`station.analysis.metrics.ip_table`)."""
    claim = "IP is higher with a robot partner than alone, in every robot block type"
    by_kind: dict[str, dict[str, float]] = {}
    for r in ip_rows:
        by_kind.setdefault(r["kind"], {})[r["unit"]] = r["ip_bit_per_s"]
    robots = [k for k in ROBOT_KINDS if by_kind.get(k)]
    missing = []
    if not by_kind.get(BlockKind.INDIVIDUAL):
        missing.append("individual block with successful trials")
    if not robots:
        missing.append("robot blocks with successful trials")
    if missing:
        return Check("a", claim, UNKNOWN, "", tuple(missing))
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
    return Check("a", claim, HOLDS if ok else FAILS, "; ".join(parts))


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
    parts.append(f"robot blocks pooled {k_all}/{n_all} ({100 * k_all / n_all:.1f}%)")
    absent = [k for k in ROBOT_KINDS if k not in robots]
    if absent:
        parts.append("not in the data: " + ", ".join(absent))
    return Check("b", claim, HOLDS if ok else FAILS, "; ".join(parts))


def check_nearest(by_distance: Sequence[Mapping]) -> Check:
    """(c) from :func:`station.analysis.metrics.collisions_by_distance` rows."""
    claim = "most collisions happen at the nearest obstacle distance"
    totals: dict[float, list[int]] = {}
    for r in by_distance:
        t = totals.setdefault(r["obstacle_distance_m"], [0, 0])
        t[0] += r["collisions"]
        t[1] += r["trials"]
    n_coll = sum(v[0] for v in totals.values())
    n_trials = sum(v[1] for v in totals.values())
    if len(totals) < 2:
        return Check("c", claim, UNKNOWN, "", ("trials at more than one obstacle distance",))
    if n_coll == 0:
        return Check("c", claim, UNKNOWN, "",
                     (f"collisions (none of the {n_trials} counted trials ended in one)",))
    ds = sorted(totals)
    nearest = ds[0]
    ok = all(totals[nearest][0] > totals[d][0] for d in ds[1:])
    detail = "; ".join(f"o = {100 * d:.1f} cm: {totals[d][0]}/{totals[d][1]}" for d in ds)
    share = totals[nearest][0] / n_coll
    return Check("c", claim, HOLDS if ok else FAILS,
                 f"{detail} (nearest holds {100 * share:.0f}% of {n_coll} collisions)")
