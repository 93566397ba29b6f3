"""The operator console of `station serve`: built per client, only after the token.

Folders: Session (new session: participant code, protocol, input source; resume of an
interrupted session), Block (start / pause / continue / abort), Break (extend / skip),
Fit (result, overlay plot, accept / refit), Data (downloads), Station (shutdown), plus a
live status panel and, only while storing finished trials fails, a *Retry storage* button
under it. Every control posts a typed command (:mod:`station.session.commands`) to the
:class:`~station.session.controller.StationController`, which also writes the audit trail;
what the console shows comes from the controller's :class:`~station.session.view.StationView`.
"""

from __future__ import annotations

import io
import tempfile
import zipfile
from datetime import datetime
from pathlib import Path

import viser

from station.session.actions import ActionState, actions
from station.session.commands import (
    Abort, AcceptFit, AssignPage, Create, ExtendBreak, Log, Pause, RepeatIndividualBlock,
    Resume, RetryStorage, SkipBreak, StartBlock, Unpause)
from station.session.controller import new_pseudonym
from station.session.view import FitProgress, SessionView, StationView
from station.ui.data_panel import DataPanel
from station.ui.console_status import DEVICE_LINE_PERIOD_S, device_markdown, status_markdown
from station.vocabulary import INPUT_SOURCE_DESCRIPTIONS, InputSource, SessionStatus
from station.vocabulary import INPUT_SOURCES as SOURCES
from station.vocabulary import SESSION_PURPOSES, SessionPurpose

#: The input dropdown's labels and the source each one names.
SOURCE_BY_LABEL = {label: source for source, label in INPUT_SOURCE_DESCRIPTIONS.items()}


