"""The participants' screens of a live session: :class:`Screens`.

Part of :class:`station.session.live.LiveSession` (one per session, made with it): which
participant page is whose screen, what happens when one disconnects, and the get-ready
before a block's first trial, which counts once the screens it waits for have drawn the
task.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from station.errors import StationError
from station.store.rows import Block
from station.session.commands import AssignPage, ClientDisconnected, TaskShown
from station.session.lanes import lane_of_slot
from station.session.view import SLOT_LETTERS
from station.vocabulary import ENDED_SESSION_STATUSES, InputSource, PauseReason, SessionStatus

if TYPE_CHECKING:
    from station.session.live import LiveSession


class Screens:
    """The pages of one live session and its get-ready (its worker thread only)."""

    def __init__(self, live: LiveSession):
        self.live = live
        #: participant slot -> the client id of its page (its screen)
        self.pages: dict[int, int] = {}
        #: pages that drew the task of the get-ready now due: client id -> whether the page
        #: answered a render request after it (False: only sent)
        self.drawn: dict[int, bool] = {}
        # the get-ready before a block's first trial: due (ends_at None: waiting for the
        # participant's page to draw the task), counting, or neither
        self.get_ready_due = False
        self.get_ready_ends_at: float | None = None

    # -- which page is whose ----------------------------------------------------------------
    def assign(self, command: AssignPage) -> None:
        """The operator makes a participant page the screen of participant A or B
        (``client_id`` None: takes the slot's screen away)."""
        live = self.live
        e = live.engine
        if not live.dyad and command.slot != 0:
            raise StationError("a one-participant session has one participant screen "
                               f"(slot 0), not slot {command.slot!r}")
        if command.auto and self.pages.get(command.slot) is not None:
            return  # the station's first-page choice never replaces an assigned screen
        if command.slot not in (0, 1):
            raise StationError(f"participant slot must be 0 (A) or 1 (B), not {command.slot!r}")
        letter = SLOT_LETTERS[command.slot]
        if e.status in ENDED_SESSION_STATUSES:
            raise StationError(f"session {e.session_id} has ended ({e.status})")
        if command.client_id is None:
            self.pages.pop(command.slot, None)
        else:
            other = 1 - command.slot
            if self.pages.get(other) == command.client_id:
                raise StationError(f"screen {command.client_id} is participant "
                                   f"{SLOT_LETTERS[other]}'s; each participant needs a screen "
                                   "of their own")
            self.pages[command.slot] = int(command.client_id)
        live._event("page_assigned", {"slot": command.slot, "letter": letter,
                                      "client_id": command.client_id,
                                      **({"auto": True} if command.auto else {})})

    def disconnected(self, command: ClientDisconnected) -> None:
        """A participant browser that drives the point went away mid-block: pause (the
        running trial ends aborted and is repeated later). An operator browser closing
        changes nothing: the session goes on and a reconnecting operator logs in again."""
        live = self.live
        e = live.engine
        if command.role != "participant":
            return
        if not live.dyad and self.pages.get(0) is not None:
            if self.pages[0] != command.client_id:
                return  # a page that was not the participant's screen
            del self.pages[0]
            live._event("page_unassigned", {"slot": 0, "client_id": command.client_id,
                                            "why": "disconnected"})
        if live.dyad:
            slot = next((k for k, cid in self.pages.items() if cid == command.client_id), None)
            if slot is None:
                return  # a page that was nobody's screen
            del self.pages[slot]
            letter = SLOT_LETTERS[slot]
            live._event("page_unassigned", {"slot": slot, "client_id": command.client_id,
                                            "why": "disconnected"})
            if live.slot_inputs[slot] == InputSource.BROWSER and \
                    e.status == SessionStatus.RUNNING and lane_of_slot(live.lanes, slot):
                live.pause_block(PauseReason.PARTICIPANT_DISCONNECTED, slot=slot,
                                 participant=letter, client_id=command.client_id)
                live.paused_for = letter
                live.note.set(f"participant {letter}'s page disconnected: the block is paused "
                              "and the running trial(s) will be repeated; assign "
                              f"{letter}'s screen again (Participants) and press Continue",
                              "block")
            else:
                live.note.set(f"participant {letter}'s page disconnected: assign "
                              f"{letter}'s screen again (Participants)", "block")
            return
        if live.input_source == InputSource.BROWSER and e.status == SessionStatus.RUNNING:
            live.pause_block(PauseReason.PARTICIPANT_DISCONNECTED)
            live.note.set("the participant's browser disconnected: the block is paused and "
                          "the running trial will be repeated; press Continue when ready",
                          "block")

    def refuse_foreign(self, client_id: int | None, what: str) -> None:
        """A one-participant session takes answers only from its participant's page (the
        assigned screen): another page's answer is refused and logged."""
        if self.live.dyad or client_id is None or client_id == self.pages.get(0):
            return
        self.live._event("answer_refused", {"answer": what, "client_id": client_id,
                                            "screen": self.pages.get(0)})
        raise StationError(f"screen {client_id} is not the participant's screen: its "
                           f"{what} answer was refused (Participants: choose the screen)")

    def require(self, group: list[Block]) -> None:
        """Every person in ``group`` (browser or device input) has a screen assigned."""
        live = self.live
        e = live.engine
        slots: set[int] = set()
        for block in group:
            slot = e.slot_of(block)
            slots |= {0, 1} if slot is None else {slot}
        missing = [SLOT_LETTERS[k] for k in sorted(slots)
                   if live.slot_inputs[k] != InputSource.SIMULATED and k not in self.pages]
        if missing:
            raise StationError("assign a screen to participant " + " and ".join(missing)
                               + " first (Participants)")

    # -- the get-ready ----------------------------------------------------------------------
    def begin_get_ready(self) -> None:
        """The block's pages show its first trial's task, no target; the count starts once
        they have drawn it (or now, without a browser to wait for)."""
        self.get_ready_due, self.get_ready_ends_at = True, None
        if self.all_drawn() and not self.live.device_stale():
            # (a device session whose device does not send yet counts down once it does:
            # the participant sees "Device not connected" until then, _watch_device)
            self.start_get_ready(rendered=False, client_id=None)

    def waiting(self) -> set[int]:
        """The pages whose drawing of the task the get-ready waits for: one participant, any
        page (an empty set: none needed for a simulated or device input); two, the assigned
        browser pages of the participants in the running block."""
        live = self.live
        if not live.dyad:
            return set()
        return {self.pages[k] for lane in live.lanes for k in lane.drivers
                if live.slot_inputs[k] == InputSource.BROWSER and k in self.pages}

    def all_drawn(self) -> bool:
        """The get-ready may count: every page it waits for has drawn the task (one
        participant with the browser: a page did)."""
        if not self.live.dyad:
            return self.live.input_source != InputSource.BROWSER or bool(self.drawn)
        return self.waiting() <= set(self.drawn)

    def task_shown(self, command: TaskShown) -> None:
        """A participant page drew the task: the get-ready's count starts once every page
        it waits for did (:meth:`all_drawn`)."""
        if self.get_ready_due and self.get_ready_ends_at is None:
            self.drawn[command.client_id] = bool(command.rendered)
            if self.all_drawn() and not self.live.device_stale():
                self.start_get_ready(rendered=command.rendered, client_id=command.client_id)

    def start_get_ready(self, *, rendered: bool, client_id: int | None) -> None:
        """The count starts: one ``get_ready_started`` event per screen it waited for (a
        two-participant session: each with its participant and whether that page
        rendered the task), else one for the page (or input) that started it."""
        live = self.live
        seconds = live.engine.protocol.timing.get_ready_s
        self.get_ready_ends_at = live.clock() + seconds
        screens = [(k, cid) for k, cid in sorted(self.pages.items())
                   if cid in self.waiting()] if live.dyad else []
        for slot, cid in screens:
            live._event("get_ready_started", {
                "seconds": seconds, "client_id": cid, "slot": slot,
                "participant": SLOT_LETTERS[slot],
                "page_rendered": self.drawn.get(cid, False)})
        if not screens:
            live._event("get_ready_started", {"seconds": seconds, "client_id": client_id,
                                              "page_rendered": rendered})

    def get_ready_pages(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """A two-participant session's get-ready: the participants whose page has not
        drawn the task yet, and those whose page answered without rendering it."""
        if not self.live.dyad or not self.get_ready_due:
            return (), ()
        waiting = self.waiting()
        slots = sorted((k, cid) for k, cid in self.pages.items() if cid in waiting)
        return (tuple(SLOT_LETTERS[k] for k, cid in slots if cid not in self.drawn),
                tuple(SLOT_LETTERS[k] for k, cid in slots if self.drawn.get(cid) is False))

    def cancel_get_ready(self) -> None:
        self.get_ready_due, self.get_ready_ends_at = False, None
