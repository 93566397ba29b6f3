"""``station ctl``'s wire: the control socket beside the database and its messages.

The station serving ``DB`` listens on the Unix socket ``DB.ctl`` (mode 0600: only the
user who runs the station, who can also read ``DB.token``, may connect; no network port).
A client sends one JSON line ``{"command": NAME, "args": {...}}`` and reads one JSON line
``{"ok": bool, "line": TEXT, "data": ...}``: ``line`` is what happened, or the station's
reason for refusing; ``data`` (``status``) the state as JSON. Standard library only: the
client (:mod:`station.ui.ctl_client`) loads nothing of the station's UI.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

#: The longest request or reply line read [bytes] (a status is a few kB).
MAX_MESSAGE_BYTES = 1 << 20
#: A Unix socket's path must fit sockaddr_un's 108 bytes (with the final NUL).
MAX_PATH_BYTES = 107


def ctl_path(db: Path | str) -> Path:
    """The control socket of the station serving ``db``: ``<db>.ctl`` beside it."""
    return Path(str(db) + ".ctl")


def _finite(value):
    """``value`` with every NaN or infinity as None (JSON has neither)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def encode(message: dict) -> bytes:
    return (json.dumps(_finite(message), allow_nan=False, default=str) + "\n").encode("utf-8")


def read_message(sock) -> dict:
    """One JSON line from ``sock``; ValueError when it is not one (or too long)."""
    buf = b""
    while not buf.endswith(b"\n"):
        chunk = sock.recv(65536)
        if not chunk:
            break
        buf += chunk
        if len(buf) > MAX_MESSAGE_BYTES:
            raise ValueError(f"a message over {MAX_MESSAGE_BYTES} bytes")
    if not buf.strip():
        raise ValueError("an empty message")
    message = json.loads(buf.decode("utf-8"))
    if not isinstance(message, dict):
        raise ValueError("a message is a JSON object")
    return message
