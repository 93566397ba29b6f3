"""The station's control socket: ``station ctl``'s commands run as the console's own.

``station serve`` listens on ``<db>.ctl`` (:mod:`station.ui.ctl_wire`), a Unix socket of
mode 0600 created owner-only from the start (no network port); a peer whose user is not
the station's (root aside) is refused. Each request becomes the console's typed command
(:mod:`station.session.commands`) posted to the
:class:`~station.session.controller.StationController` (one code path: the controller
runs it, logs it and publishes the view every console shows, as if it had been clicked).
A command :func:`station.session.actions.actions` does not allow now is refused with the
reason the console shows beside its button; one the controller refuses when it runs
answers with the controller's reason. Every command is in the audit trail
(``ctl_command``: the command and the peer's user id).
"""

from __future__ import annotations

import os
import pwd
import socket
import stat
import struct
import sys
import threading
from collections.abc import Callable
from pathlib import Path

from station.errors import StationError
from station.session.actions import actions
from station.session.commands import (
    Abort, AcceptFit, AssignPage, Create, Log, PaperConsent, Pause, RepeatIndividualBlock,
    SkipBreak, StartBlock, Unpause)
from station.session.view import StationView
from station.ui.ctl_wire import MAX_PATH_BYTES, ctl_path, encode, read_message
from station.vocabulary import InputSource

#: The console action each command is (the key of :func:`~station.session.actions.actions`).
ACTION_OF = {"create": "create", "consent": "consent_on_paper", "assign": "assign_screen",
             "start-block": "start_block", "pause": "pause", "continue": "unpause",
             "end-break": "skip_break", "accept-fit": "accept_fit", "reject-fit": "reject_fit",
             "repeat-individual": "repeat_block", "abort": "abort"}
#: How long a command may take in the controller before the client is told so [s].
COMMAND_TIMEOUT_S = 90.0


class Refused(Exception):
    """A request the station does not carry out; the message says why (one line)."""


def user_name(uid: int) -> str:
    try:
        return pwd.getpwuid(uid).pw_name
    except KeyError:
        return f"uid {uid}"


def status_line(view: StationView) -> str:
    """The station's state in one line (the console's status words)."""
    from station.ui.console_status import status_words  # the console's own words

    s = view.session
    if s is None:
        return "no session; create one (station ctl DB create ...)"
    who = ", ".join(f"{x.letter} {x.code}" for x in s.slots) if s.slots else s.code
    out = f"session {s.id} ({who}, protocol {s.protocol}): {status_words(s)}"
    cb = s.current_block
    if cb is not None and s.status in ("running", "paused"):
        out += f"; block {cb.ordinal + 1} {cb.kind}: {cb.n_done} of {cb.n_total} trials done"
    if s.last_trial is not None:
        out += f"; last trial {s.last_trial.ordinal + 1}: {s.last_trial.outcome}"
    if s.break_left_s is not None:
        out += f"; break {int(round(s.break_left_s))} s left"
    if s.get_ready is not None and s.get_ready.left_s is None:
        # a device session's get-ready waits for the device's stream, a browser's for pages
        device = InputSource.DEVICE in (view.input_source, *(x.input_source for x in s.slots))
        out += ("; get ready: it counts down once the device sends" if device else
                "; get ready: waiting for the participant's page to draw the task")
    elif s.get_ready is not None:
        out += f"; get ready: {s.get_ready.left_s:.1f} s"
    return out


def status_data(view: StationView, devices=()) -> dict:
    """The station's state as JSON (``station ctl DB status --json``)."""
    s = view.session
    session = None
    if s is not None:
        cb = s.current_block
        session = {
            "id": s.id, "code": s.code, "protocol": s.protocol, "status": s.status,
            "purpose": s.purpose, "paused": s.paused, "pause_reason": s.pause_reason,
            "participants": [{"letter": x.letter, "code": x.code, "input": x.input_source,
                              "screen": x.page, "consent": x.consent} for x in s.slots],
            "blocks": [{"ordinal": b.ordinal, "kind": b.kind, "status": b.status,
                        "planned": b.planned} for b in s.blocks],
            "block": None if cb is None else {
                "ordinal": cb.ordinal, "kind": cb.kind, "n_done": cb.n_done,
                "n_total": cb.n_total, "outcomes": dict(cb.outcomes)},
            "last_trial": None if s.last_trial is None else {
                "ordinal": s.last_trial.ordinal, "outcome": s.last_trial.outcome,
                "movement_time_s": s.last_trial.movement_time_s},
            "fit": None if s.fit is None else {
                "fit_id": s.fit.fit_id, "rmse_m": s.fit.rmse_m, "n_trials": s.fit.n_trials,
                "accepted": s.fit.accepted, "poor": _poor(s.fit)},
            "fit_progress": None if s.fit_progress is None else {
                "have": s.fit_progress.have, "need": s.fit_progress.need,
                "short": s.fit_progress.short},
            "tlx_due": s.tlx_due, "break_left_s": s.break_left_s,
            "get_ready_left_s": None if s.get_ready is None else s.get_ready.left_s,
        }
    return {"line": status_line(view), "message": view.message, "session": session,
            "input": view.input_source,
            "storage": {"ok": view.storage.ok, "unsaved_trials": view.storage.unsaved_trials},
            "interrupted": [r.session_id for r in view.interrupted],
            "actions": {str(k): {"enabled": a.enabled, "reason": a.reason}
                        for k, a in actions(view).items()},
            "device": [{k: v for k, v in st.items()} for st in devices]}


