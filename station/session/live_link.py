"""What a live session uses of the station that runs it (:class:`StationLink`), and the
loop process's spec of each participant's input.

The station (:class:`station.session.controller.StationController`) makes one link for
each new :class:`~station.session.live.LiveSession`; everything in it lives longer than
the session.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar, cast

from station.errors import StationError
from station.loop.messages import BrowserInput, DeviceSpec, InputSpec, SimulatedInput
from station.model.participant import draw_population
from station.session.commands import Command
from station.session.engine import SessionEngine
from station.session.recovery import StorageWatch
from station.session.timeline import SessionTimeline
from station.store.db import Store
from station.vocabulary import InputSource

T = TypeVar("T")


@dataclass
class Note:
    """The operator's note: a message and the console step it concerns (``step``: "" for
    the top of the console). Kept by the station; a session writes it."""

    text: str = ""
    step: str = ""

    def set(self, text: str, step: str = "") -> None:
        self.text, self.step = text, step


@dataclass(frozen=True)
class DevicePorts:
    """The station's device ports and limits (``station serve``), for a device session."""

    host: str
    port: int
    sock: Any  # the port bound for the station's lifetime, or None
    sock_b: Any  # participant B's own port, or None
    port_b: int | None
    max_force_n: float
    max_position_m: float


@dataclass(frozen=True)
class StationLink:
    """What a session uses of the station that runs it (all of it lives longer)."""

    store: Store
    timeline: SessionTimeline
    clock: Callable[[], float]
    lsl: Any  # station.loop.lsl.LslOutlets, or None
    storage: StorageWatch
    note: Note
    ports: DevicePorts
    idle_replies: Any  # station.loop.udp_input.IdleResponder, or None
    post: Callable[[Command], None]
    publish: Callable[[], None]
    watch_storage: Callable[[], bool]
    """The store's watchdog now (StationController._watch_storage): True while sound."""


def log_event(store: Store, session_id: int | None, kind: str, detail: dict[str, Any]) -> None:
    """An audit-trail event; when the store itself fails (full, read-only), stderr."""
    try:
        store.log_event(session_id, kind, detail)
    except StationError as err:
        print(f"station: could not log event {kind} {detail!r}: {err}", file=sys.stderr)


def task_area_m(task: Any) -> tuple[float, float, float, float]:
    """The task area (x_min, y_min, x_max, y_max) [m] a device session's virtual wall
    keeps the point in outside trials: the start and every target with the widest target
    width, the obstacle's half length and 4 cm around them (the part of the plane the
    screens show)."""
    import math

    d = max(task.distances_m)
    a = math.radians(task.direction_deg)
    sx, sy = task.start_m
    tx, ty = sx + d * math.cos(a), sy + d * math.sin(a)
    margin = 0.04 + max(task.widths_m) + 0.5 * task.obstacle_length_m
    return (min(sx, tx) - margin, min(sy, ty) - margin, max(sx, tx) + margin,
            max(sy, ty) + margin)


def input_spec(engine: SessionEngine, ports: DevicePorts, sources: Sequence[InputSource],
               slot: int) -> InputSpec:
    """The loop process's spec of participant ``slot``'s input (station.loop.process)."""
    e, p, source = engine, engine.protocol, sources[slot]
    if source == InputSource.SIMULATED:
        n = len(e.participant_ids)
        # slot 0 of a one-participant session keeps the population draw it always had
        return SimulatedInput(draw_population(n, e.seed)[slot], e.seed + slot)
    if source == InputSource.DEVICE:
        return DeviceSpec(
            host=ports.host, port=ports.port, sock=ports.sock,
            sock_b=ports.sock_b, port_b=ports.port_b,
            max_force_n=ports.max_force_n, max_position_m=ports.max_position_m,
            max_gap_s=p.device.max_gap_s,
            slots=tuple(k for k, x in enumerate(sources) if x == InputSource.DEVICE),
            area_m=task_area_m(p.task))
    return BrowserInput()


class OfLive(Generic[T]):
    """An attribute of the open session, read (and in tests set) on the controller;
    ``default()`` while there is none."""

    def __init__(self, default: Callable[[], T]) -> None:
        self.default = default

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, obj: Any, owner: type | None = None) -> T:
        live = None if obj is None else obj.live
        return self.default() if live is None else cast(T, getattr(live, self.name))

    def __set__(self, obj: Any, value: T) -> None:
        setattr(obj.live, self.name, value)
