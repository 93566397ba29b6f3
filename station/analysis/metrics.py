r"""Pure metrics of the report: Fitts' IP, collisions, NASA-TLX, Fitts regression, mean paths.

No I/O here: the inputs are the plain rows of :mod:`station.analysis.load` (dicts) or
numpy arrays, the outputs plain rows (dicts) ready for tables and figures.

Definitions (units SI unless said otherwise):

- Index of difficulty (Shannon, MacKenzie 1992), stored per trial:
  :math:`ID = \log_2(D/W + 1)` [bit], D the start-target distance, W the target width.
- Movement time MT [s]: target onset -> start of the successful dwell
  (:mod:`station.model.fitts`; stored as ``trials.movement_time_s``). This is the
  *target-onset* definition: it includes the reaction time.
- Reaction time RT [s]: target onset -> movement onset (``trials.onset_s``, the first
  step with speed >= the protocol's onset speed).
- Movement time from movement onset MT_mo = MT - RT [s] (the *movement-onset* definition).
  The robot partner has no reaction time (it pushes from target onset), so the two
  definitions can rank the blocks differently; every IP result is given for both.
- Index of performance per successful trial :math:`IP = ID / MT` [bit/s] and
  :math:`IP_{mo} = ID / MT_{mo}` on the same trials (a trial without a movement onset
  before its dwell has no IP_mo); per unit and block kind the mean over its successful
  trials; per block kind the mean, SD (n - 1 denominator) and n over units. Collisions,
  timeouts and aborted trials have no MT.
- Collisions ``k/n``: k trials ending ``collision`` out of the n trials that ended
  ``success``, ``collision`` or ``timeout`` (``aborted`` trials are repeated at the end of
  their block and are not counted). The obstacle distance is o = D/2 (midway).
- NASA-TLX (Hart & Staveland 1988): weight :math:`w_i` = number of the 15 pairwise
  comparisons in which scale i was chosen; weighted score :math:`\sum_i w_i r_i / 15`;
  raw score :math:`\frac{1}{6}\sum_i r_i`; both on 0..100.
- Fitts regression: ordinary least squares :math:`MT = a + b\,ID` (and the same for
  MT_mo),
  :math:`r^2 = 1 - SS_{res}/SS_{tot}`.
- Mean paths: see :func:`resample_lateral`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from station.vocabulary import (
    BLOCK_KINDS,
    COUNTED_OUTCOMES,
    TLX_SCALES,
    TrialOutcome,
)

TLX_TOLERANCE = 1e-6  # stored vs recomputed TLX scores (0..100 scale)
_ALL_PAIRS = frozenset(frozenset(p) for p in combinations(TLX_SCALES, 2))


def kind_order(kinds: Iterable[str]) -> list[str]:
    """Block kinds in the canonical order (individual, follower, equal, leader, dyad)."""
    present = set(kinds)
    return [k for k in BLOCK_KINDS if k in present]


@dataclass(frozen=True)
class Spread:
    """Mean, sample SD (n - 1; NaN for n < 2) and n of some values."""

    mean: float
    sd: float
    n: int


def spread(values: Iterable[float | None]) -> Spread:
    a = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if a.size == 0:
        return Spread(math.nan, math.nan, 0)
    return Spread(float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else math.nan, int(a.size))


# -- Fitts' index of performance -------------------------------------------------------

def trial_ip(trial: Mapping) -> float | None:
    """IP = ID / MT [bit/s] of a successful trial with a positive MT, else ``None``."""
    mt = trial.get("movement_time_s")
    if trial.get("outcome") != TrialOutcome.SUCCESS or mt is None or not mt > 0:
        return None
    return float(trial["index_of_difficulty"]) / float(mt)


def reaction_time(trial: Mapping) -> float | None:
    """RT = movement onset - target onset [s] (target onset is t = 0), else ``None``."""
    onset = trial.get("onset_s")
    return None if onset is None else float(onset)


def movement_time_from_onset(trial: Mapping) -> float | None:
    """MT_mo = MT - RT [s] of a successful trial (positive), else ``None``."""
    if trial_ip(trial) is None:
        return None
    rt = reaction_time(trial)
    if rt is None:
        return None
    mt = float(trial["movement_time_s"]) - rt
    return mt if mt > 0 else None


def trial_ip_movement_onset(trial: Mapping) -> float | None:
    """IP_mo = ID / MT_mo [bit/s] (MT from movement onset), else ``None``."""
    mt = movement_time_from_onset(trial)
    return None if mt is None else float(trial["index_of_difficulty"]) / mt


def block_ip(trials: Iterable[Mapping]) -> dict:
    """IP under both MT definitions over the successful trials of one group.

    Returns n_trials, ip_bit_per_s / ip_sd_bit_per_s (target onset), the same with
    ``_movement_onset`` (MT from movement onset; n_trials_movement_onset trials) and the
    mean reaction time reaction_time_s of those trials; NaN where there is no trial.
    """
    ok = [t for t in trials if trial_ip(t) is not None]
    a = spread(trial_ip(t) for t in ok)
    b = spread(trial_ip_movement_onset(t) for t in ok)
    rt = spread(reaction_time(t) for t in ok)
    return {"n_trials": a.n, "ip_bit_per_s": a.mean, "ip_sd_bit_per_s": a.sd,
            "ip_movement_onset_bit_per_s": b.mean, "ip_movement_onset_sd_bit_per_s": b.sd,
            "n_trials_movement_onset": b.n, "reaction_time_s": rt.mean}


def ip_table(trials: Iterable[Mapping]) -> list[dict]:
    """Per unit x block kind: n successful trials and the mean (and SD) of their IP under
    both MT definitions (:func:`block_ip`)."""
    groups: dict[tuple[str, str], list[Mapping]] = {}
    for t in trials:
        if trial_ip(t) is not None:
            groups.setdefault((t["unit"], t["kind"]), []).append(t)
    rows = []
    for (unit, kind), mine in groups.items():
        rows.append({"unit": unit, "kind": kind, **block_ip(mine)})
    order = {k: i for i, k in enumerate(BLOCK_KINDS)}
    return sorted(rows, key=lambda r: (order[r["kind"]], r["unit"]))


def ip_summary(table: Sequence[Mapping]) -> list[dict]:
    """Per block kind: mean, SD and n over units of the per-unit mean IP."""
    rows = []
    for kind in kind_order(r["kind"] for r in table):
        mine = [r for r in table if r["kind"] == kind]
        s = spread(r["ip_bit_per_s"] for r in mine)
        mo = spread(r["ip_movement_onset_bit_per_s"] for r in mine)
        rt = spread(r["reaction_time_s"] for r in mine)
        rows.append({"kind": kind, "ip_mean_bit_per_s": s.mean, "ip_sd_bit_per_s": s.sd,
                     "ip_movement_onset_bit_per_s": mo.mean,
                     "ip_movement_onset_sd_bit_per_s": mo.sd, "reaction_time_s": rt.mean,
                     "n_units": s.n, "n_trials": sum(r["n_trials"] for r in mine)})
    return rows


# -- collisions ------------------------------------------------------------------------

def collision_counts(trials: Iterable[Mapping]) -> dict[tuple[str, str], tuple[int, int]]:
    """(unit, kind) -> (k collisions, n counted trials); see the module docstring."""
    counts: dict[tuple[str, str], list[int]] = {}
    for t in trials:
        if t["outcome"] in COUNTED_OUTCOMES:
            c = counts.setdefault((t["unit"], t["kind"]), [0, 0])
            c[0] += t["outcome"] == TrialOutcome.COLLISION
            c[1] += 1
    return {k: (v[0], v[1]) for k, v in counts.items()}


def collision_layout(counts: Mapping[tuple[str, str], tuple[int, int]], units: Sequence[str],
                     kinds: Sequence[str]) -> list[dict]:
    """The paper's Table 1: one row per block kind, one ``k/n`` column per unit
    (``-`` where the unit has no counted trial of that kind)."""
    rows = []
    for kind in kinds:
        row = {"block": kind}
        for unit in units:
            k_n = counts.get((unit, kind))
            row[unit] = "-" if k_n is None else f"{k_n[0]}/{k_n[1]}"
        rows.append(row)
    return rows


def collisions_by_distance(trials: Iterable[Mapping], by_unit: bool = False) -> list[dict]:
    """Per block kind x obstacle distance o [m]: collisions and counted trials (with
    ``by_unit``: per unit x block kind x distance, each row with its ``unit``)."""
    groups: dict[tuple[str, str, float], list[int]] = {}
    for t in trials:
        if t["outcome"] in COUNTED_OUTCOMES and t.get("has_obstacle", True):
            o = round(float(t["target_distance_m"]) / 2.0, 6)
            g = groups.setdefault((t["unit"] if by_unit else "", t["kind"], o), [0, 0])
            g[0] += t["outcome"] == TrialOutcome.COLLISION
            g[1] += 1
    order = {k: i for i, k in enumerate(BLOCK_KINDS)}
    return [{**({"unit": u} if by_unit else {}), "kind": k, "obstacle_distance_m": o,
             "collisions": v[0], "trials": v[1]}
            for (u, k, o), v in sorted(groups.items(),
                                       key=lambda kv: (kv[0][0], order[kv[0][1]], kv[0][2]))]


# -- NASA-TLX ----------------------------------------------------------------------------

def tlx_weights(choices: Iterable[tuple[str, str, str]]) -> dict[str, int] | None:
    """Weights from the 15 pair choices ``(scale_a, scale_b, chosen)``: times chosen.

    ``None`` unless the choices are exactly the 15 distinct pairs, each once, with the
    chosen scale one of its pair.
    """
    seen = []
    w = dict.fromkeys(TLX_SCALES, 0)
    for a, b, chosen in choices:
        if chosen not in (a, b) or a not in w or b not in w:
            return None
        seen.append(frozenset((a, b)))
        w[chosen] += 1
    if len(seen) != len(_ALL_PAIRS) or set(seen) != _ALL_PAIRS:
        return None
    return w


def tlx_raw(ratings: Mapping[str, float]) -> float:
    """Raw TLX: mean of the six ratings."""
    return sum(float(ratings[s]) for s in TLX_SCALES) / len(TLX_SCALES)


def tlx_weighted(ratings: Mapping[str, float], weights: Mapping[str, int]) -> float:
    """Weighted TLX: sum(w_i r_i) / 15."""
    return sum(weights[s] * float(ratings[s]) for s in TLX_SCALES) / 15.0


def _pairs_for(form: Mapping, groups: Mapping[tuple, list[Mapping]]) -> list[Mapping] | None:
    """The pair choices that weight ``form``: those made after the same block, else the
    latest set of the same session and rater made at or before the rated block."""
    mine = {k: v for k, v in groups.items() if k[:2] == (form["session_key"], form["rater"])}
    if (form["session_key"], form["rater"], form["block_key"]) in mine:
        return mine[(form["session_key"], form["rater"], form["block_key"])]
    candidates = [(v[0]["block_ordinal"] if v[0]["block_ordinal"] is not None else -1, v)
                  for v in mine.values()]
    before = [c for c in candidates if c[0] <= form["block_ordinal"]]
    pool = before or candidates
    return max(pool, key=lambda c: c[0])[1] if pool else None


def tlx_forms(forms: Iterable[Mapping], pairs: Iterable[Mapping]) -> list[dict]:
    """Per TLX form: ratings, weights, stored and recomputed raw/weighted scores and a
    ``mismatch`` text (empty when the stored scores equal the recomputed ones)."""
    groups: dict[tuple, list[Mapping]] = {}
    for p in pairs:
        groups.setdefault((p["session_key"], p["rater"], p["block_key"]), []).append(p)
    rows = []
    for f in forms:
        chosen = _pairs_for(f, groups)
        w = None if chosen is None else tlx_weights(
            (p["scale_a"], p["scale_b"], p["chosen"]) for p in chosen)
        raw = tlx_raw(f)
        weighted = None if w is None else tlx_weighted(f, w)
        problems = []
        if abs(raw - float(f["raw_score"])) > TLX_TOLERANCE:
            problems.append(f"raw stored {f['raw_score']:.4g} != {raw:.4g}")
        stored_w = f["weighted_score"]
        if weighted is None and stored_w is not None:
            problems.append("weighted stored but pair choices missing or incomplete")
        elif weighted is not None and stored_w is None:
            problems.append(f"weighted not stored (recomputed {weighted:.4g})")
        elif weighted is not None and abs(weighted - float(stored_w)) > TLX_TOLERANCE:
            problems.append(f"weighted stored {stored_w:.4g} != {weighted:.4g}")
        row = {"unit": f["unit"], "rater": f["rater"], "kind": f["kind"],
               "block_ordinal": f["block_ordinal"], **{s: int(f[s]) for s in TLX_SCALES}}
        row.update({f"w_{s}": (None if w is None else w[s]) for s in TLX_SCALES})
        row.update({"raw": raw, "raw_stored": f["raw_score"], "weighted": weighted,
                    "weighted_stored": stored_w, "mismatch": "; ".join(problems)})
        rows.append(row)
    return rows


def tlx_summary(rows: Sequence[Mapping]) -> list[dict]:
    """Per block kind x measure (six scales, ``weighted``, ``raw``): mean, SD, n of forms."""
    out = []
    for kind in kind_order(r["kind"] for r in rows):
        mine = [r for r in rows if r["kind"] == kind]
        for measure in (*TLX_SCALES, "weighted", "raw"):
            s = spread(r[measure] for r in mine)
            out.append({"kind": kind, "measure": measure, "mean": s.mean, "sd": s.sd, "n": s.n})
    return out


# -- Fitts regression --------------------------------------------------------------------

@dataclass(frozen=True)
class Regression:
    """OLS line MT = intercept + slope * ID: slope [s/bit], intercept [s], r^2, n."""

    slope: float
    intercept: float
    r2: float
    n: int


def fitts_regression(ids: Sequence[float] | np.ndarray, mts: Sequence[float] | np.ndarray
                     ) -> Regression:
    """Least-squares MT on ID; NaN coefficients with fewer than 2 distinct IDs."""
    x = np.asarray(ids, dtype=float)
    y = np.asarray(mts, dtype=float)
    n = int(x.size)
    if n < 2 or np.ptp(x) == 0:
        return Regression(math.nan, math.nan, math.nan, n)
    slope, intercept = np.polyfit(x, y, 1)
    ss_tot = float(((y - y.mean()) ** 2).sum())
    ss_res = float(((y - (intercept + slope * x)) ** 2).sum())
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0 else math.nan
    return Regression(float(slope), float(intercept), r2, n)


def fitts_points(trials: Iterable[Mapping], movement_onset: bool = False
                 ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Block kind -> (ID, MT) arrays of the successful trials; MT from target onset, or
    from movement onset (``movement_onset``) on the trials that have one."""
    pts: dict[str, list[tuple[float, float]]] = {}
    for t in trials:
        mt = movement_time_from_onset(t) if movement_onset else (
            t["movement_time_s"] if trial_ip(t) is not None else None)
        if mt is not None:
            pts.setdefault(t["kind"], []).append((t["index_of_difficulty"], mt))
    return {k: (np.array([p[0] for p in v], float), np.array([p[1] for p in v], float))
            for k, v in pts.items()}