def _poor(fit) -> bool:
    return fit.rmse_guide.startswith("**poor**")


class CtlServer:
    """Serve ``station ctl`` on ``<db_path>.ctl`` for ``controller``; ``on_shutdown`` is
    what the console's *Shut down the station* does."""

    def __init__(self, controller, db_path: Path, on_shutdown: Callable[[], None]):
        self.c = controller
        self.db_path = Path(db_path)
        self.path = ctl_path(self.db_path)
        self.on_shutdown = on_shutdown
        self._sock: socket.socket | None = None
        self._inode: tuple[int, int] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._accept, name="station-ctl", daemon=True)

    # -- life cycle -------------------------------------------------------------------------
    def start(self) -> None:
        """Bind and listen; StationError (one line) when another station serves the
        database or the path is not ours to replace."""
        path = self.path
        if len(os.fsencode(path)) > MAX_PATH_BYTES:
            raise StationError(f"{path} is longer than a Unix socket path may be "
                               f"({MAX_PATH_BYTES} bytes): serve a database with a shorter path")
        self._clear_stale(path)
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)  # owner-only from its creation, not after a chmod
        try:
            sock.bind(str(path))
        except OSError as err:
            sock.close()
            raise StationError(f"cannot create the control socket {path}: "
                               f"{err.strerror or err}") from None
        finally:
            os.umask(old)
        os.chmod(path, 0o600)
        st = os.lstat(path)
        self._inode = (st.st_dev, st.st_ino)
        sock.listen(8)
        sock.settimeout(0.2)
        self._sock = sock
        self._thread.start()

    def refuse_if_served(self) -> None:
        """StationError when another station answers on this database's socket (or the
        path is not ours to replace); a socket left by a stopped station is removed."""
        self._clear_stale(self.path)

    def _clear_stale(self, path: Path) -> None:
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            return
        if not stat.S_ISSOCK(st.st_mode):
            raise StationError(f"{path} exists and is not a control socket: move it away")
        if st.st_uid != os.getuid():
            raise StationError(f"{path} belongs to another user (uid {st.st_uid}): "
                               "refusing to replace it")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        probe.settimeout(1.0)
        try:
            probe.connect(str(path))
        except (ConnectionRefusedError, FileNotFoundError):
            path.unlink(missing_ok=True)  # left by a station that stopped
            return
        except OSError:
            pass
        finally:
            probe.close()
        raise StationError(f"another station serves {self.db_path} ({path} answers): stop it "
                           "first")

    def close(self) -> None:
        """Stop listening and remove the socket (if it is still this server's)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        try:
            st = os.lstat(self.path)
            if (st.st_dev, st.st_ino) == self._inode:
                self.path.unlink()
        except FileNotFoundError:
            pass

    # -- serving ----------------------------------------------------------------------------
    def _accept(self) -> None:
        sock = self._sock  # set before the thread starts (close() closes it: accept raises)
        if sock is None:
            return
        while not self._stop.is_set():
            try:
                conn, _ = sock.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            threading.Thread(target=self._serve, args=(conn,), name="station-ctl-client",
                             daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        try:
            conn.settimeout(COMMAND_TIMEOUT_S + 10.0)
            uid = _peer_uid(conn)
            if uid not in (os.getuid(), 0):
                conn.sendall(encode({"ok": False, "line": f"uid {uid} may not control this "
                                     "station (only its own user)", "data": None}))
                return
            try:
                request = read_message(conn)
                reply = self.handle(request, uid)
            except (ValueError, UnicodeDecodeError) as err:
                reply = {"ok": False, "line": f"not a station ctl request: {err}", "data": None}
            conn.sendall(encode(reply))
        except OSError:
            pass  # the client went away
        except Exception as err:  # noqa: BLE001 - the server must survive any request
            print(f"station: ctl: {type(err).__name__}: {err}", file=sys.stderr)
        finally:
            conn.close()

    def handle(self, request: dict, uid: int) -> dict:
        """Carry out one request: ``{"ok", "line", "data"}``."""
        name = request.get("command")
        args = request.get("args") or {}
        if not isinstance(args, dict):
            return {"ok": False, "line": "args must be a JSON object", "data": None}
        try:
            if name == "status":
                view = self.c.view
                devices = self.c.device.statuses() if self.c.device is not None else ()
                return {"ok": True, "line": status_line(view),
                        "data": status_data(view, devices)}
            if name == "shutdown":
                if not args.get("yes"):
                    raise Refused("shutdown needs --yes")
                self.c.post(Log("ctl_command", {"command": name, "uid": uid}))
                self.on_shutdown()
                return {"ok": True, "line": "the station is shutting down (an open session "
                                            "is marked interrupted)", "data": None}
            if name not in ACTION_OF:
                raise Refused(f"unknown command {name!r}")
            command = self._command(name, args, uid)
            return {"ok": True, "line": self._run(name, command, uid), "data": None}
        except Refused as why:
            return {"ok": False, "line": str(why), "data": None}

    def _command(self, name: str, args: dict, uid: int):
        """The console's command for ``name``, if the console would allow it now."""
        view = self.c.view
        state = actions(view)[ACTION_OF[name]]
        if not state.enabled:
            raise Refused(state.reason)
        s = view.session
        if name == "create":
            protocol = args.get("protocol") or self.c.default_protocol.name
            loaded = self.c.protocols.get(protocol)
            if loaded is None:
                raise Refused(f"unknown protocol {protocol!r}; valid: {', '.join(self.c.protocols)}")
            pair = loaded.protocol.participants_per_session == 2
            if not pair and (args.get("code_b") or args.get("input_b")):
                raise Refused(f"protocol {protocol!r} has one participant: --code-b and "
                              "--input-b are for a two-participant protocol")
            return Create(code=str(args.get("code") or ""), protocol=protocol,
                          input_source=str(args.get("input") or InputSource.BROWSER),
                          purpose=str(args.get("purpose") or "study"),
                          second_code=str(args.get("code_b") or "") if pair else "",
                          second_input_source=args.get("input_b") if pair else None)
        if name == "consent":
            if not args.get("on_paper"):
                raise Refused("consent --on-paper records a signed paper form; a participant "
                              "answers on screen themselves")
            slot = {"A": 0, "B": 1}.get(args.get("participant") or "A")
            if slot is None:
                raise Refused("--participant is A or B")
            if slot == 1 and not s.slots:
                raise Refused("this session has one participant: there is no B")
            if s.slots and s.slots[slot].consent is not None:
                raise Refused(f"participant {s.slots[slot].letter} has answered the consent "
                              "form already")
            return PaperConsent(confirmed_by=f"{user_name(uid)} (station ctl)", slot=slot)
        if name == "assign":
            slot = {"A": 0, "B": 1}.get(args.get("slot") or "")
            screen = str(args.get("screen"))
            if slot is None:
                raise Refused("the participant is A or B")
            if screen.lower() == "none":
                return AssignPage(slot=slot, client_id=None)
            try:
                client_id = int(screen)
            except ValueError:
                raise Refused(f"SCREEN is the number a participant page shows (or none), "
                              f"not {screen!r}") from None
            return AssignPage(slot=slot, client_id=client_id)
        if name == "accept-fit":
            if _poor(s.fit) and not args.get("yes"):
                raise Refused(f"fit {s.fit.fit_id} is poor (RMSE {1000 * s.fit.rmse_m:.1f} mm:"
                              " the robot will not move like this participant); accept-fit "
                              "--yes accepts it anyway, as the console's second press does")
            return AcceptFit(accepted=True)
        if name == "abort" and not args.get("yes"):
            raise Refused("abort needs --yes")
        return {"start-block": StartBlock, "pause": Pause, "continue": Unpause,
                "end-break": SkipBreak, "reject-fit": lambda: AcceptFit(accepted=False),
                "repeat-individual": RepeatIndividualBlock,
                "abort": lambda: Abort(reason="operator")}[name]()

    def _run(self, name: str, command, uid: int) -> str:
        """Post ``command`` as the console does and wait for its outcome."""
        done = threading.Event()
        outcome: list = []

        def reply(error: str | None) -> None:
            outcome.append(error)
            done.set()

        self.c.post(Log("ctl_command", {"command": name, "uid": uid}))
        self.c.post(command, reply=reply)
        if not done.wait(COMMAND_TIMEOUT_S):
            raise Refused(f"the station did not finish {name} within {COMMAND_TIMEOUT_S:g} s "
                          "(it may still; see status)")
        if outcome[0] is not None:
            raise Refused(outcome[0])
        view = self.c.view
        return f"{name}: {view.message}" if view.message else f"{name}: done; {status_line(view)}"


def _peer_uid(conn: socket.socket) -> int:
    """The user id of the process at the other end (SO_PEERCRED: pid, uid, gid)."""
    creds = conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    return struct.unpack("3i", creds)[1]
