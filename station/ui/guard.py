"""What a browser may ask of the station's viser server: which pages may connect (the
websocket's ``Origin``) and which of viser's client-to-server messages are obeyed.

viser obeys every message type its client can send, including ones the station never uses:
``ShareUrlRequest`` would open a public tunnel to the participant screens, file uploads
write into server memory, command triggers and form submits call into code the station
never registered. :class:`ViserGuard` drops every message type outside
:data:`ALLOWED_MESSAGES` before viser's handlers see it (both the server's and each
connection's handler lists), and reports the first refusal of each connection once.

A web page on another origin (any site open in a browser on the lab machine) could
otherwise open a websocket to the station and act as a participant page. The websocket
handshake is refused with HTTP 403 unless its ``Origin`` is one of the station's own
(:func:`station_origins`, plus ``--allow-origin`` values): in websockets' ``process_request``
hook of viser's server, before any station state is sent. A handshake without ``Origin``
comes from a program, not from a browser page; such a program can send any ``Origin`` it
likes, so refusing it would protect nothing, and it is let through.
"""

from __future__ import annotations

import asyncio
import socket
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from urllib.parse import urlsplit

from viser import _messages

ALLOWED_MESSAGES: frozenset[type] = frozenset({
    _messages.ViewerCameraMessage,  # viser counts a client as connected after its camera
    _messages.GuiUpdateMessage,  # buttons, text fields, dropdowns, the TLX sliders
    _messages.SceneNodeDragMessage,  # the participant's drag on the task screen
    _messages.GetRenderResponseMessage,  # the get-ready's "the page drew the task"
})
"""The client-to-server messages of viser the station uses; every other one is dropped.

Audited against viser 1.1.1's handlers (``register_handler`` in ``_viser.py``,
``_gui_api.py``, ``_scene_api.py``): refused are ``ShareUrlRequest`` and
``ShareUrlDisconnect`` (the public share tunnel), ``FileTransferStartUpload`` and
``FileTransferPart`` (uploads: the station has no upload button), ``CommandTriggerMessage``
(no commands registered), ``GuiButtonHoldMessage``, ``GuiFormSubmitMessage``,
``GuiFormDirtyMessage`` (no hold buttons, no forms), ``SceneNodeClickMessage``,
``ScenePointerMessage`` and the ``TransformControls*`` messages (no click, pointer or
gizmo bindings), ``LocalStorageGetItemResponseMessage`` (the station never reads the
browser's storage), and any server-to-client type a client sends back."""

MAX_LOGGED_ORIGINS = 20
"""Refused origins reported one by one (then only counted): a page that reconnects in a
loop cannot grow the database."""


def _origin_key(origin: str) -> str | None:
    """``scheme://host:port`` of an Origin header, lower case, default ports made explicit
    (None for an opaque origin such as ``null`` or anything unparsable)."""
    try:
        parts = urlsplit(origin.strip())
        port = parts.port
    except ValueError:
        return None
    if parts.scheme not in ("http", "https") or not parts.hostname:
        return None
    host = parts.hostname.lower()
    if ":" in host:
        host = f"[{host}]"
    port = port if port is not None else (443 if parts.scheme == "https" else 80)
    return f"{parts.scheme}://{host}:{port}"


def station_origins(host: str, port: int, allowed: Iterable[str] = ()) -> frozenset[str]:
    """The origins a page of the station served on ``host``:``port`` (the port actually
    bound) has, plus ``allowed`` (``--allow-origin``, e.g. a reverse proxy's).

    On a loopback address a browser reaches the station as ``127.0.0.1``, ``localhost``
    or ``[::1]`` alike, so all three are its own. On a wildcard address (``0.0.0.0``,
    ``::``) the station is served under every address of this machine: its loopback
    names, its host name and fully qualified name, and the addresses they resolve to.
    Any other address is served under itself only.
    """
    names = {host}
    loopback = {"127.0.0.1", "localhost", "::1"}
    if host in loopback or host.startswith("127."):
        names |= loopback
    elif host in ("0.0.0.0", "::", ""):
        names |= loopback
        for name in {socket.gethostname(), socket.getfqdn()}:
            names.add(name)
            try:
                names |= {str(info[4][0]) for info in socket.getaddrinfo(name, None)}
            except OSError:
                pass
    out: set[str] = set()
    for name in names:
        literal = f"[{name}]" if ":" in name else name
        own = _origin_key(f"http://{literal}:{port}")
        if own is not None:  # a name that makes no origin
            out.add(own)
    for origin in allowed:
        key = _origin_key(origin)
        if key is None:
            raise ValueError(f"--allow-origin {origin!r} is not an origin like "
                             "http://host:port")
        out.add(key)
    return frozenset(out)