class OperatorPanel:
    """All operator controls on one client."""

    def __init__(self, client: viser.ClientHandle, controller, db_path: Path, on_shutdown):
        self.client = client
        self.c = controller
        self.db_path = Path(db_path)
        self._shown_status = ""
        self._fit_shown: tuple[tuple[int, bool | None] | None, FitProgress | None, bool] | None \
            = None
        gui = client.gui
        gui.configure_theme(dark_mode=True, show_logo=False, show_share_button=False,
                            control_width="large")
        gui.main_panel.set_width(460)
        self.status = gui.add_markdown("**Station**: starting")
        # the device line: its own element, refreshed from the loop's shared memory by the
        # UI loop (refresh_device), not only when the controller's view changes
        self.device_md = gui.add_markdown("")
        self._device_shown: tuple[str, tuple[bool, ...] | None, float] = ("", None, 0.0)
        # (text, stale flags, when sent)
        self.message = gui.add_markdown("")  # a note that concerns no one step
        self._pseudonym_session: int | None = None  # the session the code field was last reset for
        self._resume_hint = ""
        # shown only while finished trials cannot be stored (view.storage.ok false)
        self.retry_storage = gui.add_button("Retry storage", color="orange", visible=False)
        with gui.add_folder("Session"):
            self.code = gui.add_text("Participant code", initial_value=new_pseudonym())
            self.protocol = gui.add_dropdown("Protocol", options=list(controller.protocols),
                                             initial_value=controller.default_protocol.name)
            self.source = gui.add_dropdown("Input", options=list(SOURCE_BY_LABEL),
                                           initial_value=InputSource.BROWSER.description)
            # participant B of a two-participant protocol (shown only for such a protocol)
            self.code_b = gui.add_text("Participant B code", initial_value=new_pseudonym())
            self.source_b = gui.add_dropdown("Input B", options=list(SOURCE_BY_LABEL),
                                             initial_value=InputSource.BROWSER.description)
            self.purpose = gui.add_dropdown("Purpose", options=list(SESSION_PURPOSES),
                                            initial_value=SessionPurpose.STUDY.value)
            self.create = gui.add_button("Create session", color="green")
            self.resume_choice = gui.add_dropdown("Interrupted", options=["(none)"],
                                                  initial_value="(none)")
            self.resume_info = gui.add_markdown("")
            self.resume = gui.add_button("Resume selected session")
            self.session_hint = gui.add_markdown("")
        # a two-participant session: who is A and B, and which page is whose screen
        self.pair_folder = gui.add_folder("Participants", visible=False)
        with self.pair_folder:
            self.pair_md = gui.add_markdown("")
            self.page_a = gui.add_dropdown("Screen of A", options=[NO_PAGE],
                                           initial_value=NO_PAGE)
            self.page_b = gui.add_dropdown("Screen of B", options=[NO_PAGE],
                                           initial_value=NO_PAGE)
        self._page_options: tuple = ()
        self._pages_shown: tuple = ()
        with gui.add_folder("Block"):
            self.start_block = gui.add_button("Start next block", color="green")
            self.pause = gui.add_button("Pause (aborts the running trial)")
            self.unpause = gui.add_button("Continue")
            self.abort = gui.add_button("Abort session", color="red")
            self.block_hint = gui.add_markdown("")
        with gui.add_folder("Break"):
            self.extend = gui.add_button("Extend break by 1 min")
            self.skip = gui.add_button("End break now")
            self.break_hint = gui.add_markdown("")
        self.fit_folder = gui.add_folder("Fit")
        with self.fit_folder:
            self.fit_md = gui.add_markdown(NO_FIT_TEXT)
            self.fit_img: viser.GuiImageHandle | None = None
            self.accept = gui.add_button("Accept fit, allow robot blocks", color="green")
            self.refit = gui.add_button("Reject and refit")
            self.repeat_block = gui.add_button("Repeat the individual block", color="orange")
            self.fit_hint = gui.add_markdown("")
        #: each action's button and the folder hint its reason goes to
        self._buttons = {"create": self.create, "resume": self.resume,
                         "start_block": self.start_block, "pause": self.pause,
                         "unpause": self.unpause, "abort": self.abort,
                         "extend_break": self.extend, "skip_break": self.skip,
                         "accept_fit": self.accept, "reject_fit": self.refit,
                         "repeat_block": self.repeat_block}
        self._hints = {"session": self.session_hint, "block": self.block_hint,
                       "break": self.break_hint, "fit": self.fit_hint}
        with gui.add_folder("Results"):
            self.results_md = gui.add_markdown(NO_RESULTS_TEXT)
            self.dl_report = gui.add_button("Download the report (HTML, zip)")
        self._results_for: object = ()  # the key of what the Results folder shows
        with gui.add_folder("Data"):
            self.dl_db = gui.add_button("Download database")
            self.dl_export = gui.add_button("Download export (CSV, zip)")
            self.data = DataPanel(gui, controller, self.db_path)
        with gui.add_folder("Station", expand_by_default=False):
            self.shutdown = gui.add_button("Shut down the station", color="red")
        self._armed: dict[str, bool] = {}
        self._wire(on_shutdown)

    # -- wiring ---------------------------------------------------------------------------
    def _on_create(self, _event) -> None:
        pair = self._two_participants(self.protocol.value)
        self.c.post(Create(code=self.code.value, protocol=self.protocol.value,
                           input_source=SOURCE_BY_LABEL[self.source.value],
                           purpose=self.purpose.value,
                           second_code=self.code_b.value if pair else "",
                           second_input_source=SOURCE_BY_LABEL[self.source_b.value]
                           if pair else None))
        # a pilot or test session is chosen for one session: the next one is a study
        # session unless the operator chooses again
        self.purpose.value = SESSION_PURPOSES[0]  # type: ignore[misc]  # viser setter

    def _two_participants(self, protocol_name: str) -> bool:
        loaded = self.c.protocols.get(protocol_name)
        return loaded is not None and loaded.protocol.participants_per_session == 2

    def _show_pair_fields(self) -> None:
        """Participant B's code and input only for a two-participant protocol."""
        pair = self._two_participants(self.protocol.value)
        self.code.label = "Participant A code" if pair else "Participant code"
        self.source.label = "Input A" if pair else "Input"
        self.code_b.visible = self.source_b.visible = pair

    def _on_page_choice(self, slot: int, dropdown) -> None:
        choice = dropdown.value
        client_id = None if choice == NO_PAGE else int(choice.split()[1])
        self.c.post(AssignPage(slot=slot, client_id=client_id))

    def refresh_pages(self, view: StationView, pages) -> None:
        """The Participants folder of a two-participant session: each participant's code,
        input, screen and consent, and the connected participant pages to choose from
        (``pages``: (client id, address, connected at) of each participant page)."""
        s = view.session
        # A and B's screens while they may be assigned; one participant's while it is open
        slots = s.slots if s is not None and actions(view)["assign_screen"].enabled else ()
        single = s is not None and not s.slots and s.is_open
        if self.pair_folder.visible != (bool(slots) or single):
            self.pair_folder.visible = bool(slots) or single
        if single:
            self._refresh_single_page(s, pages)
            return
        if not slots:
            return
        if self.page_a.label != "Screen of A":  # after a one-participant session
            self.page_a.label, self.page_b.visible = "Screen of A", True
        options = (NO_PAGE,) + tuple(page_label(cid, address, at) for cid, address, at in pages)
        labels = {cid: page_label(cid, address, at) for cid, address, at in pages}
        shown = (options, tuple((x.page, x.consent, x.input_source, x.code, x.lane, x.n_done,
                                 x.tlx_due) for x in slots))
        if shown == self._pages_shown:
            return
        self._pages_shown = shown
        self.pair_md.content = pair_markdown(slots, set(labels))
        for slot, dropdown in zip(slots, (self.page_a, self.page_b)):
            if tuple(dropdown.options) != options:
                dropdown.options = list(options)
            value = labels.get(slot.page, NO_PAGE)
            if dropdown.value != value:
                dropdown.value = value  # type: ignore[misc]  # viser setter
            need = slot.needs_page
            if dropdown.disabled == need:
                dropdown.disabled = not need

    def _refresh_single_page(self, s, pages) -> None:
        """The Participants folder of a one-participant session: which page is the
        participant's screen (the first page, until the operator chooses another)."""
        labels = {cid: page_label(cid, address, at) for cid, address, at in pages}
        value = labels.get(s.page, NO_PAGE)
        options = tuple(labels.values()) if value != NO_PAGE else \
            (NO_PAGE,) + tuple(labels.values())
        shown = ("single", options, s.page)
        if shown == self._pages_shown:
            return
        self._pages_shown = shown
        self.page_a.label, self.page_b.visible = "Participant's screen", False
        self.pair_md.content = single_page_markdown(s.page, set(labels))
        if tuple(self.page_a.options) != options:
            self.page_a.options = list(options)
        if self.page_a.value != value:
            self.page_a.value = value  # type: ignore[misc]  # viser setter
        if self.page_a.disabled:
            self.page_a.disabled = False

    def _wire(self, on_shutdown) -> None:
        c = self.c
        self.create.on_click(self._on_create)
        self.protocol.on_update(lambda _e: self._show_pair_fields())
        # only the operator's choices (viser also calls back when refresh_pages sets one)
        self.page_a.on_update(lambda e: self._on_page_choice(0, self.page_a)
                              if e.client is not None else None)
        self.page_b.on_update(lambda e: self._on_page_choice(1, self.page_b)
                              if e.client is not None else None)
        self._show_pair_fields()
        self.resume.on_click(self._on_resume)
        self.retry_storage.on_click(lambda _e: c.post(RetryStorage()))
        self.start_block.on_click(lambda _e: c.post(StartBlock()))
        self.pause.on_click(lambda _e: c.post(Pause()))
        self.unpause.on_click(lambda _e: c.post(Unpause()))
        self.abort.on_click(self._confirm(self.abort, "Abort session",
                                          lambda: c.post(Abort(reason="operator"))))
        self.extend.on_click(lambda _e: c.post(ExtendBreak(seconds=60.0)))
        self.skip.on_click(lambda _e: c.post(SkipBreak()))
        accept_poor = self._confirm(
            self.accept, self.accept.label, lambda: c.post(AcceptFit(accepted=True)),
            warning=lambda: " of a POOR fit (the robot will not move like this participant)")

        def on_accept(event) -> None:
            # a poor fit (its RMSE guide says so) is accepted on the second press only
            s = c.view.session
            fit = None if s is None else s.fit
            if fit is not None and fit.rmse_guide.startswith("**poor**"):
                accept_poor(event)
            else:
                c.post(AcceptFit(accepted=True))
        self.accept.on_click(on_accept)
        self.refit.on_click(lambda _e: c.post(AcceptFit(accepted=False)))
        self.repeat_block.on_click(lambda _e: c.post(RepeatIndividualBlock()))
        self.dl_db.on_click(lambda _e: self._download_db())
        self.dl_export.on_click(lambda _e: self._download_export())
        self.dl_report.on_click(lambda _e: self._download_report())
        self.shutdown.on_click(self._confirm(self.shutdown, "Shut down the station", on_shutdown,
                                             warning=self._unsaved_warning))

    def _unsaved_warning(self) -> str:
        """What a shutdown would lose now (storage failing with trials kept in memory)."""
        st = self.c.view.storage
        n = 0 if st.ok else st.unsaved_trials
        return f" and LOSE {n} unsaved trial{'s' if n != 1 else ''}" if n else ""

    def _confirm(self, button, label, action, warning=None):
        """A button that acts on the second press; the first shows what it will do
        (``warning()`` adds what would be lost, e.g. unsaved trials)."""
        def on_click(_e) -> None:
            if not self._armed.get(label):
                self._armed[label] = True
                extra = warning() if warning is not None else ""
                button.label = f"Press again to confirm: {label}{extra}"
                return
            self._armed[label] = False
            button.label = label
            action()
        return on_click

    def _on_resume(self, _e) -> None:
        choice = self.resume_choice.value
        if choice.startswith("session "):
            self._resume_hint = ""
            self.c.post(Resume(session_id=int(choice.split()[1])))
        else:  # never a silent no-op
            self._resume_hint = "Choose a session under **Interrupted** first."
            self.session_hint.content = self._resume_hint

    def _send(self, filename: str, content: bytes) -> None:
        """Hand ``content`` to the operator's browser as a file it saves at once (its
        download folder), not as a link in a notification."""
        self.client.send_file_download(filename, content, save_immediately=True)

    def _download_db(self) -> None:
        """A consistent copy of the whole database (SQLite backup API)."""
        with tempfile.TemporaryDirectory() as tmp:
            copy = Path(tmp) / "station.db"
            self.c.store.backup_to(copy)  # its own read-only connection: safe on this thread
            self._send(download_name("database", "db"), copy.read_bytes())
        self.c.post(Log("download_database", {}))

    def _download_export(self) -> None:
        from station.store.export import export_database

        with tempfile.TemporaryDirectory() as tmp:
            counts = export_database(self.db_path, Path(tmp) / "export", "csv")
            buf = io.BytesIO()
            with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
                for f in sorted((Path(tmp) / "export").iterdir()):
                    z.write(f, f.name)
            self._send(download_name("export", "zip"), buf.getvalue())
        self.c.post(Log("download_export", {"rows": counts}))

    def _download_report(self) -> None:
        """`station report` of this database, zipped (report.html + PNG + CSV)."""
        from station.analysis.report import build_report

        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "report"
            build_report([self.db_path], out, progress=lambda _m: None)
            buf = io.BytesIO()
            with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
                for f in sorted(out.rglob("*")):
                    if f.is_file():
                        z.write(f, f.relative_to(out))
            self._send(download_name("report", "zip"), buf.getvalue())
        self.c.post(Log("download_report", {}))

    def _show_results(self, session: SessionView | None) -> None:
        """IP, collisions and TLX by block of the session that just ended; while a session
        is open, that its results come when it ends (not the previous session's); with no
        session in this run (e.g. after a restart), the newest ended one in the database."""
        ended_id = session.id if session is not None and session.status in RESULT_STATUSES \
            else None
        key = ended_id if ended_id is not None else \
            (None if session is None else ("open", session.id))
        if self._results_for == key:
            return
        self._results_for = key
        if session is not None and ended_id is None:
            self.results_md.content = (f"Session {session.id}'s results appear here when it "
                                       "ends.")
            return
        from station.analysis import session_summary
        from station.errors import StationError

        try:
            sid = ended_id if ended_id is not None else newest_ended_session(self.db_path)
            self.results_md.content = NO_RESULTS_TEXT if sid is None else \
                results_markdown(session_summary(self.db_path, sid))
        except StationError as err:
            self.results_md.content = f"The results cannot be read: {err}"

    # -- refresh (UI thread, a few times a second) -------------------------------------------
    def refresh(self, view: StationView, loop_stats: dict | None,
                robot_saturated: bool = False) -> None:
        """Show ``view`` (the controller's newest), the loop's statistics and whether the
        3D view's arm is at its joint-speed limit; only what changed is sent."""
        text = status_markdown(view, loop_stats, robot_saturated)
        if text != self._shown_status:
            self._shown_status = text
            self.status.content = text
        step = view.note_step if view.note_step in self._hints else ""
        top = f"**Note:** {view.message}" if view.message and not step else ""
        if self.message.content != top:
            self.message.content = top
        actions = console_actions(view, self.resume_choice.value.startswith("session "))
        failing = actions["retry_storage"].enabled
        if self.retry_storage.visible != failing:
            self.retry_storage.visible = failing
        for name, state in actions.items():
            button = self._buttons.get(name)  # consent on paper, screens: no button here
            if button is not None and button.disabled != (not state.enabled):
                button.disabled = not state.enabled
        for folder, hint in self._hints.items():
            text = hint_markdown(actions, folder, view.message if step == folder else "")
            if folder == "session" and self._resume_hint and not text:
                text = self._resume_hint
            if hint.content != text:
                hint.content = text
        self._show_code(view)
        options = ["(none)"] + [f"session {r.session_id} ({r.code}, {r.protocol})"
                                for r in view.interrupted]
        if tuple(self.resume_choice.options) != tuple(options):
            self.resume_choice.options = options
            self.resume_info.content = "\n".join(
                f"- session {r.session_id}: finished trials per block {list(r.finished_trials)}"
                for r in view.interrupted) or "No interrupted sessions."
        self._show_results(view.session)
        self.data.refresh(view.version, None if view.session is None else
                          (view.session.id, view.session.status))
        fit = view.session.fit if view.session is not None else None
        progress = view.session.fit_progress if view.session is not None else None
        fit_key = (None if fit is None else (fit.fit_id, fit.accepted), progress,
                   view.session is None or view.session.robot_blocks)
        if fit_key != self._fit_shown:
            image_changed = (None if fit is None else fit.fit_id) != (
                None if not self._fit_shown or self._fit_shown[0] is None
                else self._fit_shown[0][0])
            self._fit_shown = fit_key
            self.fit_md.content = fit_status_markdown(fit, progress) if fit_key[2] else \
                NO_ROBOT_FIT_TEXT
            if not image_changed:
                return
            if self.fit_img is not None:
                self.fit_img.remove()
                self.fit_img = None
            if fit is not None:
                # the figure comes as RGB pixels (station.analysis.fit_figure): viser
                # encodes it once, as PNG, for the browser
                # in the Fit folder, without a label: the image takes the panel's full
                # width, between the summary and Accept / Reject
                with self.fit_folder:
                    self.fit_img = self.client.gui.add_image(
                        fit.image, label=None, format="png", order=self.accept.order - 0.5)

    def refresh_device(self, statuses, now: float) -> None:
        """Show the device's live status (``DeviceProxy.statuses()``; empty: no device
        session). Sent at once when a slot turns stale or live, else at most every
        :data:`DEVICE_LINE_PERIOD_S` when the text changed."""
        text = device_markdown(statuses)
        stale = tuple(st["stale"] for st in statuses)
        shown, shown_stale, at = self._device_shown
        if text == shown or (stale == shown_stale and now - at < DEVICE_LINE_PERIOD_S):
            return
        self._device_shown = (text, stale, now)
        self.device_md.content = text

    def show_stopped(self) -> None:
        """The station was shut down: the console says so and offers nothing more."""
        self.status.content = ("### Station stopped\n\nThe station was shut down; start "
                               "`station serve` again to go on (an open session is marked "
                               "interrupted and can be resumed).")
        self.message.content = ""
        for hint in self._hints.values():
            hint.content = ""
        for button in self._buttons.values():
            button.disabled = True

    def _show_code(self, view: StationView) -> None:
        """While a session is open the code field shows its participant (read-only); a
        fresh pseudonym appears only when a new session can be created."""
        s = view.session
        if s is not None and s.is_open:
            if self._pseudonym_session != s.id:
                self._pseudonym_session = s.id
                self.code.value = s.code  # type: ignore[misc]  # viser setter
                self.code.disabled = True
                if s.slots:  # participant B's too
                    self.code_b.value = s.slots[1].code  # type: ignore[misc]  # viser setter
                    self.code_b.disabled = True
        elif self._pseudonym_session is not None:
            self._pseudonym_session = None
            self.code.value = new_pseudonym()  # type: ignore[misc]  # viser setter
            self.code.disabled = False
            self.code_b.value = new_pseudonym()  # type: ignore[misc]  # viser setter
            self.code_b.disabled = False