def regressions_by_kind(trials: Iterable[Mapping]) -> list[dict]:
    """Fitts regression per block kind over the successful trials with an MT, for MT from
    target onset (``slope_s_per_bit``, ...) and from movement onset (``*_movement_onset``)."""
    trials = list(trials)
    pts, mo = fitts_points(trials), fitts_points(trials, movement_onset=True)
    rows = []
    for kind in kind_order(pts):
        r = fitts_regression(*pts[kind])
        q = fitts_regression(*mo[kind]) if kind in mo else fitts_regression([], [])
        rows.append({"kind": kind, "slope_s_per_bit": r.slope, "intercept_s": r.intercept,
                     "r2": r.r2, "n_trials": r.n,
                     "slope_movement_onset_s_per_bit": q.slope,
                     "intercept_movement_onset_s": q.intercept, "r2_movement_onset": q.r2,
                     "n_trials_movement_onset": q.n})
    return rows


# -- mean paths --------------------------------------------------------------------------

def to_frame(xy: np.ndarray, start: Sequence[float] | np.ndarray,
             target: Sequence[float] | np.ndarray):
    """Progress s (0 at the start, 1 at the target centre) along the start->target axis
    and the lateral offset [m] (positive left of that direction) of positions ``xy``."""
    start = np.asarray(start, dtype=float)
    axis = np.asarray(target, dtype=float) - start
    dist = float(np.hypot(*axis))
    u = axis / dist
    rel = np.asarray(xy, dtype=float) - start
    along = rel @ u
    lateral = u[0] * rel[:, 1] - u[1] * rel[:, 0]
    return along / dist, lateral


