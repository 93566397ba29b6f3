"""Which operator actions are allowed now, and why not: the one copy of the rules.

A pure function of the controller's :class:`~station.session.view.StationView`, used by
the operator console (which buttons are enabled, the reasons beside them) and by
``station ctl`` (which commands it refuses, with the same reasons), so the two never
disagree. The controller enforces the same rules again when a command runs; these say
beforehand what it would refuse, in the operator's words.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from station.session.view import SessionView, StationView
from station.vocabulary import ENDED_SESSION_STATUSES, PauseReason, SessionStatus


class Action(StrEnum):
    """An operator action (a console button, a ``station ctl`` command)."""

    CREATE = "create"
    RESUME = "resume"
    CONSENT_ON_PAPER = "consent_on_paper"
    ASSIGN_SCREEN = "assign_screen"
    START_BLOCK = "start_block"
    PAUSE = "pause"
    UNPAUSE = "unpause"
    ABORT = "abort"
    EXTEND_BREAK = "extend_break"
    SKIP_BREAK = "skip_break"
    ACCEPT_FIT = "accept_fit"
    REJECT_FIT = "reject_fit"
    REPEAT_BLOCK = "repeat_block"
    RETRY_STORAGE = "retry_storage"


@dataclass(frozen=True)
class ActionState:
    """Whether an action is valid now; ``reason`` says why not (or what it does)."""

    enabled: bool
    reason: str = ""


def _paper_consent(s: SessionView) -> ActionState:
    """Recording a signed paper consent form: only before the first block, for a
    participant who has not answered yet."""
    if s.status != SessionStatus.REGISTERED:
        return ActionState(False, f"session {s.id} is {s.status}: consent is recorded "
                                  "before the first block")
    if s.slots and all(x.consent is not None for x in s.slots):
        return ActionState(False, "both participants have answered the consent form")
    return ActionState(True)


def _tlx_wait(s: SessionView) -> str:
    """Whose NASA-TLX the next step waits for, by letter in a two-participant session."""
    due = [x.letter for x in s.slots if x.tlx_due]
    if not due:
        return "waiting for the participant's NASA-TLX"
    return f"waiting for {' and '.join(due)}'s NASA-TLX" if len(due) == 1 else \
        f"waiting for the NASA-TLX of {' and '.join(due)}"


def actions(view: StationView, *, resume_selected: bool = True) -> dict[str, ActionState]:
    """Every operator action (:class:`Action` values as keys) with whether it is valid in
    ``view`` and, if not, why. ``resume_selected``: an interrupted session is chosen to
    resume (the console's dropdown; ``station ctl`` has no resume).

    Pure: the same rules the controller enforces, so a disabled button never hides a step
    the station would take and an enabled one is never refused for its state."""
    no = ActionState
    s = view.session
    status = None if s is None else s.status
    ended = s is None or status in ENDED_SESSION_STATUSES
    failing = not view.storage.ok
    out: dict[str, ActionState] = {}
    # trials kept in memory (or the files lost): the station retries, the operator may too
    out["retry_storage"] = no(True) if failing else no(False, "no unsaved trials: recording works")
    if ended and not failing:
        out["create"] = no(True)
        out["resume"] = no(False, "no interrupted session") if not view.interrupted else \
            no(True) if resume_selected else \
            no(False, "choose a session under Interrupted first")
    else:
        why = ("finished trials are not stored yet: fix the storage first"
               if failing or s is None else f"session {s.id} is open; finish or abort it first")
        out["create"] = out["resume"] = no(False, why)
    none = "no session: create or resume one"
    if ended:
        why = none if s is None else f"session {s.id} has ended ({status})"
        for name in ("start_block", "pause", "unpause", "abort", "extend_break", "skip_break",
                     "accept_fit", "reject_fit", "repeat_block", "consent_on_paper",
                     "assign_screen"):
            out[name] = no(False, why)
        return out
    assert s is not None  # not ended: a session is open
    out["abort"] = no(True)
    out["consent_on_paper"] = _paper_consent(s)
    out["assign_screen"] = no(True) if s.slots else no(
        False, "screens are assigned only in a two-participant session")
    fit, progress = s.fit, s.fit_progress
    # start
    unassigned = [x.letter for x in s.slots if x.needs_page and x.page is None]
    if status == SessionStatus.REGISTERED and s.slots:
        out["start_block"] = no(False, "waiting for both participants' consent" + (
            f" (assign the screen of {' and '.join(unassigned)} under Participants: the "
            "consent form appears there)" if unassigned else ""))
    elif status == SessionStatus.REGISTERED:
        out["start_block"] = no(False, "waiting for the participant's consent")
    elif status == SessionStatus.RUNNING:
        out["start_block"] = no(False, "a block is running")
    elif status == SessionStatus.PAUSED and s.pause_reason == PauseReason.DEVICE_STALE:
        out["start_block"] = no(False, "the block is paused until the device's stream is "
                                       "back; it goes on by itself")
    elif status == SessionStatus.PAUSED:
        out["start_block"] = no(False, "the block is paused: press Continue")
    elif status == SessionStatus.INTERRUPTED:
        out["start_block"] = no(False, "the session is interrupted: resume it")
    elif s.tlx_due:
        out["start_block"] = no(False, _tlx_wait(s))
    elif progress is not None and progress.short:
        out["start_block"] = no(False, f"the fit needs {progress.need} successful trials and "
                                       f"has {progress.have}: repeat the individual block")
    elif fit is not None and fit.accepted is None:
        out["start_block"] = no(False, f"decide on fit {fit.fit_id} first")
    elif status == SessionStatus.FITTING or (s.current_block is not None and progress is not None
                                            and s.current_block.kind != "individual"):
        out["start_block"] = no(False, "the robot blocks need an accepted fit")
    elif unassigned and status != SessionStatus.RUNNING:
        out["start_block"] = no(False, f"assign a screen to participant "
                                       f"{' and '.join(unassigned)} first (Participants)")
    else:
        out["start_block"] = no(True)
    out["pause"] = no(True) if status == SessionStatus.RUNNING and not s.paused else \
        no(False, "no block is running")
    if status == SessionStatus.PAUSED and unassigned:
        out["unpause"] = no(False, f"assign a screen to participant {' and '.join(unassigned)} "
                                   "first (Participants)")
    elif status == SessionStatus.PAUSED:
        out["unpause"] = no(False, "recording is stopped: retry storage first") if failing \
            else no(True)
    else:
        out["unpause"] = no(False, "the block is not paused")
    breaking = s.break_left_s is not None
    out["extend_break"] = out["skip_break"] = no(True) if breaking else \
        no(False, "no break is running")
    undecided = fit is not None and fit.accepted is None
    if not s.robot_blocks:
        out["accept_fit"] = out["reject_fit"] = out["repeat_block"] = no(
            False, "no robot blocks in this protocol")
        return out
    out["accept_fit"] = out["reject_fit"] = no(True) if undecided else no(
        False, f"fit {fit.fit_id} is accepted" if fit is not None else "no fit to decide on yet")
    # the individual block is done and the robot blocks wait for a fit (too few successes,
    # an undecided or a failed fit): the engine's repeat_individual_block accepts this
    fit_due = progress is not None and s.current_block is not None and \
        s.current_block.kind != "individual"
    if status not in (SessionStatus.BREAK, SessionStatus.FITTING) or not fit_due:
        out["repeat_block"] = no(False, "only after the individual block, before the fit "
                                        "is accepted")
    elif s.tlx_due:
        out["repeat_block"] = no(False, _tlx_wait(s))
    else:
        out["repeat_block"] = no(True)
    return out