def download_name(what: str, extension: str, at: datetime | None = None) -> str:
    """File name of a console download: what it is and when (local time, to the minute),
    e.g. ``station-export-2026-12-15T0431.zip``."""
    at = at or datetime.now()
    return f"station-{what}-{at:%Y-%m-%dT%H%M}.{extension}"


#: The session statuses whose results the Results folder shows.
RESULT_STATUSES = (SessionStatus.COMPLETED, SessionStatus.ABORTED)
NO_RESULTS_TEXT = "The session's results appear here when it ends."


def newest_ended_session(db_path: Path) -> int | None:
    """The newest completed or aborted session in the database (its own read-only
    connection), or None."""
    from station.analysis.load import open_readonly

    with open_readonly(db_path) as store:
        rows = store.session_purposes()
    return next((r.id for r in reversed(rows) if r.status in RESULT_STATUSES), None)


NO_FIT_TEXT = "No fit yet (it follows the individual block)."
NO_ROBOT_FIT_TEXT = ("This protocol has no robot blocks: nothing is fitted during the session "
                     "(`station fit` fits the OA model to stored trials afterwards).")
NO_PAGE = "(no screen)"


def page_label(client_id: int, address: str, connected_at: float) -> str:
    """A participant page in the console's screen choice (its number is on the page)."""
    return f"screen {client_id} ({address}, since {datetime.fromtimestamp(connected_at):%H:%M:%S})"


