"""Operator access: a token login on every client, before the operator console.

viser's ``server.gui`` is shared by all clients, so nothing here uses it: the
login form and the console (:class:`station.ui.console.OperatorPanel`) are created
on one ``client.gui`` each. A participant's client never receives the console's
elements, because they are only ever created on a client that gave the right token.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Callable

import viser
from viser import _messages

from station.ui.auth import LoginThrottle, check_token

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


ADDRESS_MAX_ATTEMPTS = 20
"""Wrong tokens from one address other than this machine's own before that address (all
its pages) is locked too: pages from the lab machine itself are never locked together."""


def locked_text(seconds: float) -> str:
    """The page's line while it is locked out (whole seconds, counting down)."""
    return f"Too many wrong tokens. Try again in {max(1, math.ceil(seconds))} s."


class OperatorLogin:
    """A collapsed "Operator" folder with a token field and a Log in button.

    The token field is masked and Enter in it logs in. A wrong token is refused with a
    message; after ``throttle.max_attempts`` wrong tokens this page (this connection: no
    other page is ever delayed by it) is locked out, for longer at every further lock
    (:class:`~station.ui.auth.LoginThrottle`). Wrong tokens from an address that is not
    this machine's (``remote``) also count in ``address_throttle`` under that address. While
    locked the page counts down (:meth:`tick`, called by the UI loop).

    ``on_attempt(ok, detail)`` hears the failures coalesced (never the token text): one
    report when the page gets locked (``count`` wrong tokens since the last report,
    ``refused_while_locked`` clicks during the previous lock, ``locked_s``), and one last
    (:meth:`flush`) when the page logs in or goes away with failures not yet reported. So
    a page adds at most one row per lock window however often it clicks. A correct token
    removes the form and calls ``on_login(client)`` once; the caller then builds the
    console on that client.
    """

    def __init__(
        self,
        client: viser.ClientHandle,
        expected_token: str,
        on_login: Callable[[viser.ClientHandle], None],
        throttle: LoginThrottle | None = None,
        client_key: object | None = None,
        on_attempt: Callable[[bool, dict], None] | None = None,
        *,
        address: str = "unknown",
        address_throttle: LoginThrottle | None = None,
    ) -> None:
        self.client = client
        self._key = client.client_id if client_key is None else client_key
        self._address = address
        self._address_throttle = address_throttle  # None: an address of this machine
        self._on_attempt = on_attempt or (lambda _ok, _detail: None)
        self._expected = expected_token
        self._on_login = on_login
        self._throttle = throttle or LoginThrottle()
        self._lock = threading.Lock()
        self._wrong = 0  # wrong tokens not yet reported
        self._while_locked = 0  # clicks refused while locked, not yet reported
        self._shown_locked: int | None = None  # the whole seconds the countdown shows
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

    def seconds_locked(self) -> float:
        """Seconds until this page may try again (its own lock or its address's)."""
        own = self._throttle.seconds_locked(self._key)
        by_address = 0.0 if self._address_throttle is None else \
            self._address_throttle.seconds_locked(self._address)
        return max(own, by_address)

    def _detail(self) -> dict:
        return {"client_id": self.client.client_id, "address": self._address,
                "reason": "wrong token", "count": self._wrong,
                "refused_while_locked": self._while_locked}

    def _on_click(self, _event: viser.GuiEvent) -> None:
        report = None
        with self._lock:
            if self.logged_in:
                return
            given = self._token.value
            # viser's .value setter is not next to its getter: mypy takes it as read-only
            self._token.value = ""  # type: ignore[misc]
            locked = self.seconds_locked()
            if locked > 0:
                self._while_locked += 1
                self._show_locked(locked)
                return
            if not check_token(given, self._expected):
                self._wrong += 1
                lock_s = self._throttle.fail(self._key)
                if self._address_throttle is not None:
                    lock_s = max(lock_s, self._address_throttle.fail(self._address))
                if lock_s > 0:
                    report = {**self._detail(), "locked_s": round(lock_s, 1)}
                    self._wrong = self._while_locked = 0
                    self._show_locked(lock_s)
                else:
                    self._shown_locked = None
                    self._message.content = "Wrong token. Access refused."
            else:
                self._throttle.clear(self._key)
                self.logged_in = True
                self._folder.remove()
        if report is not None:
            self._on_attempt(False, report)
            return
        if self.logged_in:
            self.flush()
            self._on_attempt(True, {"client_id": self.client.client_id,
                                    "address": self._address})
            self._on_login(self.client)

    def _show_locked(self, seconds: float) -> None:
        whole = max(1, math.ceil(seconds))
        if self._shown_locked != whole:
            self._shown_locked = whole
            self._message.content = locked_text(seconds)

    def tick(self) -> None:
        """Count the lockout down on the page (about once a second is enough; cheap when
        nothing changes), and say when it may try again."""
        with self._lock:
            if self.logged_in or self._shown_locked is None:
                return
            left = self.seconds_locked()
            if left > 0:
                self._show_locked(left)
            else:
                self._shown_locked = None
                self._message.content = "You may try again now."

    def flush(self) -> None:
        """Report the failures not yet reported (the page logs in or went away)."""
        with self._lock:
            if not (self._wrong or self._while_locked):
                return
            detail = {**self._detail(), "locked_s": round(self.seconds_locked(), 1)}
            self._wrong = self._while_locked = 0
        self._on_attempt(False, detail)
