"""The operator's 3D view renders both LWR arms (three.js scene nodes of the URDF)."""

from __future__ import annotations

import time

import pytest

from conftest import wait_until

from station.robot.urdf import DUAL_JOINT_NAMES
from station.session.commands import Consent, Create, StartBlock

from .conftest import TIMEOUT_MS, log_in, save_screenshot

pytestmark = pytest.mark.browser

ORANGE_MESHES_JS = """
() => {
  let n = 0; const xs = [];
  for (const scene of window.__stationScenes) {
    scene.updateMatrixWorld(true);
    scene.traverseVisible((o) => {
      if (!o.isMesh || !o.material) return;
      // URDF meshes carry their material colour as vertex colours
      const attr = o.geometry && o.geometry.attributes && o.geometry.attributes.color;
      const k = attr && attr.array instanceof Uint8Array ? 255 : 1;
      const c = attr ? {r: attr.array[0] / k, g: attr.array[1] / k, b: attr.array[2] / k} : o.material.color;
      if (!c) return;
      if (c.r > 0.9 && c.g > 0.03 && c.g < 0.5 && c.b < 0.05) {
        n += 1;
        const p = o.getWorldPosition(new o.position.constructor());
        xs.push([p.x, p.y, p.z]);
      }
    });
  }
  return {n, xs};
}
"""


def spread(pts) -> float:
    """The largest distance between two of the points [m]."""
    return max((sum((a - b) ** 2 for a, b in zip(p, q)) ** 0.5 for p in pts for q in pts),
               default=0.0)


@pytest.mark.slow
def test_operator_sees_both_arms_and_the_monitor(station_factory):
    station = station_factory("demo")
    c = station.controller
    page = station.open_page("operator").page
    log_in(page, station.app.token)
    page.get_by_role("button", name="Create session").wait_for(timeout=4 * TIMEOUT_MS)
    c.post(Create(code="P-ROBOT", protocol="demo", input_source="simulated", seed=3))
    c.post(Consent(agreed=True))
    c.post(StartBlock())
    # the links, then their joint transforms, arrive
    found = wait_until(lambda: (lambda f: f if f["n"] >= 14 and spread(f["xs"]) > 0.8 else None)(
        page.evaluate(ORANGE_MESHES_JS)), 60, "both arms' orange links", poll_s=0.5)
    # 7 orange links per arm (the KUKA links), on both sides of the table
    assert found["n"] >= 14, found
    # two arms: the orange links form two groups about 0.9 m apart (the bases)
    assert spread(found["xs"]) > 0.8, found["xs"]
    assert len(DUAL_JOINT_NAMES) == 14
    time.sleep(2.0)  # the screenshot shows the arm after following the point for a moment
    save_screenshot(page, "serve_operator_3d")
