"""The sections of ``report.html``, in order, built from :class:`Results` (escaped HTML)."""

from __future__ import annotations

import datetime as _dt
import json
from collections.abc import Mapping, Sequence
from pathlib import Path

from station.analysis import html as h
from station.analysis.labels import one_line
from station.analysis.metrics import kind_order
from station.analysis.quality import short_station
from station.analysis.results import Results
from station.model.fit import BOOTSTRAP_REPLICATES, PERSON_LEVEL_FACTOR
from station.vocabulary import TLX_ABBREVIATIONS, TLX_SCALES

DEFINITIONS = (
    "Definitions. ID = log2(D/W + 1) [bit] (Shannon); MT [s] = target onset to the start of "
    "the successful dwell (station.model.fitts; the reaction time included); RT [s] = target "
    "onset to movement onset; MT from movement onset = MT - RT (the robot partner has no "
    "reaction time, so every IP result is shown for both definitions); IP = ID/MT [bit/s] "
    "per successful trial, "
    "averaged per participant and block type; the spread is the SD over participants (n - 1). "
    "Collisions k/n: k collision trials of the n trials that ended in success, collision or "
    "timeout (aborted trials are repeated and not counted). NASA-TLX: weight w_i = times scale "
    "i was chosen in the 15 pairwise comparisons; weighted = sum(w_i r_i)/15, raw = mean of "
    "the six ratings (0..100; performance 0 = good, not reversed)."
)


def people_text(pooled) -> str:
    """'4 participants' or, with dyad sessions, '4 participants in 2 pairs' (people, not
    analysis units; a one-person session beside the pairs is counted too)."""
    n, pairs = h.count(len(pooled.people), "participant"), len(pooled.pairs)
    if not pairs:
        return n
    alone = len(pooled.sessions) - sum(1 for s in pooled.sessions
                                       if s.get("second_participant") is not None)
    return f"{n} in {h.count(pairs, 'pair')}" + (
        f" and {h.count(alone, 'one-person session')}" if alone else "")


def _label(r: Results, kind: str) -> str:
    """The block kind's one-line label, with the coefficients K_l its blocks stored."""
    return one_line(r.kind_labels[kind])


def sections(r: Results, figs: Mapping[str, Path], dbs: Sequence[Path],
             notes: Mapping[str, str], tables: Mapping[str, str]) -> list[str]:
    return [*_intro(r, dbs), *_left_out(r), *_missing(r), *_checks(r), *_ip(r, figs, notes, tables),
            *_collisions(r, figs, notes, tables), *_tlx(r, figs, notes, tables),
            *_regression(r, figs, notes, tables), *_paths(r, figs, notes),
            *_dyads(r, figs, notes, tables), *_fits_quality(r, tables), *_recovery(r, tables)]


def _intro(r: Results, dbs: Sequence[Path]) -> list[str]:
    now = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    src = [{"database": str(s.path), "station": short_station(s.station_id),
            "sessions used": s.sessions, "sessions already taken from another file": s.duplicates}
           for s in r.pooled.sources]
    syn = r.synthetic_label
    n = h.count
    parts = [h.para(f"Generated {now} from {n(len(dbs), 'database file')}, opened read-only. "
                    f"{people_text(r.pooled)}, "
                    f"{n(len(r.pooled.sessions), 'session')}, {n(len(r.pooled.trials), 'trial')}."),
             h.table(src, "Databases pooled")]
    if syn:
        parts.append(h.para(f"{syn}: these results come from station simulate's virtual "
                            "participants, not from people; they test the pipeline, they are "
                            "not evidence about human-robot collaboration."))
    return parts + [h.para(DEFINITIONS)]


