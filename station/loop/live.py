"""Old home of :class:`BrowserDragInput` and :class:`Snapshot`, kept as a re-export for
the session's controller until it imports them from their rooms:
:mod:`station.loop.drag` and :mod:`station.loop.shared`."""

from station.loop.drag import BrowserDragInput
from station.loop.shared import Snapshot

__all__ = ["BrowserDragInput", "Snapshot"]