def single_page_markdown(page: int | None, connected: set[int]) -> str:
    """Which page is the participant's screen in a one-participant session."""
    if page is None:
        return ("No participant screen yet: open the station's URL on the participant's "
                "screen (the first page to connect becomes theirs).")
    where = "" if page in connected else " (disconnected)"
    return (f"The participant's screen is **screen {page}**{where}: only it shows the "
            "consent, the task and the NASA-TLX; every other page says it is not assigned "
            "and its answers are refused. Choose another screen here if that is the wrong one.")


def pair_markdown(slots, connected: set[int]) -> str:
    """Who participant A and B are, their inputs, screens and consent."""
    lines = ["Each participant needs a screen of their own: open the station's URL on it "
             "(it shows its number), then choose it here."]
    for x in slots:
        source = InputSource(x.input_source).description if x.input_source in SOURCES \
            else x.input_source
        if not x.needs_page:
            screen = "no screen needed (simulated)"
        elif x.page is None:
            screen = "**no screen assigned**"
        else:
            screen = f"screen {x.page}" + ("" if x.page in connected else " (**disconnected**)")
        consent = {None: "not answered", True: "agreed", False: "declined"}[x.consent]
        progress = f"; trial {min(x.n_done + 1, x.n_total)} of {x.n_total}" \
            if x.lane is not None and x.n_total else ""
        tlx = "; NASA-TLX due" if x.tlx_due else ""
        lines.append(f"**{x.letter}**: {x.code}, {source}; {screen}; consent {consent}"
                     f"{progress}{tlx}")
    return "\n\n".join(lines)