def _left_out(r: Results) -> list[str]:
    """The sessions the selection left out and why (station.analysis.selection)."""
    p = r.pooled
    back = (f" Included on request (--include): {', '.join(p.included)}." if p.included else "")
    if not p.left_out:
        return [h.heading("Sessions left out"),
                h.para("None: every session in the databases is used." + back)]
    return [h.heading("Sessions left out"),
            h.para(f"{h.count(len(p.left_out), 'session')} left out: the results use completed "
                   "study sessions that are not excluded; station report --include "
                   "(e.g. --include aborted,pilot) brings the others back." + back),
            h.table(p.left_out, "Sessions left out (sessions_left_out.csv)")]


def _missing(r: Results) -> list[str]:
    if not r.notes:
        return [h.heading("What is missing"),
                h.para("Nothing: every session is completed and every NASA-TLX is present.")]
    return [h.heading("What is missing"), h.bullets(r.notes, "notes")]


def _checks(r: Results) -> list[str]:
    return [h.heading("The paper's directional findings, checked on this data"),
            h.checks(r.checks),
            h.para("Each claim is a one-sided test with the participant (for (f) and (g) the "
                   "pair) as the unit, since the trials of one person are repeated measures, "
                   "not independent replications: (a) and (a_mo) the paired t-test of the "
                   "per-participant mean IP with each robot block type against the individual "
                   "block (MT from target onset, and from movement onset); (b) the exact sign "
                   "test over participants of the collision rate with each robot block type "
                   "against alone; (c) the exact sign test over participants of the collision "
                   "rate at the nearest obstacle distance against each other distance; (d) "
                   "whether at least one participant's weighted TLX rose and one's fell "
                   "beyond the spread among their robot-block forms (OLS, Holm over the "
                   "participants); (e) Welch's t-test of the individual block's weighted TLX, "
                   "rose vs fell group; (f) the exact sign test over pairs of the better "
                   "partner's share of the pair's summed coupled work against 1/2, with the "
                   "ratio of all pairs' summed work as the estimate; (g) is (c) on the coupled "
                   "dyad set. 'In every' claims hold only when every part does "
                   "(intersection-union; the estimate, interval, p and n are those of the "
                   "part with the largest p). A claim holds when p < 0.05; otherwise it is "
                   "'not shown', with the direction of the data in words. Each check is one of "
                   "the paper's claims decided on its own; the Holm-adjusted p over the checks "
                   "is given beside it (checks.csv p_holm). Intervals are two-sided 95 %. "
                   "Enough data: at least 2 participants per compared block type (a, d; per "
                   "group in e), 2 pairs (f) and 5 collisions (b, c, g); with fewer it is "
                   "'cannot be checked (n = ...)'. The tests and why: docs/analysis.md.")]


def _pivot(r: Results, rows, row_key: str, col_key: str, cell) -> list[dict]:
    cols = kind_order(x[col_key] for x in rows)
    out: dict[str, dict] = {}
    for x in rows:
        out.setdefault(x[row_key], {row_key: x[row_key]})[_label(r, x[col_key])] = cell(x)
    return [{row_key: v[row_key], **{_label(r, c): v.get(_label(r, c), "-") for c in cols}}
            for v in out.values()]


def _ip(r, figs, notes, tables) -> list[str]:
    summary = [{"block type": _label(r, x["kind"]),
                "mean IP, MT from target onset [bit/s]": x["ip_mean_bit_per_s"],
                "SD [bit/s]": x["ip_sd_bit_per_s"],
                "mean IP, MT from movement onset [bit/s]": x["ip_movement_onset_bit_per_s"],
                "SD (movement onset) [bit/s]": x["ip_movement_onset_sd_bit_per_s"],
                "mean RT [s]": x["reaction_time_s"], "n participants": x["n_units"],
                "n trials": x["n_trials"]} for x in r.ip_summary]
    per = _pivot(r, [dict(x, participant=x["unit"]) for x in r.ip_rows], "participant", "kind",
                 lambda x: f"{x['ip_bit_per_s']:.3f} / {x['ip_movement_onset_bit_per_s']:.3f} "
                           f"({x['n_trials']})")
    return [h.heading("1. Fitts' index of performance"),
            h.figure(figs["ip"], "IP per block type: bars mean ± SD over participants, lines "
                     f"one per participant. {notes['ip']}"),
            h.table(summary, "IP per block type", tables["ip_summary"]),
            h.table(per, "IP per participant [bit/s]: MT from target onset / from movement "
                    "onset (n successful trials)", tables["ip"])]


