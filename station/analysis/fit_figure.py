"""The fit check the operator sees after the individual block: measured paths vs the paths
of the fitted obstacle-avoidance model, drawn once as an RGB image for the console, and a
plain-words guide to the fit's RMSE.

matplotlib (Agg, no pyplot global state) is imported when a figure is drawn, so the live
station's modules that import this one do not load it at start-up.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from station.model.oa import OAParams, rollout

FIGSIZE_IN = (6.0, 7.5)
DPI = 100
"""600 x 750 px, portrait: the reaches run up the task plane (equal axes), and the console
shows the image at its panel's full width."""
ROLLOUT_S = 2.5
"""How long each model path is simulated [s] (longer than any reach)."""
MEASURED_COLOR = "tab:blue"
MODEL_COLOR = "tab:red"


def rmse_guide(rmse_m: float, target_widths_m: Iterable[float]) -> str:
    """Plain words on the fit's RMSE, measured against the targets of the trials it used.

    The robot partner follows the fitted model, so what matters is whether the model's
    paths land where this participant's do, on the scale of the task: within the radius of
    the smallest target (good: on average the model's path stays within a small target's
    radius of the measured one), within the largest target's radius (fair), or beyond it
    (poor: the partner would pull visibly away from how this participant moves). A rule of
    thumb from the task geometry, not a published criterion.
    """
    radii = sorted(0.5 * float(w) for w in target_widths_m)
    if not radii:
        return "No trials, so no guide to the RMSE."
    small, large = radii[0], radii[-1]
    mm = 1000.0
    basis = (f"(guide: compared with the target radii of these trials, {mm * small:.0f}"
             f"\u2013{mm * large:.0f} mm; a rule of thumb from the task geometry)")
    if rmse_m <= small:
        words = (f"**good**: {mm * rmse_m:.1f} mm is within the smallest target's radius "
                 f"({mm * small:.0f} mm)")
    elif rmse_m <= large:
        words = (f"**fair**: {mm * rmse_m:.1f} mm is more than the smallest target's radius "
                 f"({mm * small:.0f} mm) but within the largest's ({mm * large:.0f} mm); "
                 "check the overlay before accepting")
    else:
        words = (f"**poor**: {mm * rmse_m:.1f} mm is more than the largest target's radius "
                 f"({mm * large:.0f} mm); the model's paths miss this participant's: "
                 "consider *Reject and refit*")
    return f"{words} {basis}"


def _draw(fig, trials: Sequence, params: OAParams):
    """Draw the overlay into ``fig``; returns its axes and legend (None without trials)."""
    ax = fig.subplots()
    conditions: set[tuple[float, float]] = set()
    for i, tr in enumerate(trials):
        ax.plot(100 * np.asarray(tr.x), 100 * np.asarray(tr.y), color=MEASURED_COLOR, lw=1.6,
                alpha=0.85, label="measured (this participant)" if i == 0 else None, zorder=2)
    for tr in trials:
        key = (round(tr.geom.target_distance_m, 4), round(tr.geom.target_width_m, 4))
        if key in conditions:
            continue  # one model path per condition
        conditions.add(key)
        _, xs, ys, _, _ = rollout(params, tr.geom, ROLLOUT_S)
        ax.plot(100 * np.array(xs), 100 * np.array(ys), color=MODEL_COLOR, lw=2.2, ls="--",
                label="fitted model" if len(conditions) == 1 else None, zorder=3)
        g = tr.geom
        ax.plot([100 * g.obstacle_ax, 100 * g.obstacle_bx],
                [100 * g.obstacle_ay, 100 * g.obstacle_by], color="k", lw=3,
                label="obstacle" if len(conditions) == 1 else None, zorder=4)
        ax.add_patch(_circle(fig, (100 * g.target_x, 100 * g.target_y), 50 * g.target_width_m))
    ax.set_aspect("equal")
    ax.set_xlabel("x [cm]")
    ax.set_ylabel("y [cm]")
    ax.grid(True, color="0.9", lw=0.6)
    fig.suptitle(f"Individual block: {len(trials)} successful trials vs fitted OA model",
                 fontsize=12)
    legend = None
    if trials:
        # above the axes, outside them: never over the start, the paths or the targets
        legend = ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=3,
                           fontsize=10, frameon=False)
    fig.tight_layout()
    return ax, legend


def _circle(fig, centre, radius):
    from matplotlib.patches import Circle

    return Circle(centre, radius, fill=False, ec="0.45", lw=1.0, zorder=1)


def fit_overlay_image(trials: Sequence, params: OAParams) -> np.ndarray:
    """Measured paths (blue), one model path per condition (red, dashed), the obstacles
    (black) and the targets (grey circles).

    ``trials`` are the individual block's successful trials as the fit used them
    (``station.model.fit_input.observed_trials``: ``x``, ``y`` [m] and ``geom``). Returns
    the figure as an RGB uint8 array of shape (height, width, 3), which viser's
    ``gui.add_image`` takes as it is.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=FIGSIZE_IN, dpi=DPI)
    canvas = FigureCanvasAgg(fig)
    _draw(fig, trials, params)
    canvas.draw()
    return np.array(canvas.buffer_rgba())[..., :3].copy()
