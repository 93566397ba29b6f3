"""The console's study hygiene controls, in the **Data** folder: which sessions the results
use, excluding a session (with a reason) or revoking that, and deleting a participant's
data on their request (the second press deletes; the first says exactly what will go).

The list of sessions is read through a read-only connection of its own
(:func:`station.analysis.load.open_readonly`), so the UI thread never uses the station's
store; exclusions and deletions are posted to the controller as typed commands
(:class:`~station.session.commands.ExcludeSession`,
:class:`~station.session.commands.DeleteParticipant`), whose worker is the one writer.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import viser

from station.analysis.selection import left_out_reasons
from station.errors import StationError
from station.session.commands import DeleteParticipant, ExcludeSession
from station.store.hygiene import describe
from station.store.rows import SessionPurposeRow

#: How often the session list is read again at most [s].
LIST_EVERY_S = 2.0
#: How many of the newest sessions the list shows.
LIST_ROWS = 12


def sessions_markdown(rows: Sequence[SessionPurposeRow], exclusions: dict[int, str]) -> str:
    """The newest sessions with their purpose, status and whether the results use them."""
    if not rows:
        return "No sessions in this database yet."
    lines = ["| session | participants | purpose | status | in results |", "|---|---|---|---|---|"]
    for r in rows[-LIST_ROWS:][::-1]:
        s = dict(r.as_dict(), excluded=exclusions.get(r.id))
        why = left_out_reasons(s)
        used = "yes" if not why else "no: " + ", ".join(
            f"excluded ({s['excluded']})" if w == "excluded" else w for w in why)
        lines.append(f"| {r.id} | {r.codes or r.code} | {r.purpose} | "
                     f"{r.status} | {used} |")
    more = len(rows) - LIST_ROWS
    tail = f"\n\n{more} older session(s) not shown." if more > 0 else ""
    return ("The results (report, Results folder) use completed **study** sessions that are "
            "not excluded.\n\n" + "\n".join(lines) + tail)


class DataPanel:
    """The Data folder's hygiene controls on one operator client (build inside the folder)."""

    def __init__(self, gui: viser.GuiApi, controller, db_path: Path):
        self.c = controller
        self.db_path = Path(db_path)
        self._listed_at = -LIST_EVERY_S
        self._listed_version = -1
        self._listed_status: tuple | None = None
        self.sessions_md = gui.add_markdown("")
        self.session_id = gui.add_number("Session id", initial_value=0, min=0, step=1)
        self.reason = gui.add_text("Reason", initial_value="")
        self.exclude = gui.add_button("Exclude session from results")
        self.revoke = gui.add_button("Revoke its exclusion")
        self.code = gui.add_text("Code to delete", initial_value="")
        self.delete = gui.add_button("Delete participant's data (asks again)", color="red")
        self.feedback = gui.add_markdown("")
        self._delete_armed: str | None = None  # the code the first press was for
        self.exclude.on_click(lambda _e: self._post_exclusion(revoke=False))
        self.revoke.on_click(lambda _e: self._post_exclusion(revoke=True))
        self.delete.on_click(lambda _e: self._on_delete())
        self.code.on_update(lambda _e: self._disarm())

    def _post_exclusion(self, *, revoke: bool) -> None:
        sid = int(self.session_id.value or 0)
        if sid < 1:
            self.feedback.content = "**Give the session id** (from the list above)."
            return
        if not self.reason.value.strip():
            self.feedback.content = "**Give a reason** (it is stored with the exclusion)."
            return
        self._run(ExcludeSession(session_id=sid, reason=self.reason.value, revoke=revoke))

    def _disarm(self) -> None:
        if self._delete_armed is not None:
            self._delete_armed = None
            self.delete.label = "Delete participant's data (asks again)"

    def _on_delete(self) -> None:
        code = self.code.value.strip()
        if not code:
            self.feedback.content = "**Give the participant's code** whose data is to be deleted."
            return
        if self._delete_armed != code:  # first press: say what will go
            from station.analysis.load import open_readonly

            try:
                with open_readonly(self.db_path) as store:
                    plan = store.participant_deletion_plan(code)
            except StationError as err:
                self.feedback.content = f"**Nothing deleted:** {err}"
                return
            self._delete_armed = code
            self.delete.label = f"Press again to delete {code} for good"
            self.feedback.content = (f"Deleting **{code}** removes {describe(plan)}, also from "
                                     "the file's free pages and log. Copies and exports made "
                                     "before are not touched. Press the red button again to "
                                     "delete.")
            return
        self._disarm()
        # viser's .value setter is not next to its getter: mypy takes it as read-only
        self.code.value = ""  # type: ignore[misc]
        self._run(DeleteParticipant(code=code))

    def _run(self, command) -> None:
        """Post ``command``, wait for the worker, and show its note here too."""
        self.c.post(command)
        try:
            self.c.wait_idle(timeout=30.0)
        except TimeoutError:
            self.feedback.content = "The station is busy; the result will show in the note."
            return
        self.feedback.content = f"**{self.c.view.message}**" if self.c.view.message else ""
        self._listed_at = -LIST_EVERY_S  # show the change at once

    def refresh(self, view_version: int, session_status: tuple | None = None) -> None:
        """Read the session list again when the station changed (at most every few s).

        ``session_status`` is the current session's (id, status): when it changes (a session
        created, completed, aborted) the list is read at once, so it never says "unfinished"
        beside a Results folder that says the session is complete."""
        now = time.monotonic()
        since = now - self._listed_at
        if session_status == self._listed_status and (
                since < LIST_EVERY_S or (view_version == self._listed_version
                                         and since < 10 * LIST_EVERY_S)):
            return
        self._listed_at, self._listed_version = now, view_version
        self._listed_status = session_status
        from station.analysis.load import open_readonly

        try:
            with open_readonly(self.db_path) as store:
                rows = store.session_purposes()
                exclusions = store.exclusions()
        except StationError as err:
            text = f"The session list cannot be read: {err}"
        else:
            text = sessions_markdown(rows, exclusions)
        if self.sessions_md.content != text:
            self.sessions_md.content = text
