r"""Human dyads: who does the work, how much the partners push against each other, how
each person does alone and the pair coupled, and the OA model of each pair.

A dyad session (``sessions.second_participant_id``) has one individual block per person
(set 1, **without** obstacles) and the coupled block (set 2, kind ``dyad``, **with** an
obstacle midway), in which both act on one point, :math:`F = F_1 + F_2`. The samples hold
:math:`F_1` = (fhx, fhy), :math:`F_2` = (fh2x, fh2y) and the point's velocity v = (vx, vy).

Definitions (SI units), over the **reach-phase** samples of a successful coupled trial:

- Work of partner i: :math:`W_i = \sum_k (F_{i,k} \cdot v_k)\,\Delta t_k` [J], with
  :math:`\Delta t_k` the recording period (:func:`work_done`). With the plant's
  semi-implicit Euler step, :math:`v_k \Delta t_k` is exactly the point's displacement of
  that step, so :math:`W_i` is the work partner i's force did on the point. A partner who
  holds back or pulls towards another path does negative work.
- **Work share** :math:`s_i = W_i / (W_1 + W_2)` (:func:`work_shares`); the two shares of a
  trial sum to 1. :math:`W_1 + W_2` is the work of the net force, which the plant's damping
  dissipates (:math:`\int B |v|^2 dt > 0` for a reach from rest to rest), so it is positive
  for every real reach; a trial with :math:`W_1 + W_2 \le 0` has no share and is left out.
  A share above 1 means the other partner's work was negative. Per person: the mean over
  the pair's successful coupled trials (so the two means of a pair sum to 1 as well).
- **Opposing (interaction) force** per sample
  :math:`f_{opp} = \max(0, -F_1 \cdot F_2) / \max(|F_1|, |F_2|)` [N], mean over the reach
  samples (:func:`opposing_force`). For forces along one line this is
  :math:`\min(|F_1|, |F_2|)` when they point against each other and 0 when they agree,
  which is the interaction force of Groten et al. (2009) (per axis: the smaller of two
  opposed forces cancels); in the plane it is the part of the weaker force that points
  against the stronger one. It is 0 for forces at right angles or in the same direction,
  never larger than the weaker force and, unlike a division by :math:`|F_1 + F_2|`, finite
  when the two cancel exactly. ``opposing_fraction``: the same over the mean of
  :math:`(|F_1| + |F_2|)/2`, the share of the effort spent against the partner.

The pair's OA model: :func:`station.model.fit.fit_oa_params` on the pair's successful
coupled trials (the model of "a typical pair", as ``station fit --blocks dyad``), with the
bounds of the session's protocol.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from station.analysis.load import Pooled, open_readonly
from station.analysis.paths import DistancePaths, mean_paths
from station.errors import FitError, StationError
from station.model.fit import FitBounds, ObservedTrial, fit_oa_params
from station.model.fit_input import observed_trial, reach_and_dwell
from station.store.rows import Trial, view_row
from station.vocabulary import BlockKind, Phase, SampleColumn, TrialOutcome

#: The columns of :data:`dyad_roles.csv <ROLE_COLUMNS>`, one row per person.
ROLE_COLUMNS = ("pair", "participant", "individual_ip_bit_per_s", "work_share", "n_trials",
                "work_share_sd", "opposing_force_n", "work_j", "summed_work_share")


# -- the pure formulas ---------------------------------------------------------------------

def _periods(t: np.ndarray) -> np.ndarray:
    """Δt_k of each sample [s]: the step to the next sample (the last one repeats the
    previous step)."""
    t = np.asarray(t, dtype=float)
    if t.size < 2:
        return np.zeros(t.size)
    d = np.diff(t)
    return np.append(d, d[-1])


def work_done(t: np.ndarray, force: np.ndarray, velocity: np.ndarray) -> float:
    """W = Σ_k (F_k · v_k) Δt_k [J] of one partner's force (n, 2) [N] on the point moving
    at ``velocity`` (n, 2) [m/s], samples at times ``t`` (n,) [s] (module docstring)."""
    f, v = np.asarray(force, dtype=float), np.asarray(velocity, dtype=float)
    return float(np.sum(np.einsum("ij,ij->i", f, v) * _periods(t)))


def work_shares(t, f1, f2, v) -> tuple[float, float] | None:
    """(s_1, s_2) = (W_1, W_2) / (W_1 + W_2) of one trial's reach samples; None when the
    net work W_1 + W_2 is not positive (module docstring)."""
    w1, w2 = work_done(t, f1, v), work_done(t, f2, v)
    total = w1 + w2
    if not total > 0:
        return None
    return w1 / total, w2 / total


def opposing_force(f1, f2) -> np.ndarray:
    """f_opp = max(0, -F_1·F_2) / max(|F_1|, |F_2|) [N] per sample (module docstring);
    0 where both forces are zero."""
    a, b = np.asarray(f1, dtype=float), np.asarray(f2, dtype=float)
    against = np.maximum(0.0, -np.einsum("ij,ij->i", a, b))
    big = np.maximum(np.hypot(a[:, 0], a[:, 1]), np.hypot(b[:, 0], b[:, 1]))
    return np.divide(against, big, out=np.zeros_like(against), where=big > 0)


@dataclass(frozen=True)
class TrialRoles:
    """Work and interaction of one successful coupled trial (reach phase)."""

    trial_key: tuple
    work_j: tuple[float, float]
    shares: tuple[float, float] | None
    opposing_force_n: float
    opposing_fraction: float


def trial_roles(key, t, f1, f2, v) -> TrialRoles:
    """:class:`TrialRoles` of one trial's reach samples (arrays as in :func:`work_done`)."""
    opp = opposing_force(f1, f2)
    effort = 0.5 * (np.hypot(*np.asarray(f1, float).T) + np.hypot(*np.asarray(f2, float).T))
    mean_opp = float(opp.mean()) if opp.size else math.nan
    frac = float(opp.mean() / effort.mean()) if opp.size and effort.mean() > 0 else math.nan
    return TrialRoles(key, (work_done(t, f1, v), work_done(t, f2, v)),
                      work_shares(t, f1, f2, v), mean_opp, frac)


