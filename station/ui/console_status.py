"""The operator console's live status panel as Markdown (pure: from the controller's
:class:`~station.session.view.StationView` and the loop's statistics).

The console (:mod:`station.ui.console`) shows it; ``station ctl`` uses the status words.
"""

from __future__ import annotations

from station.session import recovery
from station.session.view import SessionView, StationView
from station.vocabulary import INPUT_SOURCES as SOURCES
from station.vocabulary import (
    BlockStatus, InputSource, PauseReason, SessionStatus, TrialOutcome)


def storage_failing(view: StationView) -> bool:
    """True while finished trials could not be stored (the controller's ``view.storage``)."""
    return not view.storage.ok


def storage_markdown(view: StationView) -> list[str]:
    """The status lines while storage fails (none while it works)."""
    if not storage_failing(view):
        return []
    n = view.storage.unsaved_trials
    error = str(view.storage.error or "unknown error").replace("`", "'")
    if view.storage.lost:  # the watchdog: the one line names the cause and since when
        return [f"**RECORDING STOPPED: {error}.**",
                f"{n} finished trial{'s are' if n != 1 else ' is'} kept in memory; the block "
                f"is paused. The station reopens the database and stores "
                f"{'them' if n != 1 else 'it'} by itself every {recovery.STORAGE_RETRY_S:g} s "
                "(or press **Retry storage**), then press **Continue** (Block). Do not shut "
                "the station down: trials still unsaved then are lost."]
    return [f"**RECORDING STOPPED: storing trials fails.** {n} finished "
            f"trial{'s are' if n != 1 else ' is'} kept in memory only, not in the database. "
            f"Error: `{error}`",
            f"The block is paused. The station retries storing by itself every "
            f"{recovery.STORAGE_RETRY_S:g} s. **What to do:** free disk space or fix the database "
            "file's permissions, press **Retry storage**, then **Continue** (Block). Do not "
            "shut the station down: trials still unsaved then are lost."]


def status_words(s: SessionView) -> str:
    """The session's status in words (what is happening and, when stopped, why)."""
    status = s.status
    cb = s.current_block
    block = "" if cb is None else f" {cb.ordinal + 1} ({cb.kind.replace('_', ' ')})"
    if status == SessionStatus.BREAK and s.fit_progress is not None and s.fit_progress.short:
        return "break; the fit has too few successful trials: repeat the individual block or abort"
    if status == SessionStatus.PAUSED:
        reason = s.pause_reason
        text = PauseReason(reason).description if reason is not None and \
            reason in PauseReason._value2member_map_ else "paused"
        if reason == PauseReason.PARTICIPANT_DISCONNECTED and s.paused_for:
            text = f"participant {s.paused_for}'s page disconnected"
        return f"paused: {text}"
    words: dict[str, str] = {
        SessionStatus.REGISTERED: "waiting for the participants' consent" if s.slots
        else "waiting for the participant's consent",
        SessionStatus.CONSENTED: "consent given; ready for the first block",
        SessionStatus.RUNNING: f"running block{block}",
        SessionStatus.BREAK: "break" + (f"; next: block{block}" if cb is not None else ""),
        SessionStatus.FITTING: "fitting the robot partner",
        SessionStatus.COMPLETED: "completed",
        SessionStatus.DECLINED: "ended: a participant declined consent" if s.slots
        else "ended: the participant declined consent",
        SessionStatus.ABORTED: "ended: aborted",
        SessionStatus.INTERRUPTED: "interrupted: resume it to continue",
    }
    return words.get(status, status)


DEVICE_LINE_PERIOD_S = 0.1
"""How often the console's device line is resent while its text changes [s] (a change
between stale and live is sent at once)."""


