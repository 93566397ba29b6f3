"""Operator access: a token login on every client, then the operator console.

viser's ``server.gui`` is shared by all clients, so nothing here uses it: the
login form and the console are created on one ``client.gui`` each. A
participant's client never receives the console's elements, because they are
only ever created on a client that gave the right token.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import viser

from station.ui.auth import LoginThrottle

LOGIN_ORDER = 1e9
"""GUI order of the login folder: below whatever screen the client shows."""
CONSOLE_FOLDERS = ("New session", "Block", "Break", "Fit", "Data")
"""Folders of the console, in display order."""


class OperatorLogin:
    """A collapsed "Operator" folder with a token field and a Log in button.

    A wrong token is refused with a message; after ``throttle.max_attempts``
    wrong tokens the client is locked out for ``throttle.lockout_s``. A correct
    token removes the form and calls ``on_login(client)`` once; the caller
    then builds the console on that client.
    """

    def __init__(
        self,
        client: viser.ClientHandle,
        expected_token: str,
        on_login: Callable[[viser.ClientHandle], None],
        throttle: LoginThrottle | None = None,
    ) -> None:
        self.client = client
        self._expected = expected_token
        self._on_login = on_login
        self._throttle = throttle or LoginThrottle()
        self._lock = threading.Lock()
        self.logged_in = False
        gui = client.gui
        self._folder = gui.add_folder("Operator", order=LOGIN_ORDER, expand_by_default=False)
        with self._folder:
            self._token = gui.add_text("Token", initial_value="")
            self._button = gui.add_button("Log in as operator")
            self._message = gui.add_markdown("")
        self._button.on_click(self._on_click)

    def _on_click(self, _event: viser.GuiEvent) -> None:
        with self._lock:
            if self.logged_in:
                return
            given = self._token.value
            self._token.value = ""
            locked = self._throttle.seconds_locked(self.client.client_id)
            if locked > 0:
                self._message.content = f"Too many wrong tokens. Try again in {locked:.0f} s."
                return
            if not self._throttle.attempt(self.client.client_id, given, self._expected):
                locked = self._throttle.seconds_locked(self.client.client_id)
                self._message.content = "Wrong token. Access refused." + (
                    f" Locked for {locked:.0f} s." if locked > 0 else ""
                )
                return
            self.logged_in = True
            self._folder.remove()
        self._on_login(self.client)


@dataclass(frozen=True)
class ConsoleAction:
    """One operator control: a button, optionally with a text field for its argument.

    ``callback`` gets the text field's value when ``input_label`` is set, else no
    argument. With ``confirm`` the first press arms the button and only a second
    press within the same screen runs it (for destructive actions).
    """

    label: str
    callback: Callable[..., None]
    input_label: str | None = None
    confirm: bool = False


class OperatorConsole:
    """The operator's controls, grouped in :data:`CONSOLE_FOLDERS`, and a live status panel.

    ``actions`` maps a folder name to its actions; folders without actions are
    not shown. ``audit(kind, detail)``, when given, is called before every
    action runs, so the caller can write the audit trail.
    """

    def __init__(
        self,
        client: viser.ClientHandle,
        actions: Mapping[str, Sequence[ConsoleAction]],
        audit: Callable[[str, str], None] | None = None,
    ) -> None:
        unknown = set(actions) - set(CONSOLE_FOLDERS)
        if unknown:
            raise ValueError(
                f"unknown console folder(s) {sorted(unknown)}; valid: {list(CONSOLE_FOLDERS)}"
            )
        self.client = client
        self._audit = audit
        self._buttons: dict[str, viser.GuiButtonHandle] = {}
        self._status_shown: dict[str, str] = {}
        gui = client.gui
        self._status = gui.add_markdown("**Status**: waiting for the session engine")
        for folder_name in CONSOLE_FOLDERS:
            folder_actions = actions.get(folder_name, ())
            if not folder_actions:
                continue
            with gui.add_folder(folder_name):
                for action in folder_actions:
                    self._add_action(gui, folder_name, action)

    def _add_action(self, gui: viser.GuiApi, folder: str, action: ConsoleAction) -> None:
        if action.label in self._buttons:
            raise ValueError(f"duplicate console action label {action.label!r}")
        field = gui.add_text(action.input_label, initial_value="") if action.input_label else None
        button = gui.add_button(action.label)
        self._buttons[action.label] = button
        armed = [False]

        def on_click(_event: viser.GuiEvent) -> None:
            if action.confirm and not armed[0]:
                armed[0] = True
                button.label = f"Confirm: {action.label}"
                return
            if armed[0]:
                armed[0] = False
                button.label = action.label
            value = field.value if field is not None else None
            if self._audit is not None:
                self._audit("operator_action", f"{folder}/{action.label}" + (f": {value}" if value else ""))
            if field is not None:
                action.callback(value)
            else:
                action.callback()

        button.on_click(on_click)

    def set_enabled(self, label: str, enabled: bool) -> None:
        """Enable or disable the button of action ``label`` (e.g. by session state)."""
        button = self._buttons.get(label)
        if button is None:
            raise KeyError(f"no console action {label!r}; have {sorted(self._buttons)}")
        button.disabled = not enabled

    def update_status(self, status: Mapping[str, object]) -> None:
        """Show ``status`` as a two-column table; nothing is sent when it did not change."""
        shown = {str(k): str(v) for k, v in status.items()}
        if shown == self._status_shown:
            return
        self._status_shown = shown
        rows = "\n".join(f"| {k} | {_cell(v)} |" for k, v in shown.items())
        self._status.content = "**Status**\n\n| | |\n|---|---|\n" + rows


def _cell(text: str) -> str:
    """Escape a value for a markdown table cell."""
    return text.replace("|", "\\|").replace("\n", " ")