def resample_lateral(xy: np.ndarray, start, target, grid: np.ndarray, mirror: bool = False):
    """Lateral offset [m] of a path at the progress values ``grid``.

    A path can move back along the axis (overshoot, corrections while dwelling); it is read
    where it *first* reached each progress value (the running maximum of the progress),
    so the resampled offset is a function of progress. Grid values outside the progress
    the path covered are NaN. ``mirror`` flips the sign (aligns right-passing paths with
    left-passing ones so that their mean is not cancelled out).
    """
    s, lat = to_frame(xy, start, target)
    if s.size == 0:
        return np.full(len(grid), np.nan)
    env = np.maximum.accumulate(s)
    keep = np.concatenate(([True], env[1:] > env[:-1]))
    out = np.interp(grid, env[keep], lat[keep], left=np.nan, right=np.nan)
    return -out if mirror else out


def end_point(xy: np.ndarray, start, target, mirror: bool = False) -> tuple[float, float]:
    """Last position of a path in the frame of :func:`to_frame`: (lateral [m], progress)."""
    s, lat = to_frame(np.asarray(xy)[-1:], start, target)
    return (-float(lat[0]) if mirror else float(lat[0])), float(s[0])


def mean_path(paths: Sequence[np.ndarray], min_fraction: float = 0.5):
    """Pointwise mean, SD and count of resampled paths (rows); the mean is NaN where fewer
    than ``min_fraction`` of the paths reach that progress."""
    a = np.asarray(paths, dtype=float)
    if a.ndim != 2 or a.shape[0] == 0:
        return np.array([]), np.array([]), np.array([], dtype=int)
    n = np.isfinite(a).sum(axis=0)
    with np.errstate(invalid="ignore"):
        s = np.where(n > 0, np.nansum(a, axis=0), np.nan)
        mean = np.where(n >= max(1, min_fraction * a.shape[0]), s / np.maximum(n, 1), np.nan)
        dev = np.where(np.isfinite(a), a - mean, 0.0)
        sd = np.where(n > 1, np.sqrt((dev ** 2).sum(axis=0) / np.maximum(n - 1, 1)), np.nan)
    return mean, sd, n
