"""`station serve`: one viser server, the live loop, the operator console and participant screens.

Every client first sees the participant screen with a collapsed "Operator" login. A client
that enters the operator token gets the console instead (built on that client only); all
other clients only ever see the participant screen. A UI thread refreshes every client at
about 60 Hz from the controller's view and the loop's snapshot, and hands the newest
dragged handle position to the browser input; nothing the browser does runs on the loop
thread.
"""

from __future__ import annotations

import dataclasses
import math
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import viser

from station.session.commands import (
    AssignPage, ClientDisconnected, Consent, Log, TaskShown, TlxDraft, TlxPairs, TlxRatings)
from station.session.view import Screen, SessionView, StationView
from station.ui.auth import (LoginThrottle, client_address, is_own_host, load_or_create_token,
                             own_host_addresses)
from station.ui.console import OperatorPanel
from station.ui.guard import ViserGuard, station_origins
from station.ui.layout import LAYER_Z, SCENE_UNITS_PER_M, TaskGeometry, TaskViewport
from station.ui.operator import ADDRESS_MAX_ATTEMPTS, OperatorLogin
from station.ui.participant import (DEVICE_LOST_TEXT, task_instructions,
                                    ParticipantScreen)
from station.ui.robot_view import RobotView
from station.vocabulary import InputSource, Phase

GET_READY_RENDER_TIMEOUT_S = 30.0
"""How long a participant page may take to answer that it drew the task [s] (a page in
software WebGL beside a busy console can take over 10 s; the count waits for it)."""
UI_RATE_HZ = 64.0  # a little above 60 Hz, so that jitter still leaves >= 60 updates/s
WAITING_TEXT = "## Please wait\nThe operator is preparing the next step."


def unassigned_text(client_id: int) -> str:
    """A two-participant session's page that is nobody's screen yet."""
    return (f"## Screen {client_id}\nThis screen is not assigned to a participant yet: the "
            f"operator assigns it to participant A or B (Participants, screen {client_id}).")


@dataclass
class _Client:
    handle: viser.ClientHandle
    screen: ParticipantScreen
    role: str = "participant"
    panel: OperatorPanel | None = None
    shown: tuple = ()
    trial_key: object = None
    plan_node: viser.LineSegmentsHandle | None = None
    robot: RobotView | None = None
    last_handle_t: float = 0.0
    extra: dict = field(default_factory=dict)
    gone: bool = False  # disconnected: the UI loop stops updating it
    address: str = ""
    connected_at: float = 0.0
    slot_label: str | None = None  # the participant letter the page shows (dyads)
    login: OperatorLogin | None = None


def not_assigned_text(client_id: int) -> str:
    """A one-participant session's page that is not the participant's screen."""
    return (f"## Screen {client_id}, not assigned\nThis page is not the participant's screen. "
            f"The operator can make it theirs (Participants, screen {client_id}).")


def first_page(pages) -> int | None:
    """The page a one-participant session binds when it has none: the participant page
    connected first (``pages``: (client id, address, connected at))."""
    return min(pages, key=lambda p: (p[2], p[0]))[0] if pages else None


def arm_points(slots, lane_snapshots) -> tuple:
    """A two-participant session's 3D view: the snapshot each arm (A left, B right)
    follows, by the lane its participant moves in the running block (set 1: each their
    own point; coupled: both the one point); None: that participant is in no lane, and
    the arm rests over the start."""
    return tuple(lane_snapshots[x.lane] if x.lane is not None else None for x in slots)


def get_ready_markdown(get_ready) -> str | None:
    """The participant's get-ready line (a :class:`~station.session.view.GetReadyView`)."""
    if get_ready is None:
        return None
    if get_ready.left_s is None:
        return "## Get ready"
    return f"## Get ready\nThe first target appears in **{max(1, math.ceil(get_ready.left_s))} s**."