#: Which folder each action's reason is shown in, and the button's label there.
ACTION_FOLDERS = {"create": ("session", "Create session"),
                  "resume": ("session", "Resume selected session"),
                  "start_block": ("block", "Start next block"), "pause": ("block", "Pause"),
                  "unpause": ("block", "Continue"), "abort": ("block", "Abort session"),
                  "extend_break": ("break", "Extend break"),
                  "skip_break": ("break", "End break now"),
                  "accept_fit": ("fit", "Accept fit"), "reject_fit": ("fit", "Reject and refit"),
                  "repeat_block": ("fit", "Repeat the individual block")}


def console_actions(view: StationView, resume_selected: bool = True) -> dict[str, ActionState]:
    """The operator actions valid in ``view`` (:func:`station.session.actions.actions`, the
    one copy of the rules, shared with ``station ctl``)."""
    return actions(view, resume_selected=resume_selected)


def hint_markdown(actions: dict[str, ActionState], folder: str, note: str = "") -> str:
    """The folder's note (what the last step in it answered) and, for each action of the
    folder that is not valid now, why."""
    lines = [f"**Note:** {note}"] if note else []
    lines += [f"*{label}*: {actions[name].reason}" for name, (where, label) in
              ACTION_FOLDERS.items() if where == folder and name in actions
              and not actions[name].enabled and actions[name].reason]
    return "\n\n".join(lines)


