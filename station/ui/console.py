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
from pathlib import Path

import viser

from station.session import recovery
from station.session.commands import (
    Abort, AcceptFit, Create, ExtendBreak, Log, Pause, Resume, RetryStorage, SkipBreak,
    StartBlock, Unpause)
from station.session.controller import new_pseudonym
from station.session.view import SessionView, StationView
from station.ui.data_panel import DataPanel
from station.vocabulary import (
    INPUT_SOURCE_DESCRIPTIONS, BlockStatus, InputSource, SessionStatus, TrialOutcome)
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
        self._fit_shown = None
        gui = client.gui
        gui.configure_theme(dark_mode=True, show_logo=False, show_share_button=False,
                            control_width="large")
        gui.main_panel.set_width(460)
        self.status = gui.add_markdown("**Station**: starting")
        self.message = gui.add_markdown("")
        # shown only while finished trials cannot be stored (view.storage.ok false)
        self.retry_storage = gui.add_button("Retry storage", color="orange", visible=False)
        with gui.add_folder("Session"):
            self.code = gui.add_text("Participant code", initial_value=new_pseudonym())
            self.protocol = gui.add_dropdown("Protocol", options=list(controller.protocols),
                                             initial_value=controller.default_protocol.name)
            self.source = gui.add_dropdown("Input", options=list(SOURCE_BY_LABEL),
                                           initial_value=InputSource.BROWSER.description)
            self.purpose = gui.add_dropdown("Purpose", options=list(SESSION_PURPOSES),
                                            initial_value=SessionPurpose.STUDY.value)
            self.create = gui.add_button("Create session", color="green")
            self.resume_choice = gui.add_dropdown("Interrupted", options=["(none)"],
                                                  initial_value="(none)")
            self.resume_info = gui.add_markdown("")
            self.resume = gui.add_button("Resume selected session")
        with gui.add_folder("Block"):
            self.start_block = gui.add_button("Start next block", color="green")
            self.pause = gui.add_button("Pause (aborts the running trial)")
            self.unpause = gui.add_button("Continue")
            self.abort = gui.add_button("Abort session", color="red")
        with gui.add_folder("Break"):
            self.extend = gui.add_button("Extend break by 1 min")
            self.skip = gui.add_button("End break now")
        with gui.add_folder("Fit"):
            self.fit_md = gui.add_markdown("No fit yet (it follows the individual block).")
            self.fit_img = None
            self.accept = gui.add_button("Accept fit, allow robot blocks", color="green")
            self.refit = gui.add_button("Reject and refit")
        with gui.add_folder("Results"):
            self.results_md = gui.add_markdown("The session's results appear here when it ends.")
            self.dl_report = gui.add_button("Download the report (HTML, zip)")
        self._results_for = None
        with gui.add_folder("Data"):
            self.dl_db = gui.add_button("Download database")
            self.dl_export = gui.add_button("Download export (CSV, zip)")
            self.data = DataPanel(gui, controller, self.db_path)
        with gui.add_folder("Station", expand_by_default=False):
            self.shutdown = gui.add_button("Shut down the station", color="red")
        self._armed: dict[str, bool] = {}
        self._wire(on_shutdown)

    # -- wiring ---------------------------------------------------------------------------
    def _wire(self, on_shutdown) -> None:
        c = self.c
        self.create.on_click(lambda _e: c.post(Create(
            code=self.code.value, protocol=self.protocol.value,
            input_source=SOURCE_BY_LABEL[self.source.value], purpose=self.purpose.value)))
        self.resume.on_click(self._on_resume)
        self.retry_storage.on_click(lambda _e: c.post(RetryStorage()))
        self.start_block.on_click(lambda _e: c.post(StartBlock()))
        self.pause.on_click(lambda _e: c.post(Pause()))
        self.unpause.on_click(lambda _e: c.post(Unpause()))
        self.abort.on_click(self._confirm(self.abort, "Abort session",
                                          lambda: c.post(Abort(reason="operator"))))
        self.extend.on_click(lambda _e: c.post(ExtendBreak(seconds=60.0)))
        self.skip.on_click(lambda _e: c.post(SkipBreak()))
        self.accept.on_click(lambda _e: c.post(AcceptFit(accepted=True)))
        self.refit.on_click(lambda _e: c.post(AcceptFit(accepted=False)))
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
            self.c.post(Resume(session_id=int(choice.split()[1])))

    def _download_db(self) -> None:
        """A consistent copy of the whole database (SQLite backup API)."""
        with tempfile.TemporaryDirectory() as tmp:
            copy = Path(tmp) / "station.db"
            self.c.store.backup_to(copy)  # its own read-only connection: safe on this thread
            self.client.send_file_download(self.db_path.name, copy.read_bytes())
        self.c.post(Log("download_database", {}))

    def _download_export(self) -> None:
        from station.store.export import export_database

        with tempfile.TemporaryDirectory() as tmp:
            counts = export_database(self.db_path, Path(tmp) / "export", "csv")
            buf = io.BytesIO()
            with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
                for f in sorted((Path(tmp) / "export").iterdir()):
                    z.write(f, f.name)
            self.client.send_file_download(f"{self.db_path.stem}_export.zip", buf.getvalue())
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
            self.client.send_file_download(f"{self.db_path.stem}_report.zip", buf.getvalue())
        self.c.post(Log("download_report", {}))

    def _show_results(self, session: SessionView | None) -> None:
        """IP, collisions and TLX by block of the session that just ended."""
        if session is None or session.status not in (SessionStatus.COMPLETED,
                                                     SessionStatus.ABORTED):
            return
        if self._results_for == session.id:
            return
        self._results_for = session.id
        from station.analysis import session_summary

        self.results_md.content = results_markdown(session_summary(self.db_path, session.id))

    # -- refresh (UI thread, a few times a second) -------------------------------------------
    def refresh(self, view: StationView, loop_stats: dict | None,
                robot_saturated: bool = False) -> None:
        """Show ``view`` (the controller's newest), the loop's statistics and whether the
        3D view's arm is at its joint-speed limit; only what changed is sent."""
        text = status_markdown(view, loop_stats, robot_saturated)
        if text != self._shown_status:
            self._shown_status = text
            self.status.content = text
        msg = view.message
        if self.message.content != (f"**Note:** {msg}" if msg else ""):
            self.message.content = f"**Note:** {msg}" if msg else ""
        failing = storage_failing(view)
        if self.retry_storage.visible != failing:
            self.retry_storage.visible = failing
            # Continue would only be refused while trials cannot be stored
            self.unpause.disabled = failing
        options = ["(none)"] + [f"session {r.session_id} ({r.code}, {r.protocol})"
                                for r in view.interrupted]
        if tuple(self.resume_choice.options) != tuple(options):
            self.resume_choice.options = options
            self.resume_info.content = "\n".join(
                f"- session {r.session_id}: finished trials per block {list(r.finished_trials)}"
                for r in view.interrupted) or "No interrupted sessions."
        self._show_results(view.session)
        self.data.refresh(view.version)
        fit = view.session.fit if view.session is not None else None
        fit_key = None if fit is None else fit.fit_id
        if fit_key != self._fit_shown:
            self._fit_shown = fit_key
            if self.fit_img is not None:
                self.fit_img.remove()
                self.fit_img = None
            if fit is None:
                self.fit_md.content = "No fit yet (it follows the individual block)."
            else:
                self.fit_md.content = fit_markdown(fit)
                # the figure comes as RGB pixels (station.analysis.fit_figure): viser
                # encodes it once, as PNG, for the browser
                self.fit_img = self.client.gui.add_image(fit.image, label="measured vs model",
                                                         format="png", order=self.accept.order - 0.5)


