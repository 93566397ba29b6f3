"""The fit overlay: measured paths clearly visible, the legend outside the axes, and an
RMSE guide derived from the targets of the trials the fit used."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from station.analysis.fit_figure import DPI, FIGSIZE_IN, _draw, fit_overlay_image, rmse_guide
from station.model.geometry import TrialGeometry
from station.model.oa import OAParams, rollout


def _trials():
    params = OAParams()
    out = []
    for i, (ty, w) in enumerate(((0.03, 0.01), (0.13, 0.02), (0.13, 0.03))):
        oy = (-0.12 + ty) / 2
        geom = TrialGeometry(0.0, -0.12, 0.0, ty, w, -0.02, oy, 0.02, oy)
        _, xs, ys, _, _ = rollout(params, geom, 2.5)
        out.append(SimpleNamespace(geom=geom, x=np.asarray(xs) + 0.004 * (i - 1), y=np.asarray(ys)))
    return params, out


def test_measured_paths_are_drawn_in_a_clear_colour_at_full_size():
    params, trials = _trials()
    image = fit_overlay_image(trials, params)
    assert image.shape[:2] == (round(FIGSIZE_IN[1] * DPI), round(FIGSIZE_IN[0] * DPI))
    blue = (image[..., 2] > 150) & (image[..., 0] < 120)  # tab:blue, alpha 0.75 on white
    assert blue.sum() > 500, blue.sum()


def test_the_legend_is_outside_the_axes():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    params, trials = _trials()
    fig = Figure(figsize=FIGSIZE_IN, dpi=DPI)
    canvas = FigureCanvasAgg(fig)
    ax, legend = _draw(fig, trials, params)
    canvas.draw()
    renderer = canvas.get_renderer()
    axes_box = ax.get_window_extent(renderer)
    legend_box = legend.get_window_extent(renderer)
    assert legend_box.y0 >= axes_box.y1 - 1  # above the plot, over nothing drawn
    assert fig.bbox.contains(legend_box.x0, legend_box.y1 - 1)  # and inside the image


@pytest.mark.parametrize("rmse_mm, word", [(3.0, "good"), (5.0, "good"), (9.0, "fair"),
                                            (17.0, "poor")])
def test_rmse_guide_against_the_target_radii(rmse_mm, word):
    text = rmse_guide(rmse_mm / 1000, [0.01, 0.02, 0.03])  # radii 5, 10, 15 mm
    assert text.startswith(f"**{word}**")
    assert "5\u201315 mm" in text and "rule of thumb" in text
    assert f"{rmse_mm:.1f} mm" in text


def test_rmse_guide_without_trials_says_so():
    assert rmse_guide(0.01, []) == "No trials, so no guide to the RMSE."