def fit_status_markdown(fit, progress) -> str:
    """The Fit folder's text: what the fit needs and has, the fit and its decision."""
    lines = []
    if progress is not None:
        lines.append(f"The fit needs **{progress.need}** successful trials of the individual "
                     f"block; it has **{progress.have}**.")
        if progress.short:
            lines.append("Too few: **repeat the individual block** (new trials; the first "
                         "block stays stored and both are fitted) or abort the session.")
    if fit is None:
        lines.append(NO_FIT_TEXT if progress is None or not progress.short else "No fit yet.")
    else:
        lines.append(fit_markdown(fit))
        lines.append(f"**Fit {fit.fit_id} accepted**: the robot blocks use it."
                     if fit.accepted else "Accept it, or reject it to refit.")
    return "\n\n".join(lines)


def fit_markdown(fit) -> str:
    """The fit's summary line (a :class:`~station.session.view.FitView`)."""
    p = fit.params
    guide = f"RMSE {fit.rmse_guide}\n\n" if getattr(fit, "rmse_guide", "") else ""
    return (f"**Fit {fit.fit_id}**: RMSE **{1000 * fit.rmse_m:.1f} mm** over "
            f"{fit.n_trials} successful trials ({fit.fit_seconds:.1f} s)\n\n{guide}"
            f"a_K {p['a_k']:.1f}, b_K {p['b_k']:.1f}, a_D {p['a_d']:.2f}, "
            f"l1 {p['l1']:.2e}, l2 {p['l2']:.4f}, beta c0..c2 {p['c0']:.2f}, "
            f"{p['c1']:.2f}, {p['c2']:.2f}, side {p['side']:+d}, "
            f"side bias {1000 * p['side_bias_m']:.1f} mm" + estimates_markdown(fit))