# -- the pairs -----------------------------------------------------------------------------

@dataclass
class PairResult:
    """Everything the report shows about one pair (one dyad session)."""

    pair: str
    session_key: tuple
    people: tuple[str, str]
    ip_alone: tuple[float | None, float | None]
    ip_coupled: float | None
    n_coupled_success: int
    collisions_alone: tuple[tuple[int, int], tuple[int, int]]
    collisions_coupled: tuple[int, int]
    trials: list[TrialRoles] = field(default_factory=list)
    fit: dict | None = None  # {"params", "rmse_m", "n_trials", "fit_seconds", "not_pinned_down"}
    fit_error: str = ""
    paths: list[DistancePaths] = field(default_factory=list)

    def shares(self) -> list[tuple[float, float]]:
        return [tr.shares for tr in self.trials if tr.shares is not None]

    def mean_shares(self) -> tuple[float, float] | None:
        s = self.shares()
        if not s:
            return None
        a = np.asarray(s)
        return float(a[:, 0].mean()), float(a[:, 1].mean())

    def summed_work(self) -> tuple[float, float] | None:
        """(W_1, W_2) [J] summed over the trials that have a share (net work > 0)."""
        w = [tr.work_j for tr in self.trials if tr.shares is not None]
        if not w:
            return None
        a = np.asarray(w)
        return float(a[:, 0].sum()), float(a[:, 1].sum())

    def share_sd(self) -> float:
        s = self.shares()
        return float(np.std([x[0] for x in s], ddof=1)) if len(s) > 1 else math.nan

    def opposing_force_n(self) -> float:
        v = [tr.opposing_force_n for tr in self.trials if math.isfinite(tr.opposing_force_n)]
        return float(np.mean(v)) if v else math.nan

    def opposing_fraction(self) -> float:
        v = [tr.opposing_fraction for tr in self.trials if math.isfinite(tr.opposing_fraction)]
        return float(np.mean(v)) if v else math.nan


def dyad_sessions(pooled: Pooled) -> list[dict]:
    """The pooled sessions of two participants, in order."""
    return [s for s in pooled.sessions if s.get("second_participant") is not None]


#: (unit, kind) -> (k collisions, n counted trials), as ``metrics.collision_counts``
CollisionCounts = Mapping[tuple[str, str], tuple[int, int]]


