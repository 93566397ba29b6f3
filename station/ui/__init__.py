"""Browser-side building blocks of the station, on top of viser.

Everything here is a *view*: it draws per-client screens and reports what the
person did through callbacks. It never decides the session flow; the session
engine (through :mod:`station.session.controller`) does.

- :mod:`station.ui.auth` -- operator token file and a login rate limit.
- :mod:`station.ui.layout` -- task-plane geometry and the metre -> scene mapping.
- :mod:`station.ui.task_view` -- the fixed top-down task view with its drag handle.
- :mod:`station.ui.tlx_form` -- NASA-TLX rating sliders and pairwise comparisons.
- :mod:`station.ui.participant` -- :class:`ParticipantScreen`, one per participant client.
- :mod:`station.ui.page_chrome` -- the participant page's own style sheet and script (no
  viser controls, phone layout, no zoom, touch and keyboard).
- :mod:`station.ui.operator` -- :class:`OperatorLogin`, the token form on every client.
- :mod:`station.ui.console` -- :class:`OperatorPanel`, the operator's console.
- :mod:`station.ui.robot_view` -- the operator's 3D view of the two arms.
- :mod:`station.ui.app` -- `station serve`: the viser server tying them to the controller.
"""

from station.ui.layout import SCENE_UNITS_PER_M, TaskGeometry, TaskViewport

__all__ = ["SCENE_UNITS_PER_M", "TaskGeometry", "TaskViewport"]