def device_markdown(statuses) -> str:
    """The device line(s), one per slot the session uses, from ``DeviceProxy.statuses()``
    (computed at the call: the packet age and staleness are live)."""
    lines = []
    for st in statuses:
        age = st["last_packet_age_s"]
        if age is None:
            state = "**not connected: no packet yet** (F_h = 0)"
        elif st["stale"]:
            state = f"**STALE: F_h = 0**, no packet for {age:.1f} s"
        else:
            state = (f"live, {10 * round(st['packet_rate_hz'] / 10):.0f} packets/s, "
                     f"protocol v{st['version']} ({st['kind']})")
        bad = (f"malformed {st['malformed']}"
               + (f" ({st['byte_swapped']} byte-swapped)" if st["byte_swapped"] else "")
               + (f", over limit {st['over_limit']}" if st.get("over_limit") else "")
               + f", out of order {st['out_of_order']}, foreign {st['foreign']}, "
               f"wrong slot {st['wrong_slot']}")
        episodes = st["stale_episodes"]
        where = f"UDP port {st['port']}"
        if st["slot"] == 1 and st.get("port_b") is not None:
            where += f" as slot 1, or B's port {st['port_b']}"
        lines.append(f"Device slot {st['slot']} ({where}): {state}; received "
                     f"{st['received']}, {bad}; stale episodes {episodes}")
    return "\n\n".join(lines)


def _trial_words(lt) -> str:
    mt = "–" if lt.movement_time_s is None else f"{lt.movement_time_s:.3f} s"
    return f"trial {lt.ordinal + 1} {lt.outcome}, MT {mt}, missed deadlines {lt.missed_deadlines}"


def pair_block_lines(s: SessionView) -> list[str]:
    """A two-participant session's running block(s), per lane: who (A, B, or both on the
    one point), which block, which trial, the outcomes so far; the armed conditions; and
    whose last trial ended how."""
    lanes: dict[int, list] = {}
    for x in s.slots:
        if x.lane is not None:
            lanes.setdefault(x.lane, []).append(x)
    progress: list[str] = []
    conditions: list[str] = []
    for _, group in sorted(lanes.items()):
        x = group[0]
        who = " and ".join(y.letter for y in group)
        out = ", ".join(f"{k} {v}" for k, v in sorted(x.outcomes.items())) or "none yet"
        block = "" if x.block_ordinal is None else f"block {x.block_ordinal + 1} "
        progress.append(f"**{who}**: {block}trial **{min(x.n_done + 1, x.n_total)} of "
                        f"{x.n_total}** (outcomes: {out})")
        c = getattr(getattr(x.setup, "tag", None), "condition", None)
        if c is not None:
            conditions.append(f"{who} distance {100 * c.distance_m:.0f} cm, width "
                              f"{100 * c.width_m:.0f} cm, ID {c.index_of_difficulty:.2f} bit")
    lines = [" | ".join(progress)]
    if conditions and s.status == SessionStatus.RUNNING and s.get_ready is None:
        lines.append("Condition: " + " | ".join(conditions))
    return lines + pair_last_trial_lines(s)


def pair_last_trial_lines(s: SessionView) -> list[str]:
    """Whose last trial ended how (a coupled trial is both participants')."""
    groups: list[tuple[object, list[str]]] = []
    for x in s.slots:
        if x.last_trial is None:
            continue
        same = next((g for g in groups if g[0] is x.last_trial), None)
        if same is None:
            groups.append((x.last_trial, [x.letter]))
        else:
            same[1].append(x.letter)
    if not groups:
        return []
    return ["Last trial: " + " | ".join(f"{' and '.join(who)} {_trial_words(lt)}"
                                        for lt, who in groups)]