def _collisions(r, figs, notes, tables) -> list[str]:
    layout = [dict(x, block=_label(r, x["block"])) for x in r.collision_layout]
    dist = [{"block type": _label(r, x["kind"]), "obstacle distance [cm]": 100 * x["obstacle_distance_m"],
             "collisions": x["collisions"], "trials": x["trials"]} for x in r.collisions_by_distance]
    return [h.heading("2. Collisions"),
            h.table(layout, "Collisions per participant and block (k/n; the paper's Table 1)",
                    tables["collisions"]),
            h.table(dist, "Collisions by obstacle distance o = D/2", tables["collisions_by_distance"],
                    digits=1),
            h.figure(figs["collisions"], f"Collisions by obstacle distance. {notes['collisions']}")]


def _tlx(r, figs, notes, tables) -> list[str]:
    measures = [*TLX_SCALES, "weighted", "raw"]
    names = {**{s: f"{TLX_ABBREVIATIONS[s]} ({s})" for s in TLX_SCALES},
             "weighted": "total (weighted)", "raw": "raw TLX"}
    cell = {(x["kind"], x["measure"]): x for x in r.tlx_summary}
    kinds = kind_order(x["kind"] for x in r.tlx_summary)
    summary = [{"measure": names[m], **{_label(r, k): _msd(cell[(k, m)]) for k in kinds}}
               for m in measures]
    forms = [{"rater": x["rater"], "block type": _label(r, x["kind"]),
              **{TLX_ABBREVIATIONS[s]: x[s] for s in TLX_SCALES},
              "weights (MD..FR)": "-" if x["w_mental"] is None else
              " ".join(str(x[f"w_{s}"]) for s in TLX_SCALES),
              "raw": x["raw"], "weighted (recomputed)": x["weighted"],
              "weighted (stored)": x["weighted_stored"], "mismatch": x["mismatch"]}
             for x in r.tlx_rows]
    n_bad = sum(1 for x in r.tlx_rows if x["mismatch"])
    return [h.heading("3. NASA-TLX"),
            h.figure(figs["tlx"], f"NASA-TLX per scale and block type with the weighted total "
                     f"and the raw TLX beside it. {notes['tlx']}"),
            h.table(summary, "NASA-TLX per block type: mean ± SD (n forms)", tables["tlx_summary"]),
            h.figure(figs["tlx_units"], f"Weighted NASA-TLX per participant. {notes['tlx_units']}"),
            h.para(f"Stored scores checked against sum(w r)/15 and the mean recomputed from the "
                   f"stored ratings and pair choices: {n_bad} of {len(r.tlx_rows)} forms differ."),
            h.table(forms, "NASA-TLX per form", tables["tlx"], highlight="mismatch", digits=2)]


def _msd(x: Mapping) -> str:
    if x["n"] == 0:
        return "-"
    sd = "-" if x["sd"] != x["sd"] else f"{x['sd']:.1f}"
    return f"{x['mean']:.1f} ± {sd} ({x['n']})"


def _regression(r, figs, notes, tables) -> list[str]:
    rows = [{"block type": _label(r, x["kind"]), "slope b [s/bit]": x["slope_s_per_bit"],
             "intercept a [s]": x["intercept_s"], "r²": x["r2"], "n trials": x["n_trials"],
             "slope b, MT from movement onset [s/bit]": x["slope_movement_onset_s_per_bit"],
             "intercept a, movement onset [s]": x["intercept_movement_onset_s"],
             "r², movement onset": x["r2_movement_onset"]}
            for x in r.regressions]
    return [h.heading("4. Fitts regression MT = a + b ID"),
            h.table(rows, "Least-squares fit per block type (successful trials)",
                    tables["regression"]),
            h.figure(figs["fitts"], "MT against ID with the fitted lines (points spread by a few "
                     "hundredths of a bit in ID so that the block types stay visible). "
                     f"{notes['fitts']}")]


