"""``station ctl DB COMMAND``: the operator's console commands from a shell.

Talks to the station serving ``DB`` over its owner-only control socket ``DB.ctl``
(:mod:`station.ui.ctl_wire`; the server is :mod:`station.ui.ctl`). Each command prints one
line (``status --json``: one JSON object) and exits 0, or prints the station's reason
(the console's own words) and exits 1 when the command is not allowed now. Before it
connects it refuses, in one line each: no socket (no station serving ``DB``), a socket
owned by another user or open to others, and a socket no station listens on.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import stat
import sys
from pathlib import Path

from station.errors import StationError
from station.ui.ctl_wire import ctl_path, encode, read_message

#: How long a command may take in the station (a create starts the loop process) [s].
TIMEOUT_S = 120.0
_CONFIRM = {"abort": "`abort` ends the open session for good (its running trial is "
                     "aborted and nothing more is recorded): add --yes to confirm",
            "shutdown": "`shutdown` stops the station (an open session is marked "
                        "interrupted and can be resumed): add --yes to confirm"}


def add_ctl_parser(sub, parser_class) -> None:
    """The ``ctl`` subcommand and its commands (the console's own)."""
    c = sub.add_parser("ctl", help="the operator console's commands from a shell (talks to "
                                   "the running `station serve` of DB over DB.ctl)")
    c.add_argument("db", type=Path, metavar="DB", help="the database the station serves")
    cs = c.add_subparsers(dest="ctl_command", required=True, parser_class=parser_class,
                          metavar="COMMAND")
    s = cs.add_parser("status", help="the station's state in one line")
    s.add_argument("--json", action="store_true", help="the whole state as one JSON object")
    cr = cs.add_parser("create", help="create a session (Session: Create session)")
    cr.add_argument("--code", default="", help="participant code (default: a new pseudonym)")
    cr.add_argument("--input", required=True, choices=("browser", "device", "simulated"),
                    help="who moves the point")
    cr.add_argument("--protocol", default=None, help="protocol name (default: the station's)")
    cr.add_argument("--purpose", default="study", choices=("study", "pilot", "test", "demo"))
    cr.add_argument("--code-b", default="", help="participant B's code (two-participant "
                                                 "protocol; default: a new pseudonym)")
    cr.add_argument("--input-b", default=None, choices=("browser", "device", "simulated"),
                    help="participant B's input (default: A's)")
    co = cs.add_parser("consent", help="record a signed paper consent form")
    co.add_argument("--on-paper", action="store_true", required=True,
                    help="the participant signed the paper form (you confirm you hold it)")
    co.add_argument("--participant", default="A", choices=("A", "B"),
                    help="whose form (B: the second participant of a dyad)")
    a = cs.add_parser("assign", help="make participant page SCREEN the screen of A or B")
    a.add_argument("screen", metavar="SCREEN", help="the number the page shows, or none")
    a.add_argument("slot", metavar="A|B", choices=("A", "B"))
    for name, what in (("start-block", "start the next block"),
                       ("pause", "pause the block (the running trial is repeated)"),
                       ("continue", "continue the paused block"),
                       ("end-break", "end the break now"),
                       ("reject-fit", "reject the fit and refit"),
                       ("repeat-individual", "repeat the individual block (new trials)")):
        cs.add_parser(name, help=what)
    af = cs.add_parser("accept-fit", help="accept the fit: the robot blocks use it")
    af.add_argument("--yes", action="store_true", help="also accept a poor fit")
    for name, what in (("abort", "abort the session"), ("shutdown", "shut the station down")):
        x = cs.add_parser(name, help=what + " (needs --yes)")
        x.add_argument("--yes", action="store_true", help="confirm")


def request_of(args: argparse.Namespace) -> dict:
    """The request for the parsed command line; StationError for a missing --yes."""
    name = args.ctl_command
    if name in _CONFIRM and not args.yes:
        raise StationError(_CONFIRM[name])
    fields = {k: v for k, v in vars(args).items() if k not in ("command", "ctl_command", "db")}
    return {"command": name, "args": fields}


def check_socket(path: Path, db: Path) -> None:
    """Refuse (StationError, one line) what is not this user's station's control socket."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        raise StationError(f"no station is serving {db}: there is no {path} (start one with "
                           f"`station serve --db {db}`)") from None
    except OSError as err:
        raise StationError(f"cannot read {path}: {err.strerror or err}") from None
    if not stat.S_ISSOCK(st.st_mode):
        raise StationError(f"{path} is not a station's control socket (not a socket)")
    if st.st_uid != os.getuid():
        raise StationError(f"{path} belongs to another user (uid {st.st_uid}), not to you "
                           f"(uid {os.getuid()}): station ctl talks only to your own station")
    if st.st_mode & 0o077:
        raise StationError(f"{path} is open to other users (mode "
                           f"{stat.S_IMODE(st.st_mode):04o}); a station's control socket "
                           "is 0600: refusing it")


def send(db: Path, request: dict, timeout_s: float = TIMEOUT_S) -> dict:
    """Send ``request`` to the station serving ``db`` and return its reply."""
    path = ctl_path(db)
    check_socket(path, db)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(timeout_s)
    try:
        try:
            sock.connect(str(path))
        except (ConnectionRefusedError, FileNotFoundError):
            raise StationError(f"no station is running for {db} ({path} is left from one "
                               "that stopped; `station serve` replaces it)") from None
        except OSError as err:
            raise StationError(f"cannot connect to {path}: {err.strerror or err}") from None
        try:
            sock.sendall(encode(request))
            reply = read_message(sock)
        except socket.timeout:
            raise StationError(f"the station did not answer within {timeout_s:g} s") from None
        except (OSError, ValueError) as err:
            raise StationError(f"the station's answer could not be read: {err}") from None
    finally:
        sock.close()
    return reply


def ctl_command(args: argparse.Namespace) -> int:
    """Entry point of ``station ctl``: 0 done, 1 refused (the reason on stderr)."""
    reply = send(args.db, request_of(args))
    if not reply.get("ok"):
        print(f"station: refused: {reply.get('line', 'no reason given')}", file=sys.stderr)
        return 1
    if getattr(args, "json", False):
        print(json.dumps(reply.get("data"), sort_keys=True))
    else:
        print(reply.get("line", ""))
    return 0
