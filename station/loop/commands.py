"""Kept for importers on other branches (``station.session.controller``): the commands'
one home is :mod:`station.loop.messages` (:class:`~station.loop.messages.LoopCommand`
and the typed message of each). Removed at integration."""

from __future__ import annotations

from station.loop.messages import LoopCommand

__all__ = ["LoopCommand"]
