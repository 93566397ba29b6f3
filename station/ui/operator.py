"""Operator access: a token login on every client, before the operator console.

viser's ``server.gui`` is shared by all clients, so nothing here uses it: the
login form and the console (:class:`station.ui.console.OperatorPanel`) are created
on one ``client.gui`` each. A participant's client never receives the console's
elements, because they are only ever created on a client that gave the right token.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable

import viser
from viser import _messages

from station.ui.auth import LoginThrottle

LOGIN_ORDER = 1e9
"""GUI order of the login folder: below whatever screen the client shows."""
LOGIN_LABEL = "Log in as operator"
ENTER_DELAY_MS = 150
"""Enter clicks the button this long after the key: the browser sends GUI messages through
one 50 ms throttle that keeps only the newest, so the token's last keystroke goes out first."""

# viser's text input has no password type: this page script gives the token field (found
# by its label, which points at the input's GUI id) type=password whenever it is drawn (the
# folder mounts it when opened), and makes Enter in it press the login button.
_MASK_AND_ENTER_JS = """
(() => {
  const uuid = %(uuid)s, label = %(label)s, delay = %(delay)d;
  const field = () => {
    const l = document.querySelector('label[for="' + uuid + '"]');
    const row = l && l.closest('.mantine-Flex-root');
    return row ? row.querySelector('input') : null;
  };
  const mask = () => { const f = field(); if (f && f.type !== 'password') {
    f.type = 'password'; f.autocomplete = 'off'; } };
  new MutationObserver(mask).observe(document.body,
    {childList: true, subtree: true, attributes: true, attributeFilter: ['type']});
  mask();
  document.addEventListener('keydown', (e) => {
    if (e.key !== 'Enter' || e.target !== field()) return;
    e.preventDefault();
    setTimeout(() => {
      const b = [...document.querySelectorAll('button')].find((x) => x.textContent === label);
      if (b) b.click();
    }, delay);
  }, true);
})();
"""


class OperatorLogin:
    """A collapsed "Operator" folder with a token field and a Log in button.

    The token field is masked and Enter in it logs in. A wrong token is refused with a
    message; after ``throttle.max_attempts`` wrong tokens from ``client_key`` (the client's
    address, so that a reload brings no new tries; the client id without one) it is locked
    out for ``throttle.lockout_s``. ``on_attempt(ok, detail)`` hears every attempt (never
    the token text). A correct token removes the form and calls ``on_login(client)`` once;
    the caller then builds the console on that client.
    """

    def __init__(
        self,
        client: viser.ClientHandle,
        expected_token: str,
        on_login: Callable[[viser.ClientHandle], None],
        throttle: LoginThrottle | None = None,
        client_key: object | None = None,
        on_attempt: Callable[[bool, dict], None] | None = None,
    ) -> None:
        self.client = client
        self._key = client.client_id if client_key is None else client_key
        self._on_attempt = on_attempt or (lambda _ok, _detail: None)
        self._expected = expected_token
        self._on_login = on_login
        self._throttle = throttle or LoginThrottle()
        self._lock = threading.Lock()
        self.logged_in = False
        gui = client.gui
        self._folder = gui.add_folder("Operator", order=LOGIN_ORDER, expand_by_default=False)
        with self._folder:
            self._token = gui.add_text("Token", initial_value="")
            self._button = gui.add_button(LOGIN_LABEL)
            self._message = gui.add_markdown("")
        self._button.on_click(self._on_click)
        gui._websock_interface.queue_message(_messages.RunJavascriptMessage(  # noqa: SLF001
            source=_MASK_AND_ENTER_JS % {"uuid": json.dumps(self._token._impl.uuid),  # noqa: SLF001
                                         "label": json.dumps(LOGIN_LABEL),
                                         "delay": ENTER_DELAY_MS}))

    def _on_click(self, _event: viser.GuiEvent) -> None:
        with self._lock:
            if self.logged_in:
                return
            given = self._token.value
            self._token.value = ""
            detail = {"client_id": self.client.client_id, "address": str(self._key)}
            locked = self._throttle.seconds_locked(self._key)
            if locked > 0:
                self._message.content = f"Too many wrong tokens. Try again in {locked:.0f} s."
                self._on_attempt(False, {**detail, "reason": "locked out",
                                         "locked_s": round(locked, 1)})
                return
            if not self._throttle.attempt(self._key, given, self._expected):
                locked = self._throttle.seconds_locked(self._key)
                self._message.content = "Wrong token. Access refused." + (
                    f" Locked for {locked:.0f} s." if locked > 0 else ""
                )
                self._on_attempt(False, {**detail, "reason": "wrong token",
                                         "locked_s": round(locked, 1)})
                return
            self.logged_in = True
            self._folder.remove()
        self._on_attempt(True, detail)
        self._on_login(self.client)
