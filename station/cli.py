"""Command line: ``station serve|ctl|simulate|export|report|exclude|delete-participant|protocol|bench``.

Every command turns a :class:`station.errors.StationError` (and argparse errors) into a
one-line message on stderr and a non-zero exit code; no traceback reaches the user.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import NoReturn

from station.errors import StationError
from station.analysis.selection import LEFT_OUT_REASONS
from station.vocabulary import SESSION_PURPOSES, SessionPurpose


MAX_PARTICIPANTS = 10_000
"""Upper limit of ``simulate --participants`` (a typo like 10**17 would never finish)."""


def _seed(text: str) -> int:
    """``--seed``: a non-negative integer (numpy's seeding refuses negative ones)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid int value: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer (got {value})")
    return value


def _participants(text: str) -> int:
    """``--participants``: an integer up to MAX_PARTICIPANTS (>= 1 is checked by simulate)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid int value: {text!r}") from None
    if value > MAX_PARTICIPANTS:
        raise argparse.ArgumentTypeError(f"must be at most {MAX_PARTICIPANTS} (got {value})")
    return value


def _include(text: str) -> frozenset[str]:
    """``report --include``: a comma-separated list of the reasons sessions are left out."""
    wanted = frozenset(w.strip() for w in text.split(",") if w.strip())
    unknown = sorted(wanted - set(LEFT_OUT_REASONS))
    if unknown or not wanted:
        raise argparse.ArgumentTypeError(
            f"unknown: {', '.join(unknown) or '(empty)'}; valid: {', '.join(LEFT_OUT_REASONS)}")
    return wanted


def one_line(text: str) -> str:
    """``text`` with line breaks shown as ``\\n``: user input (a path with a newline) must
    not split an error message over several lines."""
    return text.replace("\r", "\\r").replace("\n", "\\n")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2
        self.exit(2, f"station: error: {one_line(message)} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="station", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    v = sub.add_parser("serve", help="run the browser station (operator console + participant screen)")
    v.add_argument("--db", type=Path, default=Path("station.db"), help="SQLite database file")
    v.add_argument("--protocol", default="hrc_obstacle", help="built-in name or TOML file")
    v.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback only)")
    v.add_argument("--port", type=int, default=8080, help="port (the next free one if busy)")
    v.add_argument("--udp-port", type=int, default=9870,
                   help="UDP port on 127.0.0.1 for the external device input, bound at "
                        "start-up (0: a free one; docs/udp.md); the next port is "
                        "participant B's own in a dyad (0: a free one too)")
    v.add_argument("--device-max-force", type=float, default=200.0, metavar="N",
                   help="largest |F| a force device may send [N] (default 200; larger "
                        "packets are malformed)")
    v.add_argument("--device-max-position", type=float, default=2.0, metavar="M",
                   help="largest |handle position| a position device may send [m] "
                        "(default 2)")
    v.add_argument("--allow-origin", action="append", default=[], metavar="URL",
                   help="another origin whose pages may connect (e.g. a reverse proxy's "
                        "https://lab.example.org); repeatable; the station's own are "
                        "always allowed, every other gets HTTP 403 (docs/operator.md)")
    v.add_argument("--lsl", action="store_true",
                   help="publish the state and the session's markers as Lab Streaming Layer "
                        "streams (needs pip install 'station[lsl]'; docs/lsl.md)")

    from station.ui.ctl_client import add_ctl_parser

    add_ctl_parser(sub, _Parser)

    s = sub.add_parser("simulate", help="run complete sessions with simulated participants")
    s.add_argument("--protocol", default="hrc_obstacle", help="built-in name or TOML file")
    s.add_argument("--participants", type=_participants, default=None,
                   help=f"number of sessions (1..{MAX_PARTICIPANTS}; default 1)")
    s.add_argument("--seed", type=_seed, default=None,
                   help="seed of the whole simulation, >= 0 (default 0)")
    s.add_argument("--db", type=Path, required=True, help="SQLite database file")
    s.add_argument("--resume", action="store_true",
                   help="finish the interrupted simulated sessions in --db first; with "
                        "--participants and --seed also start those of that run not begun yet")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.add_argument("--realtime", action="store_true",
                   help="run the trials at real time (the loop's rate), stamping every sample")
    s.add_argument("--lsl", action="store_true",
                   help="stream the samples and markers on the Lab Streaming Layer (implies "
                        "--realtime; needs pip install 'station[lsl]')")
    s.add_argument("--purpose", choices=SESSION_PURPOSES, default=SessionPurpose.STUDY.value,
                   help="purpose stored with the new sessions (default study: a simulated "
                        "cohort reports like a study; its sessions are marked synthetic)")
    s.add_argument("--engine", choices=["scalar", "batch"], default="scalar",
                   help="scalar: one step at a time (the reference, the live loop's core); "
                        "batch: each block's trials together in the batch kernel (the same "
                        "trials, faster; docs/power.md)")

    pw = sub.add_parser("power", help="power of the report's checks per sample size "
                                      "(simulated cohorts; docs/power.md)")
    pw.add_argument("--protocol", default="hrc_obstacle", help="built-in name or TOML file")
    pw.add_argument("--participants", type=int, nargs="+", required=True, metavar="N",
                    help="sample sizes (participants; a dyad protocol: pairs)")
    pw.add_argument("--cohorts", type=int, default=200, help="cohorts per sample size")
    pw.add_argument("--seed", type=_seed, default=0, help="seed of the whole study, >= 0")
    pw.add_argument("--out", type=Path, required=True, help="output directory")
    pw.add_argument("--workers", type=int, default=1, help="local worker processes")
    pw.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="a Dask distributed scheduler, e.g. tcp://host:8786 (pip install "
                         "'station[dask]')")
    pw.add_argument("--quiet", action="store_true", help="no progress bar")

    e = sub.add_parser("export", help="export every table plus a data dictionary")
    e.add_argument("db", type=Path)
    e.add_argument("--out", type=Path, required=True)
    e.add_argument("--format", choices=["csv", "jsonl", "parquet"], default="csv")
    e.add_argument("--anonymize", action="store_true",
                   help="for sharing: codes P001.. in a random order, times as seconds since "
                        "the session's start, lab free text, seeds, station_id, hosts and "
                        "paths left out (the export's README and data dictionary say what)")
    e.add_argument("--keep-dates", action="store_true",
                   help="with --anonymize: keep the calendar dates and times (the lab's own "
                        "use; the export's README says so)")

    r = sub.add_parser("report", help="the study's results (HTML + PNG + CSV) from databases")
    r.add_argument("dbs", nargs="+", type=Path, metavar="DB", help="station database(s), pooled")
    r.add_argument("--out", type=Path, required=True, help="output directory")
    r.add_argument("--quiet", action="store_true", help="no progress lines")
    r.add_argument("--recovery-folds", type=int, default=5,
                   help="folds of the held-out recovery study on synthetic sessions "
                        "(0: leave it out; it refits each simulated person k times)")
    r.add_argument("--include", type=_include, default=frozenset(), metavar="WHAT[,WHAT...]",
                   help="also use sessions left out by default: "
                        f"{', '.join(LEFT_OUT_REASONS)} (default: completed study sessions only)")

    x = sub.add_parser("exclude", help="exclude a session from the results, with a reason")
    x.add_argument("db", type=Path, metavar="DB")
    x.add_argument("session_id", type=int, metavar="SESSION_ID")
    x.add_argument("--reason", required=True, help="why (stored in the audit trail)")
    x.add_argument("--revoke", action="store_true",
                   help="take the session's exclusion back (the reason says why)")

    d = sub.add_parser("delete-participant",
                       help="delete a participant's data on their request (asks twice)")
    d.add_argument("db", type=Path, metavar="DB")
    d.add_argument("code", metavar="CODE", help="the participant's code")
    d.add_argument("--yes", action="store_true",
                   help="do not ask (needed when stdin is not a terminal)")

    ft = sub.add_parser("fit", help="fit the OA model to stored trials, with uncertainties")
    ft.add_argument("db", type=Path, metavar="DB")
    ft.add_argument("--out", type=Path, required=True, help="JSON file to write")
    ft.add_argument("--session", type=int, nargs="+", dest="sessions", metavar="ID",
                    help="sessions to fit (default: every session)")
    ft.add_argument("--blocks", nargs="+", metavar="KIND",
                    help="block kinds whose successful trials are fitted (default individual; "
                         "dyad: each pair's coupled trials)")

    pr = sub.add_parser("protocol", help="protocol files")
    prs = pr.add_subparsers(dest="protocol_command", required=True, parser_class=_Parser)
    c = prs.add_parser("check", help="validate a protocol file")
    c.add_argument("file")
    prs.add_parser("list", help="list the built-in protocols")

    b = sub.add_parser("bench", help="run the benchmarks and print a results table")
    b.add_argument("names", nargs="*", help="benchmarks to run (default: all)")
    b.add_argument("--quick", action="store_true", help="shorter runs (for smoke tests)")
    b.add_argument("--out", type=Path, metavar="DIR", default=None,
                   help="folder for the results table latest.md (default: a folder outside "
                        "the checkout, printed at the end; bench/results for a run to commit)")
    return p


def _run(args: argparse.Namespace) -> int:
    if args.command == "serve":
        from station.ui.app import serve_command

        return serve_command(args)
    if args.command == "ctl":
        from station.ui.ctl_client import ctl_command

        return ctl_command(args)
    if args.command == "simulate":
        from station.session.simulate import simulate_command

        return simulate_command(args)
    if args.command == "power":
        from station.session.power import power_command

        return power_command(args)
    if args.command == "export":
        from station.store.export import export_command

        return export_command(args.db, args.out, args.format, args.anonymize,
                              keep_dates=args.keep_dates)
    if args.command == "report":
        from station.analysis.report import report_command

        return report_command(args.dbs, args.out, quiet=args.quiet,
                              recovery_folds=args.recovery_folds, include=args.include)
    if args.command == "exclude":
        from station.store.hygiene import exclude_command

        return exclude_command(args.db, args.session_id, args.reason, revoke=args.revoke)
    if args.command == "delete-participant":
        from station.store.hygiene import delete_participant_command

        return delete_participant_command(args.db, args.code, yes=args.yes)
    if args.command == "fit":
        from station.session.fit_command import fit_command

        return fit_command(args.db, args.out, args.sessions, args.blocks)
    if args.command == "protocol":
        from station.protocol.cli import protocol_command

        return protocol_command(args)
    if args.command == "bench":
        from station.bench import bench_command

        return bench_command(args.names, quick=args.quick, out=args.out)
    raise StationError(f"unknown command {args.command!r}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return _run(args)
    except StationError as err:
        from station.protocol._issues import ProtocolValidationError

        # a protocol's rule violations are a list, one line per problem (by design); any
        # other message is kept on one line
        text = str(err) if isinstance(err, ProtocolValidationError) else one_line(str(err))
        print(f"station: error: {text}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("station: interrupted", file=sys.stderr)
        return 130