def viewport_for(protocol) -> TaskViewport:
    """The part of the task plane every screen shows: start, all targets, obstacles."""
    t = protocol.task
    import math

    d = max(t.distances_m)
    ux, uy = math.cos(math.radians(t.direction_deg)), math.sin(math.radians(t.direction_deg))
    sx, sy = t.start_m
    cx, cy = sx + 0.5 * d * ux, sy + 0.5 * d * uy
    margin = 0.04 + max(t.widths_m)
    half_w = 0.5 * abs(d * ux) + margin + 0.5 * t.obstacle_length_m
    half_h = 0.5 * abs(d * uy) + margin + 0.5 * t.obstacle_length_m * abs(ux)
    return TaskViewport(center_xy=(cx, cy), size_m=(2 * max(half_w, 0.06), 2 * half_h))


class StationApp:
    """The viser side of the station."""

    def __init__(self, controller, db_path: Path, host: str = "127.0.0.1", port: int = 8080,
                 allow_origins: tuple[str, ...] = ()):
        self.c = controller
        self.db_path = Path(db_path)
        self.token = load_or_create_token(self.db_path)
        self.throttle = LoginThrottle()  # per page
        # per address, only for addresses other than this machine's (docs/operator.md)
        self.address_throttle = LoginThrottle(max_attempts=ADDRESS_MAX_ATTEMPTS)
        self.own_addresses = own_host_addresses()
        origins = station_origins(host, 0, allow_origins)  # bad --allow-origin: before start
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.port = self.server.get_port()
        self.host = host
        self.guard = ViserGuard(station_origins(host, self.port, allow_origins) | origins,
                                report=lambda kind, detail: controller.post(Log(kind, detail)))
        try:
            self.guard.install(self.server)
        except BaseException:
            self.server.stop()
            raise
        self.clients: dict[int, _Client] = {}
        self._lock = threading.Lock()
        self.shutdown_requested = threading.Event()
        self.viewport = viewport_for(controller.default_protocol.protocol)
        self.frames = 0
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._ui_loop, name="station-ui", daemon=True)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host  # IPv6 literal
        return f"http://{host}:{self.port}"

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.server.stop()

    def show_stopped(self) -> None:
        """Tell every page the station has stopped (before the server goes away), so no
        page waits for a station that will not come back."""
        self._stop.set()
        self._thread.join(5)  # the UI loop would draw over it
        with self._lock:
            clients = list(self.clients.values())
        for st in clients:
            try:
                if st.panel is not None:
                    st.panel.show_stopped()
                else:
                    st.screen.show_stopped()
                st.handle.flush()
            except Exception:  # noqa: BLE001 - a page that went away needs no word
                continue
        self.server.flush()

    # -- clients ----------------------------------------------------------------------------
    def _on_connect(self, client: viser.ClientHandle) -> None:
        screen = ParticipantScreen(client, self.viewport)
        address = client_address(self.server, client.client_id)
        state = _Client(client, screen, address=address, connected_at=time.time())
        with self._lock:
            self.clients[client.client_id] = state
        remote = not is_own_host(address, self.own_addresses)
        state.login = OperatorLogin(
            client, self.token, self._on_login, throttle=self.throttle,
            client_key=client.client_id, on_attempt=self._on_login_attempt, address=address,
            address_throttle=self.address_throttle if remote else None)
        self.c.post(Log("client_connected", {"client_id": client.client_id}))

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            state = self.clients.pop(client.client_id, None)
        if state is not None:
            state.gone = True
            if state.login is not None:
                state.login.flush()
            self.throttle.forget(client.client_id)
            self.c.post(ClientDisconnected(client_id=client.client_id, role=state.role))

    def _on_login_attempt(self, ok: bool, detail: dict) -> None:
        """Failed logins go to ``events`` coalesced (:class:`OperatorLogin`: at most one row
        per page per lock window, with a count; the address and client, never the token);
        a successful one is the ``operator_login`` event logged when the console is built."""
        if not ok:
            self.c.post(Log("operator_login_failed", detail))

    def _on_login(self, client: viser.ClientHandle) -> None:
        with self._lock:
            state = self.clients.get(client.client_id)
        if state is None:
            return
        state.screen.close()
        state.screen.task.hide()
        state.role = "operator"
        state.panel = OperatorPanel(client, self.c, self.db_path, self.request_shutdown)
        state.robot = RobotView(client, self.viewport)
        self.c.post(Log("operator_login", {"client_id": client.client_id,
                                           "address": client_address(self.server, client.client_id)}))

    def request_shutdown(self) -> None:
        self.c.post(Log("shutdown_requested", {}))
        self.shutdown_requested.set()

    # -- the UI loop --------------------------------------------------------------------------
    def _ui_loop(self) -> None:
        period = 1.0 / UI_RATE_HZ
        next_t = time.monotonic()
        last_slow = 0.0
        while not self._stop.is_set():
            next_t += period
            view = self.c.view
            loop = self.c.loop
            snap = loop.snapshot if loop is not None else None
            dyad = view.session is not None and bool(view.session.slots)
            # the second point (two lanes: a two-participant session's individual set)
            snap2 = loop.snapshot_of(1) if dyad and loop is not None and \
                len(getattr(loop, "lanes", ())) > 1 else None
            now = time.monotonic()
            slow = now - last_slow >= 0.25
            stats = None
            if slow:
                last_slow = now
                if loop is not None:
                    stats = loop.stats.summary()
            with self._lock:
                clients = list(self.clients.values())
            # the device's live status (shared memory, a few microseconds): every frame, so
            # the console's device line turns STALE within a frame of the loop's rule
            device = self.c.device
            devices = device.statuses() if device is not None and \
                InputSource.DEVICE in self.c.slot_inputs else ()
            newest = None
            pages = [(x.handle.client_id, x.address, x.connected_at) for x in clients
                     if x.role == "participant" and not x.gone] if slow else None
            if pages is not None:
                self._bind_first_page(view, pages)
            for st in clients:
                if st.gone:  # went away since the list was taken
                    continue
                try:
                    if slow and st.login is not None and st.role == "participant":
                        st.login.tick()  # a locked page counts down
                    if st.role == "operator":
                        assert st.panel is not None  # set right after the role (login)
                        self._refresh_operator(st, view, snap, stats, slow, snap2)
                        st.panel.refresh_device(devices, now)
                        if pages is not None:
                            st.panel.refresh_pages(view, pages)
                    elif dyad:
                        self._refresh_slot_page(st, view, (snap, snap2), devices)
                    else:
                        h = self._refresh_participant(st, view, snap, devices)
                        if h is not None and (newest is None or h.t > newest.t):
                            newest = h
                    # the updates went into this client's own buffer, which viser sends in
                    # windows of 1/60 s unless flushed: flush it, or the page gets ~57/s
                    st.handle.flush()
                except Exception:  # a client that went away mid-update
                    continue
            if newest is not None and newest.t > getattr(self, "_handle_t", 0.0):
                self._handle_t = newest.t
                self.c.drag.set_handle(newest.xy[0], newest.xy[1], newest.t)
            self.server.flush()
            self.frames += 1
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_t = time.monotonic()

    def _refresh_operator(self, st: _Client, view: StationView, snap, stats, slow,
                          snap2=None) -> None:
        assert st.panel is not None and st.robot is not None  # an operator's page has both
        if slow:
            st.panel.refresh(view, stats, robot_saturated=st.robot.saturated)
        s = view.session
        arms = arm_points(s.slots, (snap, snap2)) if s is not None and s.slots else None
        st.robot.update(s.setup if s is not None else None, snap, time.monotonic(),
                        arms=arms)

    def _refresh_slot_page(self, st: _Client, view: StationView, snaps, devices=()) -> None:
        """A page of a two-participant session: the screen of the participant it is
        assigned to (large letter on top), or "not assigned"."""
        s = view.session
        assert s is not None  # called for a two-participant session only
        cid = st.handle.client_id
        slot = next((x for x in s.slots if x.page == cid), None)
        label = None if slot is None else f"# Participant {slot.letter}"
        if st.slot_label != label:
            st.slot_label = label
            st.screen.set_slot_label(label)
        key: tuple[object, ...]
        if slot is None:
            key = ("unassigned", s.id)
            if st.shown != key:
                st.shown = key
                st.screen.show_waiting(unassigned_text(cid))
            return
        c = self.c
        screen = slot.screen
        key = (screen, s.id, s.status, slot.slot)
        lost = any(d["stale"] for d in devices if d["slot"] == slot.slot) and \
            slot.input_source == InputSource.DEVICE
        if screen is Screen.CONSENT and st.shown != key:
            st.shown = key
            k = slot.slot
            st.screen.show_consent(s.consent_text,
                                   on_agree=lambda: c.post(Consent(agreed=True, slot=k)),
                                   on_decline=lambda: c.post(Consent(agreed=False, slot=k)))
        elif screen is Screen.TASK:
            st.shown = key
            snap = snaps[slot.lane] if slot.lane is not None and slot.lane < len(snaps) else None
            lane_view = dataclasses.replace(s, setup=slot.setup)
            h = self._draw_task(st, lane_view, snap, slot.input_source, lost)
            drags = c.drags
            drag = drags[slot.slot] if slot.slot < len(drags) else None
            if h is not None and drag is not None and h.t > st.last_handle_t:
                st.last_handle_t = h.t
                drag.set_handle(h.xy[0], h.xy[1], h.t)
        elif screen is Screen.WAITING and st.shown != (key, slot.waiting_text, lost):
            st.shown = (key, slot.waiting_text, lost)
            st.screen.show_waiting(DEVICE_LOST_TEXT if lost else slot.waiting_text)
        elif screen is Screen.TLX and st.shown != key:
            st.shown = key
            engine = c.engine  # its protocol is immutable: safe to read here
            step = engine.protocol.tlx.step if engine is not None else 5
            k = slot.slot
            st.screen.show_tlx(lambda ratings: c.post(TlxRatings(ratings=ratings, slot=k)),
                               step=step, draft=dict(slot.tlx_draft),
                               on_answer=lambda scale, v: c.post(TlxDraft(scale, v, slot=k)))
        elif screen is Screen.PAIRS and st.shown != key:
            st.shown = key
            k = slot.slot
            st.screen.show_pairs(list(slot.pairs or ()), lambda choices: c.post(
                TlxPairs(choices=[tuple(ch) for ch in choices], slot=k)),
                stored_ratings=dict(slot.ratings) if slot.ratings else None)
        elif screen is Screen.BREAK:
            st.shown = key
            st.screen.show_break(s.break_left_s or 0.0)
        elif screen is Screen.THANKS and st.shown != key:
            st.shown = key
            st.screen.show_thanks()
        elif screen is Screen.ENDED and st.shown != key:
            st.shown = key
            st.screen.show_ended()

    def _bind_first_page(self, view: StationView, pages) -> None:
        """A one-participant session without a participant screen takes the first page
        (the operator can choose another in Participants)."""
        s = view.session
        if s is None or s.slots or s.page is not None or not s.is_open:
            return
        cid = first_page(pages)
        key = (s.id, cid, view.version)  # once per state of the view (the controller
        if cid is not None and getattr(self, "_auto_bound", None) != key:  # ignores repeats)
            self._auto_bound = key
            self.c.post(AssignPage(slot=0, client_id=cid, auto=True))

    def _refresh_participant(self, st: _Client, view: StationView, snap, devices=()):
        screen = view.screen
        lost = any(d["stale"] for d in devices)  # a device session's device is not connected
        s = view.session
        cid = st.handle.client_id
        if s is not None and s.page != cid and s.is_open:
            # not the participant's screen: no form, no task
            key: tuple[object, ...] = ("not assigned", s.id)
            if st.shown != key:
                st.shown = key
                st.screen.show_waiting(not_assigned_text(cid))
            return None
        key = (screen, s.id if s else None, s.status if s else None)
        session_id = s.id if s else None
        c = self.c
        if screen is Screen.CONSENT and st.shown != key:
            assert s is not None  # the screens but WAITING belong to a session
            st.shown = key
            st.screen.show_consent(s.consent_text,
                                   on_agree=lambda: c.post(Consent(agreed=True, client_id=cid)),
                                   on_decline=lambda: c.post(Consent(agreed=False,
                                                                     client_id=cid)))
        elif screen is Screen.TLX and st.shown[:1] != (Screen.TLX,):
            assert s is not None
            st.shown = (Screen.TLX, session_id)
            engine = c.engine  # its protocol is immutable: safe to read here
            step = engine.protocol.tlx.step if engine is not None else 5
            st.screen.show_tlx(lambda ratings: c.post(TlxRatings(ratings=ratings, client_id=cid)),
                               step=step, draft=dict(s.tlx_draft),
                               on_answer=lambda scale, v: c.post(TlxDraft(scale, v)))
        elif screen is Screen.PAIRS and st.shown[:1] != (Screen.PAIRS,):
            assert s is not None and s.pairs is not None  # set with the PAIRS screen
            st.shown = (Screen.PAIRS, session_id)
            st.screen.show_pairs(list(s.pairs), lambda choices: c.post(
                TlxPairs(choices=[tuple(ch) for ch in choices], client_id=cid)),
                stored_ratings=dict(s.ratings) if s.ratings else None)
        elif screen is Screen.BREAK:
            assert s is not None
            st.shown = (Screen.BREAK,)
            st.screen.show_break(s.break_left_s or 0.0)
        elif screen is Screen.THANKS and st.shown[:1] != (Screen.THANKS,):
            st.shown = (Screen.THANKS,)
            st.screen.show_thanks()
        elif screen is Screen.ENDED and st.shown[:1] != (Screen.ENDED,):
            st.shown = (Screen.ENDED,)
            st.screen.show_ended()
        elif screen is Screen.WAITING and st.shown[:2] != (Screen.WAITING, lost):
            st.shown = (Screen.WAITING, lost)
            st.screen.show_waiting(DEVICE_LOST_TEXT if lost else WAITING_TEXT)
        elif screen is Screen.TASK:
            assert s is not None
            st.shown = (Screen.TASK,)
            return self._draw_task(st, s, snap, view.input_source, lost)
        return None

    def _draw_task(self, st: _Client, s: SessionView, snap, input_source=InputSource.BROWSER,
                   device_lost: bool = False):
        """Update a participant's task view; returns its handle sample."""
        setup = s.setup
        if setup is None or snap is None:
            return None
        task = st.screen.task
        key = (s.id, id(setup))
        confirm = False
        if st.trial_key != key:
            st.trial_key = key
            g = setup.geom
            geometry = TaskGeometry((g.start_x, g.start_y), (g.target_x, g.target_y),
                                    0.5 * g.target_width_m, (g.obstacle_ax, g.obstacle_ay),
                                    (g.obstacle_bx, g.obstacle_by), setup.rules.point_radius_m)
            first = st.screen.screen != Screen.TASK  # a new block: the handle starts on the start dot
            st.screen.show_task(geometry, reset_handle=first,
                                instructions=task_instructions(
                                    input_source == InputSource.DEVICE, setup.obstacle))
            self._draw_plan_path(st, s.plan_path)
            confirm = s.get_ready is not None
        st.screen.set_get_ready(get_ready_markdown(s.get_ready))
        st.screen.set_notice(DEVICE_LOST_TEXT if device_lost else None)
        if confirm:  # after the get-ready line: a page that answered has drawn it too
            self._confirm_drawn(st)
        live = snap.tag is setup.tag and snap.phase in (Phase.REACH, Phase.DWELL)
        plan_xy = (snap.ref_x, snap.ref_y) if (live and snap.ref_x is not None and
                                              s.plan_path is not None) else None
        task.update((snap.x, snap.y), live, live and setup.obstacle, plan_xy)
        if st.plan_node is not None:
            st.plan_node.visible = live
        return st.screen.handle_position()

    def _confirm_drawn(self, st: _Client) -> None:
        """Tell the controller once the page has drawn the task (the get-ready counts from
        then): a render request queued after the task's messages is answered only after the
        page has applied and rendered them. Off the UI thread: it takes a round trip."""
        client_id, handle, c = st.handle.client_id, st.handle, self.c

        def confirm() -> None:
            try:
                handle.flush()
                handle.get_render(height=32, width=32, timeout=GET_READY_RENDER_TIMEOUT_S)
                rendered = True
            except Exception:  # noqa: BLE001 - no answer: count from the sending instead
                rendered = False
            c.post(TaskShown(client_id=client_id, rendered=rendered))

        threading.Thread(target=confirm, name="station-task-shown", daemon=True).start()

    def _draw_plan_path(self, st: _Client, path) -> None:
        if st.plan_node is not None:
            st.plan_node.remove()
            st.plan_node = None
        if not path or len(path) < 2:
            return
        s = SCENE_UNITS_PER_M
        pts = np.array([(x * s, y * s, LAYER_Z["plan"]) for x, y in path])
        segs = np.stack([pts[:-1], pts[1:]], axis=1)
        st.plan_node = st.handle.scene.add_line_segments(
            "/task/items/plan_path", segs, (90, 160, 255), thickness=2.0,
            thickness_units="screen", visible=False)


