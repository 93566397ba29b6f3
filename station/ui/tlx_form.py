"""NASA-TLX on a participant client: six rows of 21 rating buttons, then pairwise comparisons.

Rules the form enforces: each scale is a row of buttons 0, 5, .., 100 (the 21 marks of the
paper form); performance is anchored Good (0) .. Poor (100) and not reversed. Any choice is
a deliberate answer, the midpoint included: no scale has a preset value. A value counts
only once the station has received it, and the station shows the value it received in the
scale's heading and, filled, on the chosen button (the heading carries it as
``data-station-value``; the page script of :mod:`station.ui.page_chrome` fills that button
and lays each scale out as one radio group: one row in value order, or one column on a
narrow panel, arrow keys within it); the page shows no value of its own, so what the
participant sees is what the station holds. The browser sends GUI messages through one
50 ms throttle that keeps only the newest message, so two quick clicks can lose the first:
the participant then sees no answer (or the older one) and can click again. *Submit
ratings* is refused, naming the scales, until all six values are received. The pairwise
screen first shows the stored ratings once, then one pair at a time in the order the
caller gives, and keeps every choice. Texts, scale names and the pair record come from
:mod:`station.tlx`; scoring stays there.
"""

from __future__ import annotations

import html
import threading
from collections.abc import Callable, Mapping, Sequence

import viser

from station.tlx import (
    DEFAULT_STEP,
    PAIRWISE_INSTRUCTION,
    RATING_MAX,
    RATING_MIN,
    SCALE_INFO,
    SCALES,
    PairChoice,
    Scale,
)

TITLES = {key: SCALE_INFO[key].title for key in SCALES}
PAIR_QUESTION = "Which contributed more to your workload?"
SUBMIT_LABEL = "Submit ratings"
NOT_ANSWERED = "not answered yet"
INTRO = ("### Workload\nRate the block you just finished: choose one number on each of the "
         "six scales (any number counts, 50 too). The number the station received is filled "
         "in and shown after the scale's question; if it is not, choose it again. Then press "
         f"**{SUBMIT_LABEL}**. With a keyboard: Tab moves to the next scale, the arrow keys "
         "choose within it.")


def rating_options(step: int = DEFAULT_STEP) -> tuple[str, ...]:
    """Labels of one scale's buttons: ``"0", "5", .., "100"`` for a step of 5."""
    return tuple(str(v) for v in range(RATING_MIN, RATING_MAX + 1, step))


def _heading(scale: Scale, value: int | None, group_uuid: str = "") -> str:
    """Title of a scale (HTML): its question, its anchors and the value the station received,
    which the element also carries as ``data-station-value`` for the page script."""
    low, high = scale.endpoints
    esc = html.escape
    answer = (f"<em>{NOT_ANSWERED}</em>" if value is None
              else f"<strong>your answer: {int(value)}</strong>")
    return (f'<div class="station-scale-head" id="station-scale-{esc(group_uuid)}" '
            f'data-station-scale="{esc(group_uuid)}" data-station-value='
            f'"{"" if value is None else int(value)}">'
            f"<p><strong>{esc(scale.title)}</strong>: {esc(scale.question)}<br>"
            f"0 = {esc(low)}, {RATING_MAX} = {esc(high)} \u00b7 {answer}</p></div>")


def ratings_summary(ratings: Mapping[str, int]) -> str:
    """The six ratings as a markdown list in form order (the stored form, shown back)."""
    return "\n".join(f"- {TITLES[k]}: **{int(ratings[k])}**" for k in SCALES if k in ratings)