def fit_markdown(fit) -> str:
    """The fit's summary line (a :class:`~station.session.view.FitView`)."""
    p = fit.params
    return (f"**Fit {fit.fit_id}**: RMSE **{1000 * fit.rmse_m:.1f} mm** over "
            f"{fit.n_trials} successful trials ({fit.fit_seconds:.1f} s)\n\n"
            f"a_K {p['a_k']:.1f}, b_K {p['b_k']:.1f}, a_D {p['a_d']:.2f}, "
            f"l1 {p['l1']:.2e}, l2 {p['l2']:.4f}, beta c0..c2 {p['c0']:.2f}, "
            f"{p['c1']:.2f}, {p['c2']:.2f}, side {p['side']:+d}, "
            f"side bias {1000 * p['side_bias_m']:.1f} mm")


def results_markdown(summary: dict) -> str:
    """The results view of one session (from station.analysis.session_summary)."""
    rows = ["| block | IP [bit/s] | collisions | TLX weighted | TLX raw |", "|---|---|---|---|---|"]
    ip, col, tlx = (summary.get(k, {}) for k in ("ip_by_block", "collisions_by_block",
                                                 "tlx_by_block"))
    for b in summary.get("blocks", []):
        k = b["ordinal"]
        i, c, t = (d.get(k) or d.get(str(k)) or {} for d in (ip, col, tlx))
        mean, sd = i.get("ip_bit_per_s"), i.get("ip_sd_bit_per_s") or 0.0
        ip_text = "–" if mean is None else f"{mean:.2f} ± {sd:.2f}"
        w, r = t.get("weighted"), t.get("raw")
        w_text = "–" if w is None else f"{w:.1f}"
        r_text = "–" if r is None else f"{r:.1f}"
        rows.append(f"| {b['ordinal'] + 1} {b['kind']} | {ip_text} | {c.get('text', '–')} | "
                    f"{w_text} | {r_text} |")
    head = f"**Results of session {summary.get('session_id')}** ({summary.get('status')})"
    if summary.get("synthetic"):
        head += " — synthetic data"
    return (head + "\n\n" + "\n".join(rows) + "\n\nIP over successful trials (mean ± SD)."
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


def storage_failing(view: StationView) -> bool:
    """True while finished trials could not be stored (the controller's ``view.storage``)."""
    return not view.storage.ok


def storage_markdown(view: StationView) -> list[str]:
    """The status lines while storage fails (none while it works)."""
    if not storage_failing(view):
        return []
    n = view.storage.unsaved_trials
    error = str(view.storage.error or "unknown error").replace("`", "'")
    return [f"**RECORDING STOPPED: storing trials fails.** {n} finished "
            f"trial{'s are' if n != 1 else ' is'} kept in memory only, not in the database. "
            f"Error: `{error}`",
            f"The block is paused. The station retries storing by itself every "
            f"{recovery.STORAGE_RETRY_S:g} s. **What to do:** free disk space or fix the database "
            "file's permissions, press **Retry storage**, then **Continue** (Block). Do not "
            "shut the station down: trials still unsaved then are lost."]


def status_markdown(view: StationView, loop_stats: dict | None,
                    robot_saturated: bool = False) -> str:
    """The live status panel as Markdown."""
    s = view.session
    lines = ["### Station", *storage_markdown(view)]
    if s is None:
        lines.append("No session. Create one in **Session** (or resume an interrupted one).")
    else:
        lines.append(f"Session **{s.id}**, participant **{s.code}**, protocol "
                     f"`{s.protocol}`, status **{s.status}**"
                     + (" (paused)" if s.paused else ""))
        lines.append("Block order: " + " → ".join(
            f"{'**' if b.status == BlockStatus.RUNNING else ''}{b.kind}"
            f"{'**' if b.status == BlockStatus.RUNNING else ''} ({b.status})" for b in s.blocks))
        cb = s.current_block
        if cb is not None:
            out = ", ".join(f"{k} {v}" for k, v in sorted(cb.outcomes.items())) or "none yet"
            lines.append(f"Block {cb.ordinal + 1} `{cb.kind}`: trial "
                         f"**{min(cb.n_done + 1, cb.n_total)} of {cb.n_total}**; "
                         f"outcomes: {out}; collisions: "
                         f"{cb.outcomes.get(TrialOutcome.COLLISION, 0)}")
        t = s.trial
        if t is not None and s.status == SessionStatus.RUNNING:
            lines.append(f"Condition: distance {100 * t.distance_m:.0f} cm, width "
                         f"{100 * t.width_m:.0f} cm, ID {t.index_of_difficulty:.2f} bit")
        lt = s.last_trial
        if lt is not None:
            mt = "–" if lt.movement_time_s is None else f"{lt.movement_time_s:.3f} s"
            lines.append(f"Last trial {lt.ordinal + 1}: {lt.outcome}, MT {mt}, "
                         f"missed deadlines {lt.missed_deadlines}")
        if s.break_left_s is not None:
            left = int(round(s.break_left_s))
            lines.append(f"Break: **{left // 60}:{left % 60:02d}** left")
        if s.status in (SessionStatus.BREAK, SessionStatus.FITTING):
            tlx = "waiting for the participant" if s.tlx_due else "submitted"
            lines.append(f"NASA-TLX: **{tlx}**")
    source = view.input_source
    lines.append(f"Input: {InputSource(source).description if source in SOURCES else source}")
    dev = view.device
    if dev is not None:
        age = dev.last_packet_age_s
        state = "**STALE: F_h = 0**" if dev.stale else "live"
        lines.append(f"Device (UDP port {dev.port}): {state}; {dev.packet_rate_hz:.0f} "
                     f"packets/s, last packet {'never' if age is None else f'{1000 * age:.0f} ms ago'}"
                     f", malformed {dev.malformed}, received {dev.received}")
    if robot_saturated:
        lines.append("3D view: the arm is at its joint-speed limit (it lags the point)")
    if loop_stats:
        sched = view.loop_scheduling
        lines.append(f"Loop: p99 lateness {loop_stats['p99_ms']:.2f} ms, missed deadlines "
                     f"{loop_stats['missed']} ({100 * loop_stats['miss_rate']:.2f} %)"
                     + (f"; {sched}" if sched else ""))
    return "\n\n".join(lines)