def check_bindable(host: str) -> None:
    """Raise StationError unless a TCP server can listen on ``host``.

    viser tries to bind in a background thread and, when every attempt fails (an address
    of no local interface, a name that does not resolve), never signals that it is ready:
    ``ViserServer()`` would then wait forever without a word. So the address is tried
    here first, on an ephemeral port.
    """
    import socket

    from station.errors import StationError

    try:
        infos = socket.getaddrinfo(host, 0, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (OSError, UnicodeError, ValueError) as err:
        raise StationError(f"cannot listen on --host {host!r}: the address does not resolve "
                           f"({getattr(err, 'strerror', None) or err})") from None
    family, kind, proto, _, address = infos[0]
    try:
        with socket.socket(family, kind, proto) as sock:
            sock.bind(address)
    except OSError as err:
        raise StationError(f"cannot listen on --host {host!r}: {err.strerror or err} (use an "
                           "address of this machine, e.g. 127.0.0.1)") from None


def serve_command(args) -> int:
    """Entry point of ``station serve``.

    Every argument is checked (protocol, database, ports, bind address, token file) before
    the station starts, so bad input gives one error line and leaves the database as it was.
    """
    import sys

    from station.errors import StationError
    from station.protocol.load import list_builtin, load_protocol
    from station.session.controller import StationController
    from station.store.db import Store
    from station.ui.auth import TokenFileError

    if not 0 < args.port < 65536 or not 0 <= args.udp_port < 65535:
        raise StationError(f"--port and --udp-port must be valid port numbers, and "
                           f"--udp-port leaves the next one for participant B "
                           f"(got {args.port}, {args.udp_port})")
    max_force = getattr(args, "device_max_force", 200.0)
    max_position = getattr(args, "device_max_position", 2.0)
    for flag, value in (("--device-max-force", max_force),
                        ("--device-max-position", max_position)):
        if not (math.isfinite(value) and value > 0):
            raise StationError(f"{flag} must be a finite number > 0 (got {value!r})")
    check_bindable(args.host)
    allow_origins = tuple(getattr(args, "allow_origin", None) or ())
    try:
        station_origins(args.host, args.port, allow_origins)
    except ValueError as err:
        raise StationError(str(err)) from None
    if getattr(args, "lsl", False):
        from station.loop.lsl import require_pylsl

        require_pylsl()  # no pylsl: one error line, nothing started or opened
    default = load_protocol(args.protocol)
    protocols = {name: load_protocol(name) for name in list_builtin()}
    protocols[default.name] = default
    from station.loop.udp_input import open_socket
    from station.store.lock import refuse_if_held

    refuse_if_held(Path(args.db))  # before the ports: the message names the running station

    # bound for the station's lifetime: a device can connect before any session. The next
    # port is participant B's own (a dyad's second device may send there instead of
    # slot 1 to the station's port)
    sockets = []
    port_b = 0 if args.udp_port == 0 else args.udp_port + 1
    for port, whose in ((args.udp_port, "the device"), (port_b, "participant B's device")):
        try:
            sockets.append(open_socket("127.0.0.1", port))
        except OSError as err:
            for sock in sockets:
                sock.close()
            raise StationError(f"cannot listen for {whose} on UDP 127.0.0.1:{port}: "
                               f"{err.strerror or err} (another station running? use "
                               "--udp-port: it and the next port are the station's)") from None
    udp_socket, udp_socket_b = sockets
    try:
        store = Store.open(args.db, hold_as="serve")  # one station per database
    except BaseException:
        for sock in sockets:
            sock.close()
        raise
    try:
        load_or_create_token(Path(args.db))
    except (TokenFileError, OSError) as err:
        store.close()
        for sock in sockets:
            sock.close()
        raise StationError(f"operator token: {err}") from None
    lsl = None
    if getattr(args, "lsl", False):
        from station.loop.lsl import LslOutlets

        lsl = LslOutlets(store.station_id, rate_hz=default.protocol.loop.recording_rate_hz)
    controller = StationController(store, default, protocols=protocols, lsl=lsl,
                                   udp_socket=udp_socket, udp_socket_b=udp_socket_b,
                                   device_max_force_n=max_force,
                                   device_max_position_m=max_position)
    from station.ui.ctl import CtlServer

    # station ctl: the console's commands over DB.ctl; refused at once when another
    # station answers there (before anything is marked interrupted), served once the
    # station has started
    ctl = CtlServer(controller, Path(args.db), lambda: app.request_shutdown())
    try:
        ctl.refuse_if_served()
    except StationError:
        store.close()
        for sock in sockets:
            sock.close()
        raise
    controller.start()
    for r in controller.interrupted:
        print(f"interrupted session {r.session_id} ({r.code}, protocol {r.protocol!r}, started "
              f"{r.started_at or 'never'}): finished trials per block "
              f"{list(r.finished_trials)}; resume it in the console (Session)")
    app = StationApp(controller, Path(args.db), host=args.host, port=args.port,
                     allow_origins=allow_origins)
    app.start()
    served: CtlServer | None = ctl
    try:
        ctl.start()
    except StationError as err:
        print(f"note: station ctl is not available: {err}", file=sys.stderr)
        served = None
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"WARNING: bound to {args.host}: other machines on the network can reach the "
              "station (the operator token still guards the console)", file=sys.stderr)
    if app.port != args.port:
        print(f"note: port {args.port} was busy; using {app.port}", file=sys.stderr)
    # installed before the URL is printed: whoever reads it may stop the station at once, and
    # Ctrl-C, `kill` and systemd all get the same clean stop
    def on_signal(signum: int, _frame: object) -> None:
        how = "interrupted" if signum == signal.SIGINT else "terminated (SIGTERM)"
        print(f"station: {how}, shutting down", file=sys.stderr)
        app.shutdown_requested.set()

    signal.signal(signal.SIGTERM, on_signal)
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:  # a background job ignores it
        signal.signal(signal.SIGINT, on_signal)
    if store.station_lock is not None:
        store.station_lock.set_url(app.url)  # a second station's refusal names it
    print(f"station serving protocol {default.name!r} with database {args.db}")
    print(f"  URL:            {app.url}")
    print(f"  port:           {app.port}")
    print(f"  operator token: {app.token}   (also in {args.db}.token, owner-only)")
    print(f"  device UDP:     127.0.0.1:{controller.udp_port} (STN1, docs/udp.md; limits "
          f"{max_force:g} N, {max_position:g} m; read by sessions with the device input; "
          "slot 0 = participant A, slot 1 = participant B of a dyad)")
    print(f"  B's device UDP: 127.0.0.1:{controller.udp_port_b} (participant B of a dyad, "
          "any slot; or slot 1 to the port above)")
    if lsl is not None:
        print(f"  LSL streams:    {lsl.state_name}, {lsl.markers_name} (docs/lsl.md)")
    if served is not None:
        print(f"  control:        {served.path} (station ctl {args.db} COMMAND; owner-only)")
    sys.stdout.flush()

    while not app.shutdown_requested.wait(0.5):
        pass
    if served is not None:
        served.close()
    app.show_stopped()
    controller.stop()
    time.sleep(0.5)  # let the pages receive the last words before the server closes
    app.stop()
    if lsl is not None:
        lsl.close()
    for sock in sockets:
        sock.close()
    store.close()
    return 0