class TlxRatingForm:
    """Six TLX scales of rating buttons with a received-value check, built into ``gui``.

    ``on_submit`` receives ``{scale_key: int rating}`` once, when the participant presses
    *Submit ratings* after the station has received a value for all six scales; it is
    exactly the set of values the headings show.
    """

    def __init__(self, gui: viser.GuiApi, on_submit: Callable[[dict[str, int]], None],
                 step: int = DEFAULT_STEP, *, draft: Mapping[str, int] | None = None,
                 on_answer: Callable[[str, int], None] | None = None) -> None:
        self._on_submit = on_submit
        self._on_answer = on_answer  # each received answer, so the station keeps a draft
        self._lock = threading.Lock()
        self._options = rating_options(step)
        self._received: dict[str, int] = {}
        self._submitted = False
        self._handles: list = [gui.add_markdown(INTRO)]
        self._groups: dict[str, viser.GuiButtonGroupHandle] = {}
        self._headings: dict[str, viser.GuiHtmlHandle] = {}
        for key in SCALES:
            heading = gui.add_html("")
            # the label names the radio group; the page shows the heading instead
            group = gui.add_button_group(SCALE_INFO[key].title, options=self._options)
            heading.content = _heading(SCALE_INFO[key], None, group._impl.uuid)  # noqa: SLF001
            group.on_click(self._choice_callback(key))
            self._headings[key] = heading
            self._groups[key] = group
            self._handles += [heading, group]
        # Submit above the status line: a shorter status never moves the button
        self._submit = gui.add_button(SUBMIT_LABEL, disabled=True)
        self._submit.on_click(self._on_click)
        self._status = gui.add_markdown(self._status_text())
        self._handles += [self._submit, self._status]
        for key, value in (draft or {}).items():  # answers the station kept (page reloaded)
            if key in self._groups and str(value) in self._options:
                self._show_received(key, int(value))

    @property
    def unanswered(self) -> tuple[str, ...]:
        """Keys of the scales the station has no value for yet, in form order."""
        return tuple(k for k in SCALES if k not in self._received)

    @property
    def received(self) -> dict[str, int]:
        """The values the station received so far (what the headings show)."""
        with self._lock:
            return dict(self._received)

    def _status_text(self) -> str:
        missing = self.unanswered
        if not missing:
            return "All six scales answered."
        return "Not answered yet: " + ", ".join(TITLES[k] for k in missing)

    def _choice_callback(self, key: str) -> Callable[[viser.GuiEvent], None]:
        def on_choice(event: viser.GuiEvent) -> None:
            label = str(event.target.value).strip()
            with self._lock:
                if self._submitted or label not in self._options:
                    return
                value = int(label)
                self._show_received(key, value)
            if self._on_answer is not None:
                self._on_answer(key, value)

        return on_choice

    def _show_received(self, key: str, value: int) -> None:
        """``value`` is the station's answer for ``key``: its heading names it (and carries
        it for the page, which fills that button), the status and Submit follow."""
        self._received[key] = value
        self._headings[key].content = _heading(
            SCALE_INFO[key], value, self._groups[key]._impl.uuid)  # noqa: SLF001
        self._status.content = self._status_text()
        self._submit.disabled = bool(self.unanswered)

    def _on_click(self, _event: viser.GuiEvent) -> None:
        """Submit: refused (the missing scales named) until all six values are received."""
        with self._lock:
            if self._submitted:
                return
            if self.unanswered:
                self._status.content = ("Not submitted. " + self._status_text())
                self._submit.disabled = True
                return
            self._submitted = True
            self._submit.disabled = True
            ratings = dict(self._received)
            self._status.content = "Ratings submitted."
        self._on_submit(ratings)

    def remove(self) -> None:
        """Take the form off the client."""
        for handle in self._handles:
            handle.remove()
        self._handles.clear()


class PairwiseForm:
    """The 15 TLX pairwise comparisons, one pair at a time.

    ``pairs`` are ``(key_a, key_b)`` tuples in the order to show them (the
    caller randomises both the order and the sides, e.g. with
    :func:`station.tlx.presentation_order`). ``on_submit`` receives a list of
    :class:`station.tlx.PairChoice` ``(scale_a, scale_b, chosen)`` in the same
    order, once. With ``stored_ratings`` (the ratings the station holds for this form), the
    screen first shows them back, and the first pair follows a click on *Continue*.
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        pairs: Sequence[tuple[str, str]],
        on_submit: Callable[[list[PairChoice]], None],
        stored_ratings: Mapping[str, int] | None = None,
    ) -> None:
        for a, b in pairs:
            if a not in TITLES or b not in TITLES or a == b:
                raise ValueError(f"not a pair of two different TLX scales: {(a, b)!r}")
        if not pairs:
            raise ValueError("pairs must not be empty")
        self._gui = gui
        self._lock = threading.Lock()
        self._pairs = list(pairs)
        self._on_submit = on_submit
        self._choices: list[PairChoice] = []
        self._title = gui.add_markdown("")
        self._buttons: list[viser.GuiButtonHandle] = []
        if stored_ratings:
            self._show_ratings(stored_ratings)
        else:
            self._show_pair(0)

    def _show_ratings(self, ratings: Mapping[str, int]) -> None:
        """The stored ratings, once, before the first pair."""
        self._title.content = ("### Your ratings\nThe station recorded these ratings for the "
                               "block you just finished:\n\n" + ratings_summary(ratings) +
                               "\n\nNext: 15 short comparisons.")
        button = self._gui.add_button("Continue")
        shown: list[bool] = []

        def on_continue(_event: viser.GuiEvent) -> None:
            with self._lock:
                if shown:
                    return
                shown.append(True)
                self._show_pair(0)

        button.on_click(on_continue)
        self._buttons.append(button)

    def _show_pair(self, index: int) -> None:
        for button in self._buttons:
            button.remove()
        self._buttons = []
        if index >= len(self._pairs):
            # recorded once the station committed them: the next screen follows then
            self._title.content = "### Thank you\nSending your choices to the station\u2026"
            return
        a, b = self._pairs[index]
        self._title.content = (
            f"### {PAIR_QUESTION}\n{PAIRWISE_INSTRUCTION}\n\nPair {index + 1} of {len(self._pairs)}"
        )
        # New buttons per pair: a late click on a previous pair's button is dropped.
        for key in (a, b):
            button = self._gui.add_button(TITLES[key])
            button.on_click(self._choice_callback(index, key))
            self._buttons.append(button)

    def _choice_callback(self, index: int, key: str) -> Callable[[viser.GuiEvent], None]:
        def on_choice(_event: viser.GuiEvent) -> None:
            with self._lock:
                if index != len(self._choices):
                    return
                a, b = self._pairs[index]
                self._choices.append(PairChoice(a, b, key))
                self._show_pair(index + 1)
                done = len(self._choices) == len(self._pairs)
            if done:
                self._on_submit(list(self._choices))

        return on_choice

    def remove(self) -> None:
        """Take the form off the client."""
        for button in self._buttons:
            button.remove()
        self._buttons = []
        self._title.remove()
