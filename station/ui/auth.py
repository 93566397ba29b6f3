"""Operator authentication: a per-database token file and a login throttle.

The token is created once per database, stored beside it as ``<db>.token`` and
reused on every later start, so the operator can bookmark or note it. The file
is created with ``O_CREAT | O_EXCL`` and mode 0600 in one system call, so there
is no moment at which another local user could read it.
"""

from __future__ import annotations

import hmac
import os
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import viser

TOKEN_BYTES = 16
"""Entropy of a new token in bytes (``secrets.token_urlsafe(16)``: 22 characters)."""


class TokenFileError(Exception):
    """The token file exists but cannot be used (unreadable, empty, or readable by others)."""


def token_path(db_path: str | os.PathLike[str]) -> Path:
    """Where the operator token of the database ``db_path`` lives: ``<db>.token``."""
    db = Path(db_path)
    return db.with_name(db.name + ".token")


def load_or_create_token(db_path: str | os.PathLike[str]) -> str:
    """Return the operator token of ``db_path``, creating it on first use.

    A new token is ``secrets.token_urlsafe(16)``, written to ``<db>.token`` with
    permissions 0600. An existing file is reused as it is; it is refused with
    :class:`TokenFileError` when it is empty or group/world accessible (someone
    else may have read it: delete the file to get a new token).
    """
    path = token_path(db_path)
    token = secrets.token_urlsafe(TOKEN_BYTES)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        return _read_token(path)
    try:
        os.write(fd, (token + "\n").encode("ascii"))
        os.fsync(fd)
    finally:
        os.close(fd)
    return token


def _read_token(path: Path) -> str:
    """Read an existing token file, refusing one that others could read."""
    mode = path.stat().st_mode
    if mode & 0o077:
        raise TokenFileError(
            f"{path} is accessible by other users (mode {mode & 0o777:o}); "
            "delete it to create a new operator token"
        )
    token = path.read_text(encoding="ascii").strip()
    if not token:
        raise TokenFileError(f"{path} is empty; delete it to create a new operator token")
    return token


def client_address(server: viser.ViserServer, client_id: int) -> str:
    """The network address (host, without the port) a viser client connected from.

    The login locks out per page; wrong tokens from an address other than this machine's
    own are also counted per address (:class:`LoginThrottle`). viser keeps each client's
    websocket connection in its server; ``"unknown"`` when it is gone (the client already
    left). Behind a reverse proxy every client has the proxy's address.
    """
    try:
        connection = server._websock_server._live_connections[client_id]  # noqa: SLF001
        host = connection.remote_address[0]
    except (AttributeError, KeyError, IndexError, TypeError):
        return "unknown"
    return str(host)


def check_token(given: str, expected: str) -> bool:
    """True when ``given`` equals ``expected``, compared in constant time."""
    return hmac.compare_digest(given.strip().encode("utf-8"), expected.encode("utf-8"))


LOOPBACK_ADDRESSES = frozenset({"127.0.0.1", "::1", "localhost"})


def own_host_addresses() -> frozenset[str]:
    """The addresses by which this machine reaches itself: loopback, and the addresses its
    host name resolves to (a page on the lab machine opened via its LAN address)."""
    import socket

    out = set(LOOPBACK_ADDRESSES)
    for name in {socket.gethostname(), socket.getfqdn()}:
        try:
            out |= {str(info[4][0]) for info in socket.getaddrinfo(name, None)}
        except OSError:
            continue
    return frozenset(out)


def is_own_host(address: str, own: frozenset[str] = LOOPBACK_ADDRESSES) -> bool:
    """True for an address of this machine (``127.0.0.0/8``, ``::1``, an IPv4-mapped
    loopback, or one of ``own``)."""
    plain = address.removeprefix("::ffff:")
    return plain in own or address in own or plain.startswith("127.")


@dataclass
class LoginThrottle:
    """Locks a key (a page, or a remote address) out for a growing while after wrong tokens.

    After ``max_attempts`` wrong tokens from one key it is locked for ``lockout_s``; every
    further wrong token after a lock locks it again for twice as long as the lock before
    (``lockout_s * 2**n``, at most ``max_lockout_s``). A correct token clears the key.
    Keys are independent: one key's wrong tokens never delay another key's login.
    ``clock`` is injectable so tests need no sleeps.
    """

    max_attempts: int = 5
    lockout_s: float = 30.0
    max_lockout_s: float = 900.0
    clock: Callable[[], float] = time.monotonic
    _failures: dict[object, int] = field(default_factory=dict)
    _locks: dict[object, int] = field(default_factory=dict)
    _locked_until: dict[object, float] = field(default_factory=dict)

    def seconds_locked(self, key: object) -> float:
        """Seconds until ``key`` may try again (0.0 when it may try now)."""
        until = self._locked_until.get(key)
        if until is None:
            return 0.0
        left = until - self.clock()
        if left <= 0:
            del self._locked_until[key]
            return 0.0
        return left

    def fail(self, key: object) -> float:
        """Count one wrong token of ``key``; returns the lock it starts (0.0: none)."""
        count = self._failures.get(key, 0) + 1
        self._failures[key] = count
        if count < self.max_attempts:
            return 0.0
        locks = self._locks.get(key, 0)
        self._locks[key] = locks + 1
        lock_s = min(self.max_lockout_s, self.lockout_s * 2.0 ** locks)
        self._locked_until[key] = self.clock() + lock_s
        return lock_s

    def clear(self, key: object) -> None:
        """The right token: ``key`` starts afresh."""
        for book in (self._failures, self._locks, self._locked_until):
            book.pop(key, None)

    def forget(self, key: object) -> None:
        """``key`` is gone (a page closed): drop what is kept about it."""
        self.clear(key)

    def attempt(self, key: object, given: str, expected: str) -> bool:
        """Check one login attempt of ``key``; False when wrong or locked out."""
        if self.seconds_locked(key) > 0:
            return False
        if check_token(given, expected):
            self.clear(key)
            return True
        self.fail(key)
        return False