def _paths(r, figs, notes) -> list[str]:
    mirrored = sum(p.n_mirrored for p in r.paths)
    total = sum(p.n_trials for p in r.paths)
    return [h.heading("5. Movement paths"),
            h.figure(figs["paths"], "Mean paths per target distance D of the participants' "
                     "successful individual trials with an obstacle (reach and dwell, resampled on the progress "
                     "along the start-target axis; thin: each participant's mean, thick: mean "
                     "over participants) and of each session's fitted OA model (dashed). "
                     f"Right-passing paths are mirrored onto the left side before averaging "
                     f"({mirrored} of {total} human trials mirrored; model paths mirrored when "
                     "the fitted side is right), so the lateral axis reads 'towards the side "
                     f"passed'. Equal axis scaling; circles: the target widths. {notes['paths']}")]


DYAD_DEFINITIONS = (
    "Work of partner i over the reach phase of a successful coupled trial: W_i = sum_k "
    "(F_i,k . v_k) dt_k [J], F_1 = (fhx, fhy), F_2 = (fh2x, fh2y), v = (vx, vy); work share "
    "s_i = W_i / (W_1 + W_2) (the two sum to 1; above 1 when the partner's work was "
    "negative, i.e. the partner held back or pulled elsewhere), mean over the pair's "
    "successful coupled trials. Opposing force per sample max(0, -F_1 . F_2) / max(|F_1|, "
    "|F_2|) [N] (for opposed forces along one line the smaller of the two: the force that "
    "cancels), mean over the reach; as a fraction of the mean effort (|F_1| + |F_2|)/2.")


def _dyads(r, figs, notes, tables) -> list[str]:
    """Human dyads: each person alone and the pair coupled, roles, the pair's paths."""
    if not r.pairs:
        # the figure still renders, saying what is missing (like every figure of the report)
        return [h.heading("Human dyads"),
                h.para("No dyad sessions (two participants coupled to one point) in the data: "
                       "no roles or pair models, and checks (f) and (g) cannot be checked."),
                h.figure(figs["dyad_paths"], f"Mean paths of the coupled dyads. "
                         f"{notes['dyad_paths']}")]
    return [h.heading("Human dyads"),
            h.para("Caveat: set 1 (each person alone) has no obstacles and set 2 (the pair "
                   "coupled) has one midway to every target, so the IP and collisions alone "
                   "and coupled compare two different tasks, not only being alone or "
                   "together."),
            h.table(r.dyad_pairs, "Per pair: IP [bit/s] and collisions k/n of each person "
                    "alone (set 1, no obstacles) and of the pair coupled (set 2, with "
                    "obstacles), the opposing force and the pair's OA fit", tables["dyad_pairs"],
                    digits=3),
            h.para(DYAD_DEFINITIONS),
            h.table(r.dyad_roles, "Roles: each person's individual IP and mean work share in "
                    "the coupled set (n successful coupled trials)", tables["dyad_roles"],
                    digits=3),
            h.figure(figs["dyad_paths"], "Mean paths per target distance of each pair's "
                     "successful coupled trials (reach and dwell, resampled on the progress "
                     "along the start-target axis, right-passing paths mirrored) and of the OA "
                     "model fitted to that pair's coupled trials (dashed; the model of 'a "
                     f"typical pair', as station fit --blocks dyad). {notes['dyad_paths']}")]


