"""The fit check the operator sees after the individual block: measured paths vs the paths
of the fitted obstacle-avoidance model, drawn once as an RGB image for the console.

matplotlib (Agg, no pyplot global state) is imported when a figure is drawn, so the live
station's modules that import this one do not load it at start-up.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from station.model.oa import OAParams, rollout

FIGSIZE_IN = (6.0, 4.2)
DPI = 90
ROLLOUT_S = 2.5
"""How long each model path is simulated [s] (longer than any reach)."""


def fit_overlay_image(trials: Sequence, params: OAParams) -> np.ndarray:
    """Measured paths (grey) and one model path per condition (red) with the obstacles.

    ``trials`` are the individual block's successful trials as the fit used them
    (``station.session.engine.observed_trials``: ``x``, ``y`` [m] and ``geom``). Returns
    the figure as an RGB uint8 array of shape (height, width, 3), which viser's
    ``gui.add_image`` takes as it is.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=FIGSIZE_IN, dpi=DPI)
    canvas = FigureCanvasAgg(fig)
    ax = fig.subplots()
    conditions: set[tuple[float, float]] = set()
    for i, tr in enumerate(trials):
        ax.plot(100 * np.asarray(tr.x), 100 * np.asarray(tr.y), color="0.6", lw=0.7,
                alpha=0.6, label="measured" if i == 0 else None)
        key = (round(tr.geom.target_distance_m, 4), round(tr.geom.target_width_m, 4))
        if key in conditions:
            continue  # one model path per condition
        conditions.add(key)
        _, xs, ys, _, _ = rollout(params, tr.geom, ROLLOUT_S)
        ax.plot(100 * np.array(xs), 100 * np.array(ys), color="tab:red", lw=1.4,
                label="fitted model" if len(conditions) == 1 else None)
        g = tr.geom
        ax.plot([100 * g.obstacle_ax, 100 * g.obstacle_bx],
                [100 * g.obstacle_ay, 100 * g.obstacle_by], color="k", lw=2)
    ax.set_aspect("equal")
    ax.set_xlabel("x [cm]")
    ax.set_ylabel("y [cm]")
    ax.set_title(f"Individual block: {len(trials)} successful trials vs fitted OA model")
    if trials:
        ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    canvas.draw()
    return np.array(canvas.buffer_rgba())[..., :3].copy()
