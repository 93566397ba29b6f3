"""Per-client participant screens: consent, task, break, NASA-TLX, thanks, waiting.

A :class:`ParticipantScreen` owns one client's GUI panel and task scene. Each
``show_*`` call replaces the current screen; callbacks of a screen that was
replaced are ignored, and each screen's callback fires at most once. The
session engine decides what to show; this class only draws it and reports
what the participant did.

Layout: the control panel is docked on the right. On the task screen it is
narrow (:data:`TASK_PANEL_WIDTH_PX`) and the task view fills the rest of the
window, so a landscape tablet shows the whole task plane with the instructions
beside it; on the form screens (consent, TLX, pairs, ...) it widens to
:data:`FORM_PANEL_WIDTH_PX` so the text stays readable on a tablet.
On a phone (at most 36 em wide) the panel is a band below the task canvas instead, and
viser's own controls are off the page: :mod:`station.ui.page_chrome`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping, Sequence

import viser

from station.tlx import PairChoice
from station.ui import page_chrome
from station.ui.layout import XY, TaskGeometry, TaskViewport
from station.ui.task_view import HandleSample, TaskView
from station.ui.tlx_form import PairwiseForm, TlxRatingForm

RETIRE_AFTER_S = 30.0
"""How long a replaced screen's elements stay hidden before they are removed [s]: longer
than a page on a loaded machine takes to catch up (one took 19 s to answer a render
request, with messages queued behind it)."""
TASK_PANEL_WIDTH_PX = 420
FORM_PANEL_WIDTH_PX = 720
TLX_PANEL_WIDTH_PX = 1100
"""The TLX form: 21 rating buttons per scale fit in one row on a 1280 px wide tablet."""


def task_instructions(device: bool = False, obstacle: bool = True) -> str:
    """What the task screen tells the participant: how they move the point (the browser
    handle, or the device's), and the black line only in a block that shows it."""
    move = ("Move the **handle of the device** to move the **white point**.\n\n"
            if device else
            "Drag anywhere on the dark screen to move the **white point**: the light circle "
            "follows your finger or mouse.\n\n")
    rest = " and keep it still" if device else ""
    line = " without touching the black line" if obstacle else ""
    return ("### Reach the red target\n" + move
            + f"1. Bring the point to the black start dot{rest}.\n"
            + f"2. When the red target appears, move into it{line}.\n"
            + "3. Stay inside until the target disappears, then return to the start.")


AGREE_LABEL = "I agree"
DECLINE_LABEL = "I do not agree"
DECLINE_QUESTION = ("### End the session?\nYou chose *I do not agree*. If you end the "
                    "session, the station records that you did not agree and asks nothing "
                    "more of you.")
CONFIRM_DECLINE_LABEL = "Yes, end the session"
GO_BACK_LABEL = "Go back"
TASK_INSTRUCTIONS = task_instructions()
"""The instructions with the browser handle and the black line (the screen's default)."""
DEVICE_LOST_TEXT = (
    "## Device not connected\n"
    "The station receives nothing from the device. Let go of the handle and wait: the "
    "operator sees it too, and the task goes on once the device is back."
)


class ParticipantScreen:
    """All screens of one participant client.

    Parameters
    ----------
    client
        The viser client of the participant.
    viewport
        Part of the task plane (m) that stays visible; see :class:`TaskViewport`.
    """

    def __init__(self, client: viser.ClientHandle, viewport: TaskViewport | None = None) -> None:
        self.client = client
        self._lock = threading.RLock()
        self._handles: list = []
        self._retired: list = []  # (when, element) of replaced screens, hidden (_replace)
        self._form: TlxRatingForm | PairwiseForm | None = None
        self._screen = ""
        self._generation = 0
        self._break_text: viser.GuiMarkdownHandle | None = None
        self._instructions = ""
        self._get_ready: viser.GuiMarkdownHandle | None = None
        self._notice: viser.GuiMarkdownHandle | None = None
        self._slot_label: viser.GuiMarkdownHandle | None = None
        gui = client.gui
        gui.configure_theme(
            dark_mode=True, show_logo=False, show_share_button=False, control_width="large"
        )
        gui.main_panel.dock_right()
        self._panel_width = 0
        # the participant page's own chrome (viser's controls hidden, phone layout, no
        # zoom, TLX radio groups); the marker names the screen and goes at the login
        page_chrome.install(client)
        self._marker: viser.GuiHtmlHandle | None = gui.add_html(page_chrome.marker_html(""),
                                                                 order=-1e9)
        self.task = TaskView(client, viewport or TaskViewport())

    @property
    def screen(self) -> str:
        """Name of the screen shown now: consent, task, break, tlx, pairs, thanks, waiting, closed."""
        return self._screen

    # -- screen switching ------------------------------------------------------------
    def _replace(self, name: str) -> int:
        """Take the current screen's elements off; return the new screen's generation.

        They are hidden now and removed at a screen change :data:`RETIRE_AFTER_S` later:
        the page applies a batch's GUI updates after its removals, so an element added
        (viser sends its text as an update) and removed within one batch of a slow page
        would be updated after it is gone ("Tried to update non-existent component")."""
        now = time.monotonic()
        for at, handle in [x for x in self._retired if now - x[0] >= RETIRE_AFTER_S]:
            handle.remove()
        self._retired = [x for x in self._retired if now - x[0] < RETIRE_AFTER_S]
        for handle in self._handles:
            handle.visible = False
            self._retired.append((now, handle))
        self._handles = []
        if self._form is not None:
            self._form.remove()
            self._form = None
        self._break_text = None
        self._get_ready = None
        self._notice = None
        self._screen = name
        self._generation += 1
        if self._marker is not None:
            self._marker.content = page_chrome.marker_html(name)
        self.task.set_visible(name == "task")
        width = TASK_PANEL_WIDTH_PX if name in ("task", "closed") else \
            TLX_PANEL_WIDTH_PX if name == "tlx" else FORM_PANEL_WIDTH_PX
        if width != self._panel_width:
            self._panel_width = width
            self.client.gui.main_panel.set_width(width)
        return self._generation

    def _once(self, generation: int, callback: Callable[..., None]) -> Callable[..., None]:
        """Wrap ``callback`` to run at most once, and only while its screen is shown."""
        fired: list[bool] = []

        def run(*args: object) -> None:
            with self._lock:
                if fired or generation != self._generation:
                    return
                fired.append(True)
            callback(*args)

        return run

    def _markdown(self, text: str) -> viser.GuiMarkdownHandle:
        handle = self.client.gui.add_markdown(text)
        self._handles.append(handle)
        return handle

    def close(self) -> None:
        """Take this screen off the client (e.g. when it becomes the operator's) and free the camera."""
        self.set_slot_label(None)
        with self._lock, self.client.atomic():
            self._replace("closed")
            self.task.camera_lock.enabled = False
            if self._marker is not None:  # no longer the participant's page
                self._marker.remove()
                self._marker = None

    # -- screens ---------------------------------------------------------------------
    def set_slot_label(self, text: str | None) -> None:
        """The participant this page belongs to, large, above every screen (a two-participant
        session: "# Participant A"); None removes it. It stays when the screen changes."""
        with self._lock:
            label = getattr(self, "_slot_label", None)
            if text is None:
                if label is not None:
                    label.remove()
                    self._slot_label = None
                return
            if label is None:
                self._slot_label = self.client.gui.add_markdown(text, order=-10.0)
            elif label.content != text:
                label.content = text

    def show_consent(
        self, text: str, on_agree: Callable[[], None], on_decline: Callable[[], None]
    ) -> None:
        """Consent text (markdown) with Agree / Decline; exactly one of the callbacks fires.

        "I do not agree" asks once more (:data:`DECLINE_QUESTION`: *Yes, end the session* /
        *Go back*): a stray key press or tap never ends a session; only the second answer
        calls ``on_decline``."""
        with self._lock, self.client.atomic():
            generation = self._replace("consent")
            self._markdown(text)
            gui = self.client.gui
            agree = gui.add_button(AGREE_LABEL, color="green")
            decline = gui.add_button(DECLINE_LABEL, color="gray")
            question = gui.add_markdown(DECLINE_QUESTION, visible=False)
            confirm = gui.add_button(CONFIRM_DECLINE_LABEL, color="red", visible=False)
            back = gui.add_button(GO_BACK_LABEL, visible=False)
            self._handles += [agree, decline, question, confirm, back]
            answer = self._once(generation, lambda choice: (on_agree if choice else on_decline)())

            def asking(ask: bool) -> None:
                with self.client.atomic():
                    agree.visible = decline.visible = not ask
                    question.visible = confirm.visible = back.visible = ask

            def on_agree_click(_event: viser.GuiEvent) -> None:
                agree.disabled = decline.disabled = True
                answer(True)

            def on_decline_click(_event: viser.GuiEvent) -> None:
                if generation == self._generation:
                    asking(True)

            def on_confirm(_event: viser.GuiEvent) -> None:
                confirm.disabled = back.disabled = agree.disabled = decline.disabled = True
                answer(False)

            def on_back(_event: viser.GuiEvent) -> None:
                if generation == self._generation and not confirm.disabled:
                    asking(False)

            agree.on_click(on_agree_click)
            decline.on_click(on_decline_click)
            confirm.on_click(on_confirm)
            back.on_click(on_back)

    def show_task(self, geometry: TaskGeometry, instructions: str = TASK_INSTRUCTIONS,
                  reset_handle: bool = True) -> None:
        """The task view for a new trial; the point and handle start on the start dot.

        Called again while the task is shown (the next trial), only the scene changes.
        """
        with self._lock, self.client.atomic():
            if self._screen != "task" or self._instructions != instructions:
                self._replace("task")
                self._markdown(instructions)
                self._instructions = instructions
            self.task.show(geometry, reset_handle=reset_handle)

    def set_get_ready(self, text: str | None) -> None:
        """The get-ready line above the task's instructions (None: none)."""
        with self._lock:
            if self._screen != "task":
                return
            # order -1: above the instructions (viser orders by creation otherwise)
            self._get_ready = self._shown_line(self._get_ready, text, -1.0)

    def _shown_line(self, handle, text: str | None, order: float):
        """A line of the task screen that comes and goes (the get-ready, a notice): made
        once, then only its text and visibility change until the screen is replaced. The
        page applies a batch's GUI updates after its removals, so an update followed soon
        by a removal would reach a component the page has already dropped ("Tried to
        update non-existent component")."""
        if text is None:
            if handle is not None and handle.visible:
                handle.visible = False
            return handle
        if handle is None:
            handle = self.client.gui.add_markdown(text, order=order)
            self._handles.append(handle)
            return handle
        if handle.content != text:
            handle.content = text
        if not handle.visible:
            handle.visible = True
        return handle

    def set_notice(self, text: str | None) -> None:
        """A notice above the task (e.g. the device is not connected); None: none."""
        with self._lock:
            if self._screen != "task":
                return
            self._notice = self._shown_line(self._notice, text, -2.0)

    def update_task(
        self,
        point_xy: XY,
        target_visible: bool,
        obstacle_visible: bool,
        partner_plan_xy: XY | None = None,
    ) -> None:
        """Cheap per-frame update (about 60 Hz): sends only what changed."""
        self.task.update(point_xy, target_visible, obstacle_visible, partner_plan_xy)

    def handle_position(self) -> HandleSample:
        """Last dragged handle position (m, task plane) with its ``time.monotonic()`` stamp."""
        return self.task.handle_position()

    def show_break(self, seconds_left: float) -> None:
        """Break screen with a countdown; call again (e.g. each second) to update it."""
        seconds = max(0, int(round(seconds_left)))
        text = f"## Break\nPlease rest.\n\n# {seconds // 60}:{seconds % 60:02d}\n\nleft in this break."
        with self._lock:
            if self._screen == "break" and self._break_text is not None:
                self._break_text.content = text
                return
            with self.client.atomic():
                self._replace("break")
                self._break_text = self._markdown(text)

    def show_tlx(self, on_submit: Callable[[dict[str, int]], None], step: int = 5, *,
                 draft: Mapping[str, int] | None = None,
                 on_answer: Callable[[str, int], None] | None = None) -> None:
        """The six NASA-TLX scales in ``step`` (the protocol's ``tlx.step``);
        ``on_submit(ratings)`` once the station received all six. ``draft``: answers the
        station kept from before a reload (shown as received); ``on_answer(scale, value)``
        after each answer received."""
        with self._lock, self.client.atomic():
            generation = self._replace("tlx")
            self._form = TlxRatingForm(self.client.gui, self._once(generation, on_submit),
                                       step=step, draft=draft, on_answer=on_answer)

    def show_pairs(
        self,
        pairs_in_order: Sequence[tuple[str, str]],
        on_submit: Callable[[list[PairChoice]], None],
        stored_ratings: Mapping[str, int] | None = None,
    ) -> None:
        """The pairwise comparisons in the given order; ``on_submit([PairChoice(a, b, chosen), ...])``.

        ``stored_ratings`` (the ratings the station holds) are shown back first, once."""
        with self._lock, self.client.atomic():
            generation = self._replace("pairs")
            self._form = PairwiseForm(
                self.client.gui, pairs_in_order, self._once(generation, on_submit),
                stored_ratings=stored_ratings,
            )

    def show_thanks(self) -> None:
        """Closing screen of a completed session."""
        with self._lock, self.client.atomic():
            self._replace("thanks")
            self._markdown("## Thank you!\nThe session is complete. Please tell the experimenter.")

    def show_ended(self) -> None:
        """Closing screen of a session that ended early (declined or aborted)."""
        with self._lock, self.client.atomic():
            self._replace("ended")
            self._markdown("## The session has ended\nThank you for your time. Please tell "
                           "the experimenter.")

    def show_stopped(self) -> None:
        """The station was shut down: nothing more will appear on this page."""
        with self._lock, self.client.atomic():
            self._replace("stopped")
            self._markdown("## The station has stopped\nThe operator shut the station down. "
                           "You can close this page.")

    def show_waiting(self, message: str) -> None:
        """A neutral screen with ``message`` (markdown), e.g. while the operator prepares;
        shown again with other words, only the text changes (see :meth:`_shown_line`)."""
        with self._lock, self.client.atomic():
            if self._screen == "waiting" and len(self._handles) == 1:
                if self._handles[0].content != message:
                    self._handles[0].content = message
                return
            self._replace("waiting")
            self._markdown(message)
