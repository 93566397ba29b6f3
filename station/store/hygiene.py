"""``station exclude`` and ``station delete-participant``: study hygiene from the shell.

Excluding a session keeps every row and adds an event with the reason (``--revoke`` adds a
later event that takes it back); the report then leaves the session out and says why.
Deleting a participant removes their rows and bytes (:mod:`station.store.erasure`) after
two confirmations on a terminal; without a terminal only ``--yes`` deletes.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

from station.errors import StationError
from station.store.db import Store
from station.store.erasure import ParticipantDeletion


def exclude_command(db: Path, session_id: int, reason: str, *, revoke: bool = False) -> int:
    """CLI entry of ``station exclude DB SESSION_ID --reason TEXT [--revoke]``."""
    with Store.open(db, create=False) as store:
        if revoke:
            store.revoke_exclusion(session_id, reason)
            print(f"session {session_id}: exclusion revoked; it counts in the results again "
                  "(if it is a completed study session)")
        else:
            store.exclude_session(session_id, reason)
            print(f"session {session_id}: excluded from the results ({reason.strip()}); "
                  "nothing was deleted")
    return 0


def describe(plan: ParticipantDeletion) -> str:
    """The rows a deletion removes, in words (no code: the caller names the participant)."""
    rows = ", ".join(f"{table} {n}" for table, n in sorted(plan.rows.items()))
    n = len(plan.sessions)
    return f"{n} session{'s' if n != 1 else ''} and {plan.total_rows} rows ({rows})"


def delete_participant_command(
    db: Path, code: str, *, yes: bool = False, stdin: TextIO | None = None,
    ask: Callable[[str], str] = input,
) -> int:
    """CLI entry of ``station delete-participant DB CODE [--yes]``: show what goes, ask twice
    (on a terminal; without one only ``--yes`` deletes), delete, print what was removed."""
    stdin = sys.stdin if stdin is None else stdin
    with Store.open(db, create=False) as store:
        plan = store.participant_deletion_plan(code)
        print(f"participant {code!r} in {db}: {describe(plan)} would be deleted for good, "
              "with their bytes in the file and its log (copies and exports made earlier "
              "are not touched)")
        if not yes:
            if not stdin.isatty():
                raise StationError("not deleting: stdin is not a terminal, so nobody can "
                                   "confirm; add --yes to delete without asking")
            if ask("Delete this participant's data? [y/N] ").strip().lower() not in ("y", "yes"):
                print("nothing was deleted")
                return 1
            if ask("Type the participant code again to confirm: ").strip() != code:
                print("the code does not match; nothing was deleted")
                return 1
        done = store.delete_participant(code)
    print(f"deleted {describe(plan)}; the audit trail keeps one participant_deleted event "
          "with the time and these counts, without the code")
    if done.redacted_events:
        print(f"the code was also removed from {done.redacted_events} other event(s)")
    if not done.file_clean:
        print(f"warning: another program has {db} open, so old pages may stay in the file "
              "and its log until it closes the database", file=sys.stderr)
    return 0
