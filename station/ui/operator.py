"""Operator access: a token login on every client, before the operator console.

viser's ``server.gui`` is shared by all clients, so nothing here uses it: the
login form and the console (:class:`station.ui.console.OperatorPanel`) are created
on one ``client.gui`` each. A participant's client never receives the console's
elements, because they are only ever created on a client that gave the right token.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import viser

from station.ui.auth import LoginThrottle

LOGIN_ORDER = 1e9
"""GUI order of the login folder: below whatever screen the client shows."""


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