def status_markdown(view: StationView, loop_stats: dict | None,
                    robot_saturated: bool = False) -> str:
    """The live status panel as Markdown."""
    s = view.session
    lines = ["### Station", *storage_markdown(view)]
    if s is None:
        lines.append("No session. Create one in **Session** (or resume an interrupted one).")
    else:
        who = (", ".join(f"participant {x.letter} **{x.code}**" for x in s.slots) if s.slots
               else f"participant **{s.code}**")
        lines.append(f"Session **{s.id}**, {who}, protocol `{s.protocol}`: "
                     f"**{status_words(s)}**")
        if s.purpose != "study":  # the Purpose dropdown keeps the last choice: say it
            lines.append(f"Purpose **{s.purpose}**: the study's results leave this session out")
        lines.append("Block order: " + " → ".join(
            f"{'**' if b.status == BlockStatus.RUNNING else ''}{b.kind}"
            f"{'**' if b.status == BlockStatus.RUNNING else ''} ({b.status})" for b in s.blocks))
        cb = s.current_block
        # a block not started yet has no "trial 1 of n"; with a short fit it is not next
        started = cb is not None and any(b.ordinal == cb.ordinal and
                                         b.status != BlockStatus.PENDING for b in s.blocks)
        ended = not s.is_open
        if cb is not None and ended:  # an aborted session: where it stopped, nothing next
            if started:
                lines.append(f"Block {cb.ordinal + 1} `{cb.kind}`: {cb.n_done} of "
                             f"{cb.n_total} trials done when the session ended")
        elif cb is not None and not started:
            short = s.fit_progress is not None and s.fit_progress.short
            lines.append("Next block: none until the individual block is repeated (or abort)"
                         if short else
                         f"Next block {cb.ordinal + 1} `{cb.kind}`: {cb.n_total} trials")
        elif cb is not None and any(x.lane is not None for x in s.slots):
            lines += pair_block_lines(s)  # each participant's own block, trial, last trial
        elif cb is not None:
            out = ", ".join(f"{k} {v}" for k, v in sorted(cb.outcomes.items())) or "none yet"
            lines.append(f"Block {cb.ordinal + 1} `{cb.kind}`: trial "
                         f"**{min(cb.n_done + 1, cb.n_total)} of {cb.n_total}**; "
                         f"outcomes: {out}; collisions: "
                         f"{cb.outcomes.get(TrialOutcome.COLLISION, 0)}")
        if s.robot_model is not None and not ended:  # the OA model driving the robot
            lines.append(s.robot_model.sentence)
        t = s.trial
        pair_running = any(x.lane is not None for x in s.slots)
        if t is not None and s.status == SessionStatus.RUNNING and s.get_ready is None and \
                not pair_running:
            lines.append(f"Condition: distance {100 * t.distance_m:.0f} cm, width "
                         f"{100 * t.width_m:.0f} cm, ID {t.index_of_difficulty:.2f} bit")
        lt = s.last_trial
        if s.slots and not pair_running:
            lines += pair_last_trial_lines(s)
        elif lt is not None and not s.slots:
            mt = "–" if lt.movement_time_s is None else f"{lt.movement_time_s:.3f} s"
            lines.append(f"Last trial {lt.ordinal + 1}: {lt.outcome}, MT {mt}, "
                         f"missed deadlines {lt.missed_deadlines}")
        gr = s.get_ready
        if gr is not None:
            pages = " and ".join(f"{x}'s" for x in gr.waiting_for) or "the participant's"
            waiting = f"Get ready: **waiting for {pages} page to draw the task**"
            lines.append(waiting if gr.left_s is None else
                         f"Get ready: **{max(1, int(-(-gr.left_s // 1)))} s** until the first "
                         "trial")
            if gr.not_rendered:
                lines.append(f"**{' and '.join(gr.not_rendered)}'s page did not confirm that "
                             "it drew the task** (no answer to the render request): check "
                             "that screen before the first target")
        if s.break_left_s is not None:
            left = int(round(s.break_left_s))
            lines.append(f"Break: **{left // 60}:{left % 60:02d}** left")
        if s.status in (SessionStatus.BREAK, SessionStatus.FITTING) and s.tlx_enabled:
            due = [x.letter for x in s.slots if x.tlx_due]
            tlx = ("waiting for " + " and ".join(due) if due else
                   "waiting for the participant" if s.tlx_due else "submitted")
            lines.append(f"NASA-TLX: **{tlx}**")
    def words(source: str) -> str:
        return InputSource(source).description if source in SOURCES else source

    if s is not None and s.slots:
        lines.append("Inputs: " + ", ".join(f"{x.letter} {words(x.input_source)}"
                                            for x in s.slots))
    else:
        lines.append(f"Input: {words(view.input_source)}")
    if robot_saturated:
        lines.append("3D view: the arm is at its joint-speed limit (it lags the point)")
    if loop_stats:
        sched = view.loop_scheduling
        lines.append(f"Loop: p99 lateness {loop_stats['p99_ms']:.2f} ms, missed deadlines "
                     f"{loop_stats['missed']} ({100 * loop_stats['miss_rate']:.2f} %)"
                     + (f"; {sched}" if sched else ""))
    return "\n\n".join(lines)