@dataclass
class ViserGuard:
    """Installed on one running ``viser.ViserServer`` (:meth:`install`).

    ``report(kind, detail)`` hears the first refused message of each connection
    (``kind`` "security", ``detail`` with ``client_id``, ``address``, ``refused``: the
    message type) and refused handshakes (``refused``: "origin", one per distinct origin
    up to :data:`MAX_LOGGED_ORIGINS`). It is called on viser's event-loop thread, so it
    must only queue (the controller's ``post``).
    """

    origins: frozenset[str]
    report: Callable[[str, dict], None]
    refused_messages: dict[int, int] = field(default_factory=dict)
    """client id -> messages dropped on that connection."""
    refused_origins: dict[str | None, int] = field(default_factory=dict)  # None: no Origin
    """origin -> handshakes refused."""
    _lock: threading.Lock = field(default_factory=threading.Lock)

    # -- the websocket handshake --------------------------------------------------------------
    def origin_allowed(self, origin: str | None) -> bool:
        """True for a handshake without Origin (a program) or with one of :attr:`origins`."""
        if origin is None:
            return True
        return _origin_key(origin) in self.origins

    def _gate(self, inner):
        """websockets' ``process_request``: 403 for a websocket upgrade from a foreign
        origin, else viser's own (which serves the page's files)."""
        import http

        def process_request(connection, request):
            if request.headers.get("Upgrade", "").lower() == "websocket":
                origin = request.headers.get("Origin")
                if not self.origin_allowed(origin):
                    self._refused_origin(origin, connection)
                    return connection.respond(http.HTTPStatus.FORBIDDEN,
                                              "Forbidden: this page's origin may not "
                                              "connect to the station\n")
            return inner(connection, request) if inner is not None else None

        process_request.station_origin_gate = True
        return process_request

    def _refused_origin(self, origin: str | None, connection) -> None:
        with self._lock:
            seen = origin in self.refused_origins
            self.refused_origins[origin] = self.refused_origins.get(origin, 0) + 1
            log = not seen and len(self.refused_origins) <= MAX_LOGGED_ORIGINS
        if log:
            self.report("security", {"refused": "origin", "origin": str(origin)[:200],
                                     "address": _address(connection)})

    # -- messages -----------------------------------------------------------------------------
    def _filtered(self, dispatch, *, reports: bool):
        """A connection's (or the server's) message dispatch that drops every message type
        outside :data:`ALLOWED_MESSAGES`; ``reports``: this one counts and reports (the
        server's: every message passes through it exactly once)."""

        async def handle(client_id, message) -> None:
            if type(message) in ALLOWED_MESSAGES:
                await dispatch(client_id, message)
                return
            if not reports:
                return
            with self._lock:
                n = self.refused_messages.get(client_id, 0)
                self.refused_messages[client_id] = n + 1
            if n == 0:
                self.report("security", {"client_id": int(client_id),
                                         "refused": type(message).__name__,
                                         "address": self._client_address(client_id)})

        return handle

    def _client_address(self, client_id) -> str:
        connection = self._ws._live_connections.get(client_id)  # noqa: SLF001
        return _address(connection)

    def install(self, server) -> None:
        """Hook the guard into ``server`` (a started ``viser.ViserServer``): the message
        filter on the server and on every connection (from its first moment: viser's
        infra-level connect callbacks run before the connection's first message is read),
        viser's share-tunnel handlers removed outright, and the origin gate in the
        websockets server's ``process_request``. Raises RuntimeError when viser's
        internals are not where this version expects them (fail closed: the station does
        not start with its doors open)."""
        ws = server._websock_server  # noqa: SLF001
        self._ws = ws
        for kind in (_messages.ShareUrlRequest, _messages.ShareUrlDisconnect):
            ws._incoming_handlers.pop(kind, None)  # noqa: SLF001
        ws._handle_incoming_message = self._filtered(  # noqa: SLF001
            ws._handle_incoming_message, reports=True)  # noqa: SLF001

        def on_connection(connection) -> None:
            connection._handle_incoming_message = self._filtered(  # noqa: SLF001
                connection._handle_incoming_message, reports=False)  # noqa: SLF001
            # the handshake was accepted before the gate was installed (the moment
            # between viser's start and install): the origin is checked here too
            raw = ws._live_connections.get(connection.client_id)  # noqa: SLF001
            request = getattr(raw, "request", None)
            origin = None if request is None else request.headers.get("Origin")
            if not self.origin_allowed(origin):
                connection._handle_incoming_message = self._filtered(  # noqa: SLF001
                    _drop, reports=False)
                self._refused_origin(origin, raw)
                asyncio.ensure_future(raw.close(1008, "origin not allowed"))

        ws.on_client_connect(on_connection)
        for connection_id in list(ws._client_state_from_id):  # noqa: SLF001
            raw = ws._live_connections.get(connection_id)  # noqa: SLF001
            if raw is not None:  # connected before the guard: close, it reconnects
                asyncio.run_coroutine_threadsafe(raw.close(1012, "restart"),
                                                 ws._background_event_loop)  # noqa: SLF001
        websockets_server = _websockets_server(ws)
        websockets_server.process_request = self._gate(websockets_server.process_request)


async def _drop(_client_id, _message) -> None:
    return None


def _address(connection) -> str:
    try:
        return str(connection.remote_address[0])
    except (AttributeError, IndexError, TypeError):
        return "unknown"


def _websockets_server(ws):
    """The ``websockets.asyncio.server.Server`` viser's infra server listens with.

    viser keeps it only as a local of its ``start_server`` coroutine (``serve_future``,
    suspended while the server runs); it is read from that task's frame on viser's own
    event loop."""
    import websockets.asyncio.server

    loop = ws._background_event_loop  # noqa: SLF001

    async def find():
        for task in asyncio.all_tasks():
            coro = task.get_coro()
            frame = getattr(coro, "cr_frame", None)
            if frame is not None and coro.cr_code.co_name == "start_server":
                found = frame.f_locals.get("serve_future")
                if isinstance(found, websockets.asyncio.server.Server):
                    return found
        return None

    found = asyncio.run_coroutine_threadsafe(find(), loop).result(timeout=10)
    if found is None:
        raise RuntimeError("cannot install the station's origin check: viser's websocket "
                           "server was not found (a viser version this station does not "
                           "know?)")
    return found