#: Quantities of the fit shown with their uncertainty (prefixes of fit.quantities' names).
_PER_LEVEL = ("K@", "D@", "lambda@", "beta@")


def estimates_markdown(fit) -> str:
    """K, D per ID level and lambda, beta per obstacle distance with their 95 % intervals
    (1.96 standard errors); a quantity the data cannot pin down (interval wider than its
    value) says so instead of reading as known."""
    rows = [(n, v, se, ok) for n, v, se, ok in getattr(fit, "estimates", ())
            if n.startswith(_PER_LEVEL)]
    if not rows:
        return ""
    lines = ["", "", "| quantity | value ± 95 % |", "|---|---|"]
    for name, value, se, pinned in rows:
        text = f"{value:.4g} ± {1.96 * se:.2g}"
        lines.append(f"| {name} | {text if pinned else 'not pinned down (' + text + ')'} |")
    return "\n".join(lines)


def results_markdown(summary: dict) -> str:
    """The results view of one session (from station.analysis.session_summary)."""
    rows = ["| block | IP [bit/s] | IP from movement onset [bit/s] | collisions | TLX weighted "
            "| TLX raw |", "|---|---|---|---|---|---|"]
    ip, col, tlx = (summary.get(k, {}) for k in ("ip_by_block", "collisions_by_block",
                                                 "tlx_by_block"))
    for b in summary.get("blocks", []):
        k = b["ordinal"]
        i, c, t = (d.get(k) or d.get(str(k)) or {} for d in (ip, col, tlx))
        mean, sd = i.get("ip_bit_per_s"), i.get("ip_sd_bit_per_s") or 0.0
        ip_text = "–" if mean is None else f"{mean:.2f} ± {sd:.2f}"
        mo, mo_sd = i.get("ip_movement_onset_bit_per_s"), i.get("ip_movement_onset_sd_bit_per_s") or 0.0
        mo_text = "–" if mo is None else f"{mo:.2f} ± {mo_sd:.2f}"
        w, r = t.get("weighted"), t.get("raw")
        w_text = "–" if w is None else f"{w:.1f}"
        r_text = "–" if r is None else f"{r:.1f}"
        raters = (summary.get("tlx_by_rater") or {}).get(k) or (summary.get(
            "tlx_by_rater") or {}).get(str(k))
        if raters:  # a two-participant session: each participant's own form
            w_text = ", ".join(f"{who} {'–' if wt is None else f'{wt:.1f}'}"
                               for who, _, wt in raters)
            r_text = ", ".join(f"{who} {raw:.1f}" for who, raw, _ in raters)
        who = f" ({b['who']})" if b.get("who") else ""
        rows.append(f"| {b['ordinal'] + 1} {b['kind']}{who} | {ip_text} | {mo_text} | "
                    f"{c.get('text', '–')} | {w_text} | {r_text} |")
    head = f"**Results of session {summary.get('session_id')}** ({summary.get('status')})"
    if summary.get("synthetic"):
        head += " — synthetic data"
    return (head + "\n\n" + "\n".join(rows) + "\n\nIP over successful trials (mean ± SD): ID / MT with MT from target onset (the "
            "reaction time included), and from movement onset."
            + results_use_note(summary))


def results_use_note(summary: dict) -> str:
    """Whether the study's results (the report) use this session, and if not, why."""
    why = summary.get("left_out")
    if why is None:
        return ""
    if not why:
        return "\n\nThe study's results (report) use this session."
    words = [f"purpose {w}" if w in SESSION_PURPOSES else w for w in why]
    return ("\n\nThe study's results (report) leave this session out: " + ", ".join(words)
            + " (Data folder; `station report --include` brings it back).")