def _recovery(r, tables) -> list[str]:
    if not r.recovery:
        return []
    worst: dict[str, float] = {}
    for x in r.recovery:
        e = x["relative_error_pct"]
        if x["quantity"].startswith(("K@", "lambda@", "beta@")) and e == e:
            worst[x["quantity"]] = max(worst.get(x["quantity"], 0.0), abs(e))
    summary = [{"quantity": q, "largest |fitted - true| / true over participants [%]": v}
               for q, v in worst.items()]
    parts = [h.heading("7. Parameter recovery (synthetic data)"),
             h.para("Each simulated participant's stored fit against the generator's true "
                    "parameters (table synthetic_truth). The generator is the simulated "
                    "person (an impedance around an OA plan with noise and corrections), not "
                    "the OA model itself. 'covered': the stored fit's 95 % interval (value "
                    f"± 1.96 SE; SE = {PERSON_LEVEL_FACTOR:g} × the SD of "
                    f"{BOOTSTRAP_REPLICATES} trial-bootstrap refits, or the cluster-robust "
                    "sandwich SE for a fit stored without the bootstrap, fits.detail "
                    "uncertainty.method; docs/fit.md) contains the true value. 'pinned down': "
                    "that interval is narrower than the value."),
             h.table(summary, "Largest relative error per quantity", digits=2),
             h.table(r.recovery, "Fitted vs true per participant and quantity (SI units)",
                     tables["recovery"], digits=4)]
    if r.held_out:
        parts.append(h.table(r.held_out, "Held-out prediction: trajectory RMSE [mm] of the "
                             "model refitted without the held-out fold vs the true parameters "
                             "on the same trials (folds over the individual block's successful "
                             "trials; pooled by trial)", tables["held_out"], digits=3))
    return parts


#: the columns of robot_models.csv the HTML table shows (the CSV has them all)
_ROBOT_MODEL_SHOWN = ("unit", "session_id", "block_ordinal", "kind", "driven_by", "fit_id",
                      "model_file", "model_path", "model_sha256", "model_unit",
                      "robot_model_side", "model_side", "participant_side", "robot_side",
                      "collisions")


def _robot_models(r, tables) -> list[str]:
    """What drove the robot in each robot block (station.analysis.provenance): one row per
    block, and the parameters of each robot_model file as it ran (per side)."""
    if not r.robot_models:
        return []
    from_file = [x for x in r.robot_models if x["driven_by"] == "robot_model file"]
    text = (f"{h.count(len(r.robot_models), 'robot block')}: "
            f"{len(r.robot_models) - len(from_file)} driven by the participant's own fit (its "
            f"parameters in the fits table), {len(from_file)} by a protocol's robot_model file "
            "(path and SHA-256 as stored when the session was created; robot_model_side "
            "'participant': the file's model mirrored to the side of the participant's own "
            "fit, 'model': the file's side).")
    runs: dict[tuple, dict] = {}
    for x in from_file:
        params = json.loads(x["robot_params"])
        runs.setdefault((x["model_sha256"], x["robot_side"]), {
            "model_file": x["model_file"], "model_sha256": x["model_sha256"][:12],
            "model_unit": x["model_unit"], "robot blocks": 0, **params})["robot blocks"] += 1
    parts = [h.para(text),
             h.table(r.robot_models, "What drove the robot in each robot block",
                     tables["robot_models"], columns=_ROBOT_MODEL_SHOWN)]
    if runs:
        parts.append(h.table(list(runs.values()), "The robot_model files' parameters as the "
                             "robot ran them (SI units; side after robot_model_side; SHA-256: "
                             "first 12 hex digits)", tables["robot_models"], digits=4))
    return parts


def _fits_quality(r, tables) -> list[str]:
    return [h.heading("6. Model fits and data quality"),
            h.table(r.fits, "OA model fit of each session (parameters in SI units as stored, "
                    "RMSE of the fitted trajectories in mm; drove_robot_blocks: the robot "
                    "blocks it drove)", tables["fits"], digits=4),
            *_robot_models(r, tables),
            h.table(r.quality, "Data quality per session", tables["quality"], digits=2)]
