"""NASA-TLX on a participant client: the six rating sliders, then pairwise comparisons.

Rules the form enforces (DESIGN.md section 4): sliders run 0..100 in steps of 5;
performance is anchored Good (0) .. Poor (100) and not reversed; a slider only
counts as answered once the participant has moved it, the unanswered ones are
listed and the submit button stays disabled until all six were moved. The
pairwise screen shows one pair at a time in the order the caller gives and
keeps every choice. Texts, scale names and the pair record come from
:mod:`station.tlx`; scoring stays there.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence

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
_INITIAL = (RATING_MIN + RATING_MAX) // 2


SETTLE_S = 0.5
"""Delay between the submit click and reading the sliders (longer than viser's throttle)."""


def _heading(scale: Scale, rated: bool, value: int | None = None) -> str:
    """Title line of a scale: whether it is rated yet and, once it is, the value the station
    received (viser throttles slider updates, so the participant can see that the station
    has the value the slider shows)."""
    state = f"rated: {value}" if rated and value is not None else ("rated" if rated else
                                                                    "*not rated yet*")
    return f"**{scale.title}** ({state})  \n{scale.definition}"


class TlxRatingForm:
    """Six TLX sliders with an answered-state check, built into ``gui``.

    ``on_submit`` receives ``{scale_key: int rating}`` once, when the
    participant presses Submit after moving all six sliders.
    """

    def __init__(self, gui: viser.GuiApi, on_submit: Callable[[dict[str, int]], None]) -> None:
        self._on_submit = on_submit
        self._lock = threading.Lock()
        self._moved: set[str] = set()
        self._submitted = False
        self._handles: list = [
            gui.add_markdown(
                "### Workload\nRate the block you just finished on each scale. "
                "Move every slider, then press **Submit ratings**."
            )
        ]
        self._sliders: dict[str, viser.GuiSliderHandle] = {}
        self._headings: dict[str, viser.GuiMarkdownHandle] = {}
        for key in SCALES:
            scale = SCALE_INFO[key]
            heading = gui.add_markdown(_heading(scale, rated=False))
            self._headings[key] = heading
            self._handles.append(heading)
            low, high = scale.endpoints
            slider = gui.add_slider(
                scale.title, min=RATING_MIN, max=RATING_MAX, step=DEFAULT_STEP,
                initial_value=_INITIAL, marks=((RATING_MIN, low), (RATING_MAX, high)),
            )
            slider.on_update(self._moved_callback(key))
            self._sliders[key] = slider
            self._handles.append(slider)
        self._status = gui.add_markdown(self._status_text())
        self._submit = gui.add_button("Submit ratings", disabled=True)
        self._submit.on_click(self._on_click)
        self._handles += [self._status, self._submit]

    @property
    def unanswered(self) -> tuple[str, ...]:
        """Keys of the scales whose slider has not been moved yet, in form order."""
        return tuple(k for k in SCALES if k not in self._moved)

    def _status_text(self) -> str:
        missing = self.unanswered
        if not missing:
            return "All six scales rated."
        return "Not yet rated: " + ", ".join(TITLES[k] for k in missing)

    def _moved_callback(self, key: str) -> Callable[[viser.GuiEvent], None]:
        def on_move(_event: viser.GuiEvent) -> None:
            with self._lock:
                if self._submitted:
                    return
                value = int(round(self._sliders[key].value))
                self._headings[key].content = _heading(SCALE_INFO[key], rated=True, value=value)
                if key in self._moved:
                    return
                self._moved.add(key)
                self._status.content = self._status_text()
                self._submit.disabled = bool(self.unanswered)

        return on_move

    def _on_click(self, _event: viser.GuiEvent) -> None:
        """Submit: the values are read ``SETTLE_S`` after the click.

        The browser throttles slider updates (~20 Hz) but sends a click at once, so the last
        movement of a slider can arrive just after the click; reading the values a moment
        later stores what the participant saw, not the previous step.
        """
        with self._lock:
            if self._submitted or self.unanswered:
                return
            self._submitted = True
            self._submit.disabled = True
        timer = threading.Timer(SETTLE_S, self._deliver)
        timer.daemon = True
        timer.start()

    def _deliver(self) -> None:
        ratings = {k: int(round(self._sliders[k].value)) for k in SCALES}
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
    order, once.
    """

    def __init__(
        self,
        gui: viser.GuiApi,
        pairs: Sequence[tuple[str, str]],
        on_submit: Callable[[list[PairChoice]], None],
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
        self._show_pair(0)

    def _show_pair(self, index: int) -> None:
        for button in self._buttons:
            button.remove()
        self._buttons = []
        if index >= len(self._pairs):
            self._title.content = "### Thank you\nYour choices were recorded."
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
