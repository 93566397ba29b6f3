"""The report's figures (matplotlib, Agg; no pyplot global state): PNG files.

Every figure carries a footer naming the data that went in (``note``: units, sessions,
trials) and, for synthetic data, a "SYNTHETIC DATA" watermark and subtitle. A figure whose
data is missing still renders, saying what is missing, so the report stays complete.
The block kinds are named by ``labels`` (:func:`station.analysis.labels.kind_labels`: the
coefficients K_l stored with the blocks); without it, by their plain names.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from station.analysis.labels import kind_labels, one_line
from station.analysis.metrics import kind_order
from station.analysis.paths import GRID, DistancePaths
from station.vocabulary import TLX_ABBREVIATIONS, TLX_SCALES

LEGEND_OUTSIDE = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "fontsize": 7,
                  "borderaxespad": 0.0}
KIND_COLOR = {"individual": "#555555", "robot_follower": "#1f77b4", "robot_equal": "#2ca02c",
              "robot_leader": "#d62728", "dyad": "#9467bd"}
DPI = 110


def _labels(labels: Mapping[str, str] | None) -> Mapping[str, str]:
    """``labels``, or the kinds' plain names when the caller knows no coefficients."""
    return kind_labels(()) if labels is None else labels


def _new(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _finish(fig: Figure, path: Path, title: str, note: str, synthetic: str) -> Path:
    """Title, data footer, synthetic watermark; save as PNG."""
    fig.suptitle(title + (f"\n{synthetic}" if synthetic else ""), fontsize=12,
                 color="black" if not synthetic else "#a00000")
    fig.text(0.01, 0.01, note, fontsize=8, ha="left", va="bottom", color="#333333", wrap=True)
    if synthetic:
        fig.text(0.5, 0.5, "SYNTHETIC DATA", fontsize=54, color="#d00000", alpha=0.10,
                 rotation=25, ha="center", va="center", zorder=0)
    fig.savefig(path, format="png")
    return path


def _empty(ax, message: str) -> None:
    ax.text(0.5, 0.5, message, ha="center", va="center", transform=ax.transAxes, fontsize=11,
            wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


def ip_figure(rows: Sequence[Mapping], summary: Sequence[Mapping], path: Path, note: str,
              synthetic: str = "", *, labels: Mapping[str, str] | None = None) -> Path:
    """Two panels, MT from target onset (left) and from movement onset (right): bars mean
    IP per block kind (SD error bars, n); lines: each unit's mean IP."""
    label = _labels(labels)
    fig = _new(13.0, 5.2)
    panels = (("ip_bit_per_s", "ip_mean_bit_per_s", "ip_sd_bit_per_s",
               "MT from target onset (reaction time included)"),
              ("ip_movement_onset_bit_per_s", "ip_movement_onset_bit_per_s",
               "ip_movement_onset_sd_bit_per_s", "MT from movement onset (reaction time removed)"))
    kinds = [r["kind"] for r in summary]
    axes = [fig.add_axes((0.06, 0.2, 0.34, 0.6)), fig.add_axes((0.46, 0.2, 0.34, 0.6))]
    top = 0.0
    for ax, (col, mean_col, sd_col, title) in zip(axes, panels):
        ax.set_title(title, fontsize=9)
        if not kinds:
            _empty(ax, "no successful trials: IP cannot be computed")
            continue
        x = np.arange(len(kinds))
        means = [r[mean_col] for r in summary]
        sds = [0.0 if math.isnan(r[sd_col]) else r[sd_col] for r in summary]
        ax.bar(x, means, yerr=sds, capsize=5, color=[KIND_COLOR[k] for k in kinds], alpha=0.45,
               edgecolor="black", label="mean over participants ± SD")
        units = list(dict.fromkeys(r["unit"] for r in rows))
        for j, u in enumerate(units):
            pts = {r["kind"]: r[col] for r in rows if r["unit"] == u}
            xs = [i for i, k in enumerate(kinds) if k in pts]
            many = f"one line per participant ({len(units)})" if j == 0 else None
            ax.plot(xs, [pts[kinds[i]] for i in xs], "-o", lw=1, ms=4, alpha=0.8,
                    label=u if len(units) <= 10 else many)
        for i, r in enumerate(summary):
            ax.text(i, 0.02, f"n = {r['n_units']}\n({r['n_trials']} trials)", ha="center",
                    va="bottom", fontsize=8, transform=ax.get_xaxis_transform())
        ax.set_xticks(x, [label[k] for k in kinds])
        ax.set_ylabel("index of performance IP = ID / MT [bit/s]")
        ax.grid(axis="y", alpha=0.3)
        finite = [m + s for m, s in zip(means, sds) if m == m]
        top = max([top, *finite, *[r[col] for r in rows if r[col] == r[col]]])
    if kinds:
        for ax in axes:
            ax.set_ylim(0, top * 1.08 if top > 0 else 1.0)
        axes[1].legend(**LEGEND_OUTSIDE)
    return _finish(fig, path, "Fitts' index of performance per block type (successful trials), "
                   "two MT definitions", note, synthetic)


def collisions_figure(by_distance: Sequence[Mapping], path: Path, note: str,
                      synthetic: str = "", *, labels: Mapping[str, str] | None = None) -> Path:
    """Grouped bars: collisions per obstacle distance [cm] and block kind (labels k/n)."""
    label = _labels(labels)
    fig = _new(8.0, 4.8)
    ax = fig.add_axes((0.1, 0.17, 0.86, 0.65))
    dists = sorted({r["obstacle_distance_m"] for r in by_distance})
    kinds = kind_order(r["kind"] for r in by_distance)
    if not dists:
        _empty(ax, "no trials with an obstacle")
    else:
        width = 0.8 / len(kinds)
        cell = {(r["kind"], r["obstacle_distance_m"]): r for r in by_distance}
        for j, kind in enumerate(kinds):
            xs = np.arange(len(dists)) + (j - (len(kinds) - 1) / 2) * width
            rs = [cell.get((kind, d)) for d in dists]
            ks = [0 if r is None else r["collisions"] for r in rs]
            ax.bar(xs, ks, width * 0.95, color=KIND_COLOR[kind],
                   label=one_line(label[kind]))
            for xi, r, k in zip(xs, rs, ks):
                if r is not None:
                    ax.text(xi, k, f"{k}/{r['trials']}", ha="center", va="bottom", fontsize=7)
        ax.set_xticks(np.arange(len(dists)), [f"{100 * d:.1f} cm" for d in dists])
        ax.set_xlabel("obstacle distance from the start o = D/2 [cm]")
        ax.set_ylabel("collisions [count]")
        top = max((r["collisions"] for r in by_distance), default=0)
        ax.set_ylim(0, max(1.0, top * 1.25))
        ax.legend(fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    return _finish(fig, path, "Collisions by obstacle distance and block type (k/n per bar)",
                   note, synthetic)


def tlx_figure(summary: Sequence[Mapping], path: Path, note: str, synthetic: str = "", *,
               labels: Mapping[str, str] | None = None) -> Path:
    """Grouped bars per scale (MD PD TD PE EF FR), the weighted total and the raw TLX."""
    label = _labels(labels)
    fig = _new(10.0, 5.4)
    ax = fig.add_axes((0.07, 0.15, 0.9, 0.6))
    kinds = kind_order(r["kind"] for r in summary)
    measures = (*TLX_SCALES, "weighted", "raw")
    measure_labels = ([TLX_ABBREVIATIONS[m] for m in TLX_SCALES]
                      + ["total\n(weighted)", "raw TLX\n(mean of 6)"])
    if not kinds:
        _empty(ax, "no NASA-TLX forms in the data")
    else:
        cell = {(r["kind"], r["measure"]): r for r in summary}
        width = 0.8 / len(kinds)
        for j, kind in enumerate(kinds):
            xs = np.arange(len(measures)) + (j - (len(kinds) - 1) / 2) * width
            ms = [cell[(kind, m)]["mean"] for m in measures]
            sd = [cell[(kind, m)]["sd"] for m in measures]
            n = cell[(kind, "mental")]["n"]
            ax.bar(xs, np.nan_to_num(ms), width * 0.95, yerr=np.nan_to_num(sd), capsize=2,
                   color=KIND_COLOR[kind], label=f"{one_line(label[kind])} (n = {n})")
        ax.axvline(len(TLX_SCALES) - 0.5, color="black", lw=0.8, ls=":")
        ax.set_xticks(np.arange(len(measures)), measure_labels)
        ax.set_ylabel("NASA-TLX score [0-100] (mean ± SD over forms)")
        ax.set_ylim(0, 100)
        ax.legend(fontsize=8, ncol=len(kinds), loc="lower center", bbox_to_anchor=(0.5, 1.01),
                  borderaxespad=0.0)
        ax.grid(axis="y", alpha=0.3)
    return _finish(fig, path, "NASA-TLX per scale and block type, weighted total and raw TLX",
                   note, synthetic)


def tlx_units_figure(forms: Sequence[Mapping], path: Path, note: str, synthetic: str = "", *,
                     labels: Mapping[str, str] | None = None) -> Path:
    """Each rater's weighted TLX (solid; raw dashed when no weights) across block kinds."""
    label = _labels(labels)
    fig = _new(9.5, 4.8)
    ax = fig.add_axes((0.08, 0.2, 0.7, 0.62))
    kinds = kind_order(r["kind"] for r in forms)
    if not kinds:
        _empty(ax, "no NASA-TLX forms in the data")
    else:
        raters = list(dict.fromkeys(r["rater"] for r in forms))
        n_raters = len(raters)
        for rater in raters:
            mine = {r["kind"]: r for r in forms if r["rater"] == rater}
            xs = [i for i, k in enumerate(kinds) if k in mine]
            w = [mine[kinds[i]]["weighted"] for i in xs]
            shown = rater if n_raters <= 10 else None
            if all(v is not None for v in w):
                ax.plot(xs, w, "-o", ms=4, label=shown)
            else:
                ax.plot(xs, [mine[kinds[i]]["raw"] for i in xs], "--o", ms=4,
                        label=None if shown is None else f"{rater} (raw)")
        ax.set_xticks(np.arange(len(kinds)), [label[k] for k in kinds])
        ax.set_ylabel("weighted NASA-TLX [0-100] (dashed: raw, no weights)")
        ax.set_ylim(0, 100)
        if n_raters <= 10:
            ax.legend(**LEGEND_OUTSIDE)
        else:
            ax.text(1.01, 1.0, f"one line per\nparticipant ({n_raters})", transform=ax.transAxes,
                    va="top", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    return _finish(fig, path, "NASA-TLX weighted total per participant", note, synthetic)


def fitts_figure(points: Mapping[str, tuple[np.ndarray, np.ndarray]], regressions: Sequence[Mapping],
                 path: Path, note: str, synthetic: str = "",
                 points_movement_onset: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
                 *, labels: Mapping[str, str] | None = None) -> Path:
    """MT [s] against ID [bit] per block kind (points, slightly jittered in ID) and the
    least-squares lines; left MT from target onset, right from movement onset."""
    kind_label = _labels(labels)
    fig = _new(13.0, 5.4)
    axes = [fig.add_axes((0.06, 0.17, 0.42, 0.63)), fig.add_axes((0.56, 0.17, 0.42, 0.63))]
    panels = ((points, "", "MT from target onset → dwell start [s]"),
              (points_movement_onset or {}, "_movement_onset",
               "MT from movement onset → dwell start [s]"))
    for ax, (pts_by_kind, sfx, ylabel) in zip(axes, panels):
        if not regressions:
            _empty(ax, "no successful trials: no regression")
            continue
        kinds = [r["kind"] for r in regressions]
        rng = np.random.default_rng(0)
        slope_col = "slope_s_per_bit" if not sfx else "slope_movement_onset_s_per_bit"
        icpt_col, r2_col, n_col = (f"intercept{sfx}_s", f"r2{sfx}", f"n_trials{sfx}")
        for j, r in enumerate(regressions):
            if r["kind"] not in pts_by_kind:
                continue
            ids, mts = pts_by_kind[r["kind"]]
            jitter = (j - (len(kinds) - 1) / 2) * 0.025 + rng.uniform(-0.01, 0.01, len(ids))
            c = KIND_COLOR[r["kind"]]
            ax.scatter(ids + jitter, mts, s=6, alpha=0.35, color=c)
            label = one_line(kind_label[r["kind"]])
            if not math.isnan(r[slope_col]):
                xs = np.array([ids.min(), ids.max()])
                ax.plot(xs, r[icpt_col] + r[slope_col] * xs, color=c, lw=2,
                        label=f"{label}: MT = {r[icpt_col]:.3f} + {r[slope_col]:.3f} ID, "
                              f"r² = {r[r2_col]:.2f}, n = {r[n_col]}")
            else:
                ax.plot([], [], color=c, label=f"{label}: n = {r[n_col]} (too few IDs)")
        ax.set_xlabel("index of difficulty ID = log2(D/W + 1) [bit]")
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=7, loc="upper left")
        ax.grid(alpha=0.3)
    return _finish(fig, path, "Fitts' law: MT against ID per block type (successful trials), "
                   "two MT definitions", note, synthetic)


def paths_figure(paths: Sequence[DistancePaths], path: Path, note: str, synthetic: str = "") -> Path:
    """Mean paths per target distance, in cm, equal axis scaling, obstacle and targets drawn."""
    n = max(1, len(paths))
    fig = _new(3.4 * n + 1.0, 7.2)
    if not paths:
        _empty(fig.add_axes((0.1, 0.15, 0.85, 0.7)),
               "no successful individual trials with an obstacle")
        return _finish(fig, path, "Mean paths", note, synthetic)
    top = max(p.distance_m for p in paths) * 100 + 3
    half = max(4.0, _max_lateral(paths) * 100 + 1.0)
    axes = fig.subplots(1, n, sharex=True, sharey=True, squeeze=False)[0]
    fig.subplots_adjust(left=0.08, right=0.98, top=0.83, bottom=0.17, wspace=0.08)
    for ax, p in zip(axes, paths):
        d = p.distance_m * 100
        for u, lat in p.human.items():
            ax.plot(*_curve(lat, p.human_end[u], d), color="#1f77b4", lw=0.7, alpha=0.35)
        for u, lat in p.model.items():
            ax.plot(*_curve(lat, p.model_end[u], d), color="#ff7f0e", lw=0.7, alpha=0.45, ls="--")
        ax.plot(*_curve(*p.mean("human"), d), color="#1f77b4", lw=2.5,
                label=f"participants, mean of {len(p.human)} ({p.n_trials} trials)")
        if p.model:
            ax.plot(*_curve(*p.mean("model"), d), color="#ff7f0e", lw=2.5, ls="--",
                    label=f"fitted OA model, mean of {len(p.model)}")
        la, sa, lb, sb = p.obstacle
        ax.plot([la * 100, lb * 100], [sa * 100, sb * 100], color="black", lw=3,
                solid_capstyle="butt", label="obstacle")
        for w in p.widths_m:
            ax.add_patch(Circle((0, d), w * 50, fill=False, color="#c00000", lw=0.8))
        ax.plot(0, 0, "ko", ms=5)
        ax.set_aspect("equal")
        ax.set_xlim(-half, half)
        ax.set_ylim(-2, top)
        ax.set_title(f"D = {d:.0f} cm ({p.n_mirrored} of {p.n_trials} mirrored)", fontsize=9)
        ax.set_xlabel("lateral offset [cm]\n(+ = side passed)")
        ax.legend(fontsize=6.5, loc="lower left")
        ax.grid(alpha=0.25)
    axes[0].set_ylabel("distance along start → target [cm]")
    return _finish(fig, path, "Mean paths of the individual trials and of the OA model fitted to "
                   "each participant (right-passing paths mirrored)", note, synthetic)


def _curve(lat: np.ndarray, end: tuple[float, float], d_cm: float):
    """Plot coordinates [cm] of a resampled path joined to its end position."""
    ok = np.isfinite(lat)
    x = np.append(lat[ok] * 100, end[0] * 100)
    y = np.append(GRID[ok] * d_cm, end[1] * d_cm)
    return x, y


def _max_lateral(paths: Sequence[DistancePaths]) -> float:
    vals = [np.nanmax(np.abs(v)) for p in paths for v in (*p.human.values(), *p.model.values())
            if np.isfinite(v).any()]
    obstacle = [max(abs(p.obstacle[0]), abs(p.obstacle[2])) for p in paths]
    return max([*vals, *obstacle, 0.0])


def dyad_paths_figure(pairs: Sequence, path: Path, note: str, synthetic: str = "") -> Path:
    """The paper's movement figure for the coupled set: one row per pair, one column per
    target distance; the pair's mean path (successful coupled trials, right-passing ones
    mirrored) and the OA model fitted to that pair (dashed), in cm, equal axis scaling.

    ``pairs``: :class:`station.analysis.dyad.PairResult` (``pair``, ``paths``)."""
    rows = [p for p in pairs if p.paths]
    if not rows:
        fig = _new(8.0, 4.0)
        _empty(fig.add_axes((0.1, 0.2, 0.85, 0.6)),
               "no successful coupled dyad trials with an obstacle")
        return _finish(fig, path, "Mean paths of the coupled dyads", note, synthetic)
    dists = sorted({round(d.distance_m, 6) for p in rows for d in p.paths})
    n_r, n_c = len(rows), len(dists)
    top = max(dists) * 100 + 3
    half = max(4.0, max(_max_lateral(p.paths) for p in rows) * 100 + 1.0)
    fig = _new(2.4 * n_c + 1.4, 3.6 * n_r + 1.6)
    axes = fig.subplots(n_r, n_c, sharex=True, sharey=True, squeeze=False)
    fig.subplots_adjust(left=0.1, right=0.98, top=1 - 1.0 / (3.6 * n_r + 1.6),
                        bottom=1.1 / (3.6 * n_r + 1.6), wspace=0.08, hspace=0.25)
    for i, p in enumerate(rows):
        by_d = {round(d.distance_m, 6): d for d in p.paths}
        for j, dist in enumerate(dists):
            ax = axes[i][j]
            dp = by_d.get(dist)
            if dp is None:
                _empty(ax, "no successful trial")
                continue
            d = dp.distance_m * 100
            (human, human_end), (model, model_end) = dp.mean("human"), dp.mean("model")
            ax.plot(*_curve(human, human_end, d), color="#9467bd", lw=2.2,
                    label=f"pair, mean of {dp.n_trials} trials")
            if dp.model:
                ax.plot(*_curve(model, model_end, d), color="#ff7f0e", lw=2.0, ls="--",
                        label="OA model fitted to the pair")
            la, sa, lb, sb = dp.obstacle
            ax.plot([la * 100, lb * 100], [sa * 100, sb * 100], color="black", lw=3,
                    solid_capstyle="butt")
            for w in dp.widths_m:
                ax.add_patch(Circle((0, d), w * 50, fill=False, color="#c00000", lw=0.8))
            ax.plot(0, 0, "ko", ms=4)
            ax.set_aspect("equal")
            ax.set_xlim(-half, half)
            ax.set_ylim(-2, top)
            ax.set_title(f"{p.pair}\nD = {d:.0f} cm ({dp.n_mirrored} of {dp.n_trials} "
                         "mirrored)", fontsize=7)
            ax.grid(alpha=0.25)
            ax.tick_params(labelsize=7)
            if i == n_r - 1:
                ax.set_xlabel("lateral offset [cm] (+ = side passed)", fontsize=8)
            if j == 0:
                ax.set_ylabel("along start → target [cm]", fontsize=8)
            if i == 0 and j == 0:
                ax.legend(fontsize=6.5, loc="lower left")
    return _finish(fig, path, "Coupled dyads (set 2): mean paths per target distance and the "
                   "OA model fitted to each pair", note, synthetic)