def _kn(counts: CollisionCounts, unit: str, kind: str) -> tuple[int, int]:
    return counts.get((unit, kind), (0, 0))


def _ip(ip_rows: Sequence[Mapping], unit: str, kind: str) -> float | None:
    for r in ip_rows:
        if r["unit"] == unit and r["kind"] == kind and r["n_trials"] > 0:
            return float(r["ip_bit_per_s"])
    return None


def _reach_arrays(rows: list[tuple]):
    """t, F_1, F_2, v of the reach-phase samples (rows as ``Store.samples_of``)."""
    reach = [r for r in rows if r[SampleColumn.PHASE] == Phase.REACH]
    if len(reach) < 2 or reach[0][SampleColumn.FH2X] is None:
        return None
    a = np.array([(r[SampleColumn.T], r[SampleColumn.FHX], r[SampleColumn.FHY],
                   r[SampleColumn.FH2X], r[SampleColumn.FH2Y], r[SampleColumn.VX],
                   r[SampleColumn.VY]) for r in reach], dtype=float)
    return a[:, 0], a[:, 1:3], a[:, 3:5], a[:, 5:7]


def _pair(r: Sequence[float]) -> tuple[float, float]:
    low, high = r  # a protocol range is [low, high]
    return low, high


def _fit_settings(session: Mapping):
    """(bounds, max_evaluations, point radius, onset speed) from the session's protocol."""
    from station.protocol.load import parse_protocol

    p = parse_protocol(tomllib.loads(session["protocol_text"]))
    f = p.fit
    bounds = FitBounds(stiffness_range_s2=_pair(f.stiffness_range_s2),
                       damping_range_s=_pair(f.damping_range_s),
                       lam_range=_pair(f.lam_range), beta_range=_pair(f.beta_range))
    return bounds, f.max_evaluations, p.task.point_radius_m, p.timing.onset_speed_m_per_s


def analyse_pairs(pooled: Pooled, ip_rows: Sequence[Mapping], counts: CollisionCounts,
                  progress: Callable[[str], None] = lambda _: None,
                  fit_pairs: bool = True) -> list[PairResult]:
    """One :class:`PairResult` per dyad session: IP and collisions alone and coupled, the
    roles of every successful coupled trial, the pair's OA fit and mean paths (reads the
    samples of the successful coupled trials; ``fit_pairs`` False leaves the fit out)."""
    out = []
    sessions = dyad_sessions(pooled)
    for i, s in enumerate(sessions):
        pair, a, b = s["unit"], s["participant"], s["second_participant"]
        coupled = [t for t in pooled.trials if t["session_key"] == s["key"]
                   and t["kind"] == BlockKind.DYAD]
        ok = [t for t in coupled if t["outcome"] == TrialOutcome.SUCCESS]
        pr = PairResult(pair=pair, session_key=s["key"], people=(a, b),
                        ip_alone=(_ip(ip_rows, a, BlockKind.INDIVIDUAL),
                                  _ip(ip_rows, b, BlockKind.INDIVIDUAL)),
                        ip_coupled=_ip(ip_rows, pair, BlockKind.DYAD),
                        n_coupled_success=len(ok),
                        collisions_alone=(_kn(counts, a, BlockKind.INDIVIDUAL),
                                          _kn(counts, b, BlockKind.INDIVIDUAL)),
                        collisions_coupled=_kn(counts, pair, BlockKind.DYAD))
        progress(f"dyad {i + 1}/{len(sessions)} ({pair}): reading {len(ok)} successful "
                 "coupled trials")
        positions: dict[tuple, np.ndarray] = {}
        observed: list[ObservedTrial] = []
        with open_readonly(pooled.sources[s["source"]].path) as store:
            for t in ok:
                rows = store.samples_of(t["id"])
                arrays = _reach_arrays(rows)
                if arrays is not None:
                    pr.trials.append(trial_roles(t["key"], *arrays))
                txy = reach_and_dwell(rows)
                positions[t["key"]] = txy
                if t["has_obstacle"]:
                    o = observed_trial(view_row(Trial, t), txy)
                    if o is not None:
                        observed.append(o)
        fits = {}
        if fit_pairs:
            pr.fit, pr.fit_error = _fit_pair(s, observed, progress, pair)
            if pr.fit is not None:
                fits[s["key"]] = {"params": pr.fit["params"], "unit": pair}
        with_obstacle = [t for t in ok if t["has_obstacle"]]
        pr.paths = mean_paths(with_obstacle, positions, fits)
        out.append(pr)
    return out


