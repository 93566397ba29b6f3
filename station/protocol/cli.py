"""``station protocol check FILE`` and ``station protocol list``."""

from __future__ import annotations

import argparse

from station.errors import StationError
from station.protocol.consent_check import consent_warnings
from station.protocol.load import LoadedProtocol, builtin_dir, list_builtin, load_protocol
from station.protocol.plan import session_trial_count


def summary(loaded: LoadedProtocol) -> str:
    """One line: name, blocks, trials, participants and the sha256 prefix of the file."""
    p = loaded.protocol
    per_block = "+".join(str(p.block_trial_count(i)) for i in range(len(p.blocks)))
    if p.participants_per_session == 1:
        who = "1 participant per session"
    else:  # each does the individual blocks alone: more trials per session than planned
        who = (f"{p.participants_per_session} participants per session "
               f"({session_trial_count(p)} trials: each does the individual blocks alone)")
    return (f"{loaded.name}: {len(p.blocks)} blocks, {p.total_trials} trials ({per_block}), "
            f"{who}, sha256 {loaded.sha256_short}")


def protocol_command(args: argparse.Namespace) -> int:
    """Run ``protocol check`` (prints ``OK <summary>``) or ``protocol list``; 0 on success.

    A bad protocol raises :class:`~station.errors.ProtocolError`; the CLI prints it.
    """
    if args.protocol_command == "check":
        loaded = load_protocol(args.file)
        print(f"OK {summary(loaded)}")
        for i, model in sorted(loaded.robot_models.items()):
            print(f"robot model of blocks[{i}] ({loaded.protocol.blocks[i].kind}): "
                  f"{model.describe()}, not the participant's own fit (side: "
                  + ("mirrored to the participant's preferred side)"
                     if model.side_mode == "participant" else "the file's)"))
        for warning in consent_warnings(loaded.protocol):
            print(f"warning: {warning}")
        return 0
    if args.protocol_command == "list":
        names = list_builtin()
        if not names:
            raise StationError(f"no built-in protocols found in {builtin_dir()}")
        for name in names:
            loaded = load_protocol(name)
            print(f"{summary(loaded)} - {loaded.protocol.title}")
        return 0
    raise StationError(f"unknown protocol command {args.protocol_command!r}")