def _fit_pair(session, observed, progress, pair) -> tuple[dict | None, str]:
    if not observed:
        return None, "no successful coupled trials with an obstacle"
    progress(f"fitting the OA model to {pair}'s {len(observed)} coupled trials")
    try:
        bounds, max_eval, radius, onset = _fit_settings(session)
        res = fit_oa_params(observed, bounds=bounds, max_evaluations=max_eval,
                            point_radius_m=radius, onset_speed_m_per_s=onset)
    except (FitError, StationError) as err:
        return None, str(err)
    loose = [n for n, e in res.estimates.items() if not e.pinned_down]
    return {"params": res.params.to_dict(), "rmse_m": res.rmse_m, "n_trials": res.n_trials,
            "fit_seconds": res.fit_seconds, "not_pinned_down": loose}, ""


# -- tables ----------------------------------------------------------------------------------

def role_rows(pairs: Sequence[PairResult]) -> list[dict]:
    """``dyad_roles.csv``: one row per person (:data:`ROLE_COLUMNS`); the two work shares
    of a pair sum to 1 (empty when the pair has no successful coupled trial with a share).
    ``work_share`` is the mean of the per-trial shares; ``work_j`` the person's work summed
    over those trials and ``summed_work_share`` = W_i / (W_1 + W_2) of the sums, which
    check (f) uses (a trial with little net work cannot swing it)."""
    rows = []
    for p in pairs:
        shares = p.mean_shares()
        n = len(p.shares())
        sd = p.share_sd()
        work = p.summed_work()
        for j, person in enumerate(p.people):
            rows.append({"pair": p.pair, "participant": person,
                         "individual_ip_bit_per_s": p.ip_alone[j],
                         "work_share": None if shares is None else shares[j],
                         "n_trials": n, "work_share_sd": sd,
                         "opposing_force_n": p.opposing_force_n(),
                         "work_j": None if work is None else work[j],
                         "summed_work_share": None if work is None else work[j] / sum(work)})
    return rows


def pair_rows(pairs: Sequence[PairResult]) -> list[dict]:
    """``dyad_pairs.csv``: per pair, IP and collisions of each person alone (set 1, no
    obstacles) and of the pair coupled (set 2, with obstacles), the interaction force and
    the pair's OA fit."""
    rows = []
    for p in pairs:
        (ka, na), (kb, nb) = p.collisions_alone
        kc, nc = p.collisions_coupled
        fit = p.fit or {}
        rows.append({
            "pair": p.pair, "participant_a": p.people[0], "participant_b": p.people[1],
            "ip_alone_a_bit_per_s": p.ip_alone[0], "ip_alone_b_bit_per_s": p.ip_alone[1],
            "ip_coupled_bit_per_s": p.ip_coupled,
            "collisions_alone_a": f"{ka}/{na}", "collisions_alone_b": f"{kb}/{nb}",
            "collisions_coupled": f"{kc}/{nc}", "coupled_successes": p.n_coupled_success,
            "opposing_force_n": p.opposing_force_n(),
            "opposing_fraction": p.opposing_fraction(),
            "fit_n_trials": fit.get("n_trials"),
            "fit_rmse_mm": None if not fit else 1000 * fit["rmse_m"],
            "fit_not_pinned_down": ", ".join(fit.get("not_pinned_down", [])) if fit
            else p.fit_error})
    return rows


def trial_rows(pairs: Sequence[PairResult]) -> list[dict]:
    """``dyad_trials.csv``: per successful coupled trial, each partner's work, the shares
    and the opposing force."""
    rows = []
    for p in pairs:
        for tr in p.trials:
            rows.append({"pair": p.pair, "trial_id": tr.trial_key[1],
                         "work_a_j": tr.work_j[0], "work_b_j": tr.work_j[1],
                         "work_share_a": None if tr.shares is None else tr.shares[0],
                         "work_share_b": None if tr.shares is None else tr.shares[1],
                         "opposing_force_n": tr.opposing_force_n,
                         "opposing_fraction": tr.opposing_fraction})
    return rows
